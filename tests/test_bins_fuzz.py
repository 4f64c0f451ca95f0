"""Binning at the edges: ``bin(x) = min(floor(x * nbins), nbins - 1)`` with x = (v - lo) / (hi - lo) clamped to [0, 1],
for values that land exactly on an edge (integer data, windows, the top of the range), in the data histograms, the
march kernel's VH and the float64 reference, against a direct integer computation of the convention."""

from __future__ import annotations

import numpy as np
import pytest
from support import l1

import warpvh as vh
from warpvh import reference
from warpvh._resources import resolve_device, volume_resources
from warpvh.histogram import data_histograms

TF = vh.piecewise([(0.0, 0.3), (1.0, 0.3)])
CAMERA = vh.Camera(azimuth=31, elevation=12)


def exact_bins(values, lo: int, hi: int, nb: int) -> np.ndarray:
    """The convention in integers (exact for integer values and range): floor((v - lo) * nb / (hi - lo)), clamped."""
    d = np.asarray(values, dtype=np.int64) - lo
    if hi == lo:
        return np.zeros(d.shape, np.int64)
    return np.clip(d * nb // (hi - lo), 0, nb - 1)


def volume_of(values, dtype, value_range=None, nx: int = 16) -> vh.Volume:
    """The values in a (2, ny, nx) volume, padded with the last one."""
    v = np.asarray(values)
    n = -(-len(v) // (2 * nx)) * 2 * nx
    v = np.concatenate([v, np.full(n - len(v), v[-1])])
    return vh.Volume(v.reshape(2, -1, nx).astype(dtype), value_range=value_range)


def cpu_data_hist(vol: vh.Volume, nb: int) -> np.ndarray:
    res = volume_resources(vol, resolve_device("cpu"))
    return data_histograms(vol, res.array, None, nb, None, 1.0)[0]


DATA_CASES = [
    ("uint8", None, (1, 2, 4, 17, 64, 128, 255, 256, 4096)),
    ("uint8", (0, 255), (17, 255, 256)),
    ("uint8", (0, 256), (128, 256)),
    ("uint8", (0, 100), (100, 400)),
    ("uint8", (10, 200), (255,)),
    ("uint16", (1000, 1400), (100, 255, 400)),
    ("int16", (-160, 240), (100, 400)),
    ("int16", (-2000, -1000), (100, 400)),
    ("int16", (-1024, 3071), (4096,)),
    ("uint16", (0, 65535), (4096, 65536)),
]


@pytest.mark.parametrize("dtype, value_range, nbins", DATA_CASES, ids=lambda c: str(c).replace(" ", ""))
def test_data_histogram_is_the_convention_for_every_integer(dtype, value_range, nbins):
    """Every integer of the window +- 3 (below and above it: clamped into the first and last bin; the top value
    hi: the last bin): each voxel counted once, in its own bin. ``(v - lo) * (1 / W) * n`` rounds thrice in float64
    and had put whole values on an edge in the bin below (uint8 over (0, 255) with 255 bins: 24 of the 256, with 17
    bins 45, 90 and 180; uint16 1020 over (1000, 1400) with 100 bins)."""
    info = np.iinfo(dtype)
    lo, hi = value_range or (0, 255)
    values = np.arange(max(lo - 3, info.min), min(hi + 3, info.max) + 1)
    vol = volume_of(values, dtype, value_range)
    assert vol.value_range == (lo, hi)
    flat = vol.data.ravel()
    for nb in nbins:
        h = cpu_data_hist(vol, nb)
        assert h.sum() == flat.size
        np.testing.assert_array_equal(h, np.bincount(exact_bins(flat, lo, hi, nb), minlength=nb), err_msg=f"{nb} bins")


#: (dtype, value range, bins) where x * bins lands on integers for integer values.
EDGE_CASES = [
    ("uint8", (0, 100), 100),  # the float32 march had put 5, 10, 15, 20, ... in the bin below
    ("uint8", (0, 255), 255),  # the float64 data histogram and reference: 33, 37, 41, ...
    ("uint8", (0, 255), 17),
    ("uint16", (1000, 1400), 100),  # a narrow CT-like window: 1020, 1040, ...
    ("int16", (-160, 240), 400),  # a window through negative values
]


def every_other_edge(lo: int, hi: int, nb: int) -> np.ndarray:
    """Integer values on every other bin edge (so that a value put one bin low lands in an empty bin), the top of the
    range and values beyond both ends of the window."""
    w = hi - lo
    j = np.arange(0, nb + 1, 2)
    on = lo + j * w // nb
    on = on[(j * w) % nb == 0]
    return np.unique(np.concatenate([on, [lo - 2, lo - 1, hi, hi + 1, hi + 3]]))


@pytest.mark.parametrize("dtype, value_range, nb", EDGE_CASES, ids=lambda c: str(c).replace(" ", ""))
def test_values_on_edges_keep_their_bin_in_vh_data_histogram_and_reference(dtype, value_range, nb):
    """Voxels on bin edges: the VH (nearest: the voxels themselves, fractional: split over them) has mass only in the
    bins of present values, as the float64 reference and the data histogram (same edges, the reported ones)."""
    lo, hi = value_range
    info = np.iinfo(dtype)
    values = every_other_edge(lo, hi, nb)
    values = values[(values >= info.min) & (values <= info.max)]
    rng = np.random.default_rng(nb)
    data = rng.choice(values, size=(7, 8, 9)).astype(dtype)
    vol = vh.Volume(data, value_range=value_range)
    bins = exact_bins(data.ravel(), lo, hi, nb)
    allowed = np.bincount(bins, minlength=nb) > 0
    for mode in ("nearest", "fractional"):
        h = vh.visibility_histogram(vol, TF, CAMERA, rays=12, bins=nb, gradient_bins=None, mode=mode, device="cpu")
        ref = reference.march(vol, TF, CAMERA.place(vol, 12, 12), 12, 12, bins=nb, mode=mode)
        assert h.vh.sum() > 1.0
        for name, vis in (("kernel", h.vh), ("reference", ref["vh"])):
            stray = vis[~allowed].sum() / vis.sum()
            assert stray == 0.0, f"{mode} {name}: {stray:.3f} of the VH in bins of no present value"
        assert l1(h.vh, ref["vh"]) < 1e-4
        np.testing.assert_array_equal(h.data_hist, np.bincount(bins, minlength=nb))
        np.testing.assert_array_equal(h.value_edges, np.linspace(lo, hi, nb + 1))


def ramp(step: int, n: int = 11) -> vh.Volume:
    """v = step * x: the gradient is (step, 0, 0) at every voxel (one-sided differences at the border too)."""
    x = np.arange(n, dtype=np.int64) * step
    return vh.Volume(np.broadcast_to(x, (4, 5, n)).astype(np.uint8))


@pytest.mark.parametrize(
    "step, g_max, gb, expected",
    [
        (5, 25.0, 10, 2),  # the float32 march had put g = 5 in gradient bin 1
        (6, 11.0, 55, 30),  # the float64 data histogram and reference: bin 29
        (5, 5.0, 4, 3),  # g = g_max: the last bin
        (5, 2.0, 3, 2),  # a gradient range narrower than the data: clamped into the last bin
        (5, 25.0, 1, 0),
    ],
)
def test_gradient_on_an_edge_keeps_its_bin(step, g_max, gb, expected):
    """Gradient magnitudes on a gradient-bin edge (of an explicit ``gradient_range``) keep their bin in the 2D VH, the
    2D data histogram and the reference; the value axis (5 bins over (0, 10 step): edges at multiples of 2 step) too."""
    vol = ramp(step)
    nb = 5
    lo, hi = vol.value_range
    vbins = exact_bins(vol.data.ravel(), int(lo), int(hi), nb)
    want = np.zeros((nb, gb))
    np.add.at(want, (vbins, expected), 1.0)
    for mode in ("nearest", "fractional"):
        kw = dict(bins=nb, gradient_bins=gb, mode=mode)
        h = vh.visibility_histogram(vol, TF, CAMERA, rays=10, gradient_range=(0, g_max), device="cpu", **kw)
        assert h.settings["gradient_max"] == g_max
        np.testing.assert_array_equal(h.gradient_edges, np.linspace(0.0, g_max, gb + 1))
        ref = reference.march(vol, TF, CAMERA.place(vol, 10, 10), 10, 10, gradient_max=g_max, **kw)
        for name, vis in (("kernel", h.vh2d), ("reference", ref["vh2d"])):
            assert vis.sum() > 0.5
            stray = vis[want == 0].sum() / vis.sum()
            assert stray == 0.0, f"{mode} {name}: {stray:.3f} of the 2D VH outside the expected bins"
        np.testing.assert_array_equal(h.data_hist2d, want)
        np.testing.assert_array_equal(h.data_hist, want.sum(axis=1))
        np.testing.assert_allclose(h.vh2d.sum(axis=1), h.vh, rtol=1e-6, atol=1e-9)


def test_robust_gradient_max_clamps_the_few_huge_gradients_into_the_last_bin():
    """The default g_max is the 99.5th percentile of the voxel magnitudes (reported, and the reported edges): the
    voxels beyond it are counted in the last gradient bin, none dropped."""
    rng = np.random.default_rng(5)
    data = rng.integers(0, 4, (9, 10, 11)).astype(np.uint8)
    data[4, 4, 4] = 250
    vol = vh.Volume(data)
    res = volume_resources(vol, resolve_device("cpu"))
    g = res.gradient_magnitude.numpy().astype(np.float64).ravel() / res.gradient_scale
    h = vh.visibility_histogram(vol, TF, CAMERA, rays=8, bins=4, gradient_bins=8, mode="nearest", device="cpu")
    gmax = h.settings["gradient_max"]
    assert gmax == pytest.approx(np.percentile(g, 99.5), rel=1e-12) and (g > gmax).sum() >= 4
    np.testing.assert_array_equal(h.gradient_edges, np.linspace(0.0, gmax, 9))
    gb = np.minimum(np.floor(np.minimum(g * 8 / gmax, 8)), 7).astype(np.int64)
    assert h.data_hist2d.sum() == data.size
    np.testing.assert_array_equal(h.data_hist2d.sum(axis=0), np.bincount(gb, minlength=8))


def test_zero_width_range_puts_every_value_in_bin_0():
    """A zero-width value range maps every value to 0 (`Volume`): data histogram and VH agree, in every mode."""
    const = vh.Volume(np.full((3, 4, 5), 42, np.uint8))
    window = vh.Volume(np.arange(60, dtype=np.uint8).reshape(3, 4, 5), value_range=(7, 7))
    for vol in (const, window):
        for mode in ("post", "nearest", "fractional"):
            h = vh.visibility_histogram(vol, TF, CAMERA, rays=6, bins=8, gradient_bins=None, mode=mode, device="cpu")
            assert h.vh[0] > 0 and h.vh[1:].sum() == 0 and h.data_hist[0] == vol.data.size


def test_post_samples_of_a_plateau_on_an_edge_keep_its_bin():
    """A plateau of an edge value, sampled (post) between voxels, stays the value: every sample in its bin (Warp's
    lerp, a (1 - t) + b t, had put 0.7-1 % of them one bin low; the trilinear is a + (b - a) t now)."""
    vol = vh.Volume(np.full((6, 6, 6), 1020, np.uint16), value_range=(1000, 1400))
    h = vh.visibility_histogram(vol, TF, CAMERA, rays=16, bins=100, gradient_bins=None, step=0.37, device="cpu")
    assert h.vh[5] > 0 and h.vh[5] == h.vh.sum()


#: (dtype, value range, bins): windows far from 0, where a texture sample's rounding is many times that of its x
TEXTURE_CASES = [
    ("uint8", (200, 240), 40),
    ("uint16", (1000, 1400), 100),  # the fuzz's 1020
    ("int16", (-3000, -2600), 400),
    ("float32", (1000, 1400), 400),
]


@pytest.mark.parametrize("gradient_bins", [None, 8], ids=["value", "pair"])
@pytest.mark.parametrize("dtype, value_range, nb", TEXTURE_CASES, ids=lambda c: str(c).replace(" ", ""))
def test_texture_samples_of_a_plateau_on_an_edge_keep_its_bin(dtype, value_range, nb, gradient_bins, device):
    """Plateaus of edge values sampled through the texture (with a 2D VH: the (value, |gradient|) texture): every
    sample in the plateau's bin, as on the array path. The normalised sample had been scaled back to data units, less
    lo, in float32: its rounding, 51 times x's own at 1020 over (1000, 1400), put 36 % of the samples one bin low."""
    lo, hi = value_range
    on = lo + np.arange(nb + 1) * (hi - lo) // nb
    on = on[(np.arange(nb + 1) * (hi - lo)) % nb == 0]
    for v in on[:: -(-len(on) // 8)]:  # 8 of them, from lo to hi
        vol = vh.Volume(np.full((6, 6, 6), v, dtype), value_range=value_range)
        h = vh.visibility_histogram(vol, TF, CAMERA, rays=12, bins=nb, gradient_bins=gradient_bins, step=0.37,
                                    sampling="texture", device=device)  # fmt: skip
        want = exact_bins([v], lo, hi, nb)[0]
        assert h.vh[want] > 0 and h.vh[want] == h.vh.sum(), f"{v}: {1 - h.vh[want] / h.vh.sum():.3f} of the VH off"
