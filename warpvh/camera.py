"""Orbit camera around a volume: perspective or orthographic, named axis views."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from warpvh._checks import is_int, is_real

#: Named views give the viewing direction (ParaView's convention: "+z" looks along +z) and the view-up.
AXIS_VIEWS = {
    "+x": ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    "-x": ((-1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    "+y": ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
    "-y": ((0.0, -1.0, 0.0), (0.0, 0.0, 1.0)),
    "+z": ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
    "-z": ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
}
#: |forward x up| below this counts as a polar view: the up vector is replaced (see `_orbit`).
POLAR_EPS = 1e-6
#: Largest magnitude of an angle (azimuth, elevation, roll), degrees: a thousand turns and more is a typo (at 1e17
#: float64 no longer holds whole degrees, and the cosine of 1e300 is that of an angle nobody asked for). The CLI's
#: angle options share it.
MAX_ANGLE = 360.0e3


def _cross(a, b) -> np.ndarray:
    """a x b of two 3-vectors (np.cross costs ~10x more on a single pair)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _norm(v) -> float:
    return math.sqrt(float(np.dot(v, v)))


def _unit(v, name: str) -> np.ndarray:
    """``v`` as a unit float64 3-vector; a ValueError (TypeError for what is not numbers) naming ``name``."""
    w = _vector(v, name)
    big = float(np.abs(w).max()) if np.isfinite(w).all() else np.nan
    if not (np.isfinite(big) and big > 0):
        raise ValueError(f"{name} must be a non-zero finite 3-vector, got {v!r}")
    w = w / big  # (1e300, 1e300, 0) and (1e-300, 0, 0) are directions too: their squares leave float64
    return w / _norm(w)


def _vector(v, name: str) -> np.ndarray:
    """``v`` as a float64 3-vector (not checked for finiteness); TypeError / ValueError naming ``name``."""
    if isinstance(v, str | bytes) or v is None:
        raise TypeError(f"{name} must be three numbers (x, y, z), got {v!r}")
    try:
        w = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be three numbers (x, y, z), got {v!r}") from None
    if w.shape != (3,):
        raise ValueError(f"{name} must be three numbers (x, y, z), got {v!r}")
    return w


def _real(v, name: str) -> float:
    """``v`` as a finite float; TypeError for what is not a real number (bool, str, complex, arrays), ValueError for
    NaN/Inf, both naming ``name``."""
    if not is_real(v):
        raise TypeError(f"{name} must be a real number, got {v!r}")
    if not math.isfinite(float(v)):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return float(v)


#: Largest distance of the eye from the volume centre, and largest image-plane half extent, in world units: inside
#: float32 (3.4e38), which the kernels use, with room for their sums and products.
MAX_EXTENT = 1e37


