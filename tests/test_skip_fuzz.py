"""Empty-space skipping changes no result: seeded property fuzz of ``skip_empty`` on against off.

Many tiny random scenes (5^3 to 20^3 volumes of every stored dtype, anisotropic spacing, value ranges inside, outside
and narrower than one value step; piecewise TFs with steps and zero stretches, Gaussian mixtures with delta-like and
wide terms, gradient modulation, 2D tables and widgets; cameras outside, inside, along the axes, orthographic and
perspective; steps of 0.25 to 4 voxels, jitter, early termination, stretched rays, radial rays). TF positions are drawn
at the x of the volume's own values (as float64 and as the kernels' float32 give it) and a few ulps off, where a mask
that rounds differently from the kernels shows. Skipping takes the very samples it would take without: per-ray
outputs and the tally must be equal, and so must the histograms (bit for bit on the CPU, whose bins are float64 rows
per worker; within float atomics' order on CUDA). A few kernel variants only (each compiles once): the runtime
parameters vary per case.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import warp as wp
from support import l1

import warpvh as vh
from warpvh import engine, reference
from warpvh._resources import resolve_device, volume_resources
from warpvh.camera import View, radial_frame
from warpvh.energy import VisibilityEnergy
from warpvh.engine import MarchSettings
from warpvh.tf import GaussianMixture, PiecewiseLinear, TransferFunction, Widgets2D

LIMITS = {"uint8": (0, 255), "uint16": (0, 65535), "int16": (-32768, 32767)}


# --- random scenes ---------------------------------------------------------------------------------------------------


def random_data(rng, dtype: str, shape: tuple[int, int, int]) -> np.ndarray:
    """Plateaus (boxes, often on brick corners, and balls), linear ramps and a little noise over a background."""
    if dtype == "float32":
        scale = 10.0 ** rng.uniform(-3, 5)
        levels = rng.uniform(-1, 1, 6) * scale + (rng.uniform(-3, 3) * scale if rng.random() < 0.5 else 0.0)
    else:
        lo, hi = LIMITS[dtype]
        top = min(hi, lo + int(rng.integers(2, 300))) if rng.random() < 0.5 else hi  # labels, or the full range
        levels = rng.integers(lo, top + 1, 6).astype(np.float64)
    data = np.full(shape, levels[0])
    grid = np.stack(np.meshgrid(*(np.arange(n) for n in shape), indexing="ij"), axis=-1)
    for _ in range(int(rng.integers(1, 5))):
        v, kind = levels[rng.integers(1, 6)], rng.integers(0, 3)
        if kind == 0:
            a = np.array([rng.integers(0, n) for n in shape])
            if rng.random() < 0.4:
                a = 8 * (a // 8)
            b = [min(n, ai + int(rng.integers(1, n + 1))) for ai, n in zip(a, shape)]
            data[a[0] : b[0], a[1] : b[1], a[2] : b[2]] = v
        else:
            c, r = rng.uniform(0, np.array(shape) - 1), rng.uniform(1, max(shape) / 2)
            dist = np.linalg.norm(grid - c, axis=-1)
            inside = dist <= r
            data[inside] = v if kind == 1 else data[inside] + (v - data[inside]) * (1 - dist[inside] / r)
    if rng.random() < 0.2:
        a = [int(rng.integers(0, n)) for n in shape]
        sub = data[a[0] : a[0] + 4, a[1] : a[1] + 4, a[2] : a[2] + 4]
        sub += rng.normal(0, 0.1 * (np.ptp(levels) + 1), sub.shape)
    if dtype != "float32":
        data = np.clip(np.round(data), *LIMITS[dtype])
    return data.astype(dtype)


def random_volume(rng, dtype: str) -> vh.Volume:
    shape = tuple(int(n) for n in rng.integers(5, 21, 3))
    data = random_data(rng, dtype, shape)
    spacing = tuple(10.0 ** rng.uniform(-0.5, 0.5, 3)) if rng.random() < 0.7 else (1.0, 1.0, 1.0)
    origin = tuple(rng.uniform(-5, 5, 3)) if rng.random() < 0.5 else (0.0, 0.0, 0.0)
    lo, hi = float(data.min()), float(data.max())
    value_range = None
    if rng.random() < 0.3 and hi > lo:
        value_range = tuple(sorted(rng.uniform(lo - 0.5 * (hi - lo), hi + 0.5 * (hi - lo), 2)))
    return vh.Volume(data, spacing=spacing, origin=origin, value_range=value_range)


def random_window(rng, vol: vh.Volume):
    """A TF value range: None, narrower than one value step, outside the data, or anywhere near it."""
    if rng.random() < 0.7:
        return None
    lo, hi = vol.data_range
    width = max(hi - lo, 1.0)
    r = rng.random()
    if r < 0.3:
        v = float(rng.choice(np.unique(vol.data)))
        step = width / 1000 if vol.data.dtype == np.float32 else 1.0
        window = (v + 0.2 * step, v + 0.7 * step)
    elif r < 0.5:
        window = (hi + 0.1 * width, hi + 0.5 * width) if rng.random() < 0.5 else (lo - 0.5 * width, lo - 0.1 * width)
    else:
        window = tuple(sorted(rng.uniform(lo - 0.3 * width, hi + 0.3 * width, 2)))
    return window if window[1] > window[0] else None


def critical_xs(rng, vol: vh.Volume, window, k: int) -> np.ndarray:
    """k positions in x at the volume's own values (float64 or the kernels' float32 classification), a few ulps off."""
    lo, hi = window if window is not None else vol.value_range
    scale = 1.0 / (hi - lo) if hi > lo else 0.0
    v = rng.choice(np.unique(vol.data), k)
    x64 = (v.astype(np.float64) - lo) * scale
    x32 = ((v.astype(np.float32) - np.float32(lo)) * np.float32(scale)).astype(np.float64)
    x = np.where(rng.random(k) < 0.5, x64, x32)
    ulps = rng.choice([0.0, 0.0, 1e-9, -1e-9, 3e-8, -3e-8, 6e-8, -6e-8, 1.2e-7, -1.2e-7, 1e-6, -1e-6], k)
    return x + ulps * np.maximum(np.abs(x), 1.0)


def positions(rng, vol, window, k: int) -> np.ndarray:
    x = rng.uniform(-0.1, 1.1, k)
    pick = rng.random(k) < 0.6
    if pick.any():
        x[pick] = critical_xs(rng, vol, window, int(pick.sum()))
    return x


def random_piecewise(rng, vol, window, name="opacity", hi=1.0) -> PiecewiseLinear:
    """Knots at critical and random positions, half of them 0 (zero stretches), often with a step."""
    m = int(rng.integers(2, 8))
    xs = np.sort(positions(rng, vol, window, m))
    ys = rng.uniform(0, hi, m)
    ys[rng.random(m) < 0.5] = 0.0
    if rng.random() < 0.6:
        i = int(rng.integers(0, m))
        xs, ys = np.insert(xs, i, xs[i]), np.insert(ys, i, 0.0 if rng.random() < 0.5 else rng.uniform(0, hi))
    return PiecewiseLinear(xs, ys, name=name, hi=hi)


def random_gaussians(rng, vol, window, smooth: bool = False) -> GaussianMixture:
    """Delta-like to wide terms, centred at critical positions or at their cut (6 sigma) from them."""
    n = int(rng.integers(1, 5))
    if smooth:
        return GaussianMixture(rng.uniform(0.05, 1, n), rng.uniform(0, 1, n), rng.uniform(0.05, 0.3, n))
    sigma = np.maximum(10.0 ** rng.uniform(-6, -0.3, n), 1e-6)
    mu = positions(rng, vol, window, n) + rng.choice([0.0, 0.0, 3.0, 5.999, 6.0, -6.0, 6.001], n) * sigma
    a = rng.uniform(0, 1, n)
    a[rng.random(n) < 0.15] = 0.0
    a[rng.random(n) < 0.15] = 1.0
    return GaussianMixture(a, mu, sigma)


def random_widgets(rng) -> Widgets2D:
    n = int(rng.integers(1, 4))
    return Widgets2D(rng.uniform(0, 1, n), rng.uniform(-0.1, 1.1, n), rng.uniform(0, 1, n),
                     10.0 ** rng.uniform(-2.3, -0.5, n), 10.0 ** rng.uniform(-2, -0.3, n))  # fmt: skip


def random_view(rng, vol: vh.Volume, w: int, h: int) -> View:
    """An orbit, an axis view (maybe from inside), a hand-made axis view with its eye on the voxel grid (samples on
    brick faces) or a camera inside the volume looking anywhere."""
    lo, hi = vol.box
    ortho, r = bool(rng.random() < 0.5), rng.random()
    if r < 0.3:
        return vh.Camera(azimuth=rng.uniform(-180, 180), elevation=rng.uniform(-90, 90), orthographic=ortho,
                         fov=rng.uniform(10, 120), zoom=10 ** rng.uniform(-0.3, 0.5)).place(vol, w, h)  # fmt: skip
    if r < 0.55:
        inside = rng.random() < 0.5
        cam = vh.Camera(view=str(rng.choice(list(vh.AXIS_VIEWS))), orthographic=ortho, fov=rng.uniform(20, 150),
                        distance=rng.uniform(0.05, 0.9) * vol.radius if inside else None,
                        center=tuple(rng.uniform(lo, hi)) if inside else None,
                        zoom=10 ** rng.uniform(-0.3, 0.5))  # fmt: skip
        return cam.place(vol, w, h)
    if r < 0.85:
        axis, sign = int(rng.integers(0, 3)), float(rng.choice([-1.0, 1.0]))
        forward, right = np.zeros(3), np.zeros(3)
        forward[axis], right[(axis + 1) % 3] = sign, 1.0
        idx = rng.integers(0, vol.dims).astype(np.float64) + rng.choice([0.0, 0.5, 0.25], 3)
        eye = lo + idx * np.asarray(vol.spacing)
        up = np.cross(right, forward)
        half = rng.uniform(0.2, 1.2) * vol.radius if ortho else np.tan(np.radians(rng.uniform(10, 150)) / 2)
        return View(eye, forward, right, up, half, half * h / w, ortho)
    cam = vh.Camera(azimuth=rng.uniform(-180, 180), elevation=rng.uniform(-90, 90), orthographic=ortho,
                    distance=rng.uniform(0.01, 0.5) * vol.radius, center=tuple(rng.uniform(lo, hi)),
                    fov=rng.uniform(20, 170))  # fmt: skip
    return cam.place(vol, w, h)


def random_settings(rng, **kw) -> MarchSettings:
    step = float(rng.choice([0.25, 0.5, 1.0, 2.0, 4.0])) if rng.random() < 0.4 else float(10 ** rng.uniform(-0.6, 0.6))
    return MarchSettings(step=step, early_termination=float(rng.choice([0.0, 1e-4, 0.05, 0.5])),
                         jitter=int(rng.integers(1, 1000)) if rng.random() < 0.3 else 0,
                         table_size=int(rng.choice([16, 256, 8192])), **kw)  # fmt: skip


# --- the comparison --------------------------------------------------------------------------------------------------


def march_both(vol, tf, views, w, h, settings, device, **kw):
    """(skip on, skip off) of one march: each the per-ray `MarchResult` and its device tally; and whether the mask
    skips any brick."""
    out = []
    for skip in (True, False):
        m = engine.Marcher(vol, tf, views, w, h, settings=dataclasses.replace(settings, skip_empty=skip),
                           device=device, **kw)  # fmt: skip
        m.launch()
        out.append((m.result(per_ray=True), m.result(per_ray=False).tally))
        if skip:  # the kernel's brick mask (input 6; a dummy without skipping)
            skips = bool((m.inputs[6].numpy() == 0).any())
    return out[0], out[1], skips


def assert_same(on, off, device, where):
    (a, ta), (b, tb) = on, off
    for name in ("transmittance", "state", "rgba", "depth"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None)
        if x is not None:
            assert np.array_equal(x, y), f"{where}: {name} differs by up to {np.abs(x - y).max():.3g}"
    assert np.array_equal(ta, tb), f"{where}: tally {ta} != {tb}"
    for name in ("vh", "vh2d"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None)
        if x is None:
            continue
        if wp.get_device(device).is_cuda:  # float atomics add in no fixed order
            np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6 * max(float(y.max()), 1e-30), err_msg=where)
        else:
            assert np.array_equal(x, y), f"{where}: {name} differs by up to {np.abs(x - y).max():.3g}"


# (dtype, opacity, modulation, 2D term, tf_eval, table_form, mode, gradient bins, render, rays): one kernel variant
# each (with and without skipping); what the cases vary is runtime parameters.
VARIANTS = {
    "int16-steps-analytic-post": ("int16", "piecewise", None, None, "analytic", "auto", "post", False, False, "camera"),
    "uint8-gauss-table-fractional-2d": ("uint8", "gaussians", None, None, "table", "opacity", "fractional", True,
                                        False, "camera"),
    "uint16-steps-steptable-nearest": ("uint16", "piecewise", None, None, "table", "step", "nearest", False, False,
                                       "camera"),
    "float32-gauss-k-render": ("float32", "gaussians", "global", None, "analytic", "auto", "post", False, True,
                               "camera"),
    "int16-widgets-K-table-2d": ("int16", "piecewise", "table", "widgets", "table", "opacity", "post", True, False,
                                 "camera"),
    "uint8-2dtable-spherical": ("uint8", "piecewise", None, "table", "analytic", "auto", "post", False, False,
                                "spherical"),
}  # fmt: skip
CASES = 80


def random_tf(rng, vol, opacity, modulation, tf2d) -> TransferFunction:
    window = random_window(rng, vol)
    op = random_piecewise(rng, vol, window) if opacity == "piecewise" else random_gaussians(rng, vol, window)
    if tf2d == "widgets" and rng.random() < 0.3:  # a widget-only TF: its 1D opacity zero or small
        op = PiecewiseLinear([0.0, 1.0], [float(rng.choice([0.0, 1e-6, 1e-3]))] * 2)
    k = None
    if modulation == "global":
        k = float(rng.uniform(0.1, 3))
    elif modulation == "table":
        k = random_piecewise(rng, vol, window, name="k", hi=5.0)
    t2 = None
    if tf2d == "table":
        t2 = rng.uniform(0, 1, tuple(rng.integers(2, 7, 2)))
        t2[rng.random(t2.shape) < 0.3] = 0.0
    elif tf2d == "widgets":
        t2 = random_widgets(rng)
    unit = float(10 ** rng.uniform(-0.5, 0.5)) if rng.random() < 0.3 else None
    return TransferFunction(op, gradient_exponent=k, opacity_2d=t2, unit_distance=unit, value_range=window)


@pytest.mark.filterwarnings("ignore:value_range .* float32 values")  # narrow windows: few float32 values in them
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_skipping_changes_nothing(device, monkeypatch, variant):
    dtype, opacity, modulation, tf2d, tf_eval, form, mode, gbins, render, rays = VARIANTS[variant]
    rng = np.random.default_rng(list(VARIANTS).index(variant))
    skipped = 0
    for case in range(CASES):
        vol = random_volume(rng, dtype)
        tf = random_tf(rng, vol, opacity, modulation, tf2d)
        w, h = (int(n) for n in rng.integers(3, 12, 2))
        if rays == "camera":
            view = random_view(rng, vol, w, h)
        else:  # about a centre anywhere in the box (or the box's), along any axis
            center = rng.uniform(*vol.box) if rng.random() < 0.7 else None
            view = radial_frame(vol, rays, center=center, axis=rng.normal(size=3))
        settings = random_settings(rng, tf_eval=tf_eval, table_form=form)
        # stretched rays (a cap on the samples per ray) on a few cases
        monkeypatch.setattr(engine, "MAX_STEPS", int(rng.integers(2, 12)) if rng.random() < 0.1 else 1 << 20)
        kw = dict(mode=mode, rays=rays, render=render, shading=render and bool(rng.random() < 0.7))
        if not render:
            kw.update(bins=int(rng.integers(1, 70)), gradient_bins=int(rng.integers(1, 12)) if gbins else 0)
        on, off, skips = march_both(vol, tf, [view], w, h, settings, device, **kw)
        assert on[0].settings["tf_eval"] == tf_eval
        assert_same(on, off, device, f"{variant} case {case}")
        skipped += skips
    assert skipped >= CASES // 8  # the mask did skip bricks in many cases


def test_skipping_matches_the_float64_reference(device):
    """Where it is cheap (smooth Gaussians, camera rays, no jitter): the skipping march against `reference.march`."""
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(12):
        vol = random_volume(rng, "uint8")
        tf = TransferFunction(random_gaussians(rng, vol, None, smooth=True))
        w = h = 8
        view = random_view(rng, vol, w, h)
        settings = dataclasses.replace(random_settings(rng, tf_eval="table", table_form="opacity"), jitter=0,
                                       table_size=8192, early_termination=0.0)  # fmt: skip
        both = march_both(vol, tf, [view], w, h, settings, device, bins=32, gradient_bins=8, mode="fractional")
        assert_same(*both[:2], device, "reference case")
        on = both[0][0]
        ref = reference.march(vol, tf, view, w, h, step=settings.step, bins=32, gradient_bins=8, mode="fractional",
                              gradient_max=on.settings["gradient_max"], early_termination=0.0)  # fmt: skip
        hit = ref["state"] != 0
        np.testing.assert_allclose(on.transmittance.ravel()[hit], ref["transmittance"][hit], atol=2e-3)
        if ref["vh"].sum() > 0.5:
            worst = max(worst, l1(on.vh, ref["vh"]))
    assert worst < 2e-2


# --- regressions ----------------------------------------------------------------------------------------------------


def test_mask_classifies_as_the_kernels_do(device):
    """The brick mask had classified the float32 brick ranges in float32 (NumPy 2 keeps a float32 array minus a float
    in float32), and against the TF in float64: a threshold TF at -495 HU over (-1000, 3000), x = 0.12625, saw the
    plateau of -495 at x = 0.12624999880 and skipped it, though the kernels (float32 knots) give it the step's opacity:
    all its visibility lost (VH 0 against 45.7), rays' transmittance off by up to 0.9999."""
    data = np.full((25, 25, 25), -1000, np.int16)
    data[2:15, 3:14, 1:15] = -495  # in bricks [0:2, 0:2, 0:2]
    data[-1, -1, -1] = 3000
    vol = vh.Volume(data)
    x = (-495 + 1000) / 4000
    tf = vh.piecewise([(0.0, 0.0), (x, 0.0), (x, 0.5), (1.0, 0.5)])
    settings = MarchSettings(tf_eval="analytic", table_form="auto")
    view = vh.Camera(azimuth=30, elevation=20).place(vol, 24, 24)
    on, off, skips = march_both(vol, tf, [view], 24, 24, settings, device, bins=64)
    assert skips and off[0].vh.sum() > 10
    assert_same(on, off, device, "threshold at a plateau's value")
    # the mask holds the brick of the plateau and keeps the empty ones empty
    res = volume_resources(vol, resolve_device(device))
    mask = engine._brick_mask(res, vol, tf, resolve_device(device)).numpy()
    assert mask[:2, :2, :2].all() and mask[2, 2, 2] == 1 and mask.sum() == 9
    # a step just above x = 1, where the kernels clamp x: its knot 1 + 3e-8 is 1 in float32, so the kernels give the
    # plateau of the volume's maximum (x = 1) the step's opacity; the mask, clipped to [0, 1], had skipped it (VH 0
    # against 8.2)
    data = np.zeros((17, 17, 17), np.int16)
    data[:8, :8, :8] = 100  # in brick (0, 0, 0) alone
    vol = vh.Volume(data)
    tf = vh.piecewise([(0.0, 0.0), (1.0, 0.0), (1.0 + 3e-8, 0.5), (1.1, 0.5)])
    view = vh.Camera(azimuth=30, elevation=20).place(vol, 12, 12)
    on, off, skips = march_both(vol, tf, [view], 12, 12, settings, device, bins=64)
    assert skips and off[0].vh.sum() > 1
    assert_same(on, off, device, "a step at x = 1")
    # a delta-like Gaussian whose cut (6 sigma) ends at the plateau's x as the kernels classify it (float32): the
    # float32-classified mask had missed the plateau (the VH 0 against 2.3e-7, all there is)
    data = np.zeros((17, 17, 17), np.uint8)
    data[:8, :8, :8] = 107  # in brick (0, 0, 0) alone
    data[-1, -1, -1] = 255
    vol = vh.Volume(data)
    x32 = float(np.float32(107) * np.float32(1 / 255))
    tf = vh.gaussians([(1.0, x32 + 6e-6, 1e-6)])
    view = vh.Camera(azimuth=30, elevation=20).place(vol, 8, 8)
    on, off, skips = march_both(vol, tf, [view], 8, 8, settings, device, bins=8)
    assert skips and off[0].vh.sum() > 0
    assert_same(on, off, device, "a Gaussian's cut at a plateau's value")


