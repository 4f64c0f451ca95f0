"""The target-visibility objective E_V = KL(q || p): energy and VH against float64 references, the two-launch
gradient against central differences, its zero, an optimisation, validation, transparent TFs and target files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_adjoint import EXACT, RAYS, N, energy_for, gradient_error, shells_tf
from warpvh.data_gen import make

import warpvh
from warpvh.energy import VisibilityEnergy, reference_energy
from warpvh.optimize import minimize
from warpvh.target import TARGET_EPS, kl_divergence, read_target, target_distribution

#: Not a multiple of 17 or 3: no plateau value of nested_shells (k / 17) or thin_shell (1 / 3) on a bin edge.
NB = 16
RAMP = np.linspace(1.0, 2.0, NB)  # every bin wanted, the bright ones more


def test_energy_and_vh_match_the_float64_reference_and_the_engine(device):
    e = energy_for("nested_shells", shells_tf(), device, target=RAMP, weights=(1.0, 1.0, 1.0))
    assert e.visibility == "target" and e.describe()["target"]["bins"] == NB
    _, _, parts = e(e.theta0)
    ref = reference_energy(e, e.theta0)
    assert parts.visibility == pytest.approx(ref.visibility, rel=1e-5)
    assert parts.total == pytest.approx(ref.total, rel=1e-5)
    # the energy's VH is the engine's 1D VH over the same bins (same samples, analytic TF, no early termination)
    h = warpvh.visibility_histogram(e.volume, shells_tf(), e.views[0], rays=RAYS, bins=NB, gradient_bins=None,
                                    settings=EXACT, tf_eval="analytic", device=device)  # fmt: skip
    np.testing.assert_allclose(e.vh(e.theta0), h.vh, rtol=1e-5, atol=1e-7 * h.vh.max())


@pytest.mark.parametrize(
    "target, modulation",
    [(RAMP, "none"), (np.r_[np.zeros(6), np.ones(4), np.zeros(6)], "none"), (RAMP, "global"),
     ("uniform", "per-gaussian")],
)  # fmt: skip
def test_gradient_matches_finite_differences(device, target, modulation):
    e = energy_for("nested_shells", shells_tf(), device, target=target, target_bins=NB, modulation=modulation,
                   weights=(1.0, 1.0, 1.0), boxes={"a": (0.0, 0.55)})  # fmt: skip
    th = e.theta0.copy()
    if modulation == "global":
        th[-1] = 1.5
    elif modulation == "per-gaussian":
        th[-4:] = [0.5, 2.0, 1.0, 3.0]
    assert gradient_error(e, th) < 1e-4


def test_thin_opaque_shell(device):
    """Segment opacity up to 1 - 3e-7 in front of everything else."""
    tf = warpvh.gaussians([(0.3, 0.32, 0.04), (0.95, 0.9, 0.05)], unit_distance=0.1)
    e = energy_for("thin_shell", tf, device, target=RAMP)
    assert gradient_error(e, e.theta0) < 1e-4


def test_near_one_opacity(device):
    tf = warpvh.gaussians([(0.3, 0.32, 0.04), (1.0 - 1e-6, 0.9, 0.05)])
    e = energy_for("thin_shell", tf, device, target=RAMP)
    assert gradient_error(e, e.theta0, rel=1e-7) < 1e-4


def test_narrow_gaussian(device):
    tf = warpvh.gaussians([(0.9, 0.25, 1e-3), (0.5, 0.45, 0.05)])
    e = energy_for("nested_shells", tf, device, target=RAMP)
    _, g, _ = e(e.theta0)
    assert abs(g[2]) > 0.1 * np.abs(g).max()  # the narrow peak is hit and matters
    assert gradient_error(e, e.theta0, rel=1e-4) < 5e-3


def test_pass_2_from_the_stored_ray_state_equals_both_passes(device):
    """The gradient launch skips pass 1 (it reads L and the stopping index pass 1 left): same sums, early ray
    termination included."""
    import warp as wp
    from warpvh.kernels import adjoint as ak

    vol = warpvh.Volume(make("thin_shell", N))
    tf = warpvh.gaussians([(0.3, 0.32, 0.04), (0.95, 0.9, 0.05)], unit_distance=0.1)
    view = warpvh.Camera(azimuth=30, elevation=20).place(vol, RAYS, RAYS)
    e = VisibilityEnergy(vol, tf, [view], RAYS, RAYS, target=RAMP, device=device)
    th = e.theta0
    table = wp.array(np.linspace(-1.0, 1.0, NB, dtype=np.float32), dtype=float, device=e.device)
    cols = slice(ak.COL_PARAMS, ak.COL_PARAMS + e.layout.size)
    both = e._launch(th, True, table, ak.PASS_BOTH)
    e._launch(th, False)
    alone = e._launch(th, True, table, ak.PASS_2)
    assert np.abs(both[cols]).max() > 0
    np.testing.assert_allclose(alone[cols], both[cols], rtol=1e-12, atol=0)


def test_kl_and_gradient_vanish_at_the_current_vh(device):
    e = energy_for("nested_shells", shells_tf(), device, target=RAMP)
    vh = e.vh(e.theta0)
    _, g_other, _ = e(e.theta0)
    at = energy_for("nested_shells", shells_tf(), device, target=vh)
    ev, g = at.visibility_term(at.theta0)
    assert 0 <= ev < NB * TARGET_EPS  # only the smoothing is left
    assert np.abs(g).max() < 1e-3 * np.abs(g_other).max()


def test_view_set_vh_is_the_sum_over_its_views(device):
    from warpvh.viewsets import sphere

    vol = warpvh.Volume(make("nested_shells", N))
    v1, v2 = sphere(2).views(vol, RAYS, RAYS)
    es = [VisibilityEnergy(vol, shells_tf(), vs, RAYS, RAYS, target=RAMP, settings=EXACT, device=device)
          for vs in ([v1, v2], [v1], [v2])]  # fmt: skip
    vh12, vh1, vh2 = (e.vh(es[0].theta0) for e in es)
    assert not np.allclose(vh1, vh2)
    np.testing.assert_allclose(vh12, vh1 + vh2, rtol=1e-6, atol=1e-9)


def test_optimisation_raises_the_targeted_share(device):
    """cg towards a target on the bone interval: bone's share of the VH grows (E_S and E_V both count)."""
    vol = warpvh.Volume(make("head_phantom", 20))
    tf = warpvh.gaussians([(0.3, 0.25, 0.01), (0.4, 0.27, 0.01), (0.5, 0.35, 0.02), (0.6, 0.56, 0.04)])
    view = warpvh.Camera(azimuth=30).place(vol, RAYS, RAYS)
    x = (np.arange(32) + 0.5) / 32
    bone = (x >= 0.4) & (x < 0.55)  # the phantom's bone (~0.5 at 20^3) and the values next to it
    e = VisibilityEnergy(vol, tf, [view], RAYS, RAYS, target=bone.astype(float), device=device)
    r = minimize(e, method="cg", max_iter=20)

    def share(theta):
        vh = e.vh(theta)
        return vh[bone].sum() / vh.sum()

    assert np.all(np.diff(r.energies) <= 1e-12) and r.energy < 0.75 * r.energies[0]
    assert share(r.theta) > 1.5 * share(e.theta0)


