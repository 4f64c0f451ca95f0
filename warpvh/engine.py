"""Rendering and visibility histograms: validation, device set-up and the launch of one march kernel."""

from __future__ import annotations

import dataclasses
import math
import os
import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache
from typing import Literal

import numpy as np
import warp as wp

from warpvh import __version__
from warpvh._checks import is_real, warn
from warpvh._resources import add_rows, cached, dummy, read_back, resolve_device, volume_resources, wp_dtype
from warpvh.camera import MAX_EXTENT, Camera, View
from warpvh.kernels import march as mk
from warpvh.kernels.numerics import ALPHA_MAX, FIXED_SCALE, GAUSS_CUTOFF_SIGMAS
from warpvh.kernels.tally import TALLY_ROWS, ray_tally_kernel
from warpvh.tf import COLOR_TABLE_SIZE, TABLE_SIZE, WIDGET_TABLE, GaussianMixture, PiecewiseLinear, TransferFunction
from warpvh.volume import Volume

Mode = Literal["post", "fractional", "nearest"]
MODES = {"post": mk.HIST_POST, "fractional": mk.HIST_FRACTIONAL, "nearest": mk.HIST_NEAREST}
SAMPLING = ("auto", "array", "texture")
RAYS = {"camera": mk.RAYS_CAMERA, "spherical": mk.RAYS_SPHERICAL, "cylindrical": mk.RAYS_CYLINDRICAL}
TF_EVAL = ("auto", "analytic", "table")
TABLE_FORMS = ("auto", "opacity", "step")
#: ``tf_eval="auto"`` uses the table where its linear interpolation stays within this fraction of the TF's peak
#: opacity (checked on 7 points inside every cell and at every corner of a piecewise TF), else the analytic TF.
TABLE_RTOL = 1e-4
#: Default early-ray-termination threshold on the transmittance; what it drops is reported.
EARLY_TERMINATION = 1e-4
#: Upper bound on samples per ray: a longer ray is marched with its steps stretched to cover it (see
#: `steps_capped`; results report it as ``settings["steps_capped"]``).
MAX_STEPS = 1 << 20
#: Histogram replicas on CUDA (a ray adds to replica ray % n), chosen so that hot bins do not serialise and
#: no float32 bin grows so large that one sample's visibility rounds away (CPU bins are float64).
CUDA_REPLICAS_1D = 1024
CUDA_REPLICAS_2D = 32
#: Threads per block of the march on CUDA.
CUDA_BLOCK_DIM = 256
MAX_BINS = 1 << 16
#: Blinn-Phong headlight of renders: ambient, diffuse, specular, shininess.
AMBIENT, DIFFUSE, SPECULAR, SHININESS = 0.25, 0.75, 0.35, 24.0
#: Shading fades in linearly over gradient lengths up to this fraction of the data's range per smallest voxel spacing
#: (none where the gradient vanishes, full above): the normal of a gradient ulps from zero is noise, and a sample on a
#: plateau's boundary plane (the middle ray of an axis view) had been lit at random by the rounding of its trilinear
#: weights, up to 0.3 of its colour off the reference (which cut at 1e-12, the kernels at 1e-12 of another scale).
SHADE_GRADIENT = 2.0**-10
MAX_BINS_2D = 1 << 22


