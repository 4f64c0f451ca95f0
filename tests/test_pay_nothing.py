"""A scene pays nothing for what it does not use: the device resources a scene builds are exactly those its kernel
variant reads, the TF tables and reports it does not need are never made, and what does not change from call to call
(the probes of the table checks, the voxel edges of the undersampling report) is made once."""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import pytest
from support import scene_tf
from warpvh.data_gen import make

import warpvh as vh
from warpvh import engine
from warpvh._resources import VolumeResources, resolve_device, volume_resources
from warpvh.energy import VisibilityEnergy
from warpvh.tf import GaussianMixture, TransferFunction, Widgets2D

TF = scene_tf("nested_shells")
MODULATED = TransferFunction(TF.opacity, gradient_exponent=1.0)
WIDGETS = TransferFunction(TF.opacity, opacity_2d=Widgets2D([0.9], [0.5], [0.5], [0.1], [0.3]))
#: Built by every scene: the undersampling report (per TF), on the host.
REPORT = {"undersampling"}
SKIP = {"brick_ranges", "brick_masks"}
MAGNITUDES = {"gradient_magnitude", "gmax"}
PAIRS = {*MAGNITUDES, "value_gmag"}  # value and |gradient| sampled together
PAIR_TEXTURE = {*MAGNITUDES, "value_gmag_texture"}
TEXTURE_RENDER = dict(size=8, shading=False, sampling="texture")
VH = dict(rays=8, gradient_bins=None)
VH2 = dict(rays=8, gradient_bins=4)
SCENES = {  # name: (call, TF, keyword arguments, the resources built besides REPORT)
    "vh1d": (vh.visibility_histogram, TF, VH, {"array", *SKIP}),
    "vh1d_noskip": (vh.visibility_histogram, TF, dict(VH, skip_empty=False), {"array"}),
    "vh1d_nearest": (vh.visibility_histogram, TF, dict(VH, mode="nearest"), {"array", *SKIP}),
    "vh1d_texture": (vh.visibility_histogram, TF, dict(VH, sampling="texture"), {"array", "texture", *SKIP}),
    "vh2d": (vh.visibility_histogram, TF, VH2, {"array", *SKIP, *PAIRS}),
    # fractional bins take the corners' magnitudes: the samples need values alone, no pairs
    "vh2d_fractional": (vh.visibility_histogram, TF, dict(VH2, mode="fractional"), {"array", *SKIP, *MAGNITUDES}),
    # the pairs' texture is copied from pairs that are then dropped: texture sampling never reads them
    "vh2d_texture": (vh.visibility_histogram, TF, dict(VH2, sampling="texture"), {"array", *SKIP, *PAIR_TEXTURE}),
    "vh1d_modulated": (vh.visibility_histogram, MODULATED, VH, {"array", *SKIP, *PAIRS}),
    "vh1d_widgets": (vh.visibility_histogram, WIDGETS, VH, {"array", *SKIP, *PAIRS}),
    "render": (vh.render, TF, dict(size=8, shading=False), {"array", *SKIP}),
    "render_shaded": (vh.render, TF, dict(size=8), {"array", *SKIP, "gradient"}),  # no magnitudes: shading
    "render_shaded_modulated": (vh.render, MODULATED, dict(size=8), {"array", *SKIP, *PAIRS, "gradient"}),
    "render_texture_noskip": (vh.render, TF, dict(TEXTURE_RENDER, skip_empty=False), {"texture"}),
}


def built(volume: vh.Volume, device) -> set:
    """The named device resources of ``volume`` (the data histograms aside: host counts, per binning)."""
    return set(volume_resources(volume, resolve_device(device))._cache) - {"data_histograms"}


def shells() -> vh.Volume:
    return vh.Volume(make("nested_shells", 16))  # a new one: its own device resources


@pytest.mark.parametrize("scene", SCENES)
def test_a_scene_builds_only_the_device_resources_it_reads(device, scene):
    """No gradient vectors for a 2D histogram or a gradient-modulated TF (12 bytes a voxel, only shading reads them)
    and no magnitudes for a shaded render; no brick ranges without empty-space skipping; no (value, |gradient|)
    array behind its texture, no volume array for a texture render without bins or bricks."""
    call, tf, kw, want = SCENES[scene]
    vol = shells()
    call(vol, tf, device=device, **kw)
    assert built(vol, device) == want | REPORT


def test_gradient_vectors_and_magnitudes_are_made_apart_and_agree(device):
    """The two are made by separate launches of one kernel, in either order, and still agree."""
    for first in ("gradient", "gradient_magnitude"):
        res = VolumeResources(vh.Volume(make("nested_shells", 12)), resolve_device(device))
        getattr(res, first)
        assert set(res._cache) == {"array", first}
        g, m = res.gradient.numpy(), res.gradient_magnitude.numpy()
        assert m.max() > 0 and np.allclose(m, np.linalg.norm(g.astype(np.float64), axis=-1), rtol=1e-6, atol=0)


def fail(name):
    def raise_(*args, **kwargs):
        raise AssertionError(f"{name} was called")

    return raise_


@pytest.fixture
def fresh_tf_caches(monkeypatch):
    """Empty TF caches (tables, errors, device arrays): nothing is found made by an earlier test."""
    for name in ("_TF_ARRAYS", "_TABLE_ERRORS", "_TABLE_PROBES"):
        monkeypatch.setattr(engine, name, OrderedDict(), raising=False)