def brick_face_scene(rng, **volume_kw):
    """A volume of 0 up to a brick face (x = 8, 16 or 24 cells) and 255 beyond, at a random spacing and origin, a
    step that puts a sample's midpoint on the face, and rays along +x through it: (volume, settings, view)."""
    face = int(rng.choice([8, 16, 24]))
    data = np.zeros((5, 5, 33), np.int16)
    data[:, :, face + 1 :] = 255
    spacing, origin = tuple(rng.uniform(0.3, 3, 3)), tuple(rng.uniform(-50, 50, 3))
    vol = vh.Volume(data, spacing=spacing, origin=origin, **volume_kw)
    lo, hi = vol.box
    k = int(rng.integers(0, 12))
    settings = MarchSettings(step=face / (k + 0.5) * spacing[0] / min(spacing), early_termination=0.0,
                             tf_eval="analytic")  # fmt: skip
    eye = np.array([lo[0] - 5, 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2])])
    view = View(eye, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]),
                0.55 * (hi[1] - lo[1]), 0.55 * (hi[2] - lo[2]), True)  # fmt: skip
    return vol, settings, view


def test_skips_land_before_a_brick_exit(device):
    """A skip jumped to round((exit - start) / step + 0.5): a sample on the exit face was passed untested, and float32
    (positions in voxel units, the exit in world units) puts it a few ulps inside the next brick, where a TF step just
    above the empty side's value gives it opacity. Rays along x through a volume of 0 up to a brick face and 255
    beyond, at steps that put a midpoint on the face: skipping had moved up to 98% of the visibility from the bin of
    that sample to the last bin (VH L1 1.97), a ray's transmittance by up to 0.07."""
    rng = np.random.default_rng(3)
    differs = 0
    for _ in range(240):
        vol, settings, view = brick_face_scene(rng)
        thr = float(rng.choice([1.2e-6, 2e-6, 3e-6, 5e-6]))
        tf = vh.piecewise([(0.0, 0.0), (thr, 0.0), (thr, 0.3), (1.0, 0.3)])
        on, off, skips = march_both(vol, tf, [view], 3, 3, settings, device, bins=8)
        assert skips
        differs += not (np.array_equal(on[0].transmittance, off[0].transmittance) and np.allclose(on[0].vh, off[0].vh))
    assert differs == 0