def test_transparent_tf_stays_finite(device):
    """S = 0: nothing is visible, p_b = eps / (1 + nb eps): the largest E; the gradient raises the amplitudes."""
    tf = warpvh.gaussians([(0.0, 0.3, 0.05), (0.0, 0.8, 0.05)])
    e = energy_for("nested_shells", tf, device, target=RAMP, weights=(0.0, 1.0, 0.0))
    assert not e.vh(e.theta0).any()
    _, g, parts = e(e.theta0)
    q = RAMP / RAMP.sum()
    top = float((q * np.log(q * (1 + NB * TARGET_EPS) / TARGET_EPS)).sum())
    assert parts.visibility == pytest.approx(top, rel=1e-12)
    assert np.isfinite(g).all() and g[0] < 0 and g[1] < 0
    assert reference_energy(e, e.theta0).visibility == pytest.approx(parts.visibility, rel=1e-12)
    r = minimize(e, max_iter=5)
    assert np.isfinite(r.energies).all() and r.theta[:2].min() > 0 and r.energy < 0.5 * top


def test_kl_divergence_on_the_host():
    q = target_distribution([1.0, 0.0, 3.0])
    vh = np.array([2.0, 1.0, 1.0])
    e, g = kl_divergence(vh, q)
    p = (vh / 4 + TARGET_EPS) / (1 + 3 * TARGET_EPS)
    assert e == pytest.approx(0.25 * np.log(0.25 / p[0]) + 0.75 * np.log(0.75 / p[2]), rel=1e-12)
    fd = [(kl_divergence(vh + h, q, grad=False)[0] - kl_divergence(vh - h, q, grad=False)[0]) / 2e-6
          for h in np.eye(3) * 1e-6]  # fmt: skip
    np.testing.assert_allclose(g, fd, rtol=1e-6)
    assert g @ vh == pytest.approx(0.0, abs=1e-12)  # scale invariant
    assert np.isfinite(kl_divergence(np.array([1.0, 0.0, 0.0]), q)[0])  # an empty target bin: large, finite
    e0, g0 = kl_divergence(np.zeros(3), q)  # nothing visible: the upper bound, gradient -q / eps
    assert e0 > kl_divergence(np.array([1.0, 0.0, 0.0]), q)[0] and np.array_equal(g0, -q / TARGET_EPS)


