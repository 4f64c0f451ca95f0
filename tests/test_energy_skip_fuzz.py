"""Empty-space skipping changes neither the optimiser's energy nor its gradient: seeded property fuzz of
``settings.skip_empty`` on against off for `VisibilityEnergy` (the adjoint's own brick mask, rebuilt at every theta).

Tiny random scenes (5^3 to 16^3 volumes of every stored dtype; CT-like int16 with padding, air, tissue and bone and
windows such as (-1000, 3000) and (0, 80); value ranges that put every integer value on a node of the importance
table; thresholds at voxel values), TFs of every kind the energy takes (narrow Gaussians centred at the volume's own
x or at the mask's reach from it, mixtures fitted to piecewise TFs, a fixed piecewise opacity under 2D widgets, a
fixed 2D table), no, global and per-Gaussian modulation, importance as the TF's opacity, as intervals ending at voxel
values or as a table with zero stretches, transmittance, contribution and target visibility, the analytic mixture and
its node table, camera views, view sets and radial rays. Every case evaluates E_V, its gradient (every parameter
group) and, for the target term, the VH at the initial theta and at random ones (centres moved onto critical values,
widths changed, amplitudes from 0). Skipping leaves out only samples of zero opacity and zero importance whose
parameter derivatives are zero, and each ray's sums run in the same order, so the results are bit-identical on the
CPU (one float64 row per worker; within float atomics' order on CUDA). A few kernel variants (two each: the skipping
kernel and the one without brick tests): the cases vary runtime parameters.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
import warp as wp
from test_skip_fuzz import critical_xs, random_data, random_piecewise, random_view, random_widgets
from warpvh.kernels.march import gaussian_mixture, table_lookup
from warpvh.kernels.sampling import trilinear

import warpvh as vh
from warpvh import energy as en
from warpvh.camera import radial_frame
from warpvh.energy import VisibilityEnergy
from warpvh.engine import MarchSettings
from warpvh.tf import GaussianMixture, TransferFunction, Widgets2D
from warpvh.viewsets import sphere

# --- random scenes ---------------------------------------------------------------------------------------------------

#: Padding values of CT scanners outside the reconstruction circle.
CT_PADDING = (-32768, -3024, -2048)


def ct_data(rng, shape: tuple[int, int, int]) -> np.ndarray:
    """int16 CT-like: padding outside a cylinder, air, a tissue ball of small integers and a bone shell ramping to
    3000, and a plateau at a random integer (a threshold may sit exactly on it)."""
    grid = np.stack(np.meshgrid(*(np.arange(n) for n in shape), indexing="ij"), axis=-1).astype(np.float64)
    c = rng.uniform(0.3, 0.7, 3) * (np.array(shape) - 1)
    r = np.linalg.norm(grid - c, axis=-1) / (0.5 * max(shape))
    data = np.full(shape, -1000.0)
    data[np.hypot(grid[..., 1] - c[1], grid[..., 2] - c[2]) > 0.45 * max(shape)] = rng.choice(CT_PADDING)
    tissue = r < rng.uniform(0.2, 0.6)
    data[tissue] = rng.integers(0, 81, int(tissue.sum()))
    shell = (r >= 0.6) & (r < 0.8)
    data[shell] = 3000.0 * np.clip((0.8 - r[shell]) / 0.1, 0, 1) + rng.uniform(-1, 1, int(shell.sum()))
    a = [int(rng.integers(0, n)) for n in shape]
    data[a[0] : a[0] + 4, a[1] : a[1] + 4, a[2] : a[2] + 4] = int(rng.integers(-1000, 3001))
    return np.round(data).astype(np.int16)


def random_volume(rng, dtype: str) -> vh.Volume:
    shape = tuple(int(n) for n in rng.integers(9, 34, 3))
    data = ct_data(rng, shape) if dtype == "int16" and rng.random() < 0.6 else random_data(rng, dtype, shape)
    spacing = tuple(10.0 ** rng.uniform(-0.4, 0.4, 3)) if rng.random() < 0.7 else (1.0, 1.0, 1.0)
    return vh.Volume(data, spacing=spacing, origin=tuple(rng.uniform(-5, 5, 3)))


def random_window(rng, vol: vh.Volume):
    """The TF's value range: None, a CT window, one that puts every integer value on an importance node (width a
    multiple of `IMPORTANCE_SIZE` - 1), two of the volume's own values, or anywhere near the data."""
    lo, hi = vol.data_range
    values = np.unique(vol.data)
    r = rng.random()
    if r < 0.3 or hi <= lo:
        return None
    if vol.data.dtype.kind in "iu":
        if r < 0.5 and vol.data.dtype == np.int16:
            return [(-1000.0, 3000.0), (0.0, 80.0), (-160.0, 240.0), (-1024.0, 3071.0)][int(rng.integers(0, 4))]
        if r < 0.65:
            v0 = float(rng.choice(values))
            width = float((en.IMPORTANCE_SIZE - 1) * int(rng.choice([1, 3, 16])) / int(rng.choice([1, 4, 31])))
            return (v0, v0 + width) if rng.random() < 0.5 else (v0 - width, v0)
    if r < 0.8 and values.size > 1:
        a, b = sorted(rng.choice(values, 2, replace=False))
        return float(a), float(b)
    window = tuple(sorted(rng.uniform(lo - 0.3 * (hi - lo), hi + 0.3 * (hi - lo), 2)))
    return window if window[1] > window[0] else None