def energies(vol, tf, view, w, h, settings, device, **kw):
    """(energy, gradient) with the brick mask and with every brick marched, and whether the mask skips any brick."""
    e = VisibilityEnergy(vol, tf, [view], w, h, settings=settings, weights=(0.0, 1.0, 0.0), device=device, **kw)
    theta = e.theta0
    masked = e(theta)[:2]
    ones = wp.array(np.ones(e._mask.shape, np.uint8), dtype=wp.uint8, device=e.device)
    e._brick_mask = lambda *args: ones
    return masked, e(theta)[:2], bool((e._mask.numpy() == 0).any())


def test_adjoint_skips_land_before_a_brick_exit(device):
    """The adjoint's pass 1 jumped as the march had (pass 2 lands short of an entry): with an importance that rises
    from 0 just above the empty side's value, a ray's important sample on the exit face was left out of the energy
    and its normalisation (relative error up to 1.5e-3 against every brick marched)."""
    rng = np.random.default_rng(5)
    importance = np.ones(1024)
    importance[0] = 0.0
    worst = 0.0
    for _ in range(100):
        vol, settings, view = brick_face_scene(rng, value_range=(0.0, 255.0))
        try:
            (e1, _), (e2, _), skips = energies(vol, vh.gaussians([(0.5, 0.6, 0.05)]), view, 3, 3, settings, device,
                                               importance=importance)  # fmt: skip
        except ValueError as err:  # no important value on these rays
            assert "importance" in str(err)
            continue
        assert skips
        worst = max(worst, abs(e1 - e2) / abs(e2))
    assert worst < 1e-6