@dataclass(frozen=True)
class View:
    """One camera placed for one volume, float64: what the kernels and the references consume."""

    eye: np.ndarray
    forward: np.ndarray
    right: np.ndarray
    up: np.ndarray
    half_width: float  # tan(fov_x / 2) for perspective, world half-width for orthographic
    half_height: float
    orthographic: bool

    def rays(self, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        """Ray origins and unit directions, shape (height * width, 3), row 0 at the top."""
        u = (np.arange(width) + 0.5) / width * 2.0 - 1.0
        v = 1.0 - (np.arange(height) + 0.5) / height * 2.0
        uu, vv = np.meshgrid(u * self.half_width, v * self.half_height)
        offs = uu.reshape(-1, 1) * self.right + vv.reshape(-1, 1) * self.up
        if self.orthographic:
            return self.eye + offs, np.broadcast_to(self.forward, offs.shape).copy()
        d = self.forward + offs
        return np.broadcast_to(self.eye, d.shape).copy(), d / np.linalg.norm(d, axis=1, keepdims=True)


@dataclass(frozen=True)
class Camera:
    """Orbit camera looking at a centre (default: the volume centre).

    The eye sits at ``distance`` from the centre in direction
    ``(cos(el) cos(az), cos(el) sin(az), sin(el))`` of the frame whose third axis is ``up`` and whose first axis is
    world x made normal to ``up`` (world y where ``up`` is along x), i.e. azimuth turns about ``up`` and elevation
    lifts towards it: elevation 0 is normal to ``up`` whatever its direction. A named ``view`` ("+x", ... "-z") sets
    the viewing direction and up instead, then azimuth and elevation orbit from there.

    Args:
        azimuth, elevation: degrees.
        distance: eye to centre in world units; None fits the bounding sphere (perspective) or puts the eye
            just outside it (orthographic).
        up: world up vector.
        fov: field of view in degrees across the image's shorter side (vertical for landscape; perspective).
        orthographic: parallel rays covering the bounding sphere uniformly.
        view: named axis view or None.
        center: look-at point (x, y, z) or None for the volume centre.
        zoom: scales the image plane (2 shows half the extent).
        roll: degrees the image turns about the viewing direction (counter-clockwise); e.g. 180 turns a named
            view upside down.
    """

    azimuth: float = 0.0
    elevation: float = 0.0
    distance: float | None = None
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    fov: float = 30.0
    orthographic: bool = False
    view: str | None = None
    center: tuple[float, float, float] | None = None
    zoom: float = 1.0
    roll: float = 0.0

    def __post_init__(self):
        for name in ("azimuth", "elevation", "fov", "zoom", "roll"):
            _real(getattr(self, name), name)
        for name in ("azimuth", "elevation", "roll"):
            _angles(getattr(self, name), name)
        if not 0.0 < self.fov < 180.0:
            raise ValueError(f"fov must be in (0, 180) degrees, got {self.fov}")
        if self.zoom <= 0:
            raise ValueError(f"zoom must be positive, got {self.zoom}")
        if self.distance is not None and not _real(self.distance, "distance") > 0:
            raise ValueError(f"distance must be a positive number, got {self.distance!r}")
        if self.view is not None and not (isinstance(self.view, str) and self.view in AXIS_VIEWS):
            raise ValueError(f"view must be one of {sorted(AXIS_VIEWS)}, got {self.view!r}")
        if not isinstance(self.orthographic, bool | np.bool_):
            raise TypeError(f"orthographic must be True or False, got {self.orthographic!r}")
        _unit(self.up, "up")
        if self.center is not None and not np.isfinite(_vector(self.center, "center")).all():
            raise ValueError(f"center must be three finite numbers (x, y, z), got {self.center!r}")

    def place(self, volume, width: int, height: int) -> View:
        """The `View` of this camera for ``volume`` and an image of ``width`` x ``height`` rays."""
        return self.place_orbits(volume, width, height, [self.azimuth], [self.elevation])[0]

    def place_orbits(self, volume, width: int, height: int, azimuth, elevation) -> list[View]:
        """The `View`s of this camera moved to each (``azimuth[i]``, ``elevation[i]``), degrees: `place` of each,
        vectorised (a view set of thousands of views is placed in milliseconds instead of a second)."""
        for name, n in (("width", width), ("height", height)):
            if not is_int(n) or n < 1:
                raise ValueError(f"{name} must be a positive integer (rays), got {n!r}")
        az, el = (np.radians(_angles(a, name)) for a, name in ((azimuth, "azimuth"), (elevation, "elevation")))
        if az.shape != el.shape:
            raise ValueError(f"azimuth and elevation must have the same length, got {az.size} and {el.size}")
        center = volume.center if self.center is None else np.asarray(self.center, dtype=np.float64)
        radius = volume.radius
        if self.view is not None:
            direction, up = (np.asarray(v) for v in AXIS_VIEWS[self.view])
            back = -direction
        else:
            up = _unit(self.up, "up")
            back = _horizontal(up)
        forward, up = _orbit(back, up, az, el)
        aspect = width / height
        if self.orthographic:
            distance = self.distance if self.distance is not None else 1.5 * radius
            hh = radius / self.zoom * (1.0 if aspect >= 1 else 1.0 / aspect)
        else:
            t = np.tan(np.radians(self.fov) / 2)
            distance = self.distance if self.distance is not None else 1.05 * radius / np.sin(np.radians(self.fov) / 2)
            hh = t / self.zoom * (1.0 if aspect >= 1 else 1.0 / aspect)
        eye = center - distance * forward
        # the kernels hold the eye (relative to the volume centre) and the image plane in float32
        far = float(np.abs(eye - volume.center).max())
        if not far <= MAX_EXTENT:
            if float(np.abs(center - volume.center).max()) > distance:
                cause = f"center {center.tolist()}"
            elif self.distance is not None:
                cause = f"distance {distance:g}"
            else:
                cause = f"fov {self.fov:g} (fitting the volume from {distance:.3g})"
            raise ValueError(f"{cause} puts the eye {far:.3g} world units from the volume centre, beyond "
                             f"{MAX_EXTENT:g}")  # fmt: skip
        wide = hh * max(aspect, 1.0) * (1.0 if self.orthographic else distance)
        if not wide <= MAX_EXTENT:
            raise ValueError(f"zoom {self.zoom:g} makes the image {wide:.3g} world units wide at the volume, beyond "
                             f"{MAX_EXTENT:g}")  # fmt: skip
        right = np.cross(forward, up)
        right /= np.linalg.norm(right, axis=1, keepdims=True)
        true_up = np.cross(right, forward)
        c, s = np.cos(np.radians(self.roll)), np.sin(np.radians(self.roll))
        right, true_up = c * right + s * true_up, c * true_up - s * right
        return [View(eye[i], forward[i], right[i], true_up[i], hh * aspect, hh, self.orthographic)
                for i in range(len(az))]  # fmt: skip


def _angles(a, name: str) -> np.ndarray:
    """Finite angles (degrees) within +-`MAX_ANGLE` as a flat float64 array; TypeError / ValueError naming
    ``name``."""
    try:
        out = np.asarray(a, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be numbers (degrees), got {a!r}") from None
    if not np.isfinite(out).all():
        raise ValueError(f"{name} must be finite, got {a!r}")
    if out.size and np.abs(out).max() > MAX_ANGLE:
        raise ValueError(f"{name} must be within +-{MAX_ANGLE:g} degrees, got {a!r}")
    return out


def _horizontal(up: np.ndarray) -> np.ndarray:
    """The unit direction of azimuth 0 about ``up``: world x made normal to ``up`` (world y where up is along x)."""
    h = np.array([1.0, 0.0, 0.0]) - up * up[0]
    if _norm(h) < POLAR_EPS:
        h = np.array([0.0, 1.0, 0.0]) - up * up[1]
    return h / _norm(h)


def _orbit(back: np.ndarray, up: np.ndarray, az: np.ndarray, el: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward directions (n, 3) after orbiting the eye direction ``back`` by azimuths/elevations ``az``, ``el``
    (radians, shape (n,)) about ``up``, and a usable up for each (``up``, or at the poles the horizontal direction
    the orbit came from, so that the image keeps turning)."""
    side = _cross(up, back)
    if _norm(side) < POLAR_EPS:  # named view along up is impossible; axis views never are
        side = _cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else _cross(up, [0.0, 1.0, 0.0])
    side /= _norm(side)
    base = _cross(side, up)  # horizontal part of back, unit
    h = back - up * np.dot(back, up)
    el = el + np.arctan2(np.dot(back, up), _norm(h))
    horizontal = np.cos(az)[:, None] * base + np.sin(az)[:, None] * side
    eye_dir = np.cos(el)[:, None] * horizontal + np.sin(el)[:, None] * up
    forward = -eye_dir / np.linalg.norm(eye_dir, axis=1, keepdims=True)
    ups = np.repeat(up[None, :], len(az), axis=0)
    polar = np.linalg.norm(np.cross(forward, up), axis=1) < POLAR_EPS
    ups[polar] = np.where((np.sin(el) > 0)[:, None], -horizontal, horizontal)[polar]
    return forward, ups


#: The 8 corners of a box as (x, y, z) choices of hi (True) or lo.
_CORNER_BITS = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], dtype=bool)


def box_corners(volume) -> np.ndarray:
    """The 8 corners (8, 3) of the volume's box (the hull of the voxel centres), world units."""
    lo, hi = volume.box
    return np.where(_CORNER_BITS, hi, lo)


def radial_frame(volume, kind: str, center=None, axis=(0.0, 0.0, 1.0)) -> View:
    """The frame of radial rays about ``center`` (default: the volume centre): a `View` whose eye is the centre,
    whose (right, forward, up) is an orthonormal frame with up = ``axis`` (polar axis of the sphere, axis of the
    cylinder), half_width the radius R that covers the whole box and half_height the cylinder's half length.
    """
    if kind not in ("spherical", "cylindrical"):
        raise ValueError(f"kind must be 'spherical' or 'cylindrical', got {kind!r}")
    lo, hi = volume.box
    c = 0.5 * (lo + hi) if center is None else _vector(center, "center")
    if not np.isfinite(c).all():
        raise ValueError(f"center must be three finite numbers (x, y, z), got {center!r}")
    if not ((c >= lo).all() and (c <= hi).all()):  # the paper's centres lie in the volume domain (eq. 8)
        raise ValueError(f"center must lie inside the volume's box {lo.tolist()} .. {hi.tolist()}, got {c.tolist()}")
    up = _unit(axis, "axis")
    right = _cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    right /= _norm(right)
    forward = _cross(up, right)
    corners = box_corners(volume) - c
    along = corners @ up
    if kind == "spherical":
        radius = float(np.linalg.norm(corners, axis=1).max())
        half = radius
    else:
        radius = float(np.linalg.norm(corners - along[:, None] * up, axis=1).max())
        half = float(np.abs(along).max())
    return View(c, forward, right, up, radius, half, False)  # > 0: a volume has 2 voxels a side at least
