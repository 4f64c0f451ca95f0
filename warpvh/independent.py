"""View-independent visibility histograms (paper section 3.3): omni-directional, radial and hybrid.

- **Omni-directional** (eq. 6): the sum of the view VHs over a `ViewSet` (Fibonacci sphere, hemisphere or
  cylinder rings, orthographic or perspective). Views are batched: one launch marches many views (the view
  index is part of the launch grid), with about ``rays_per_launch`` rays per launch; each launch accumulates
  its bins in float32 (per-replica rows), and the launches' partials are summed on the device in float64.
- **Radial** (eq. 7): rays from the bounding sphere (or cylinder about ``axis``) of radius R inward to the
  centre (or axis), samples weighted by the Jacobian ``r^2 sin(phi) / R^2`` (or ``r / R``).
- **Hybrid** (eq. 8): the sum of radial VHs about several centres (default: the 8 octant centres), in one
  launch per group of centres with the same R.

Radial rays are marched directly by the shared march kernel (``rays="spherical"|"cylindrical"``), not by
resampling the volume onto an (r, theta, phi) grid first: the samples are exact trilinear samples of the
original volume (a resampled copy would interpolate twice and alias near the centre, where the grid's cells
shrink), no second copy of the volume lives on the device, every engine mode (post, fractional, nearest, 2D,
gradient-modulated TFs, deterministic bins) works unchanged, and a centre anywhere costs the same.

Totals are float64, or with ``MarchSettings(deterministic=True)`` int64 fixed point (`engine.fixed_point_scale`)
converted once at the end: exact sums, so any split of the views into launches, devices, shards or workers gives
the same bits.

The per-ray bookkeeping of a result (``rays_hit``, ``exit_transmittance``, ``dropped_visibility``) is summed
over every view (in fixed point); ``vh.sum() + exit_transmittance + dropped_visibility == rays_hit`` holds for
omni-directional histograms but not for radial ones, whose samples carry the Jacobian weight.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import warp as wp

from warpvh._checks import is_int
from warpvh._resources import add_rows, read_back, resolve_device
from warpvh.camera import Camera, View, radial_frame
from warpvh.engine import (
    Marcher,
    MarchResult,
    MarchSettings,
    VisibilityHistogram,
    _check_inputs,
    _check_size,
    resolve_settings,
    stop_point,
    vh_from_2d,
    view_table,
)
from warpvh.histogram import assemble, check_bins
from warpvh.kernels.numerics import FIXED_SCALE
from warpvh.kernels.tally import TALLY_ROWS
from warpvh.tf import TransferFunction
from warpvh.viewsets import ViewSet, sphere
from warpvh.volume import Volume

#: Rays marched by one launch of an omni-directional histogram (whole views: at least one view per launch).
RAYS_PER_LAUNCH = 1 << 23
#: Most rays of one launch, whatever ``rays_per_launch`` asks: the kernels index rays (and find their view) in int32.
MAX_LAUNCH_RAYS = (1 << 31) - 1
#: Most rays whose sums one int64 fixed-point total (units of 2^-32) holds: a ray adds at most 1 to any bin or tally
#: column (its visibility and final T sum to 1; radial weights are <= 1), int64 holds 2^31 such units, and 2^24 of
#: them are left for the rounding of each add. `march_views` reads its totals back before they reach it; sums of
#: parts beyond it are Python integers (`fixed_sum`): 4096 views of 1024^2 rays had wrapped around silently.
MAX_FIXED_RAYS = (1 << 31) - (1 << 24)
_INT64_MAX = (1 << 63) - 1
#: Default number of views of an omni-directional histogram.
DEFAULT_VIEWS = 64
#: Hybrid centres whose weights differ by less than this share one launch (and one weight).
SAME_WEIGHT_RTOL = 1e-9
RADIAL_KINDS = ("spherical", "cylindrical")
_FIXED = float(FIXED_SCALE)


@dataclass
class Partial:
    """Raw sums of a march over a set of views: what a launch group, a device, a shard or a worker returns.

    Attributes:
        vh: (nbins,) float64, or int64 fixed point (value * ``scale``) when ``fixed``; None without a 1D histogram.
        vh2d: (nbins * gbins,) like ``vh``, or None.
        tally: (3,) int64: rays that hit the box, fixed-point sums of the final T of the rays that left it and
            of the rays stopped by early termination.
        n_views: views summed.
        fixed: True for deterministic (int64) sums.
        settings: the march settings (`Marcher.settings`).
        width, height: rays per view.
    """

    vh: np.ndarray | None
    vh2d: np.ndarray | None
    tally: np.ndarray
    n_views: int
    fixed: bool
    settings: dict
    width: int
    height: int

    def __add__(self, other: Partial) -> Partial:
        if not isinstance(other, Partial):
            return NotImplemented
        if what := self._difference(other):
            raise ValueError(f"cannot add partial sums of different {what}")

        def add(a, b):
            return None if a is None else fixed_sum(a, b) if self.fixed else a + b

        return dataclasses.replace(self, vh=add(self.vh, other.vh), vh2d=add(self.vh2d, other.vh2d),
                                   tally=fixed_sum(self.tally, other.tally), n_views=self.n_views + other.n_views,
                                   width=self.width or other.width, height=self.height or other.height)  # fmt: skip

    def _difference(self, other: Partial) -> str | None:
        """What differs between two partial sums that must agree to be added, or None: a 2D histogram on one side
        only had been dropped or a TypeError, bins of different sizes a broadcast error or silently garbage (a
        single-bin side broadcasts). Rays per view are compared where both record them (merged shards: 0)."""
        if self.fixed != other.fixed:
            return "kinds (deterministic and float)"
        for name in ("vh", "vh2d"):
            a, b = getattr(self, name), getattr(other, name)
            if (a is None) != (b is None) or (a is not None and a.shape != b.shape):
                sizes = ["none" if x is None else "x".join(map(str, x.shape)) for x in (a, b)]
                return f"{name} bins ({sizes[0]} and {sizes[1]})"
        if self.width and other.width and (self.width, self.height) != (other.width, other.height):
            return f"rays per view ({self.width}x{self.height} and {other.width}x{other.height})"
        if self.fixed and self.scale != other.scale:
            return f"fixed-point scales ({self.scale:g} and {other.scale:g})"
        return None

    @property
    def scale(self) -> float:
        """Fixed-point units per unit of the bins' sums (`engine.fixed_point_scale`; 2^32 in shards of old)."""
        return float(self.settings.get("fixed_point_scale") or _FIXED)

    def histograms(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The 1D and 2D sums as float64 (flat 2D)."""

        def conv(a):
            return None if a is None else (a.astype(np.float64) / self.scale if self.fixed else a.astype(np.float64))

        return conv(self.vh), conv(self.vh2d)


def fixed_sum(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a + b`` of fixed-point sums, exactly: int64 while the sum fits, else Python integers (an object array)."""
    if a.dtype == np.int64 and b.dtype == np.int64:
        if int(np.abs(a).max(initial=0)) + int(np.abs(b).max(initial=0)) <= _INT64_MAX:
            return a + b
    return a.astype(object) + b.astype(object)


def sum_partials(parts: Sequence[Partial]) -> Partial:
    """Sum in the given order (deterministic partials sum to the same bits in any order)."""
    parts = list(parts)
    if not parts:
        raise ValueError("no partial sums to add")
    total = parts[0]
    for p in parts[1:]:
        total = total + p
    return total


def march_views(
    volume: Volume,
    tf: TransferFunction,
    views: Sequence[View],
    width: int,
    height: int,
    *,
    settings: MarchSettings,
    bins: int,
    gradient_bins: int,
    mode: str,
    gradient_range: tuple[float, float] | None,
    rays: str = "camera",
    device=None,
    rays_per_launch: int = RAYS_PER_LAUNCH,
    stop: threading.Event | None = None,
) -> Partial:
    """Core (trusts its inputs): march placed ``views`` in launches of whole views, sum on the device, read back
    once.

    Consecutive launches of the same size reuse one `Marcher` (only the view table changes). ``stop``: a
    `run_threads` event, tested before each launch (`stop_point`).
    """
    dev = resolve_device(device)
    npix = max(width * height, 1)
    per_launch = max(1, min(len(views), int(rays_per_launch) // npix, min(MAX_LAUNCH_RAYS, MAX_FIXED_RAYS) // npix))
    fixed = settings.deterministic
    acc = wp.int64 if fixed else wp.float64
    from_2d = vh_from_2d(bins, gradient_bins)
    total1 = wp.zeros(max(bins, 1), dtype=acc, device=dev) if bins and not from_2d else None
    total2 = wp.zeros(max(bins, 1) * max(gradient_bins, 1), dtype=acc, device=dev) if gradient_bins else None
    tally_rows = wp.zeros((TALLY_ROWS, 3), dtype=wp.int64, device=dev)
    tally = wp.zeros(3, dtype=wp.int64, device=dev)
    marcher = None
    sums, on_device = None, 0  # totals read back so far; views summed on the device since

    def drain() -> list:  # the device totals (tally: int64 fixed point in every mode), added to sums; zeroed
        add_rows(tally_rows, tally)
        got = [None if a is None else a.copy() for a in read_back(total1, total2, tally)]  # sync point
        for a in (total1, total2, tally_rows, tally):
            if a is not None:
                a.zero_()
        if sums is None:
            return got
        return [None if a is None else fixed_sum(a, b) if fixed or i == 2 else a + b
                for i, (a, b) in enumerate(zip(sums, got))]  # fmt: skip

    for start in range(0, len(views), per_launch):
        stop_point(stop)
        chunk = list(views[start : start + per_launch])
        if (on_device + len(chunk)) * npix > MAX_FIXED_RAYS:
            sums, on_device = drain(), 0
        on_device += len(chunk)
        if marcher is None or marcher.shape[0] != len(chunk):
            marcher = Marcher(volume, tf, chunk, width, height, settings=settings, bins=bins,
                              gradient_bins=gradient_bins, mode=mode, gradient_range=gradient_range, rays=rays,
                              device=dev)  # fmt: skip
        else:
            marcher.inputs[0] = view_table(chunk, volume, dev, camera=rays == "camera")
        marcher.launch()
        for reps, total in ((marcher.out_hist, total1), (marcher.out_hist2d, total2)):
            if total is not None:
                add_rows(reps, total)
        marcher.add_tally(tally_rows)
    vh, vh2d, tally = drain()  # once per call, unless the call holds more than MAX_FIXED_RAYS rays
    if from_2d:
        vh = vh2d.reshape(bins, gradient_bins).sum(axis=1)  # exact in int64 (deterministic) too
    return Partial(
        vh=vh,
        vh2d=vh2d,
        tally=tally,
        n_views=len(views),
        fixed=fixed,
        settings=dict(marcher.settings),
        width=width,
        height=height,
    )


def finish(volume: Volume, tf: TransferFunction, part: Partial, bins: int, gradient_bins: int | None, mode: str,
           device, extra: dict) -> VisibilityHistogram:  # fmt: skip
    """Wrap a `Partial` as a `VisibilityHistogram` (data histograms and edges via `histogram.assemble`)."""
    vh, vh2d = part.histograms()
    out = MarchResult(settings=part.settings, width=part.width, height=part.height, n_views=part.n_views,
                      transmittance=None, state=None, tally=part.tally, vh=vh,
                      vh2d=vh2d.reshape(bins, gradient_bins) if vh2d is not None else None)  # fmt: skip
    return assemble(volume, tf, out, bins, gradient_bins, mode, device, extra=extra)


def _common(volume, tf, rays, bins, gradient_bins, mode, gradient_range, settings, overrides):
    settings = resolve_settings(settings, overrides)
    _check_inputs(volume, tf, [])
    width, height = _check_size(rays, "rays")
    bins, gradient_bins = check_bins(bins, gradient_bins, mode, gradient_range)
    return settings, width, height, bins, gradient_bins


def resolve_views(views, volume: Volume, width: int, height: int) -> tuple[list[View], dict]:
    """Placed views and a JSON description from a `ViewSet`, an int (Fibonacci sphere), or Cameras/Views."""
    if views is None:
        views = sphere(DEFAULT_VIEWS)
    if is_int(views):
        views = sphere(int(views))
    if isinstance(views, ViewSet):
        return views.views(volume, width, height), views.to_dict()
    if isinstance(views, Camera | View):
        views = [views]
    try:
        views = list(views)
    except TypeError:
        raise TypeError(f"views must be a ViewSet, an int or a list of Cameras/Views, got {views!r}") from None
    if not views:
        raise ValueError("views must hold at least one view")
    for v in views:
        if not isinstance(v, Camera | View):
            raise TypeError(f"views must hold Cameras or Views, got {type(v).__name__}")
    placed = [v if isinstance(v, View) else v.place(volume, width, height) for v in views]
    return placed, {"kind": "list", "n_views": len(placed)}


def omni_histogram(
    volume: Volume,
    tf: TransferFunction,
    views: ViewSet | int | Sequence[Camera | View] | None = None,
    *,
    rays: int | tuple[int, int] = 128,
    bins: int = 256,
    gradient_bins: int | None = 64,
    mode: str = "post",
    gradient_range: tuple[float, float] | None = None,
    settings: MarchSettings | None = None,
    device=None,
    rays_per_launch: int = RAYS_PER_LAUNCH,
    **setting_overrides,
) -> VisibilityHistogram:
    """The omni-directional visibility histogram (paper eq. 6): the sum of the VHs of ``views``.

    Args:
        volume: the volume.
        tf: the transfer function.
        views: a `ViewSet` (`warpvh.viewsets.sphere`, ``cylinder``), an int n (Fibonacci sphere of n
            orthographic views) or a list of `Camera`/`View`; default a sphere of 64 views.
        rays: ray grid per view, an int (square) or (width, height).
        bins, gradient_bins, mode, gradient_range, settings, setting_overrides: as for `visibility_histogram`.
        device: "cpu", "cuda:N", None (CUDA when present), or "cuda:all" / a list of devices to spread the views
            over several devices (`warpvh.distributed.multi_device`).
        rays_per_launch: rays per launch (whole views, at least one per launch).

    Returns:
        A `VisibilityHistogram` whose bins and bookkeeping are sums over the views (``settings["n_views"]``);
        ``normalized()`` gives the distribution.
    """
    settings, width, height, bins, gradient_bins = _common(volume, tf, rays, bins, gradient_bins, mode,
                                                           gradient_range, settings, setting_overrides)  # fmt: skip
    if isinstance(rays_per_launch, bool | np.bool_) or not (
        isinstance(rays_per_launch, int | np.integer) and rays_per_launch >= 1
    ):
        raise ValueError(f"rays_per_launch must be a positive integer, got {rays_per_launch!r}")
    placed, desc = resolve_views(views, volume, width, height)
    kw = dict(settings=settings, bins=bins, gradient_bins=gradient_bins or 0, mode=mode,
              gradient_range=gradient_range, rays_per_launch=rays_per_launch)  # fmt: skip
    from warpvh.distributed import is_multi_device, multi_device

    if is_multi_device(device):
        part, devices = multi_device(volume, tf, placed, width, height, devices=device, **kw)
        first = devices[0]
        extra = {"views": desc, "devices": [str(d) for d in devices]}
    else:
        part = march_views(volume, tf, placed, width, height, device=device, **kw)
        first, extra = device, {"views": desc}
    return finish(volume, tf, part, bins, gradient_bins, mode, first, {"histogram": "omni", **extra})


def _check_kind(kind: str) -> None:
    if kind not in RADIAL_KINDS:
        raise ValueError(f"kind must be one of {RADIAL_KINDS}, got {kind!r}")


def radial_histogram(
    volume: Volume,
    tf: TransferFunction,
    kind: str = "spherical",
    center=None,
    *,
    axis=(0.0, 0.0, 1.0),
    rays: int | tuple[int, int] = (256, 128),
    bins: int = 256,
    gradient_bins: int | None = 64,
    mode: str = "post",
    gradient_range: tuple[float, float] | None = None,
    settings: MarchSettings | None = None,
    device=None,
    **setting_overrides,
) -> VisibilityHistogram:
    """The radial visibility histogram (paper eq. 7) about ``center``.

    Rays start on the sphere (or cylinder about ``axis``) of radius R that covers the volume's box and march
    inward to the centre (axis); each sample's visibility is weighted by ``r^2 sin(phi) / R^2`` (``r / R``).

    Args:
        kind: "spherical" or "cylindrical".
        center: (x, y, z) world point; default the volume centre.
        axis: polar axis of the sphere / axis of the cylinder.
        rays: (azimuth, polar angle) rays for spheres, (azimuth, height) for cylinders; an int is square.
        Others: as for `omni_histogram`.

    Returns:
        A `VisibilityHistogram` (``settings["radius"]`` is R, ``settings["half_height"]`` the cylinder's half length).
    """
    _check_kind(kind)
    settings, width, height, bins, gradient_bins = _common(volume, tf, rays, bins, gradient_bins, mode,
                                                           gradient_range, settings, setting_overrides)  # fmt: skip
    frame = radial_frame(volume, kind, center, axis)
    part = march_views(volume, tf, [frame], width, height, settings=settings, bins=bins,
                       gradient_bins=gradient_bins or 0, mode=mode, gradient_range=gradient_range, rays=kind,
                       device=device)  # fmt: skip
    extra = {"histogram": "radial", "kind": kind, "center": frame.eye.tolist(), "axis": frame.up.tolist(),
             "radius": frame.half_width, "half_height": frame.half_height}  # fmt: skip
    return finish(volume, tf, part, bins, gradient_bins, mode, device, extra)


#: Most centres of a hybrid histogram (16^3): each is a full radial VH.
MAX_CENTERS = 4096


def octant_centers(volume: Volume, k: int = 8) -> np.ndarray:
    """(k, 3) float64 world centres of the cells of an m x m x m split of the box, k = m^3 (8: the octants),
    in x-fastest order."""
    m = round(k ** (1.0 / 3.0)) if isinstance(k, int | np.integer) and 1 <= k <= MAX_CENTERS else 0
    if m < 1 or m**3 != k:
        raise ValueError(f"the number of hybrid centres must be a cube (1, 8, 27, 64, ...) up to {MAX_CENTERS}, "
                         f"got {k!r}")  # fmt: skip
    lo, hi = volume.box
    f = (np.arange(m) + 0.5) / m
    zz, yy, xx = np.meshgrid(f, f, f, indexing="ij")
    frac = np.stack([xx.ravel(), yy.ravel(), zz.ravel()], axis=1)
    return lo + frac * (hi - lo)


def hybrid_histogram(
    volume: Volume,
    tf: TransferFunction,
    centers: int | Sequence[Sequence[float]] | None = None,
    kind: str = "spherical",
    *,
    axis=(0.0, 0.0, 1.0),
    rays: int | tuple[int, int] = (256, 128),
    bins: int = 256,
    gradient_bins: int | None = 64,
    mode: str = "post",
    gradient_range: tuple[float, float] | None = None,
    settings: MarchSettings | None = None,
    device=None,
    **setting_overrides,
) -> VisibilityHistogram:
    """The hybrid visibility histogram (paper eq. 8): radial VHs summed over ``centers``.

    Each centre's RVH is brought to a common volume scale before summing. A radial ray stands for a solid angle
    (spherical) or an angle times a height ``2 H_p / height`` (cylindrical), and its samples carry ``r^2 / R_p^2``
    (``r / R_p``), so centre p is weighted by ``R_p^2`` (``R_p H_p``), divided by the largest such weight: every
    centre then measures volume in the same units (the default octant centres all have weight 1).

    Args:
        centers: None (the 8 octant centres), an int k = m^3 (`octant_centers`) or (k, 3) world points.
        Others: as for `radial_histogram`.
    """
    _check_kind(kind)
    settings, width, height, bins, gradient_bins = _common(volume, tf, rays, bins, gradient_bins, mode,
                                                           gradient_range, settings, setting_overrides)  # fmt: skip
    if isinstance(centers, bool | np.bool_ | str | bytes):
        raise TypeError(f"centers must be None, a number of octant centres or (k, 3) points, got {centers!r}")
    if centers is None or isinstance(centers, int | np.integer):
        pts = octant_centers(volume, 8 if centers is None else int(centers))
    else:
        try:
            pts = np.asarray(centers, dtype=np.float64)
        except (TypeError, ValueError):  # ragged, or not numbers
            raise TypeError(f"centers must be (k, 3) finite points (x, y, z), got {centers!r}") from None
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0 or not np.isfinite(pts).all():
            raise ValueError(f"centers must be (k, 3) finite points (x, y, z), got shape {pts.shape}")
    if len(pts) > MAX_CENTERS:
        raise ValueError(f"a hybrid histogram takes at most {MAX_CENTERS} centres, got {len(pts)}")
    frames = [radial_frame(volume, kind, p, axis) for p in pts]
    radii = np.array([f.half_width for f in frames])
    scale = radii**2 if kind == "spherical" else radii * np.array([f.half_height for f in frames])
    weights = scale / scale.max()
    kw = dict(settings=settings, bins=bins, gradient_bins=gradient_bins or 0, mode=mode,
              gradient_range=gradient_range, rays=kind, device=device)  # fmt: skip
    # group centres with the same weight: one launch each
    groups: list[list[int]] = []
    for i, w in enumerate(weights):
        for g in groups:
            if abs(weights[g[0]] - w) <= SAME_WEIGHT_RTOL:
                g.append(i)
                break
        else:
            groups.append([i])
    total = None
    for g in groups:
        part = march_views(volume, tf, [frames[i] for i in g], width, height, **kw)
        w = float(weights[g[0]])
        if len(groups) > 1:  # weighted sum: leave fixed point
            vh, vh2d = part.histograms()
            part = dataclasses.replace(part, vh=None if vh is None else vh * w, vh2d=None if vh2d is None else vh2d * w,
                                       fixed=False)  # fmt: skip
        total = part if total is None else total + part
    extra = {"histogram": "hybrid", "kind": kind, "centers": pts.tolist(), "axis": frames[0].up.tolist(),
             "radii": radii.tolist(), "weights": weights.tolist()}  # fmt: skip
    return finish(volume, tf, total, bins, gradient_bins, mode, device, extra)