def object_xs(rng, vol, window, k: int) -> np.ndarray:
    """`critical_xs` (the volume's own x, as float64 or float32 classify it, a few ulps off), mostly at values other
    than the background's (the most common one), so that the bricks of the background may be skipped."""
    values, counts = np.unique(vol.data, return_counts=True)
    if values.size > 1 and rng.random() < 0.8:
        values = values[values != values[np.argmax(counts)]]
    return critical_xs(rng, SimpleNamespace(data=values, value_range=vol.value_range), window, k)


def reach_xs(rng, vol, window, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian centres and widths: at the volume's own x, or at a cut (6 sigma) or the mask's reach from one, give or
    take the kernels' float32 rounding."""
    sigma = 10.0 ** rng.uniform(-4.5, -1.3, k)
    cut = en.GAUSS_CUTOFF_SIGMAS * np.array([1.0, 1.0 + en.SUPPORT_PAD, 1.0 + 2 * en.SUPPORT_PAD])
    off = rng.choice([0.0, 0.0, *cut, *(-cut), 3.0, 12.0], k) * sigma
    off += rng.choice([0.0, 1e-6, -1e-6, 3e-6, -3e-6, 3e-5, -3e-5], k)
    return np.clip(object_xs(rng, vol, window, k) + off, 0.0, 1.0), sigma


def random_mixture(rng, vol, window) -> GaussianMixture:
    n = int(rng.integers(1, 5))
    mu, sigma = reach_xs(rng, vol, window, n)
    a = rng.uniform(0.05, 1.0, n)
    a[rng.random(n) < 0.2] = 1.0
    return GaussianMixture(a, mu, sigma)


def random_tf(rng, vol, window, opacity: str, modulation: str, two_d: str | None) -> TransferFunction:
    op = random_mixture(rng, vol, window) if opacity == "gaussians" else random_piecewise(rng, vol, window)
    t2 = None
    if two_d == "table":
        t2 = rng.uniform(0, 1, tuple(rng.integers(2, 7, 2)))
        t2[rng.random(t2.shape) < 0.3] = 0.0
    elif two_d == "widgets":
        t2 = random_widgets(rng)  # narrow in x, near the volume's own values
        n = t2.n
        sx = en.WIDGET_SIGMA_MIN[0] * 10.0 ** rng.uniform(0, 1, n)
        mx = np.clip(object_xs(rng, vol, window, n) + rng.choice([0.0, 6.0, -6.0, 7.0], n) * sx, -0.1, 1.1)
        t2 = Widgets2D(t2.a, mx, t2.mg, sx, t2.sg)
    k = float(rng.uniform(0.1, 3)) if modulation == "global" else None
    unit = float(10 ** rng.uniform(-0.5, 0.5)) if rng.random() < 0.3 else None
    return TransferFunction(op, gradient_exponent=k, opacity_2d=t2, unit_distance=unit, value_range=window)


def random_importance(rng, vol: vh.Volume, window):
    """None (the TF's opacity), intervals from and to voxel values (data units) or a table with zero stretches."""
    r = rng.random()
    if r < 0.35:
        return None
    if r < 0.8:
        values = np.unique(vol.data).astype(np.float64)
        a = float(rng.choice(values))
        b = float(rng.choice(values[values > a])) if (values > a).any() and rng.random() < 0.7 else a + 1.0
        return [(a, b)] if rng.random() < 0.7 else [(a, b, float(rng.uniform(0.5, 3)))]
    table = rng.uniform(0, 1, int(rng.integers(2, 40)))
    table[rng.random(table.size) < 0.5] = 0.0
    table[int(rng.integers(0, table.size))] = 1.0
    return table


def random_views(rng, vol, rays: str, w: int, h: int) -> list:
    if rays != "camera":
        center = rng.uniform(*vol.box) if rng.random() < 0.7 else None
        return [radial_frame(vol, rays, center=center, axis=rng.normal(size=3))]
    if rng.random() < 0.3:  # a view set
        views = sphere(int(rng.integers(2, 5)), orthographic=bool(rng.random() < 0.5))
        return views.views(vol, w, h)
    return [random_view(rng, vol, w, h) for _ in range(int(rng.integers(1, 3)))]


def random_thetas(rng, e: VisibilityEnergy, window, k: int) -> list[np.ndarray]:
    """theta0 and ``k`` random parameter vectors within the bounds: centres moved onto (or to a cut from) critical
    values, widths changed, amplitudes from 0 (a term out of reach may come into it), exponents in [0, 4]."""
    lay, out = e.layout, [e.theta0]
    for _ in range(k):
        th = e.theta0.copy()
        if lay.n:
            mu, sigma = reach_xs(rng, e.volume, window, lay.n)
            keep = rng.random(lay.n) < 0.3
            th[lay.group("mu")] = np.where(keep, th[lay.group("mu")], mu)
            th[lay.group("sigma")] = np.where(keep, th[lay.group("sigma")], sigma)
            th[lay.group("a")] = np.where(rng.random(lay.n) < 0.2, 0.0, rng.uniform(0, 1, lay.n))
        th[lay.group("k")] = rng.uniform(0, 4, lay.nk)
        if lay.nw:
            th[lay.group("wx")] += rng.normal(0, 0.05, lay.nw)
            th[lay.group("wsx")] *= np.exp(rng.normal(0, 0.5, lay.nw))
            th[lay.group("wa")] = np.where(rng.random(lay.nw) < 0.2, 0.0, rng.uniform(0, 1, lay.nw))
        out.append(np.clip(th, e.lower, e.upper))
    return out


# --- the comparison --------------------------------------------------------------------------------------------------


def energy_pair(vol, tf, views, w, h, settings, device, **kw) -> tuple[VisibilityEnergy, VisibilityEnergy]:
    """The energy with skipping on and off (same scene)."""
    kw.update(weights=(0.0, 1.0, 0.0), satisfaction="uniform", device=device)
    return tuple(
        VisibilityEnergy(vol, tf, views, w, h, settings=dataclasses.replace(settings, skip_empty=skip), **kw)
        for skip in (True, False)
    )


def evaluate(e: VisibilityEnergy, theta: np.ndarray) -> list:
    """E_V and its gradient at theta, and the raw VH for the target term."""
    ev, g = e.visibility_term(theta, grad=True)
    return [np.float64(ev), g] + ([e.vh(theta)] if e.target is not None else [])


def evaluate_unmasked(e: VisibilityEnergy, theta: np.ndarray) -> list:
    """`evaluate` with the skipping kernel but a mask of ones (every brick marched)."""
    mask = e._brick_mask
    ones = wp.array(np.ones(e._mask.shape, np.uint8), dtype=wp.uint8, device=e.device)
    e._brick_mask = lambda *args: ones
    try:
        return evaluate(e, theta)
    finally:
        e._brick_mask = mask


def assert_same(on: list, off: list, where: str, rtol: float = 0.0):
    """Bit-identical, or (on CUDA) within ``rtol`` and 1e-6 of the largest value."""
    for name, x, y in zip(("E_V", "dE_V/dtheta", "VH"), on, off):
        if rtol:
            np.testing.assert_allclose(x, y, rtol=rtol, atol=1e-6 * max(float(np.abs(y).max()), 1e-30), err_msg=where)
        else:
            assert np.array_equal(x, y), f"{where}: {name} differs by up to {np.max(np.abs(x - y)):.3g}"


def assert_skipping_same(on: VisibilityEnergy, off: VisibilityEnergy, theta: np.ndarray, where: str):
    """On the CPU skipping on and off agree bitwise. On CUDA the skipping kernel with its mask agrees with itself
    with every brick marched to float64 atomics' order (the accumulators; 1e-12), and with the kernel without brick
    tests to 1e-4: NVRTC compiles the two kernels apart and contracts their float32 products into FMAs differently
    (an H100: a gradient element 1.5e-5 apart with no brick skipped, the mask of ones giving the same 1.5e-5)."""
    x = evaluate(on, theta)
    if not wp.get_device(on.device).is_cuda:
        return assert_same(x, evaluate(off, theta), where)
    assert_same(x, evaluate_unmasked(on, theta), where + " (mask of ones)", rtol=1e-12)
    assert_same(x, evaluate(off, theta), where, rtol=1e-4)


def skips_any(e: VisibilityEnergy, theta) -> bool:
    """Whether the mask at theta leaves some brick out."""
    mask = e._brick_mask(theta, e.uses_table(theta), e._gauss(theta))
    return bool((mask.numpy() == 0).any())


# (dtype, 1D opacity, modulation, 2D term, visibility, tf_eval, rays): one pair of kernel variants each
VARIANTS = {
    "int16-transmittance-analytic": ("int16", "gaussians", "none", None, "transmittance", "analytic", "camera"),
    "uint16-contribution-table-global": ("uint16", "gaussians", "global", None, "contribution", "table", "camera"),
    "int16-target-per-gaussian": ("int16", "gaussians", "per-gaussian", None, "target", "analytic", "camera"),
    "uint8-widgets-fixed-piecewise": ("uint8", "piecewise", "none", "widgets", "transmittance", "analytic", "camera"),
    "float32-2dtable-spherical": ("float32", "gaussians", "none", "table", "contribution", "analytic", "spherical"),
    "int16-per-gaussian-table-cylindrical": ("int16", "fitted", "per-gaussian", None, "transmittance", "table",
                                             "cylindrical"),
    "uint16-target-widgets-table-global": ("uint16", "gaussians", "global", "widgets", "target", "table", "camera"),
}  # fmt: skip
CASES = 24


@pytest.mark.filterwarnings("ignore:value_range .* float32 values")  # narrow windows: few float32 values in them
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_energy_skipping_changes_nothing(device, monkeypatch, variant):
    dtype, opacity, modulation, two_d, visibility, tf_eval, rays = VARIANTS[variant]
    rng = np.random.default_rng(100 + list(VARIANTS).index(variant))
    skipped = compared = 0
    for case in range(CASES):
        vol = random_volume(rng, dtype)
        window = random_window(rng, vol)
        fit = opacity == "fitted" and rng.random() < 0.5  # a mixture fitted to a piecewise TF (it covers [0, 1])
        tf = random_tf(rng, vol, window, "piecewise" if fit else "gaussians" if opacity == "fitted" else opacity,
                       modulation, two_d)  # fmt: skip
        w, h = (int(n) for n in rng.integers(3, 9, 2))
        views = random_views(rng, vol, rays, w, h)
        settings = MarchSettings(step=float(10 ** rng.uniform(-0.5, 0.5)), tf_eval=tf_eval,
                                 early_termination=float(rng.choice([0.0, 1e-4, 0.05, 0.5])),
                                 table_size=int(rng.choice([16, 256, 4096])))  # fmt: skip
        monkeypatch.setattr(en, "MAX_STEPS", int(rng.integers(2, 12)) if rng.random() < 0.1 else 1 << 20)
        kw = dict(modulation=modulation, visibility=visibility, rays=rays)
        if fit:
            kw["gaussians"] = int(rng.integers(2, 9))
        if visibility == "target":
            kw.update(target="uniform", target_bins=int(rng.integers(4, 40)))
        else:
            kw["importance"] = random_importance(rng, vol, window)
        try:
            on, off = energy_pair(vol, tf, views, w, h, settings, device, **kw)
        except ValueError as err:  # no ray meets an important value, or no value of the TF's range is important
            assert "importance" in str(err)
            continue
        for i, theta in enumerate(random_thetas(rng, on, window, 2)):
            assert_skipping_same(on, off, theta, f"{variant} case {case} theta {i}")
            skipped += skips_any(on, theta)
            compared += 1
    assert compared >= CASES and skipped >= 6  # most cases compared, and the mask did skip bricks in some


# --- regressions ----------------------------------------------------------------------------------------------------


@wp.kernel(enable_backward=False)
def sample_classes_kernel(vol: wp.array3d(dtype=wp.int16), f: wp.array(dtype=wp.vec3), value_lo: float,
                          value_scale: float, importance: wp.array(dtype=float), gauss: wp.array(dtype=wp.vec3),
                          out: wp.array(dtype=wp.vec2)):  # fmt: skip
    """One thread: the importance and the opacity that the adjoint kernel gives a sample at voxel index f[i]."""
    i = wp.tid()
    x = wp.clamp((trilinear(vol, f[i]) - value_lo) * value_scale, 0.0, 1.0)
    out[i] = wp.vec2(table_lookup(importance, x), gaussian_mixture(gauss, x))


def test_mask_holds_what_trilinear_rounding_reaches(device):
    """A brick of int16 values -32768, -3024 and 39 (all <= 39) samples 39.002 where float32 rounds past its corners
    (a lerp between -16000 and 39): with x = v / 1023 that meets an importance rising from 40 (its table's node 40),
    over (0, 80) a Gaussian whose cut lies 1e-5 above x(39). The mask, from the brick's float32 range (1e-6 of pad for
    the Gaussians, none for the importance), had skipped the brick: its samples' importance and opacity lost (a
    tiny but real change of E_V and its gradient where a ray meets such a sample)."""
    rng = np.random.default_rng(2)
    data = rng.choice(np.array([-32768, -3024, 39], np.int16), (9, 9, 17))
    data[:, :, 9:] = rng.integers(40, 81, (9, 9, 8))  # brick (0, 0, 1): voxels 8 to 16 along x
    sigma = 1e-3
    cases = [((0.0, 1023.0), [(40.0, 80.0)], GaussianMixture([0.5], [0.9], [0.01])),
             ((0.0, 80.0), [(60.0, 80.0)], GaussianMixture([0.5], [39 / 80 + 6 * sigma + 1e-5], [sigma]))]  # fmt: skip
    # positions in brick 0 on and next to voxel planes, where the lerps' fractions are 0 or 1
    cells = rng.integers(0, 8, (400_000, 3)).astype(np.float64)
    f = (cells + rng.choice([0.0, 1e-4, 1 - 1e-4, 1.0, 0.5], cells.shape)).astype(np.float32)
    dev = wp.get_device(device)
    for window, importance, mix in cases:
        vol = vh.Volume(data, value_range=window)
        view = vh.Camera(azimuth=30, elevation=20).place(vol, 8, 8)
        e = VisibilityEnergy(vol, TransferFunction(mix), [view], 8, 8, weights=(0.0, 1.0, 0.0), device=device,
                             satisfaction="uniform", importance=importance,
                             settings=MarchSettings(tf_eval="analytic"))  # fmt: skip
        gauss = e._gauss(e.theta0)
        mask = e._brick_mask(e.theta0, False, gauss).numpy()
        out = wp.zeros(len(f), dtype=wp.vec2, device=dev)
        wp.launch(sample_classes_kernel, dim=len(f), device=dev,
                  inputs=[e._array, wp.array(f, dtype=wp.vec3, device=dev), e.params.value_lo, e.params.value_scale,
                          e._importance, gauss], outputs=[out])  # fmt: skip
        reached = (out.numpy() > 0).any(axis=1)
        assert reached.any(), f"{window}: no sample rounds past the brick's range (the case shows nothing)"
        assert mask[0, 0, 0] == 1, f"{window}: brick 0 skipped, but {int(reached.sum())} of its samples count"


def test_skip_empty_off_tests_no_brick(device):
    """`VisibilityEnergy` had ignored ``settings.skip_empty`` (it always skipped where its mask allowed): with it off
    the kernel is compiled without brick tests, so even a mask of zeros (skip every brick) changes nothing."""
    data = np.zeros((17, 17, 17), np.uint8)
    data[4:12, 4:12, 4:12] = 200
    vol = vh.Volume(data)
    view = vh.Camera(azimuth=30, elevation=20).place(vol, 8, 8)
    tf = TransferFunction(GaussianMixture([0.5], [0.8], [0.05]))
    e = VisibilityEnergy(vol, tf, [view], 8, 8, weights=(0.0, 1.0, 0.0), device=device, satisfaction="uniform",
                         settings=MarchSettings(skip_empty=False))  # fmt: skip
    ev, g = e.visibility_term(e.theta0)
    zeros = wp.zeros((3, 3, 3), dtype=wp.uint8, device=e.device)
    e._brick_mask = lambda *args: zeros
    ev0, g0 = e.visibility_term(e.theta0)
    assert ev < 0 and ev0 == ev and np.array_equal(g0, g)
    assert e.describe()["skip_empty"] is False
