"""Omni-directional histograms against the float64 reference: seeded property fuzz of `omni_histogram`, view sets and
shards.

Tiny random scenes (4^3 to 9^3 volumes of every stored dtype, plateaus, ramps and constant volumes, spacings from
1e-6 to 1e6 and origins up to 1e6 voxels away) under a few kernel variants (each compiles once; the cases vary runtime
parameters): Fibonacci spheres of 1, 2, 3 and many views (near the poles, where an orbit camera's frame turns) and
hemispheres, cylinder rings at elevation 0 and near +-90 degrees, custom up vectors, orthographic and perspective
(fov down to 1e-4 degrees: eyes ~1e6 radii away), zooms, lists of cameras just outside the box and 1e6 radii away;
piecewise TFs with steps, Gaussian mixtures with delta-like terms, thin opaque shells, opacities near 0 and near 1;
1D and 2D bins, post / fractional / nearest. Each case's OVH must be the sum of the reference's per-view VHs (in
normalised L1, within `tolerance`), in whatever batching of the views into launches; its bookkeeping must agree with
what was marched; deterministic sums must be bit-identical in any batching, device split and shard split.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from support import l1
from test_render_fuzz import EPS32, tolerance
from test_skip_fuzz import random_data, random_gaussians, random_piecewise

import warpvh as vh
from warpvh import independent as ind
from warpvh import reference, shards, viewsets
from warpvh.tf import PiecewiseLinear, TransferFunction

pytestmark = pytest.mark.filterwarnings("ignore::warpvh.engine.UndersamplingWarning",
                                        "ignore:value_range .* float32 values")  # fmt: skip

#: (dtype, opacity, mode, gradient bins, deterministic): one kernel variant each.
VARIANTS = {
    "uint8-piecewise-post": ("uint8", "piecewise", "post", 0, False),
    "uint16-gauss-fractional-2d": ("uint16", "gaussians", "fractional", 3, False),
    "int16-piecewise-nearest-det": ("int16", "piecewise", "nearest", 0, True),
    "float32-gauss-post-2d-det": ("float32", "gaussians", "post", 4, True),
    "float64-piecewise-post": ("float64", "piecewise", "post", 0, False),
}
CASES = 24
#: Nearly every case's normalised L1 is within this (the float32 bound is loose for most: it covers the rare sample
#: that a steep TF or a near-1 opacity makes sensitive, so a systematic error of most cases would hide below it).
TYPICAL = 2e-5
#: The fraction of a variant's cases that may lie beyond `TYPICAL` (within the bound).
TYPICAL_OUTLIERS = 0.1


# --- random scenes ---------------------------------------------------------------------------------------------------


def random_volume(rng, dtype: str) -> vh.Volume:
    """`random_data` (int16 as CT: -1024 air up to bone), 1 in 10 constant; spacing 1e-6..1e6 with anisotropy, the
    origin up to 1e6 voxels away."""
    shape = tuple(int(n) for n in rng.integers(4, 10, 3))
    data = random_data(rng, "float32" if dtype == "float64" else dtype, shape).astype(dtype)
    if dtype == "int16" and rng.random() < 0.5:
        data = np.clip(data.astype(np.int32) // 16 - 1024, -1024, 3071).astype(np.int16)
    if rng.random() < 0.1:
        data[...] = data.flat[0]
    scale = float(10.0 ** rng.choice([-6.0, -3.0, 0.0, 0.0, 3.0, 6.0]))
    spacing = tuple(scale * 10.0 ** rng.uniform(-0.3, 0.3, 3))
    far = float(rng.choice([0.0, 0.0, 10.0, 1e6]))
    return vh.Volume(data, spacing=spacing, origin=tuple(rng.uniform(-1, 1, 3) * far * scale))


def random_tf(rng, vol: vh.Volume, opacity: str) -> TransferFunction:
    """A thin opaque shell, a wide TF or the skip fuzz's (critical positions, steps, delta-like Gaussians), the last
    two often scaled to near 0."""
    r = rng.random()
    if r < 0.15:  # a thin opaque shell: one value's neighbourhood at opacity 1
        x = float(rng.uniform(0.1, 0.9))
        w = float(10.0 ** rng.uniform(-4, -1.5))
        op = PiecewiseLinear([0.0, x - w, x, x + w, 1.0], [0.0, 0.0, 1.0, 0.0, 0.0])
    elif r < 0.5:  # wide: every sample sees some opacity
        xs = np.sort(rng.uniform(-0.1, 1.1, 4))
        ys = rng.uniform(0.05, 1.0, 4)
        op = PiecewiseLinear(xs, ys) if opacity == "piecewise" else vh.GaussianMixture(ys, xs, rng.uniform(0.2, 1, 4))
    elif opacity == "piecewise":
        op = random_piecewise(rng, vol, None)
    else:
        op = random_gaussians(rng, vol, None)
    scale = float(rng.choice([1.0, 1.0, 1.0, 1e-6, 1e-3])) if r >= 0.15 else 1.0
    if scale != 1.0:
        op = dataclasses.replace(op, ys=op.ys * scale) if opacity == "piecewise" else dataclasses.replace(
            op, a=op.a * scale)  # fmt: skip
    unit = float(10 ** rng.uniform(-0.5, 0.5)) * min(vol.spacing) if rng.random() < 0.3 else None
    return TransferFunction(op, unit_distance=unit)


def random_views(rng, vol: vh.Volume):
    """A `ViewSet` (sphere of 1, 2, 3 or many views, hemisphere, cylinder at elevations 0 or near 90) or a list of
    cameras from just outside the box to 1e6 radii away."""
    up = tuple(rng.normal(size=3)) if rng.random() < 0.3 else tuple(float(rng.choice([-1, 1])) * np.eye(3)[int(
        rng.integers(0, 3))])  # fmt: skip
    ortho = bool(rng.random() < 0.5)
    fov = float(rng.choice([30.0, 30.0, 90.0, 1e-4]))
    zoom = float(10 ** rng.uniform(-0.2, 0.5))
    kw = dict(orthographic=ortho, fov=fov, zoom=zoom, up=up)
    r = rng.random()
    if r < 0.45:
        n = int(rng.choice([1, 2, 3, int(rng.integers(4, 40))]))
        return viewsets.sphere(n, hemisphere=bool(rng.random() < 0.2), **kw)
    if r < 0.8:
        top = float(rng.choice([0.0, 30.0, 89.9, 89.99999]))
        return viewsets.cylinder(int(rng.integers(1, 6)), int(rng.integers(1, 4)), max_elevation=top, **kw)
    cams = []
    for _ in range(int(rng.integers(1, 5))):
        dist = float(rng.choice([1.0001, 1.5, 1e6])) * vol.radius
        fov_c = 60.0 if dist < 2 * vol.radius else float(np.degrees(2 * np.arcsin(1.05 * vol.radius / dist)))
        cams.append(vh.Camera(azimuth=float(rng.uniform(-180, 180)), elevation=float(rng.choice([90.0, -90.0, 0.0,
                    rng.uniform(-90, 90)])), distance=dist, orthographic=ortho, fov=fov_c, up=up))  # fmt: skip
    return cams


def random_case(rng, variant: str) -> dict:
    dtype, opacity, mode, gbins, det = VARIANTS[variant]
    vol = random_volume(rng, dtype)
    tf = random_tf(rng, vol, opacity)
    # nearest: even grids, whose rays miss the centre planes (an odd grid's middle ray on the voxel planes of an
    # axis view ties at every sample: the float64 and float32 positions round to either voxel)
    w, h = (int(rng.integers(1, 4)) * 2 for _ in range(2)) if mode == "nearest" else rng.integers(1, 7, 2)
    settings = vh.MarchSettings(step=float(10 ** rng.uniform(-0.5, 0.4)), deterministic=det,
                                early_termination=float(rng.choice([0.0, 1e-4, 0.5])))  # fmt: skip
    return dict(vol=vol, tf=tf, views=random_views(rng, vol), size=(int(w), int(h)), mode=mode, bins=int(
        rng.integers(3, 17)), gradient_bins=gbins or None, settings=settings, shading=False)  # fmt: skip


# --- the comparison --------------------------------------------------------------------------------------------------


def omni(case: dict, device, **kw):
    kw = {"rays": case["size"], "bins": case["bins"], "gradient_bins": case["gradient_bins"], "mode": case["mode"],
          "settings": case["settings"], "device": device, **kw}  # fmt: skip
    return ind.omni_histogram(case["vol"], case["tf"], case["views"], **kw)


def reference_omni(case: dict, gradient_max: float) -> tuple[np.ndarray, np.ndarray | None]:
    """The float64 reference: `reference.march` of each placed view, summed."""
    w, h = case["size"]
    placed, _ = ind.resolve_views(case["views"], case["vol"], w, h)
    s = case["settings"]
    outs = [reference.march(case["vol"], case["tf"], v, w, h, step=s.step, bins=case["bins"], mode=case["mode"],
                            gradient_bins=case["gradient_bins"] or 0, gradient_max=gradient_max,
                            early_termination=s.early_termination) for v in placed]  # fmt: skip
    vh2d = sum(o["vh2d"] for o in outs) if case["gradient_bins"] else None
    return sum(o["vh"] for o in outs), vh2d


def bound(case: dict, h: vh.VisibilityHistogram) -> float:
    """A float32 bound of the normalised L1: each ray's visibility is off by at most twice the render fuzz's bound of
    its transmittance (`tolerance`: n samples, each alpha off by its opacity's float32 error times its sensitivity,
    plus T's roundings), relative to the histogram's mass; deterministic bins add 2^-33 of a ray a flush."""
    _, t_tol, _ = tolerance(case, h)
    n = np.ceil(2.0 * case["vol"].radius / h.settings["step_world"]) + 2
    fixed = n / h.settings["fixed_point_scale"] * float(1 << 32) * 2.0**-33 if h.settings["fixed_point_scale"] else 0
    return 2.0 * (t_tol + fixed) * h.rays_hit / max(h.vh.sum(), 1e-300)


def check_bookkeeping(case: dict, h: vh.VisibilityHistogram, where: str) -> None:
    w, h_ = case["size"]
    placed, desc = ind.resolve_views(case["views"], case["vol"], w, h_)
    s = h.settings
    for name in ("vh", "vh2d", "data_hist", "data_hist2d"):
        a = getattr(h, name)
        assert a is None or np.isfinite(a).all(), f"{where}: {name} holds NaN or Inf"
    assert np.isfinite([h.exit_transmittance, h.dropped_visibility]).all(), where
    assert s["n_views"] == len(placed) and s["views"] == desc and s["histogram"] == "omni", where
    assert s["rays"] == [w, h_] and s["bins"] == case["bins"] and s["mode"] == case["mode"], where
    assert s["gradient_bins"] == case["gradient_bins"] and (h.vh2d is None) == (case["gradient_bins"] is None), where
    assert s["deterministic"] == case["settings"].deterministic, where
    assert (s["fixed_point_scale"] is not None) == case["settings"].deterministic, where
    assert 0 <= h.rays_hit <= len(placed) * w * h_, where
    if h.vh2d is not None:
        np.testing.assert_allclose(h.vh2d.sum(axis=1), h.vh, rtol=1e-12, atol=1e-300, err_msg=where)
    # every ray that hit: its visibility, final T and dropped T sum to 1 (T's float32 roundings, n per ray)
    n = np.ceil(2.0 * case["vol"].radius / s["step_world"]) + 2
    total = h.vh.sum() + h.exit_transmittance + h.dropped_visibility
    assert abs(total - h.rays_hit) <= 4 * n * EPS32 * max(h.rays_hit, 1), f"{where}: {total} != {h.rays_hit} rays"


def run_variant(variant: str, cases: int, seed: int, device) -> None:
    rng = np.random.default_rng([seed, list(VARIANTS).index(variant)])
    errors = []
    for i in range(cases):
        case = random_case(rng, variant)
        where = f"{variant} case {i}"
        per_launch = int(rng.integers(1, 4)) * case["size"][0] * case["size"][1]
        h = omni(case, device, rays_per_launch=per_launch)
        check_bookkeeping(case, h, where)
        ref, ref2 = reference_omni(case, h.settings["gradient_max"])
        if ref.sum() == 0:
            assert h.vh.sum() == 0, f"{where}: {h.vh.sum():.3g} of visibility where the reference has none"
            continue
        tol = bound(case, h)
        err = l1(h.normalized(), ref / ref.sum())
        assert err <= tol, f"{where}: normalised L1 {err:.3g} > {tol:.3g}"
        # the mass too: the histogram's sum within the same bound of the reference's
        assert abs(h.vh.sum() - ref.sum()) <= tol * ref.sum(), f"{where}: mass {h.vh.sum():.9g} vs {ref.sum():.9g}"
        if ref2 is not None and case["mode"] != "nearest":
            err2 = l1(h.vh2d / max(h.vh2d.sum(), 1e-300), ref2 / ref2.sum())  # empty where a cut-off ties
            assert err2 <= tol + 2 * gradient_flips(case, h), f"{where}: 2D normalised L1 {err2:.3g}"
        errors.append(err)
    errors = np.asarray(errors)
    assert np.mean(errors > TYPICAL) <= TYPICAL_OUTLIERS, (
        f"{variant}: {np.mean(errors > TYPICAL):.0%} of the cases beyond {TYPICAL:g} (largest {errors.max():.3g})"
    )


def gradient_flips(case: dict, h: vh.VisibilityHistogram) -> float:
    """The share of the 2D VH that the gradient bins' edges may move: voxels (and so samples on plateaus and ramps)
    of one gradient magnitude, the kernels' float32 and the reference's float64 on either side of an edge. Bounded by
    the fraction of voxels whose g / g_max lies within float32 roundings of an edge, times a sample's reach (a cell:
    8 voxels)."""
    g = np.linalg.norm(reference.gradient(case["vol"]), axis=-1) / h.settings["gradient_max"] * case["gradient_bins"]
    near = np.abs(g - np.round(g)) <= 64 * EPS32 * np.maximum(g, 1.0)
    return min(1.0, 8.0 * float(near.mean())) if near.any() else 0.0


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_omni_matches_the_reference(device, variant):
    run_variant(variant, CASES, 0, device)


@pytest.mark.slow
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_omni_matches_the_reference_sweep(device, variant):
    run_variant(variant, 6 * CASES, 1, device)


# --- invariances -----------------------------------------------------------------------------------------------------


def test_any_batching_device_and_shard_split_gives_the_same_sums(device, tmp_path):
    """Fuzzed view sets with jitter on: deterministic sums are bit-identical in any batching into launches, split over
    devices and into shards (merged in any order); float sums are the per-view VHs' sum within float32 atomics. The
    shard indices are NumPy integers: `compute_shard` had refused them ("shard index must be in [0, count) ..., got
    np.int64(0)/2"), where every other count of the API takes them."""
    rng = np.random.default_rng([3, 0])
    for i in range(6):
        variant = list(VARIANTS)[i % len(VARIANTS)]
        case = random_case(rng, variant)
        while not isinstance(case["views"], viewsets.ViewSet):
            case = random_case(rng, variant)
        case["settings"] = dataclasses.replace(case["settings"], jitter=int(rng.integers(1, 1 << 20)),
                                               deterministic=True)  # fmt: skip
        w, h = case["size"]
        where = f"case {i} ({variant}, {case['views'].describe()})"
        runs = [omni(case, device, rays_per_launch=k * w * h) for k in (1, 2, 1 << 20)]
        runs.append(omni(case, [device, device]))
        count = int(rng.integers(1, len(case["views"]) + 3))
        kw = {k: case[k] for k in ("bins", "gradient_bins", "mode", "settings")}
        paths = [shards.write_shard(shards.compute_shard(case["vol"], case["tf"], case["views"], j, count,
                                                         rays=case["size"], device=device, **kw),
                                    tmp_path / f"{i}-{j}.npz") for j in rng.permutation(count)]  # fmt: skip
        runs.append(shards.merge_shards(paths)[0])
        for r in runs[1:]:
            for name in ("vh", "vh2d"):
                a, b = getattr(r, name), getattr(runs[0], name)
                assert (a is None) == (b is None) and (a is None or np.array_equal(a, b)), f"{where}: {name}"
            assert (r.rays_hit, r.exit_transmittance, r.dropped_visibility) == (
                runs[0].rays_hit, runs[0].exit_transmittance, runs[0].dropped_visibility), where  # fmt: skip
            assert r.settings["n_views"] == len(case["views"]) and r.settings["views"] == case["views"].to_dict()
        float_case = dict(case, settings=dataclasses.replace(case["settings"], deterministic=False))
        whole = omni(float_case, device)
        views = case["views"].views(case["vol"], w, h)
        per_view = sum(omni(dict(float_case, views=[v]), device).vh for v in views)
        np.testing.assert_allclose(whole.vh, per_view, rtol=1e-5, atol=1e-7 * max(per_view.max(), 1e-30), err_msg=where)
        np.testing.assert_allclose(whole.vh, runs[0].vh, rtol=1e-5, atol=1e-7 * max(per_view.max(), 1e-30))


def test_deterministic_bins_keep_a_nearly_transparent_histogram(device, tmp_path):
    """Deterministic (int64 fixed-point) bins had a fixed resolution of 2^-32: a TF of opacity 1e-10 per voxel lost
    60% of its OVH to rounding (normalised L1 0.999 against the float bins), one of 1e-11 all of it (an empty
    histogram), and so did every shard job (shards are always deterministic). The resolution now follows the most a
    ray can collect (`engine.fixed_point_scale`)."""
    rng = np.random.default_rng(5)
    vol = vh.Volume(random_data(rng, "float32", (7, 8, 9)), spacing=(1.0, 0.7, 1.3))
    views = viewsets.sphere(9)
    for a in (1e-6, 1e-10, 1e-13):
        tf = vh.piecewise([(0.0, 0.0), (0.5, a), (1.0, a / 3)])
        kw = dict(rays=5, bins=8, gradient_bins=None, device=device)
        ref = sum(reference.march(vol, tf, v, 5, 5, bins=8)["vh"] for v in views.views(vol, 5, 5))
        det = ind.omni_histogram(vol, tf, views, deterministic=True, **kw)
        assert l1(det.vh, ref) < 1e-6, f"opacity {a:g}: L1 {l1(det.vh, ref):.3g}"
        assert det.settings["fixed_point_scale"] >= 2.0**32
        paths = [shards.write_shard(shards.compute_shard(vol, tf, views, j, 2, rays=5, bins=8, gradient_bins=None,
                                                         device=device), tmp_path / f"{a:g}-{j}.npz")
                 for j in range(2)]  # fmt: skip
        merged = shards.merge_shards(paths)[0]
        assert np.array_equal(merged.vh, det.vh)
    opaque = vh.piecewise([(0.0, 1.0), (1.0, 1.0)])  # a ray may collect all of its visibility: no refinement
    h = ind.omni_histogram(vol, opaque, views, deterministic=True, rays=5, bins=8, gradient_bins=None, device=device)
    assert h.settings["fixed_point_scale"] == 2.0**32


#: Normalised L1 between the OVHs of a ball for spheres of 1 to 128 views and one of 512 (orthographic, 24^2 rays),
#: measured on the CPU: 0.123 (one view, along x: its ray grid aligned with the voxels), 0.022, 0.041, 0.023, 0.0079,
#: 0.0039 (the rotated ray grids sample the ball differently); bounded at ~1.6-2x that. The mass per view agrees
#: within 0.26% (one view) to 1.2e-5 (128).
SYMMETRIC_BOUNDS = {1: 0.2, 2: 0.04, 3: 0.07, 8: 0.04, 32: 0.015, 128: 0.008}
#: The mass per view's bound (relative).
SYMMETRIC_MASS = 5e-3


def test_a_ball_gives_the_same_omni_histogram_for_any_sphere_count(device):
    n = 17
    r = np.linalg.norm(np.stack(np.meshgrid(*[np.arange(n) - (n - 1) / 2] * 3, indexing="ij")), axis=0)
    vol = vh.Volume((255 * np.clip(1 - r / (n / 2), 0, 1)).astype(np.uint8))
    tf = vh.piecewise([(0.0, 0.0), (0.3, 0.05), (0.6, 0.5), (0.8, 0.1), (1.0, 0.9)])
    kw = dict(rays=24, bins=32, gradient_bins=None, device=device)
    many = ind.omni_histogram(vol, tf, viewsets.sphere(512), **kw)
    for count, limit in SYMMETRIC_BOUNDS.items():
        few = ind.omni_histogram(vol, tf, viewsets.sphere(count), **kw)
        err = l1(few.normalized(), many.normalized())
        assert err < limit, f"{count} views: L1 {err:.3g} against 512"
        assert np.isclose(few.vh.sum() / count, many.vh.sum() / 512, rtol=SYMMETRIC_MASS)
