"""Radial rays in the adjoint (paper eq. 7): gradients against float64 central differences, and the energy
against the radial VH of `warpvh.radial_histogram` (the same samples and Jacobian weights)."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from test_adjoint import EXACT, N, gradient_error, shells_tf
from warpvh.data_gen import make
from warpvh.kernels import adjoint as ak

import warpvh
from warpvh.camera import radial_frame
from warpvh.energy import VisibilityEnergy, reference_energy
from warpvh.optimize import optimize

RADIAL_RAYS = (12, 8)  # azimuth x polar angle (or height)
NB = 16
SHELLS = warpvh.Volume(make("nested_shells", N))


def radial_energy(kind, device, center=None, tf=None, **kw):
    kw.setdefault("weights", (0.0, 1.0, 0.0))
    frame = radial_frame(SHELLS, kind, center)
    return VisibilityEnergy(SHELLS, tf or shells_tf(), [frame], *RADIAL_RAYS, rays=kind, settings=EXACT, device=device,
                            **kw)  # fmt: skip


@pytest.mark.parametrize("kind", ["spherical", "cylindrical"])
@pytest.mark.parametrize(
    "kw",
    [{"visibility": "transmittance"}, {"visibility": "contribution", "importance": [(0.2, 0.7)]},
     {"target": np.linspace(1.0, 2.0, NB)}],
    ids=["transmittance", "contribution", "target"],
)  # fmt: skip
def test_gradient_matches_finite_differences(device, kind, kw):
    e = radial_energy(kind, device, weights=(1.0, 1.0, 1.0), boxes={"a": (0.0, 0.55)}, **kw)
    _, _, parts = e(e.theta0)
    assert parts.visibility == pytest.approx(reference_energy(e, e.theta0).visibility, rel=1e-5)
    assert gradient_error(e, e.theta0) < 1e-4


def test_off_centre_gradient(device):
    e = radial_energy("spherical", device, center=SHELLS.center + np.array([2.0, -1.5, 1.0]), visibility="contribution")
    assert gradient_error(e, e.theta0) < 1e-4


@pytest.mark.parametrize("widgets", [False, True])
def test_2d_term_gradient(device, widgets):
    """A fixed 2D table, or 2D widgets as parameters, over cylindrical rays."""
    from test_adjoint import WIDGETS, boundary_table

    tf = shells_tf(opacity_2d=WIDGETS if widgets else boundary_table())
    e = radial_energy("cylindrical", device, tf=tf, weights=(1.0, 1.0, 1.0))
    assert e.layout.nw == (2 if widgets else 0)
    assert gradient_error(e, e.theta0) < 1e-4


@pytest.mark.parametrize("kind", ["spherical", "cylindrical"])
def test_energy_is_minus_the_weighted_radial_vh(device, kind):
    """The radial VH of the same rays: contribution mode with w = 0.7 gives -0.7 * its mass; binned weights w_b
    (the target kernel) give -sum_b w_b RVH_b; the target kernel's per-bin VH is the RVH itself."""
    h = warpvh.radial_histogram(SHELLS, shells_tf(), kind, rays=RADIAL_RAYS, bins=NB, gradient_bins=None,
                                settings=EXACT, device=device)  # fmt: skip
    e = radial_energy(kind, device, visibility="contribution", importance=np.full(2, 0.7))
    ev, _ = e.visibility_term(e.theta0, grad=False)
    assert ev * e._norm_rays == pytest.approx(-0.7 * h.vh.sum(), rel=1e-6)
    e = radial_energy(kind, device, target="uniform", target_bins=NB)
    np.testing.assert_allclose(e.vh(e.theta0), h.vh, rtol=1e-5, atol=1e-7 * h.vh.max())
    w = np.random.default_rng(1).uniform(-1.0, 1.0, NB)
    raw = e._launch(e.theta0, False, wp.array(w.astype(np.float32), dtype=float, device=e.device))
    assert raw[ak.COL_ENERGY] == pytest.approx(-(w @ h.vh), rel=1e-5)


def test_optimize_over_radial_rays(device):
    r = optimize(SHELLS, shells_tf(), rays=RADIAL_RAYS, radial="cylindrical", center=SHELLS.center + 1.0,
                 importance=[(0.2, 0.7)], visibility="contribution", max_iter=3, device=device)  # fmt: skip
    assert r.energy < r.energies[0] and r.problem["ray_kind"] == "cylindrical"


@pytest.mark.parametrize(
    "kwargs, match",
    [({"radial": "conical"}, "radial must be"), ({"radial": "spherical", "camera": warpvh.Camera()}, "replace"),
     ({"center": (1.0, 2.0, 3.0)}, "center is the centre of radial rays")],
)  # fmt: skip
def test_bad_radial_arguments_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        optimize(SHELLS, shells_tf(), rays=4, max_iter=0, device="cpu", **kwargs)
    with pytest.raises(ValueError, match="rays"):
        VisibilityEnergy(SHELLS, shells_tf(), [radial_frame(SHELLS, "spherical")], 4, 4, rays="conical", device="cpu")
