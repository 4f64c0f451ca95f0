"""Several devices and dask workers: merged results are bit-identical to a single-process run."""

from __future__ import annotations

import numpy as np
import pytest
from support import scene_tf
from warpvh.data_gen import make

import warpvh as vh
from warpvh import distributed, viewsets
from warpvh.independent import omni_histogram

VOL = vh.Volume(make("eccentric_blob", 16))
TF = scene_tf("eccentric_blob")
VIEWS = viewsets.sphere(9, orthographic=False)
KW = dict(rays=10, bins=32, gradient_bins=8)
DET = vh.MarchSettings(deterministic=True)


def assert_same(a, b):
    for k in ("vh", "vh2d", "data_hist", "data_hist2d"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert (a.rays_hit, a.exit_transmittance, a.dropped_visibility) == (b.rays_hit, b.exit_transmittance,
                                                                        b.dropped_visibility)  # fmt: skip


def test_split_blocks():
    assert [list(r) for r in distributed.split(7, 3)] == [[0, 1], [2, 3], [4, 5, 6]]
    assert sum(len(r) for r in distributed.split(5, 8)) == 5


def test_several_devices_sum_to_the_single_run(device):
    single = omni_histogram(VOL, TF, VIEWS, settings=DET, device=device, **KW)
    multi = omni_histogram(VOL, TF, VIEWS, settings=DET, device=[device, device, device], **KW)
    assert_same(multi, single)
    assert multi.settings["devices"] == [str(single.settings["device"])] * 3


def test_cuda_all_without_cuda_is_refused():
    if vh.engine.wp.get_cuda_devices():
        pytest.skip("CUDA present")
    with pytest.raises(ValueError, match="cuda:all"):
        omni_histogram(VOL, TF, VIEWS, device="cuda:all", **KW)


@pytest.fixture(scope="module")
def cluster():
    pytest.importorskip("distributed")
    from distributed import Client

    with distributed.local_cluster(2) as c, Client(c) as client:
        yield client


def test_dask_local_cluster_is_bit_identical(cluster, tmp_path):
    single = omni_histogram(VOL, TF, VIEWS, settings=DET, device="cpu", **KW)
    for per_task in (1, 4):
        h = distributed.dask_histogram(VOL, TF, VIEWS, scheduler=cluster, views_per_task=per_task, device="cpu",
                                       **KW)  # fmt: skip
        assert_same(h, single)
        assert h.settings["backend"] == "dask" and len(h.settings["workers"]) == 2
    # a volume file is read once per worker
    np.save(tmp_path / "blob.npy", VOL.data)
    h = distributed.dask_histogram(str(tmp_path / "blob.npy"), TF, VIEWS, scheduler=cluster, device="cpu", **KW)
    assert_same(h, single)


def test_dask_validates_before_starting_anything():
    pytest.importorskip("distributed")
    with pytest.raises(TypeError, match="ViewSet"):
        distributed.dask_histogram(VOL, TF, [vh.Camera()], scheduler="tcp://nowhere:1")
    with pytest.raises(ValueError, match="views_per_task"):
        distributed.dask_histogram(VOL, TF, VIEWS, views_per_task=0, scheduler="tcp://nowhere:1")