@dataclass(frozen=True)
class MarchSettings:
    """Everything that decides the samples of a march (reported with each result).

    Args:
        step: sample spacing in units of the smallest voxel spacing.
        early_termination: stop a ray once its transmittance falls below this (0 disables).
        sampling: "array" (hand-written trilinear, float32, same on every device), "texture" (hardware
            filtering on CUDA with 8-bit fractional weights) or "auto" (array: see benchmarks/RESULTS.md).
        tf_eval: "analytic" evaluates the TF exactly per sample; "table" looks it up in ``table_size`` entries
            (linear interpolation); "auto" (default) takes the table where its error is below ``TABLE_RTOL`` of
            the peak opacity (smooth TFs: the table is ~1.4x faster on CUDA), else the analytic TF (narrow peaks,
            steps). A render's colour is decided alike, from its `COLOR_TABLE_SIZE`-entry table's error (see
            `color_table_error`). The result's settings say which was used and the tables' measured errors.
        table_form: what a table holds. "opacity": the opacity per unit distance, clipped to 1 after the lookup;
            "step": the opacity and transparency of one full step, ``1 - (1 - a)^(ds / unit)`` and ``(1 - a)^(ds /
            unit)``, so that a full step needs no log or exp (only the first and last segment of a ray are
            corrected for their length; a TF without gradient modulation or 2D part only); "auto" (default):
            "step" where allowed and its error is within ``TABLE_RTOL`` (or no larger than the opacity
            table's), else "opacity".
        skip_empty: skip bricks the TF maps to zero opacity (exact: the same samples are taken).
        jitter: seed (> 0) of a per-ray random offset of the first sample, in [0, step): trades the wood-grain
            banding of regular sampling for noise; 0 (default) samples every ray from its entry point.
        fast_math: compile with CUDA fast math (approximate transcendentals and division); no effect on CPU.
        deterministic: bit-identical histograms run to run on every device: bins accumulate in int64 fixed
            point (2^-32 of the most a ray can add, or finer: `fixed_point_scale`), whose sums do not depend on the
            order of the atomic adds.
        shape_constants: compile the volume's shape into the march kernel (array sampling): the cell clamps and
            corner offsets become constants, at the cost of one kernel variant (a compile) per volume shape.
    """

    step: float = 0.5
    early_termination: float = EARLY_TERMINATION
    sampling: str = "auto"
    tf_eval: str = "auto"
    table_size: int = TABLE_SIZE
    table_form: str = "auto"
    skip_empty: bool = True
    deterministic: bool = False
    fast_math: bool = False
    jitter: int = 0
    shape_constants: bool = False

    def __post_init__(self):
        if not (is_real(self.step) and np.isfinite(self.step) and self.step > 0):
            raise ValueError(f"step must be a positive number of voxels, got {self.step!r}")
        if not (is_real(self.early_termination) and 0.0 <= self.early_termination < 1.0):
            raise ValueError(f"early_termination must be in [0, 1), got {self.early_termination!r}")
        for name in ("step", "early_termination"):  # numpy numbers as Python floats: the settings are reported as JSON
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("skip_empty", "deterministic", "fast_math", "shape_constants"):  # "no" had been taken as True
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise TypeError(f"{name} must be True or False, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))
        if self.sampling not in SAMPLING:
            raise ValueError(f"sampling must be one of {SAMPLING}, got {self.sampling!r}")
        if self.tf_eval not in TF_EVAL:
            raise ValueError(f"tf_eval must be one of {TF_EVAL}, got {self.tf_eval!r}")
        if self.table_form not in TABLE_FORMS:
            raise ValueError(f"table_form must be one of {TABLE_FORMS}, got {self.table_form!r}")
        if not (isinstance(self.jitter, int) and 0 <= self.jitter < 1 << 31):
            raise ValueError(f"jitter must be an integer seed in [0, 2^31), got {self.jitter!r}")
        if not (isinstance(self.table_size, int) and 2 <= self.table_size <= 1 << 20):
            raise ValueError(f"table_size must be an integer in [2, 2^20], got {self.table_size!r}")


def resolve_settings(settings: MarchSettings | None, overrides: dict, **defaults) -> MarchSettings:
    """``settings`` (default: `MarchSettings` of ``defaults``) with the keyword ``overrides`` applied."""
    if settings is None:
        return MarchSettings(**{**defaults, **overrides})
    if not isinstance(settings, MarchSettings):
        raise TypeError(f"settings must be a warpvh.MarchSettings, got {type(settings).__name__}")
    return dataclasses.replace(settings, **overrides) if overrides else settings


@dataclass
class MarchResult:
    """Raw outputs of one march over ``n_views`` views of ``height`` x ``width`` rays (numpy, host)."""

    settings: dict
    width: int
    height: int
    n_views: int
    transmittance: np.ndarray | None  # (n_views, height, width) float32, final T per ray (1 for misses)
    state: np.ndarray | None  # (n_views, height, width) uint8: 0 missed, 1 left the box, 2 terminated early
    #: (3,) int64 summed on the device: rays that hit the box, fixed-point (FIXED_SCALE) sums of the final T of the
    #: rays that left it and of those stopped early (set instead of the per-ray arrays by ``result(per_ray=False)``)
    tally: np.ndarray | None = None
    vh: np.ndarray | None = None  # (nbins,) float64
    vh2d: np.ndarray | None = None  # (nbins, gbins) float64
    rgba: np.ndarray | None = None  # (n_views, height, width, 4) float32, premultiplied
    depth: np.ndarray | None = None  # (n_views, height, width) float32, 0 where no surface
    extra: dict = field(default_factory=dict)


@dataclass
class VisibilityHistogram:
    """A visibility histogram and what it was computed from.

    Attributes:
        vh: (nbins,) float64, visibility per value bin (sum of T * alpha).
        vh2d: (nbins, gbins) float64 indexed [value_bin, gradient_bin], or None.
        data_hist: (nbins,) float64 voxel counts over the same value bins.
        data_hist2d: (nbins, gbins) float64 voxel counts over value x gradient magnitude, or None.
        value_edges: (nbins + 1,) bin edges in data units.
        gradient_edges: (gbins + 1,) gradient-magnitude edges (data units per world unit), or None.
        rays_hit: rays that entered the box.
        exit_transmittance: sum of the final T of rays that left the box.
        dropped_visibility: sum of the final T of rays stopped by early termination (an upper bound of the
            visibility not counted). ``vh.sum() + exit_transmittance + dropped_visibility == rays_hit``.
        settings: every setting used (JSON-serialisable).
    """

    vh: np.ndarray
    vh2d: np.ndarray | None
    data_hist: np.ndarray
    data_hist2d: np.ndarray | None
    value_edges: np.ndarray
    gradient_edges: np.ndarray | None
    rays_hit: int
    exit_transmittance: float
    dropped_visibility: float
    settings: dict

    def normalized(self) -> np.ndarray:
        """The 1D VH divided by its sum (zeros if empty)."""
        s = self.vh.sum()
        return self.vh / s if s > 0 else np.zeros_like(self.vh)


@dataclass
class Image:
    """A rendered image: premultiplied float RGBA over the background, depth and final transmittance."""

    rgba: np.ndarray  # (height, width, 4) float32
    depth: np.ndarray  # (height, width) float32, distance along the ray where opacity reaches 0.5; 0 if never
    transmittance: np.ndarray  # (height, width) float32
    settings: dict


def _check_size(size, name: str) -> tuple[int, int]:
    try:
        w, h = (size, size) if isinstance(size, int | np.integer) else tuple(size)
        if w != int(w) or h != int(h) or isinstance(w, bool | np.bool_) or isinstance(h, bool | np.bool_):
            raise ValueError
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be an int or (width, height) of ints, got {size!r}") from None
    if not (1 <= w <= 1 << 15 and 1 <= h <= 1 << 15):
        raise ValueError(f"{name} must be between 1 and 32768 per side, got {(w, h)}")
    return int(w), int(h)


def _check_inputs(volume, tf, cameras):
    if not isinstance(volume, Volume):
        raise TypeError(f"volume must be a warpvh.Volume, got {type(volume).__name__}")
    if not isinstance(tf, TransferFunction):
        raise TypeError(f"tf must be a warpvh.TransferFunction, got {type(tf).__name__}")
    for c in cameras:
        if not isinstance(c, Camera | View):
            raise TypeError(f"camera must be a warpvh.Camera, got {type(c).__name__}")


def classified(volume: Volume, tf: TransferFunction) -> Volume:
    """The volume as the TF classifies it (the TF's value range, if it has one, wins)."""
    return volume.with_value_range(tf.value_range) if tf.value_range is not None else volume


_VIEW_TABLES: OrderedDict = OrderedDict()


def set_geometry(p: mk.MarchParams, volume: Volume) -> None:
    """The volume's grid in the kernels' frame: world coordinates less the volume centre (made here in float64), so
    that float32 positions keep their precision however far the volume lies from the world origin."""
    c = volume.center
    lo, hi = volume.box
    p.origin = wp.vec3(*(lo - c))
    p.inv_spacing = wp.vec3(*(1.0 / np.asarray(volume.spacing, dtype=np.float64)))
    p.box_lo, p.box_hi = wp.vec3(*(lo - c)), wp.vec3(*(hi - c))


#: A `View`'s forward must have unit length to this (relative): orthographic rays step along it as it is.
UNIT_TOLERANCE = 1e-6


def _view_columns(views) -> dict:
    """The fields of `View`s as float64 columns ((n, 3) vectors, (n,) numbers), checked: finite, vectors of 3, a unit
    forward (a hand-made View of forward 0 had hit nothing, one of length 2 had marched orthographic rays at half
    their opacity); a ValueError naming the view and the field."""
    col = {}
    for name in ("eye", "forward", "right", "up", "half_width", "half_height", "orthographic"):
        shape = (3,) if name in ("eye", "forward", "right", "up") else ()
        values = [getattr(v, name) for v in views]
        try:  # a column at a time: 4096 views ~5 ms
            col[name] = np.array(values, dtype=np.float64)
        except (TypeError, ValueError):
            col[name] = None
        if col[name] is None or col[name].shape != (len(values), *shape) or not np.isfinite(col[name]).all():
            i = next(i for i, v in enumerate(values) if not _finite_of_shape(v, shape))
            what = "three finite numbers" if shape else "a finite number"
            raise ValueError(f"view {i}: {name} must be {what}, got {values[i]!r}")
    length = np.linalg.norm(col["forward"], axis=1)
    off = ~(np.abs(length - 1.0) <= UNIT_TOLERANCE)
    if off.any():
        i = int(np.argmax(off))
        raise ValueError(f"view {i}: forward must be a unit vector, got {col['forward'][i].tolist()} (length "
                         f"{length[i]:.9g})")  # fmt: skip
    return col


def _finite_of_shape(v, shape: tuple) -> bool:
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        return False
    return a.shape == shape and bool(np.isfinite(a).all())


#: Perspective eyes at most this many bounding radii from the volume centre start their rays at the eye (see
#: `view_table`); farther ones from the plane through the centre, where the rays that can hit the box cross it
#: within ~1.2 near of the centre.
EYE_START_RADII = 2.0


def view_table(views, volume: Volume, dev, camera: bool = True) -> wp.array:
    """The placed `View`s as the kernels' `ViewParams` array (read only; cached: repeated calls skip the upload), in
    the kernels' frame of `set_geometry` (world positions less the volume centre). Camera rays start from the plane
    through the centre normal to the view, made here in float64 (perspective rays of an eye near the volume: at the
    eye). ``camera=False``: `radial_frame`s (whose half width is a radius, not an image's extent at unit depth)."""
    col = _view_columns(views)
    eye = col["eye"] - volume.center
    forward = col["forward"]
    near = -(eye * forward).sum(axis=1)
    perspective = (col["orthographic"] == 0) & camera
    wide = np.maximum(col["half_width"], col["half_height"]) * np.where(perspective, np.abs(near), 1.0)
    far = np.maximum(np.abs(eye).max(axis=1), wide)
    if not np.all(far <= MAX_EXTENT):  # `Camera.place` names distance or zoom; this catches hand-made Views
        i = int(np.argmax(~(far <= MAX_EXTENT)))
        raise ValueError(f"view {i}: its eye or image lies {far[i]:.3g} world units from the volume, beyond "
                         f"{MAX_EXTENT:g} (the kernels' float32)")  # fmt: skip
    # an eye within EYE_START_RADII radii of the centre starts its perspective rays at the eye itself (near 0): a ray
    # nearly parallel to the image plane (a wide fov) meets the plane through the centre |off| * near away, where
    # float32 had lost the whole chord (fov 179.99999 from inside the box: VH L1 0.39); the eye is as close as that
    near = np.where(perspective & (np.linalg.norm(eye, axis=1) <= EYE_START_RADII * volume.radius), 0.0, near)
    vp = np.zeros(len(views), dtype=_view_dtype())
    for name in ("forward", "right", "up", "half_width", "half_height", "orthographic"):
        vp[name] = col[name]
    vp["eye"], vp["near"], vp["near_point"] = eye, near, eye + near[:, None] * forward
    return cached(_VIEW_TABLES, (vp.tobytes(), str(dev)), lambda: wp.array(vp, dtype=mk.ViewParams, device=dev), 32)


@cache
def _view_dtype() -> np.dtype:
    return np.dtype(mk.ViewParams.numpy_dtype())  # Warp gives a dict spec, which numpy parses on every use (~60 us)


def vh_from_2d(bins: int, gradient_bins: int) -> bool:
    """Whether the 1D VH is summed from the 2D VH's rows instead of binned by the kernel: where both are asked
    for. Every contribution goes to the same value bin in both (in fractional mode, each corner's), so the row
    sums are the 1D VH; the kernel then keeps one set of bins and one run a sample (the 1D bins cost ~10% of the
    1D+2D sample loop's SASS)."""
    return bins > 0 and gradient_bins > 0


def cpu_workers(dev, n_items: int) -> int:
    """Launches a pass is split into: one on CUDA; on the CPU one per core, at most 2 and at most ``n_items``
    (Warp's CPU launch runs on one thread)."""
    return 1 if dev.is_cuda else max(1, min(os.cpu_count() or 1, 2, n_items))


def worker_params(p: mk.MarchParams, n_rays: int, workers: int, is_cuda: bool) -> list:
    """(params, ray count) per launch: contiguous ray blocks, each CPU worker with its own histogram row."""
    if workers == 1:
        p.ray_offset, p.rep_base = 0, 0
        return [(p, n_rays)]
    out = []
    for w in range(workers):
        pw = mk.MarchParams()
        for name in mk.MarchParams.vars:
            setattr(pw, name, getattr(p, name))
        pw.ray_offset, pw.rep_base = n_rays * w // workers, (0 if is_cuda else w)
        out.append((pw, n_rays * (w + 1) // workers - pw.ray_offset))
    return out


def steps_capped(volume: Volume, settings: MarchSettings) -> bool:
    """Whether the longest chord through the box (its diagonal) needs more than `MAX_STEPS` samples at
    ``settings.step``: such rays are marched with longer steps than asked for."""
    return step_world(volume, settings) > settings.step * float(np.min(volume.spacing))


def shade_gradient(volume: Volume) -> float:
    """The gradient length (data units per world unit) above which renders are fully shaded: `SHADE_GRADIENT` of the
    data's range (1 where it is constant) per smallest voxel spacing."""
    lo, hi = volume.data_range
    return SHADE_GRADIENT * ((hi - lo) if hi > lo else 1.0) / float(np.min(volume.spacing))


def step_world(volume: Volume, settings: MarchSettings) -> float:
    """A full step in world units: ``settings.step`` smallest spacings, but no shorter than the diagonal over
    `MAX_STEPS`, where the longest rays are stretched anyway (far below it 1 / step leaves float32), and no longer
    than the diagonal: a longer step is one segment of each ray's length all the same (a step of 1e39 voxels had
    become Inf in float32, an empty histogram without a word)."""
    diagonal = 2.0 * volume.radius
    full = settings.step * float(np.min(volume.spacing))
    return max(min(full, diagonal), diagonal / MAX_STEPS) if diagonal > 0 else full


#: Most a deterministic march's fixed-point resolution (2^-32) is refined by (`fixed_point_scale`): down to 2^-72.
MAX_FIXED_REFINE = 2.0**40


def opacity_bound(tf: TransferFunction) -> float:
    """An upper bound of the TF's opacity per unit distance anywhere (gradient modulation and 2D parts only lower it):
    the largest knot of a piecewise TF, the sum of a mixture's peaks; at most 1."""
    o = tf.opacity
    peak = float(np.sum(o.a)) if isinstance(o, GaussianMixture) else float(np.max(o.ys))
    return min(max(peak, 0.0), 1.0)


def fixed_point_scale(volume: Volume, tf: TransferFunction, unit: float) -> float:
    """Units per unit of visibility of deterministic bins: `FIXED_SCALE` (2^32) times the largest power of two (at most
    `MAX_FIXED_REFINE`) by which the most visibility one ray can collect, ``1 - (1 - a)^(L / unit)`` for the opacity
    bound a and the box diagonal L, stays within 1: so a ray still adds at most 2^32 units (`MAX_FIXED_RAYS` holds),
    and a nearly transparent TF keeps its histogram (at 2^-32 a TF of opacity 1e-10 per voxel had lost 60% of its
    visibility to rounding, one of 1e-11 all of it: an empty histogram without a word)."""
    a = opacity_bound(tf)
    most = -math.expm1(2.0 * volume.radius / unit * math.log1p(-a)) if a < 1.0 else 1.0
    refine = MAX_FIXED_REFINE if not most > 1.0 / MAX_FIXED_REFINE else 2.0 ** math.floor(-math.log2(most))
    return float(FIXED_SCALE) * max(refine, 1.0)


class Marcher:
    """One march set up on the device: build once, `launch` any number of times, read back with `result`.

    Inputs are trusted (the public functions validate them). ``views`` are placed `View`s, marched together in
    one launch of ``len(views) * width * height`` rays; histograms are summed over all of them. With
    ``rays="spherical"`` or ``"cylindrical"`` each view is a `radial_frame` and its ``width x height`` rays run
    radially inward over (azimuth x polar angle) or (azimuth x height); samples are weighted by the Jacobian
    ``r^2 sin(phi) / R^2`` or ``r / R`` (paper eq. 7).
    """

    def __init__(
        self,
        volume: Volume,
        tf: TransferFunction,
        views: list[View],
        width: int,
        height: int,
        *,
        settings: MarchSettings,
        bins: int = 0,
        gradient_bins: int = 0,
        mode: str = "post",
        gradient_range: tuple[float, float] | None = None,
        render: bool = False,
        shading: bool = False,
        background=(0.0, 0.0, 0.0, 0.0),
        rays: str = "camera",
        device=None,
    ):
        dev = self.device = resolve_device(device)
        vol = classified(volume, tf)
        res = volume_resources(volume, dev)
        texture = settings.sampling == "texture"
        spacing = np.asarray(volume.spacing)
        unit = tf.unit_distance if tf.unit_distance is not None else float(spacing.min())
        ds = step_world(volume, settings)
        step = ds / unit  # a full step in unit distances
        modulation = _modulation(tf)
        self.vh_from_2d = vh_from_2d(bins, gradient_bins)
        self.flags = flags = mk.MarchFlags(
            vol_dtype=wp_dtype(volume),
            texture=texture,
            opacity=_opacity_kind(tf, settings, step),
            modulation=modulation,
            tf_2d=tf.opacity_2d is not None,
            hist_1d=bins > 0 and not self.vh_from_2d,
            hist_2d=gradient_bins > 0,
            hist_mode=MODES[mode],
            render=render,
            color_analytic=render and _color_analytic(tf, settings),
            shading=render and shading,
            skip=settings.skip_empty,
            rays=RAYS[rays],
            deterministic=settings.deterministic,
            hist_f64=not dev.is_cuda,
            fast_math=settings.fast_math and dev.is_cuda,
            dims=tuple(volume.shape) if settings.shape_constants and not texture else None,
        )
        self.kernel = mk.march_kernel(flags)
        table_step = step if flags.opacity == mk.OPACITY_STEP_TABLE else None

        gmax = (gradient_range[1] if gradient_range is not None else res.gradient_max) if flags.needs_gmag else 1.0
        self.n_rays = n_rays = len(views) * width * height
        self.workers = cpu_workers(dev, n_rays)
        n_rep, n_rep2 = (CUDA_REPLICAS_1D, CUDA_REPLICAS_2D) if dev.is_cuda else (1, 1)

        p = self.params = mk.MarchParams()
        set_geometry(p, volume)
        p.value_lo = vol.value_range[0]
        p.value_scale = vol.value_scale
        p.gmag_scale = 1.0 / (gmax * res.gradient_scale)
        p.ds = ds
        p.inv_unit = 1.0 / unit
        p.ert = settings.early_termination
        p.jitter = settings.jitter
        fixed = fixed_point_scale(volume, tf, unit) if settings.deterministic else None
        p.hist_scale = fixed / float(FIXED_SCALE) if fixed else 1.0
        p.max_steps = MAX_STEPS
        p.width, p.height = width, height
        p.nbins, p.gbins = max(bins, 1), max(gradient_bins, 1)
        p.n_rep, p.n_rep2 = n_rep, n_rep2
        p.k_global = float(tf.gradient_exponent) if modulation == mk.MOD_GLOBAL else 0.0
        p.ambient, p.diffuse, p.specular, p.shininess = AMBIENT, DIFFUSE, SPECULAR, SHININESS
        p.inv_shade_gradient = 1.0 / (shade_gradient(volume) * res.gradient_scale)
        p.background = wp.vec4(*(float(c) for c in background))

        views_wp = view_table(views, volume, dev, camera=rays == "camera")

        f32, vec3 = wp.float32, wp.vec3
        acc = wp.int64 if flags.deterministic else wp.float64 if flags.hist_f64 else f32
        rows, rows2 = (n_rep, n_rep2) if dev.is_cuda else (self.workers, self.workers)
        self.out_hist = wp.empty((rows, p.nbins), dtype=acc, device=dev) if flags.hist_1d else None  # zeroed by launch
        self.out_hist2d = wp.empty((rows2, p.nbins * p.gbins), dtype=acc, device=dev) if flags.hist_2d else None
        self.out_rgba = wp.empty(n_rays, dtype=wp.vec4, device=dev) if render else None
        self.out_depth = wp.empty(n_rays, dtype=f32, device=dev) if render else None
        self.out_t = wp.empty(n_rays, dtype=f32, device=dev)
        self.out_state = wp.empty(n_rays, dtype=wp.uint8, device=dev)
        tabulated = flags.opacity in mk.TABULATED
        table = settings.table_size if tabulated else 0
        bricks = _brick_mask(res, vol, tf, dev, table, texture) if flags.skip else dummy(dev, wp.uint8, 3)
        gmag = res.gradient_magnitude if flags.needs_gmag else dummy(dev, f32, 3)
        if flags.pair:  # the pair texture holds values in data units
            source = res.value_gradient_texture if texture else res.value_gradient
        else:
            source = res.texture if texture else res.array
        p.tex_scale, p.tex_offset = res.texture_mapping(vol.value_range, pair=flags.pair)
        self.inputs = [
            views_wp, p,
            source, res.array if flags.reads_array else dummy(dev, flags.vol_dtype, 3),
            gmag,
            res.gradient if flags.needs_grad else dummy(dev, vec3, 3),
            bricks, *_tf_arrays(tf, flags, settings, table_step, dev),
        ]  # fmt: skip
        self.outputs = [
            self.out_hist if flags.hist_1d else dummy(dev, acc, 2),
            self.out_hist2d if flags.hist_2d else dummy(dev, acc, 2),
            self.out_rgba if render else dummy(dev, wp.vec4),
            self.out_depth if render else dummy(dev, f32),
            self.out_t,
            self.out_state,
        ]
        self.shape = (len(views), height, width)
        color = ("analytic" if flags.color_analytic else "table") if render else None
        self.settings = {**vars(settings), "tf_eval": "table" if tabulated else "analytic",
                         "table_form": ("opacity" if table_step is None else "step") if tabulated else None,
                         "table_error": table_error(tf, settings.table_size, table_step) if tabulated else None,
                         "modulation_table_error": modulation_table_error(tf, settings.table_size)
                         if flags.modulation == mk.MOD_TABLE else None,
                         "table_2d_error": table_2d_error(tf) if tf.widgets is not None else None,
                         "color_eval": color, "color_table_error": color_table_error(tf) if color == "table" else None,
                         **undersampling(res, vol, tf, ds),
                         "fixed_point_scale": fixed,
                         "unit_distance": unit, "step_world": ds, "gradient_max": gmax, "device": str(dev),
                         "max_steps": MAX_STEPS, "steps_capped": steps_capped(volume, settings),
                         "warpvh": __version__}  # fmt: skip
        self._worker_params = worker_params(p, n_rays, self.workers, dev.is_cuda)
        if self.workers > 1:
            wp.load_module(self.kernel.module, device=dev)

    def launch(self) -> None:
        """Zero the histograms and march every ray (asynchronous on CUDA)."""
        for h in (self.out_hist, self.out_hist2d):
            if h is not None:
                h.zero_()
        if self.workers == 1:
            self._launch(0)
        else:  # Warp's CPU launch is single-threaded and releases the GIL: one launch per core
            run_threads(self._launch, self.workers)

    def _launch(self, w: int) -> None:
        pw, count = self._worker_params[w]
        inputs = list(self.inputs)
        inputs[1] = pw
        wp.launch(
            self.kernel, dim=count, inputs=inputs, outputs=self.outputs, device=self.device, block_dim=CUDA_BLOCK_DIM
        )

    def _replica_sums(self) -> wp.array | None:
        """One device array of the 1D then the 2D replica sums (int64 fixed point in deterministic mode)."""
        reps = [h for h in (self.out_hist, self.out_hist2d) if h is not None]
        if not reps:
            return None
        dtype = wp.int64 if reps[0].dtype == wp.int64 else wp.float64
        out = wp.zeros(sum(r.shape[1] for r in reps), dtype=dtype, device=self.device)
        start = 0
        for r in reps:
            add_rows(r, out[start : start + r.shape[1]])
            start += r.shape[1]
        return out

    def _split_sums(self, sums: np.ndarray | None) -> tuple[np.ndarray | None, np.ndarray | None]:
        p = self.params
        if sums is None:
            return None, None
        if sums.dtype == np.int64:
            sums = sums * (1.0 / self.settings["fixed_point_scale"])
        n1 = p.nbins if self.out_hist is not None else 0
        h1 = sums[:n1] if self.out_hist is not None else None
        h2 = sums[n1:].reshape(p.nbins, p.gbins) if self.out_hist2d is not None else None
        return (h2.sum(axis=1) if self.vh_from_2d else h1), h2

    def add_tally(self, rows: wp.array) -> None:
        """Add every ray's outcome to ``rows`` ((TALLY_ROWS, 3) int64, see `ray_tally_kernel`) on the device."""
        wp.launch(ray_tally_kernel, dim=self.n_rays, inputs=[self.out_t, self.out_state], outputs=[rows],
                  device=self.device)  # fmt: skip

    def _tally_total(self) -> wp.array:
        """The (3,) int64 tally of `MarchResult` on the device."""
        rows = wp.zeros((TALLY_ROWS, 3), dtype=wp.int64, device=self.device)
        total = wp.zeros(3, dtype=wp.int64, device=self.device)
        self.add_tally(rows)
        add_rows(rows, total)
        return total

    def result(self, per_ray: bool = True) -> MarchResult:
        """Read everything back with one synchronisation (sync point); without ``per_ray`` only the histograms
        and the tally (fewer bytes)."""
        n, h, w = self.shape
        render = self.out_rgba is not None
        t, state, tally, sums, rgba, depth = read_back(
            self.out_t if per_ray else None, self.out_state if per_ray else None,
            None if per_ray else self._tally_total(), self._replica_sums(),
            self.out_rgba if render else None, self.out_depth if render else None,
        )  # fmt: skip
        out = MarchResult(settings=self.settings, width=w, height=h, n_views=n,
                          transmittance=t.reshape(self.shape) if per_ray else None,
                          state=state.reshape(self.shape) if per_ray else None, tally=tally)  # fmt: skip
        out.vh, out.vh2d = self._split_sums(sums)
        if render:
            out.rgba = rgba.reshape(*self.shape, 4)
            out.depth = depth.reshape(self.shape)
        return out


class Stopped(Exception):
    """Raised in a `run_threads` thread that stops early: another thread failed, or the caller was interrupted."""


def stop_point(stop: threading.Event | None) -> None:
    """Where a thread of `run_threads` may stop early (between launches): raises `Stopped` once ``stop`` is set."""
    if stop is not None and stop.is_set():
        raise Stopped("stopped: another thread failed or the caller was interrupted")


def run_threads(fn, n: int, names: Sequence[str] | None = None, stop: threading.Event | None = None) -> None:
    """Run ``fn(i)`` for i in range(n), one host thread each (named by ``names``), and wait for all; the first
    error is re-raised in the caller's thread. The first error, or one that ends the caller's wait (Ctrl-C), sets
    ``stop``, so that threads that test it (`stop_point`, between launches) end early: they had gone on with every
    launch (the views of a multi-device march), in the background once Ctrl-C had come back, and the process had
    waited for them at exit."""
    errors: list[BaseException] = []

    def body(i: int) -> None:
        try:
            fn(i)
        except BaseException as e:  # re-raised in the caller's thread
            errors.append(e)
            if stop is not None:
                stop.set()

    threads = [threading.Thread(target=body, args=(i,), name=None if names is None else names[i]) for i in range(n)]
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    except BaseException:
        if stop is not None:
            stop.set()
        raise
    if errors:
        raise errors[0]


def march(volume: Volume, tf: TransferFunction, views: list[View], width: int, height: int, *, per_ray: bool = True,
          **kwargs) -> MarchResult:  # fmt: skip
    """Core: march ``views`` once with one specialised kernel (see `Marcher`) and read the results back."""
    m = Marcher(volume, tf, views, width, height, **kwargs)
    m.launch()
    return m.result(per_ray)


def _modulation(tf: TransferFunction) -> int:
    k = tf.gradient_exponent
    if k is None or (not isinstance(k, PiecewiseLinear) and float(k) == 0.0):
        return mk.MOD_NONE
    return mk.MOD_TABLE if isinstance(k, PiecewiseLinear) else mk.MOD_GLOBAL


def _opacity_kind(tf: TransferFunction, settings: MarchSettings, step: float | None = None) -> int:
    """The kernel's opacity kind; ``step``: a full step in unit distances (default ``settings.step``, the unit
    being the smallest voxel spacing)."""
    step = settings.step if step is None else step
    n, form = settings.table_size, settings.table_form
    if settings.tf_eval == "analytic" or (settings.tf_eval == "auto" and table_error(tf, n) > TABLE_RTOL):
        return mk.OPACITY_GAUSSIANS if isinstance(tf.opacity, GaussianMixture) else mk.OPACITY_PIECEWISE
    opacity_error = table_error(tf, n)  # cached
    plain = tf.opacity_2d is None and _modulation(tf) == mk.MOD_NONE
    if form == "step" and not plain:
        raise ValueError("table_form='step' needs a TF without gradient modulation or 2D part")
    if form == "step" or (form == "auto" and plain and table_error(tf, n, step) <= max(TABLE_RTOL, opacity_error)):
        return mk.OPACITY_STEP_TABLE
    return mk.OPACITY_TABLE


_TABLE_ERRORS: OrderedDict = OrderedDict()


def table_error(tf: TransferFunction, n: int, step: float | None = None) -> float:
    """Largest |table lookup - opacity| over x in [0, 1], relative to the peak opacity (cached per TF, size and
    form). With ``step`` (the step over the unit distance), of the step table's opacity of a full step (see
    `MarchSettings.table_form`); inf where a full step's transparency reaches `TRANSPARENCY_FLOOR` (huge steps,
    opacities near 1), whose partial segments, 1 - T^f, would be far off.

    Measured at 7 points inside every cell and at the corners of a piecewise TF (where its error peaks); a Gaussian
    narrower than two cells counts as unresolved (inf).
    """

    def measure() -> float:
        o = tf.opacity
        h = 1.0 / (n - 1)
        if isinstance(o, GaussianMixture) and np.any((o.a > 0) & (o.sigma < 2.0 * h)):
            return np.inf
        x, exact, nodes = _table_probes(tf, n)
        grid = np.linspace(0.0, 1.0, n)
        t_error = 0.0
        if step is None:  # as the kernels
            looked_up = np.minimum(np.interp(x, grid, nodes), 1.0)
        else:
            exact_t = step_opacity(nodes, step)[1]
            if exact_t.min() <= TRANSPARENCY_FLOOR:  # partial segments' 1 - T^f: far off
                return np.inf
            table = step_table(nodes, step).astype(np.float64)
            # a full step absorbs 1 - T: float32 stores T near 1 to 3e-8, a bias every step repeats (tiny steps)
            t_error = float(np.abs(table[:, 1] - exact_t).max())
            exact, nodes = step_opacity(exact, step)[0], table[:, 0]
            looked_up = np.interp(x, grid, nodes)
        peak = max(float(exact.max()), min(float(nodes.max()), 1.0))
        return max(float(np.abs(looked_up - exact).max()), t_error) / peak if peak > 0 else 0.0

    return cached(_TABLE_ERRORS, (tf.digest, n, step), measure, 64)


_TABLE_PROBES: OrderedDict = OrderedDict()


def _table_probes(tf: TransferFunction, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`table_error`'s probe points, the opacity there and the table's nodes (float64), made once per TF and size
    for the last few TFs: "auto" measures the opacity and the step tables on them (the TF had been evaluated at the
    57k points twice per new TF, ~1.8 ms of the ~5.5 ms that deciding "auto" costs)."""

    def make():
        o = tf.opacity
        x = _probe_points(n, o.xs if isinstance(o, PiecewiseLinear) else None)
        return x, o(x), tf.table(n).astype(np.float64)

    return cached(_TABLE_PROBES, (tf.digest, n), make, 4)


def _probe_points(n: int, knots: np.ndarray | None = None) -> np.ndarray:
    """Where a table of ``n`` nodes over [0, 1] is checked: 7 points inside every cell, and at a piecewise
    function's ``knots`` and either side of them (where its error peaks)."""
    x = (np.arange(n - 1)[:, None] + np.arange(1, 8)[None, :] / 8.0).ravel() * (1.0 / (n - 1))
    if knots is None:
        return x
    return np.concatenate([x, np.clip(np.concatenate([knots, knots - 1e-9, knots + 1e-9]), 0.0, 1.0)])


def modulation_table_error(tf: TransferFunction, n: int) -> float:
    """Largest |table lookup - K(x)| of a per-interval gradient exponent K(x) (the kernels always look it up in a
    table of ``n`` nodes), relative to its largest value; measured as `table_error` measures a piecewise TF."""

    def measure() -> float:
        k = tf.gradient_exponent
        x = _probe_points(n, k.xs)
        grid = np.linspace(0.0, 1.0, n)
        nodes = k(grid).astype(np.float32).astype(np.float64)
        exact = k(x)
        peak = float(np.abs(exact).max())
        return float(np.abs(np.interp(x, grid, nodes) - exact).max()) / peak if peak > 0 else 0.0

    return cached(_TABLE_ERRORS, (tf.digest, n, "modulation"), measure, 64)


def table_2d_error(tf: TransferFunction) -> float:
    """Largest |bilinear lookup - M| of 2D widgets M, which the kernels look up in a table of `WIDGET_TABLE` nodes
    (`TransferFunction.table_2d`, float32, clipped to 1 after the lookup), relative to M's largest value; measured at
    the `_probe_points` of each axis (widgets have no knots); inf where a widget is narrower than two cells
    (`Widgets2D.unresolved`), as `table_error` counts a Gaussian. ~75 ms on the host, once per TF."""

    def measure() -> float:
        w = tf.widgets
        if w.unresolved(WIDGET_TABLE):
            return np.inf
        nodes = w.nodes(WIDGET_TABLE).astype(np.float32).astype(np.float64)
        x, g = _probe_points(WIDGET_TABLE[0]), _probe_points(WIDGET_TABLE[1])
        rows = _lerp_nodes(nodes, x)  # bilinear is separable: along x here, along g per block of rows below
        j, v = _cells(WIDGET_TABLE[1], g)
        gx, gg = w.factors(x, w.mx, w.sx)[0] * w.a, w.factors(g, w.mg, w.sg)[0]
        error = peak = 0.0
        for i in range(0, x.size, 32):  # blocks of 32 x 1785 probes stay in cache (all of them: 51 MB an array)
            exact = np.minimum(gx[i : i + 32] @ gg.T, 1.0)
            r = rows[i : i + 32]
            looked_up = np.minimum(r[:, j] + (r[:, j + 1] - r[:, j]) * v, 1.0)
            error, peak = max(error, float(np.abs(looked_up - exact).max())), max(peak, float(exact.max()))
        return error / peak if peak > 0 else 0.0

    return cached(_TABLE_ERRORS, (tf.digest, "2d"), measure, 64)


def _cells(n: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cells (index i, fraction u) of x in [0, 1] in a table of n nodes at x = i / (n - 1), as the kernels'."""
    u = x * (n - 1)
    i = np.minimum(u.astype(np.int64), n - 2)
    return i, u - i


def _lerp_nodes(nodes: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Rows of ``nodes`` (sampled at x = i / (n - 1) along axis 0) linearly interpolated at ``x`` in [0, 1]."""
    i, u = _cells(nodes.shape[0], x)
    return nodes[i] + (nodes[i + 1] - nodes[i]) * u[:, None]


def _color_analytic(tf: TransferFunction, settings: MarchSettings) -> bool:
    """Whether a render evaluates the colour from its points instead of its table (see `MarchSettings.tf_eval`)."""
    return settings.tf_eval == "analytic" or (settings.tf_eval == "auto" and color_table_error(tf) > TABLE_RTOL)


def color_table_error(tf: TransferFunction, n: int = COLOR_TABLE_SIZE) -> float:
    """Largest |table lookup - colour| (any channel) of the colour table of ``n`` entries, times the opacity there,
    relative to the peak opacity: the error the table adds to the colour emitted per unit distance, c * A, as
    `table_error` measures A's (where the TF is transparent its colour does not count; the 1D opacity bounds A at
    any gradient). Measured at the `_probe_points` of the colour's and a piecewise opacity's knots."""

    def measure() -> float:
        o, c = tf.opacity, tf.color
        x = _probe_points(n, np.concatenate([c.xs, o.xs]) if isinstance(o, PiecewiseLinear) else c.xs)
        grid, nodes = np.linspace(0.0, 1.0, n), tf.color_table(n).astype(np.float64)
        looked_up = np.stack([np.interp(x, grid, nodes[:, k]) for k in range(3)], axis=-1)
        a = o(x)
        peak = float(a.max())
        return float((np.abs(looked_up - c(x)).max(axis=1) * a).max()) / peak if peak > 0 else 0.0

    return cached(_TABLE_ERRORS, (tf.digest, n, "color"), measure, 64)


class UndersamplingWarning(UserWarning):
    """A TF feature is narrower than the change of the sampled value over one step (see `undersampling`)."""


#: `undersampling` looks at the edges of about this many voxels (a strided subsample, on the host).
EDGE_SAMPLES = 1 << 17


def voxel_edges(volume: Volume) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The edges between neighbouring voxels along each axis, over a strided subsample of about `EDGE_SAMPLES`
    voxels: the values at either end (lower, upper; data units), between which the trilinear interpolant runs along
    the edge, and its length (world units); float64, on the host (no gradient volume)."""
    d = volume.data
    s = max(1, int(np.ceil((d.size / EDGE_SAMPLES) ** (1.0 / 3.0))))
    base = d[:-1:s, :-1:s, :-1:s].astype(np.float64).ravel()
    ends = [b.astype(np.float64).ravel() for b in (d[1::s, :-1:s, :-1:s], d[:-1:s, 1::s, :-1:s], d[:-1:s, :-1:s, 1::s])]
    lo = np.concatenate([np.minimum(base, e) for e in ends])
    hi = np.concatenate([np.maximum(base, e) for e in ends])
    length = np.repeat(np.asarray(volume.spacing[::-1], dtype=np.float64), base.size)  # +z, +y, +x
    return lo, hi, length


_EDGE_RATES: OrderedDict = OrderedDict()


def _edge_rates(vol: Volume) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The `voxel_edges` in x (their ends, clamped to [0, 1], and the rate of x along them), on the host, cached for
    the last two volumes and value ranges (~9 MB each, whatever the devices): they do not depend on the TF (made per
    TF, they had cost ~3-4 ms of host time per call at 128^3 where an optimiser or a sweep changes the TF)."""

    def make():
        lo_v, scale = vol.value_range[0], vol.value_scale
        lo, hi, length = voxel_edges(vol)
        lo, hi = (np.clip((v - lo_v) * scale, 0.0, 1.0) for v in (lo, hi))
        return lo, hi, (hi - lo) / length

    return cached(_EDGE_RATES, (vol.digest, vol.value_range), make, 2)


def undersampling(res, vol: Volume, tf: TransferFunction, ds: float) -> dict:
    """Report of the TF features that samples hit or miss at random (a report only: results do not change; cached
    per TF, value range and step).

    A feature (`TransferFunction.features` within [0, 1]: a Gaussian's mu -+ sigma, a piecewise peak's non-zero
    interval) is undersampled where the voxel edges whose x (clamped to [0, 1], as the kernels') reach it
    (`voxel_edges`: on a plateau at its value, or across it) mostly step over it: their median rate of x times the
    step ``ds`` (world units) is more than its width. A feature at a plateau's value is seen on the plateau however
    steep the plateau's edges. Returns ``undersampled`` (bool; it also warns) and ``undersampled_features``, ``[x0, x1,
    change of x over one step]`` each.
    """

    def make() -> dict:
        lo, hi, rate = _edge_rates(vol)
        found = []
        for x0, x1 in np.clip(tf.features(), 0.0, 1.0):
            reach = (lo <= x1) & (hi >= x0)
            dx = float(np.median(rate[reach])) * ds if x1 > x0 and reach.any() else 0.0
            if dx > x1 - x0:
                found.append([float(x0), float(x1), dx])
        return {"undersampled": bool(found), "undersampled_features": found}

    report = cached(res._get("undersampling", OrderedDict), (tf.digest, vol.value_range, ds), make, 8)
    if report["undersampled"]:
        x0, x1, dx = min(report["undersampled_features"], key=lambda f: f[1] - f[0])
        now = ds / float(np.min(vol.spacing))  # in smallest voxel spacings, as MarchSettings.step
        warn(f"the TF's opacity feature over x in [{x0:.6g}, {x1:.6g}] is narrower than the change of x over "
             f"one step where the volume's values reach it ({dx:.3g}): samples hit or miss it at random "
             f"(settings['undersampled_features']; a step of {_floor3(now * (x1 - x0) / dx):g} voxels "
             f"resolves it, not {now:.3g})", UndersamplingWarning)  # fmt: skip
    return {**report, "undersampled_features": [list(f) for f in report["undersampled_features"]]}  # the caller's


def _floor3(v: float) -> float:
    """``v`` > 0 rounded down to 3 significant digits (a step printed rounded up may not resolve what it should)."""
    scale = 10.0 ** (2 - np.floor(np.log10(v)))
    return float(np.floor(v * scale) / scale)


#: The step table keeps a full step's transparency at least this (float32 normal, so its log is finite).
TRANSPARENCY_FLOOR = 1e-30


def step_opacity(a: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """float64 (alpha, transparency) of a step of ``step`` unit distances at opacity a (clipped to the kernels'
    largest opacity, 1 - 2^-24); the transparency is kept above `TRANSPARENCY_FLOOR`."""
    lt = step * np.log1p(-np.clip(a, 0.0, ALPHA_MAX))
    return -np.expm1(lt), np.maximum(np.exp(lt), TRANSPARENCY_FLOOR)


def step_table(opacity_table: np.ndarray, step: float) -> np.ndarray:
    """(n, 2) float32 (alpha, transparency) of a full step over a TF's opacity table (``tf.table(n)``; see
    `MarchSettings.table_form`)."""
    return np.stack(step_opacity(np.asarray(opacity_table, np.float64), step), axis=1).astype(np.float32)


_TF_ARRAYS: OrderedDict = OrderedDict()


def _tf_arrays(tf: TransferFunction, flags: mk.MarchFlags, settings: MarchSettings, step: float | None, dev) -> list:
    """Device arrays of the TF for the kernel variant (dummies for what it does not read), cached for the last
    few TFs: an optimiser or a view sweep reuses them instead of tabulating and uploading again. ``step``: a full
    step in unit distances (the step table's; None for other kinds)."""
    kinds = (flags.opacity, flags.modulation, flags.tf_2d, flags.render, flags.color_analytic)
    key = (tf.digest, kinds, settings.table_size, step, str(dev))
    return cached(_TF_ARRAYS, key, lambda: _make_tf_arrays(tf, flags, settings, step, dev), 16)


def _make_tf_arrays(tf: TransferFunction, flags: mk.MarchFlags, settings: MarchSettings, step, dev) -> list:
    f32 = wp.float32
    n = settings.table_size
    if flags.opacity == mk.OPACITY_STEP_TABLE:
        table = wp.array(step_table(tf.table(n), step), dtype=wp.vec2, device=dev)
    elif flags.opacity == mk.OPACITY_TABLE:
        table = wp.array(tf.table(n), dtype=f32, device=dev)
    else:
        table = dummy(dev, f32)
    if flags.opacity == mk.OPACITY_GAUSSIANS:
        o = tf.opacity
        gauss = wp.array(np.stack([o.a, o.mu, 1.0 / o.sigma], axis=1).astype(np.float32), dtype=wp.vec3, device=dev)
    else:
        gauss = dummy(dev, wp.vec3)
    if flags.opacity == mk.OPACITY_PIECEWISE:
        pw_x = wp.array(tf.opacity.xs.astype(np.float32), dtype=f32, device=dev)
        pw_y = wp.array(tf.opacity.ys.astype(np.float32), dtype=f32, device=dev)
    else:
        pw_x = pw_y = dummy(dev, f32)
    k_table = (
        wp.array(tf.gradient_exponent(np.linspace(0, 1, settings.table_size)).astype(np.float32), dtype=f32, device=dev)
        if flags.modulation == mk.MOD_TABLE
        else dummy(dev, f32)
    )
    tf2d = wp.array(tf.table_2d().astype(np.float32), dtype=f32, device=dev) if flags.tf_2d else dummy(dev, f32, 2)
    if flags.color_analytic:  # the colour's points: their rgb where the table would be, and their x
        colors = wp.array(tf.color.rgb.astype(np.float32), dtype=wp.vec3, device=dev)
        color_x = wp.array(tf.color.xs.astype(np.float32), dtype=f32, device=dev)
    else:
        colors = wp.array(tf.color_table(), dtype=wp.vec3, device=dev) if flags.render else dummy(dev, wp.vec3)
        color_x = dummy(dev, f32)
    return [table, gauss, pw_x, pw_y, k_table, tf2d, colors, color_x]


#: Relative float32 rounding that the mask of empty bricks allows the kernels' classification and TF (16 roundings
#: of 2^-24): x = (v - lo) * scale comes out of a sample (three nested lerps, or a texture's filtering, each of which
#: can round past its corners' range), a subtraction and a product in float32, and a Gaussian's cut
#: |x - mu| / sigma <= 6 is tested in float32 on float32 mu and 1 / sigma.
MASK_ROUNDING = 2.0**-20


def _brick_mask(res, vol: Volume, tf: TransferFunction, dev, table_size: int = 0, texture: bool = False) -> wp.array:
    """uint8 per brick: 1 where the TF gives some value in the brick's range a non-zero opacity (cached per TF).

    Conservative to float32: each brick's x range is made in float64 (the float32 brick ranges with a float scalar
    had been classified in float32 under NumPy 2, and a TF step at the x of a plateau's value, 0.12625 for -495 over
    (-1000, 3000), had come out one float32 below it: the plateau skipped, though the kernels see the step), widened by
    the kernels' rounding (`MASK_ROUNDING`) and with ``texture`` the texture path's margin (`texture_margin`), also
    past [0, 1], and a table's cell; a Gaussian's reach by its float32 cut's."""

    def make():
        rng = res.brick_ranges.astype(np.float64)
        lo_v, scale = vol.value_range[0], vol.value_scale
        magnitude = np.maximum(np.abs(rng[..., 0]), np.abs(rng[..., 1])) + abs(lo_v)
        pad = MASK_ROUNDING * (magnitude * scale + 1.0)
        if texture:  # the kernels raise a texture sample's x by the margin
            pad = pad + res.texture_margin(vol.value_range)
        if table_size:  # a table spreads non-zero entries by one cell
            pad = pad + 1.0 / (table_size - 1)
        # the kernels clamp x to [0, 1] (the interval keeps the clamped values), and float32 rounds a TF knot within
        # 6e-8 above 1 to 1 (1 + 3e-8 is 1): the pad reaches past the ends
        lo = np.clip((rng[..., 0] - lo_v) * scale - pad, -pad, 1.0)
        hi = np.clip((rng[..., 1] - lo_v) * scale + pad, 0.0, 1.0 + pad)
        o = tf.opacity
        if isinstance(o, GaussianMixture):  # some term with a > 0 whose cut reaches [lo, hi]
            reach = GAUSS_CUTOFF_SIGMAS * o.sigma * (1.0 + MASK_ROUNDING) + np.abs(o.mu) * MASK_ROUNDING
            gap = np.abs(np.clip(o.mu, lo[..., None], hi[..., None]) - o.mu)
            visible = ((o.a > 0.0) & (gap <= reach)).any(axis=-1)
        else:
            visible = o.interval_max(lo, hi) > 0.0
        return wp.array(visible.astype(np.uint8), dtype=wp.uint8, device=dev)

    masks = res._get("brick_masks", OrderedDict)  # the last few TFs (an optimiser changes it every step)
    return cached(masks, (tf.digest, vol.value_range, table_size, texture), make, 8)