def test_what_a_scene_does_not_use_is_never_tabulated(device, monkeypatch, fresh_tf_caches):
    """A VH makes no colour table nor its report; an analytic TF no opacity table nor its error; a TF without 2D part
    or K(x) no 2D or K(x) table nor their reports; skip_empty=False no brick mask."""
    for name in ("color_table_error", "table_2d_error", "modulation_table_error"):
        monkeypatch.setattr(engine, name, fail(name))
    for name in ("color_table", "table_2d"):
        monkeypatch.setattr(TransferFunction, name, fail(name))
    h = vh.visibility_histogram(shells(), TF, device=device, **VH2)
    assert h.settings["color_eval"] is None and h.settings["tf_eval"] == "table"
    monkeypatch.setattr(engine, "table_error", fail("table_error"))
    monkeypatch.setattr(TransferFunction, "table", fail("table"))
    monkeypatch.setattr(engine, "_brick_mask", fail("_brick_mask"))
    monkeypatch.setattr(VolumeResources, "brick_ranges", property(fail("brick_ranges")))
    h = vh.visibility_histogram(shells(), TF, tf_eval="analytic", skip_empty=False, device=device, **VH2)
    assert h.settings["table_error"] is None and h.vh.sum() > 0


def test_a_render_with_analytic_colour_makes_no_colour_table(device, monkeypatch, fresh_tf_caches):
    monkeypatch.setattr(TransferFunction, "color_table", fail("color_table"))
    monkeypatch.setattr(engine, "color_table_error", fail("color_table_error"))
    img = vh.render(shells(), TF, size=8, shading=False, tf_eval="analytic", device=device)
    assert img.settings["color_eval"] == "analytic" and img.rgba[..., 3].max() > 0


def counting(monkeypatch, owner, name: str) -> list:
    """Count the calls of ``owner.name`` (still calling it) in the returned one-item list."""
    calls, original = [0], getattr(owner, name)

    def counted(*args, **kwargs):
        calls[0] += 1
        return original(*args, **kwargs)

    monkeypatch.setattr(owner, name, counted)
    return calls


def test_auto_evaluates_the_tf_at_the_table_probes_once(device, monkeypatch, fresh_tf_caches):
    """ "auto" decides on the opacity table's and the step table's errors: one evaluation of the TF at the probe
    points serves both, and another step's (a settings sweep) too (it had been one per measure: ~1.8 ms of host time
    per new TF)."""
    calls = counting(monkeypatch, GaussianMixture, "__call__")
    vol = shells()
    for step in (0.5, 0.3):
        h = vh.visibility_histogram(vol, TF, step=step, device=device, **VH)
        assert h.settings["table_form"] == "step" and 0 < h.settings["table_error"] < engine.TABLE_RTOL
    assert calls[0] == 1
    monkeypatch.setattr(
        engine, "_TABLE_PROBES", OrderedDict(), raising=False
    )  # the errors do not depend on the sharing
    for step in (None, engine.step_world(vol, vh.MarchSettings()) / min(vol.spacing)):
        measured = engine._TABLE_ERRORS.pop((TF.digest, engine.TABLE_SIZE, step))
        assert engine.table_error(TF, engine.TABLE_SIZE, step) == measured


def test_the_voxel_edges_are_made_once_per_volume(device, monkeypatch):
    """The undersampling report is made per TF from the voxel edges, which depend only on the volume and the value
    range: made once for a sweep of TFs (per TF, they had cost ~5 ms of host time per call at 128^3)."""
    monkeypatch.setattr(engine, "_EDGE_RATES", OrderedDict(), raising=False)
    calls = counting(monkeypatch, engine, "voxel_edges")
    vol, narrow = shells(), vh.gaussians([(1.0, 0.45, 1e-5)])
    reports = []
    with pytest.warns(engine.UndersamplingWarning):
        for tf in (vh.gaussians([(0.5, 0.5, 0.3)]), narrow, vh.gaussians([(1.0, 0.45, 1e-5), (0.5, 0.7, 0.3)])):
            reports.append(vh.visibility_histogram(vol, tf, device=device, **VH).settings["undersampled_features"])
    assert calls[0] == 1 and reports[0] == [] and len(reports[1]) == 1 and reports[2] == reports[1]
    monkeypatch.setattr(engine, "_EDGE_RATES", OrderedDict(), raising=False)
    with pytest.warns(engine.UndersamplingWarning):  # made from scratch: the same report
        again = vh.visibility_histogram(shells(), narrow, device=device, **VH).settings["undersampled_features"]
    assert again == reports[1] and calls[0] == 2


def test_an_energy_reads_gradient_magnitudes_only(device):
    """The adjoint of a gradient-modulated TF reads |gradient|, never the vectors."""
    vol = vh.Volume(make("nested_shells", 16))
    view = vh.Camera(azimuth=30, elevation=20).place(vol, 8, 8)
    VisibilityEnergy(vol, TF, [view], 8, 8, modulation="global", weights=(0.0, 1.0, 0.0), device=device)
    assert "gradient_magnitude" in built(vol, device) and "gradient" not in built(vol, device)


def test_the_brick_edge_is_compiled_in():
    """Skipping kernels find a sample's brick by the compile-time edge, a shift (as the launch parameter
    ``MarchParams.brick`` it had cost three integer divisions a sample: 55 of the 763 SASS instructions of the
    shaded render's sample loop), which is the edge the brick ranges are made over."""
    from warpvh.kernels import march as mk
    from warpvh.kernels.prep import BRICK

    assert "brick" not in mk.MarchParams.vars and mk.BRICK is BRICK == 8
    vol = vh.Volume(np.arange(2 * 17 * 9, dtype=np.float32).reshape(2, 17, 9))
    ranges = volume_resources(vol, resolve_device("cpu")).brick_ranges
    assert ranges.shape == (1, 2, 1, 2) and ranges[0, 0, 0].tolist() == [0.0, vol.data[:, :9, :].max()]
