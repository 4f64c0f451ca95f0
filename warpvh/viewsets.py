"""Viewpoint sets for view-independent histograms and image sweeps: Fibonacci spheres and cylinder rings.

A `ViewSet` is a deterministic, ordered list of viewing directions about an ``up`` axis, each given as
(azimuth, elevation) in degrees of the frame used by `Camera` (azimuth turns about ``up``, elevation lifts
towards it), plus the camera model shared by every view. ``views(volume, width, height)`` places them with
`Camera.place`, so the view of index i is the same on every machine: shards (`warpvh.shards`) and workers
(`warpvh.distributed`) only need the description (`ViewSet.to_dict`) and the indices they own.

- ``sphere(n)``: the Fibonacci (golden-angle) lattice, n points of equal area on the sphere (or, with
  ``hemisphere=True``, on the half with elevation >= 0), ordered from the top down.
- ``cylinder(rings, heights)``: ``rings`` azimuths (equally spaced, from 0) at each of ``heights`` heights on a
  cylinder about ``up``; heights are equally spaced on the cylinder wall (not in angle) between the
  elevations -max_elevation and +max_elevation, each view looking at the volume centre; ordered height by
  height, azimuths within.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from warpvh._checks import is_int
from warpvh.camera import Camera, View, _real, _unit

KINDS = ("sphere", "cylinder")
#: Largest view set (the launch grid holds the view index in an int32 ray index).
MAX_VIEWS = 1 << 20
GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))


@dataclass(frozen=True)
class ViewSet:
    """An ordered set of viewing directions about ``up`` and the camera model they share.

    Build one with `sphere` or `cylinder`.

    Attributes:
        kind: "sphere" or "cylinder".
        count: number of views (sphere) or azimuth rings (cylinder).
        heights: cylinder heights (1 for spheres).
        hemisphere: sphere only: keep the half with elevation >= 0.
        max_elevation: cylinder only: elevation (degrees) of the top and bottom heights' centres.
        orthographic, fov, zoom: the `Camera` of every view.
        up: the sphere's pole / the cylinder's axis (x, y, z).
    """

    kind: str = "sphere"
    count: int = 64
    heights: int = 1
    hemisphere: bool = False
    max_elevation: float = 45.0
    orthographic: bool = True
    fov: float = 30.0
    zoom: float = 1.0
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        for name in ("count", "heights"):
            v = getattr(self, name)
            if not (is_int(v) and v >= 1):
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        for name in ("hemisphere", "orthographic"):  # a string ("no") would have been taken as True
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise TypeError(f"{name} must be True or False, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))  # to_dict is JSON
        if self.count * self.heights > MAX_VIEWS:
            what = "views" if self.heights == 1 else f"views x heights ({self.count} x {self.heights})"
            raise ValueError(f"{what}: a view set holds at most {MAX_VIEWS} views, got {self.count * self.heights}")
        if self.kind == "sphere" and self.heights != 1:
            raise ValueError(f"heights is for cylinders; a sphere has heights=1, got {self.heights!r}")
        if self.kind == "cylinder" and self.hemisphere:
            raise ValueError("hemisphere is for spheres; a cylinder's views are set by heights and max_elevation")
        if not 0.0 <= _real(self.max_elevation, "max_elevation") < 90.0:
            raise ValueError(f"max_elevation must be in [0, 90) degrees, got {self.max_elevation!r}")
        object.__setattr__(self, "up", tuple(float(c) for c in _unit(self.up, "up")))
        self.camera()  # validates the camera model

    def __len__(self) -> int:
        return self.count * self.heights

    def angles(self) -> np.ndarray:
        """(n, 2) float64 (azimuth, elevation) in degrees, in the set's order."""
        if self.kind == "sphere":
            i = np.arange(self.count, dtype=np.float64)
            # equal-area bands: z at the centres of n equal slices of [-1, 1] (or [0, 1] for a hemisphere)
            z = 1.0 - (i + 0.5) / self.count * (1.0 if self.hemisphere else 2.0)
            az = np.degrees(np.mod(i * GOLDEN_ANGLE, 2.0 * np.pi))
            el = np.degrees(np.arcsin(np.clip(z, -1.0, 1.0)))
            return np.stack([az, el], axis=1)
        top = np.tan(np.radians(self.max_elevation))
        h = np.linspace(top, -top, self.heights) if self.heights > 1 else np.zeros(1)
        el = np.degrees(np.arctan(h))
        az = np.arange(self.count, dtype=np.float64) * (360.0 / self.count)
        ee, aa = np.meshgrid(el, az, indexing="ij")
        return np.stack([aa.ravel(), ee.ravel()], axis=1)

    def directions(self) -> np.ndarray:
        """(n, 3) float64 unit vectors from the centre towards each eye, in the frame whose third axis is up
        and whose first axis is that of `Camera` at azimuth 0 (world x for up = +z)."""
        a = np.radians(self.angles())
        az, el = a[:, 0], a[:, 1]
        return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)

    def camera(self, azimuth: float = 0.0, elevation: float = 0.0) -> Camera:
        """The set's camera model (projection, fov, zoom, up) at one orbit position."""
        return Camera(azimuth=azimuth, elevation=elevation, up=self.up, fov=self.fov, orthographic=self.orthographic,
                      zoom=self.zoom)  # fmt: skip

    def cameras(self, indices=None) -> list[Camera]:
        """The `Camera` of each view (all of them, or those at ``indices``)."""
        ang = self.angles()
        idx = range(len(self)) if indices is None else indices
        return [self.camera(float(ang[i, 0]), float(ang[i, 1])) for i in idx]

    def views(self, volume, width: int, height: int, indices=None) -> list[View]:
        """The placed `View`s for ``volume`` and a ``width`` x ``height`` ray grid (placed together)."""
        ang = self.angles() if indices is None else self.angles()[np.asarray(indices, dtype=np.int64)]
        return self.camera().place_orbits(volume, width, height, ang[:, 0], ang[:, 1])

    def to_dict(self) -> dict:
        """A JSON description from which `from_dict` rebuilds the same set."""
        d = asdict(self)
        d["up"] = list(self.up)
        d["n_views"] = len(self)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ViewSet:
        d = {k: v for k, v in d.items() if k != "n_views"}
        return cls(**{**d, "up": tuple(d.get("up", (0.0, 0.0, 1.0)))})

    def describe(self) -> str:
        cam = "orthographic" if self.orthographic else f"perspective {self.fov:g} deg"
        if self.kind == "sphere":
            return f"{'hemi' if self.hemisphere else ''}sphere of {self.count} views ({cam})"
        return f"cylinder of {self.count} azimuths x {self.heights} heights ({cam})"


def sphere(n: int, *, hemisphere: bool = False, orthographic: bool = True, fov: float = 30.0, zoom: float = 1.0,
           up=(0.0, 0.0, 1.0)) -> ViewSet:  # fmt: skip
    """``n`` views on a Fibonacci sphere (or upper hemisphere about ``up``); see `ViewSet`."""
    return ViewSet("sphere", n, 1, hemisphere, 45.0, orthographic, fov, zoom, tuple(up))


def cylinder(rings: int, heights: int = 1, *, max_elevation: float = 30.0, orthographic: bool = True,
             fov: float = 30.0, zoom: float = 1.0, up=(0.0, 0.0, 1.0)) -> ViewSet:  # fmt: skip
    """``rings`` azimuths x ``heights`` heights on a cylinder about ``up``; see `ViewSet`."""
    return ViewSet("cylinder", rings, heights, False, max_elevation, orthographic, fov, zoom, tuple(up))
