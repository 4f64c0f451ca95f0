"""The `Volume`: a scalar field on a regular grid, kept in its native dtype."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

import numpy as np

from warpvh._checks import warn
from warpvh.camera import MAX_EXTENT
from warpvh.tf import FLOAT32_MIN_LEVELS, float32_levels, float32_range_problem, read_only

#: Smallest voxel spacing in world units (1 / spacing stays a normal float32 number).
MIN_SPACING = 1e-35
#: Largest |box coordinate| in smallest spacings: float64 positions then resolve a voxel to 2^-12 of it.
MAX_OFFSET_VOXELS = 2.0**40
#: The kernels hold positions in float32 relative to the volume centre, rounded to 2^-24 of their distance from it:
#: at the box's corners ``radius / min(spacing) * 2^-24`` smallest spacings (`Volume.position_error`), which only
#: strongly anisotropic spacings make large (a box of n voxels a side: n * 5e-8). Measured (VH L1 against the float64
#: `reference.march`, 64 bins, needle-shaped boxes of 8^3-48^3 voxels, two scenes, orthographic rays across the thin
#: axis): at most 0.002 below 2^-12 of a voxel, up to 0.006 at 2^-11..2^-10, 0.02-0.14 at 1/16, 0.06-0.24 at 1/8, up
#: to 1.1 at 1/2 (spacing (1e-3, 1, 1e3) at 16^3: 0.45 of a voxel, L1 0.44); about 2-12 times the error.
POSITION_ROUNDING = 2.0**-24
#: Position error (smallest spacings) from which a Volume is refused: its VHs would be several % off and worse.
MAX_POSITION_ERROR = 2.0**-4
#: Position error from which a Volume warns (`PrecisionWarning`): its VHs may be more than the engine's accuracy off.
WARN_POSITION_ERROR = 2.0**-12

#: dtypes kept on the device as they are; anything else is converted (see `Volume`).
NATIVE_DTYPES = (np.uint8, np.uint16, np.int16, np.float32)


class PrecisionWarning(UserWarning):
    """The kernels' float32 positions place this volume's samples only to a visible fraction of a voxel (see
    `Volume.position_error`)."""


def _triple(value, name: str, positive: bool) -> tuple[float, float, float]:
    try:
        out = tuple(float(v) for v in (value if isinstance(value, Sequence | np.ndarray) else (value,) * 3))
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number or three numbers (x, y, z), got {value!r}") from None
    if len(out) != 3 or not all(np.isfinite(out)):
        raise ValueError(f"{name} must be three finite numbers (x, y, z), got {value!r}")
    if positive and min(out) <= 0.0:
        raise ValueError(f"{name} must be positive, got {out}")
    return out


class Volume:
    """A scalar volume: a C-order array indexed ``[z, y, x]`` with world geometry.

    Voxel ``[k, j, i]`` sits at ``origin + (i, j, k) * spacing``; the box sampled by the renderer is the hull
    of the voxel centres. Values map to ``[0, 1]`` for classification by ``value_range`` (data units).

    Args:
        data: array of shape ``(nz, ny, nx)``, each axis >= 2. uint8, uint16, int16 and float32 are kept as
            they are; bool, int8 and uint8-like integers that fit int16 become int16, other types float32.
            Byte-swapped (big-endian) input becomes native. Values beyond float32's range raise ValueError;
            a conversion to float32 that leaves fewer than `FLOAT32_MIN_LEVELS` distinct values across the
            data's range (a range far from 0) warns. ``volume.data`` is a read-only view, shared with ``data``
            where no conversion was needed: results are cached by a digest of the data made once, so do not
            change ``data`` afterwards (build a new Volume).
        spacing: voxel size ``(sx, sy, sz)`` in world units, or one number. Spacings so unlike each other that the
            kernels' float32 positions would be off by `MAX_POSITION_ERROR` (1/16) of a voxel or more raise
            ValueError, from `WARN_POSITION_ERROR` (2^-12) they warn (`position_error`, `PrecisionWarning`).
        origin: world position ``(x, y, z)`` of voxel ``[0, 0, 0]``.
        value_range: ``(lo, hi)`` data values mapped to 0 and 1; default: the data's finite min and max.
            A zero-width range maps every value to 0.
        nan_as: value written over NaN/Inf voxels. Without it, NaN/Inf voxels raise ValueError.
        name: label used in reports.
    """

    def __init__(
        self,
        data: np.ndarray,
        spacing: float | Sequence[float] = 1.0,
        origin: Sequence[float] = (0.0, 0.0, 0.0),
        value_range: tuple[float, float] | None = None,
        nan_as: float | None = None,
        name: str = "volume",
    ):
        data = np.asarray(data)
        if data.ndim != 3:
            raise ValueError(f"data must be a 3D array indexed [z, y, x], got shape {data.shape}")
        if min(data.shape) < 2:
            raise ValueError(f"data must have at least 2 voxels along each axis, got shape {data.shape}")
        if data.dtype.kind not in "biuf":
            raise TypeError(f"data must hold numbers, got dtype {data.dtype}")
        self.data = np.ascontiguousarray(_native(data))
        if self.data.dtype.kind == "f":
            bad = ~np.isfinite(self.data)
            if bad.any():
                if nan_as is None:
                    raise ValueError(f"data holds {int(bad.sum())} NaN/Inf voxels; pass nan_as=<value> to replace them")
                big = float(np.finfo(self.data.dtype).max)  # 1e39 had become Inf voxels in float32 data
                if not (np.isfinite(nan_as) and abs(nan_as) <= big):
                    raise ValueError(f"nan_as must be finite and within {self.data.dtype} (+-{big:.3g}), got {nan_as}")
                self.data = self.data.copy()
                self.data[bad] = nan_as
        self.data = read_only(self.data)  # results are cached by the data's digest, made once
        self.spacing = _triple(spacing, "spacing", positive=True)
        self.origin = _triple(origin, "origin", positive=False)
        self._check_geometry()
        self.name = str(name)
        lo, hi = float(self.data.min()), float(self.data.max())
        self.data_range = (lo, hi)
        self.value_range = self._check_range(value_range) if value_range is not None else (lo, hi)
        if data.dtype.newbyteorder("=") == np.float32 or value_range is not None:  # else `_native` has warned
            self._check_levels()
        self._digest: str | None = None
        self._device_cache: dict = {}

    def _check_geometry(self) -> None:
        if min(self.spacing) < MIN_SPACING:
            raise ValueError(f"spacing {self.spacing} is below {MIN_SPACING:g} (the kernels' float32 1 / spacing)")
        lo, hi = self.box
        if not np.all(hi - lo <= MAX_EXTENT):  # the kernels hold positions in float32, as cameras'
            raise ValueError(f"spacing {self.spacing} makes the box {float((hi - lo).max()):.3g} world units wide, "
                             f"beyond {MAX_EXTENT:g} (the kernels' float32)")  # fmt: skip
        # first: the box's own extent is then < 2^21 smallest spacings, so an offset beyond MAX_OFFSET_VOXELS is the
        # origin's doing (spacing (1e-6, 1, 1e6) at the origin 0 had been blamed on the origin)
        self._check_position_error()
        offset = float(np.maximum(np.abs(lo), np.abs(hi)).max()) / min(self.spacing)
        if not offset <= MAX_OFFSET_VOXELS:
            raise ValueError(f"origin {self.origin} puts the box {offset:.3g} voxels from 0, beyond "
                             f"{MAX_OFFSET_VOXELS:.3g} (float64 no longer resolves a voxel's position)")  # fmt: skip

    def _check_position_error(self) -> None:
        """Refuse spacings whose anisotropy makes the kernels' float32 sample positions garbage, warn where they are
        visibly off (`MAX_POSITION_ERROR`, `WARN_POSITION_ERROR`): spacing (1e-3, 1, 1e3) at 16^3 had given a VH 0.44
        off the float64 reference (L1) without a word. Made here, before any march, radial march or adjoint, and
        before the CLI's step warnings."""
        error = self.position_error
        reach = f"spacing {self.spacing} puts the box's corners {error / POSITION_ROUNDING:.3g} smallest spacings from "
        if not error < MAX_POSITION_ERROR:
            raise ValueError(f"{reach}its centre, where the kernels' float32 positions are off by ~{error:.2g} of a "
                             f"voxel (at most {MAX_POSITION_ERROR:g}; VHs would be garbage): give the spacings in one "
                             "unit, or resample the data to spacings closer to each other")  # fmt: skip
        if error >= WARN_POSITION_ERROR:
            warn(f"{reach}its centre, where the kernels' float32 positions are off by ~{error:.2g} of a voxel, which "
                 "moves VHs by up to ~10 times as much (L1)", PrecisionWarning)  # fmt: skip

    @property
    def position_error(self) -> float:
        """How far the kernels' float32 sample positions may be off, in smallest spacings: ``radius / min(spacing) *
        2^-24`` (positions are relative to the volume centre; see `POSITION_ROUNDING`)."""
        return self.radius / min(self.spacing) * POSITION_ROUNDING

    @staticmethod
    def _check_range(value_range) -> tuple[float, float]:
        try:
            lo, hi = (float(v) for v in value_range)
        except (TypeError, ValueError):
            raise TypeError(f"value_range must be two numbers (lo, hi), got {value_range!r}") from None
        if not (np.isfinite(lo) and np.isfinite(hi)) or hi < lo:
            raise ValueError(f"value_range must be finite with lo <= hi, got {(lo, hi)}")
        if problem := float32_range_problem(lo, hi):
            raise ValueError(f"value_range [{lo:g}, {hi:g}] {problem}")
        return lo, hi

    def with_value_range(self, value_range: tuple[float, float] | None) -> Volume:
        """A view of this volume classified over another value range (shares data and device resources)."""
        out = object.__new__(Volume)
        out.__dict__.update(self.__dict__)
        out.value_range = self._check_range(value_range) if value_range is not None else self.data_range
        out._check_levels()
        return out

    def _check_levels(self) -> None:
        """Warn where float32 data resolves its value range into few values: the kernels interpolate in float32
        (data 1000 + [0, 0.01] had given VH L1 0.26 against the float64 reference, without a word)."""
        lo, hi = self.value_range
        levels = float32_levels(lo, hi)
        if self.data.dtype == np.float32 and 0 < levels < FLOAT32_MIN_LEVELS:
            warn(
                f"value_range [{lo:.9g}, {hi:.9g}] holds only ~{levels:.0f} float32 values, in which the kernels "
                "interpolate float32 data: subtract an offset from the data first"
            )

    @property
    def shape(self) -> tuple[int, int, int]:
        """Array shape ``(nz, ny, nx)``."""
        return self.data.shape

    @property
    def dims(self) -> tuple[int, int, int]:
        """Grid size ``(nx, ny, nz)``."""
        return self.data.shape[::-1]

    @property
    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """World-space corners ``(lo, hi)`` of the hull of the voxel centres, (x, y, z) each."""
        lo = np.asarray(self.origin, dtype=np.float64)
        return lo, lo + (np.asarray(self.dims) - 1) * np.asarray(self.spacing)

    @property
    def center(self) -> np.ndarray:
        lo, hi = self.box
        return 0.5 * (lo + hi)

    @property
    def radius(self) -> float:
        """Radius of the bounding sphere of the box."""
        lo, hi = self.box
        return float(0.5 * np.linalg.norm(hi - lo))

    @property
    def value_scale(self) -> float:
        """Factor mapping ``value - lo`` to ``[0, 1]`` (0 for a zero-width range)."""
        lo, hi = self.value_range
        return 1.0 / (hi - lo) if hi > lo else 0.0

    def normalized(self, values: np.ndarray | None = None) -> np.ndarray:
        """The values (default: the volume's own) mapped to ``[0, 1]`` by ``value_range``, clamped, as float64
        (host-side)."""
        lo, _ = self.value_range
        data = self.data if values is None else np.asarray(values)
        return np.clip((data.astype(np.float64) - lo) * self.value_scale, 0.0, 1.0)

    @property
    def digest(self) -> str:
        """SHA-256 of the data, dtype, shape and geometry (not the value range)."""
        if self._digest is None:
            h = hashlib.sha256()
            h.update(repr((self.data.dtype.str, self.data.shape, self.spacing, self.origin)).encode())
            h.update(memoryview(self.data).cast("B"))
            self._digest = h.hexdigest()
        return self._digest

    def __repr__(self) -> str:
        return (
            f"Volume({self.name!r}, dims={self.dims}, dtype={self.data.dtype}, spacing={self.spacing}, "
            f"value_range={self.value_range})"
        )