@pytest.mark.parametrize(
    "kwargs, match",
    [({"target": [1.0, -1.0]}, ">= 0"), ({"target": [0.0, 0.0, 0.0]}, "all 0"), ({"target": [1.0, np.nan]}, "finite"),
     ({"target": [[1.0, 2.0]]}, "1D"), ({"target": [1.0]}, "between 2"), ({"target": "flat"}, "'uniform'"),
     ({"target": RAMP, "target_bins": 8}, "target_bins is 8"), ({"target": "uniform", "target_bins": 1}, "target_bins"),
     ({"visibility": "target"}, "needs a target"), ({"target": RAMP, "visibility": "contribution"}, "only used"),
     ({"target_bins": 8}, "only used"), ({"target": RAMP, "importance": [(0.2, 0.4)]}, "importance is not used")],
)  # fmt: skip
def test_bad_targets_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        energy_for("nested_shells", shells_tf(), "cpu", **kwargs)


def test_target_files(tmp_path):
    w = [0.0, 1.0, 2.5, 1e-3]
    np.save(tmp_path / "t.npy", np.array(w))
    (tmp_path / "t.json").write_text(json.dumps(w))
    (tmp_path / "col.csv").write_text("weight\n" + "\n".join(map(str, w)) + "\n")
    (tmp_path / "row.csv").write_text(",".join(map(str, w)))
    for name in ("t.npy", "t.json", "col.csv", "row.csv"):
        np.testing.assert_array_equal(read_target(tmp_path / name), w)
    bad = {"b.json": '{"a": 1}', "c.json": "[1, 2,", "d.csv": "1,2\n3,4\n", "e.csv": "a\nb\n", "f.txt": "1",
           "g.npy": "not numpy"}  # fmt: skip
    for name, text in bad.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(ValueError, match=name):
            read_target(tmp_path / name)
    with pytest.raises(FileNotFoundError):
        read_target(tmp_path / "missing.csv")


def test_fixed_2d_table_gradient(device):
    """The target objective with the user TF's 2D table as a fixed factor: pass 1's VH and pass 2's gradient."""
    from test_adjoint import boundary_table

    e = energy_for("nested_shells", shells_tf(opacity_2d=boundary_table()), device, target=RAMP,
                   weights=(1.0, 1.0, 1.0))  # fmt: skip
    assert gradient_error(e, e.theta0) < 1e-4


def test_widgets_gradient(device):
    """The target objective with 2D widgets as parameters: pass 2 alone from the stored ray state splats dE/dM."""
    from test_adjoint import WIDGETS

    e = energy_for("nested_shells", shells_tf(opacity_2d=WIDGETS), device, target=RAMP, weights=(1.0, 1.0, 1.0))
    assert e.layout.nw == 2
    assert gradient_error(e, e.theta0) < 1e-4