def test_adjoint_skipping_changes_nothing(device):
    """The optimiser's energy and gradient with the brick mask equal those with every brick marched (random scenes as
    above, the TF a Gaussian mixture; transmittance, contribution and target visibility, no, global and per-Gaussian
    modulation, the analytic mixture and its node table)."""
    rng = np.random.default_rng(11)
    skipped = 0
    for case in range(16):
        if case % 2:  # a ball (a plateau and a ramp) in an empty background: bricks of background only
            shape = tuple(int(n) for n in rng.integers(12, 21, 3))
            dist = np.linalg.norm(np.stack(np.meshgrid(*(np.arange(n) for n in shape), indexing="ij"), -1)
                                  - rng.uniform(4, np.array(shape) - 4), axis=-1)  # fmt: skip
            data = np.where(dist < 3, 1000, np.clip(1000 * (5 - dist) / 2, 0, 1000)).astype(np.int16)
            vol = vh.Volume(data, spacing=tuple(10.0 ** rng.uniform(-0.3, 0.3, 3)))
        else:
            vol = random_volume(rng, "int16")
        n = int(rng.integers(1, 4))  # narrow terms at the volume's own values: some bricks in reach, some not
        mix = GaussianMixture(rng.uniform(0.2, 1, n), critical_xs(rng, vol, None, n), 10 ** rng.uniform(-2.3, -1.3, n))
        kw = {}
        visibility = ["transmittance", "contribution", "target"][case % 3]
        if visibility == "target":
            kw.update(target="uniform", target_bins=int(rng.integers(4, 40)))
        elif rng.random() < 0.5:
            lo, hi = vol.value_range
            a, b = sorted(rng.uniform(lo, hi, 2))
            kw["importance"] = [(a, b + 1e-3 * (hi - lo + 1))]
        view = random_view(rng, vol, 6, 6)
        settings = dataclasses.replace(random_settings(rng, tf_eval=["analytic", "table"][case // 2 % 2]), jitter=0)
        modulation = ["none", "global", "per-gaussian"][case % 3]
        try:
            (e1, g1), (e2, g2), skips = energies(vol, TransferFunction(mix), view, 6, 6, settings, device,
                                                 visibility=visibility, modulation=modulation, **kw)  # fmt: skip
        except ValueError as err:  # no ray meets an important value from this view
            assert "importance" in str(err)
            continue
        assert e1 == pytest.approx(e2, rel=1e-6, abs=1e-12)
        np.testing.assert_allclose(g1, g2, rtol=1e-5, atol=1e-6 * max(np.abs(g2).max(), 1e-30))
        skipped += skips
    assert skipped >= 4