def _native(data: np.ndarray) -> np.ndarray:
    """Convert to a native-endian dtype the device keeps as it is."""
    dt = data.dtype.newbyteorder("=")
    data = data.astype(dt, copy=False)
    if dt in [np.dtype(t) for t in NATIVE_DTYPES]:
        return data
    if dt.kind == "b" or dt == np.int8:
        return data.astype(np.int16)
    if dt.kind in "iu" and data.size and data.min() >= 0 and data.max() <= 65535:
        return data.astype(np.uint16)
    if dt.kind in "iu" and data.size and data.min() >= -32768 and data.max() <= 32767:
        return data.astype(np.int16)
    values = data[np.isfinite(data)] if dt.kind == "f" else data
    if values.size:
        lo, hi = float(values.min()), float(values.max())
        big = max(abs(lo), abs(hi))
        if big > float(np.finfo(np.float32).max):
            raise ValueError(f"data holds values beyond float32's range (|v| up to {big:.3g}): rescale it")
        levels = float32_levels(lo, hi)
        if 0 < levels < FLOAT32_MIN_LEVELS:
            kept = f"keeps ~{levels:.0f} distinct values over its range [{lo:.9g}, {hi:.9g}]"
            warn(f"{dt} data stored as float32 {kept}, which lies far from 0: subtract an offset first")
    return data.astype(np.float32)
