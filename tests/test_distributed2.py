"""Several devices, dask workers and shards: same result however split, clear errors, no hang, right metadata."""

from __future__ import annotations

import json
import os
import random
import sys
import threading
import time

import numpy as np
import pytest
from support import scene_tf
from warpvh.data_gen import make

import warpvh as vh
from warpvh import distributed, shards, viewsets
from warpvh.independent import omni_histogram

VOL = vh.Volume(make("eccentric_blob", 16))
TF = scene_tf("eccentric_blob")
VIEWS = viewsets.sphere(9, orthographic=False)
KW = dict(rays=8, bins=32, gradient_bins=8)
DET = vh.MarchSettings(deterministic=True)


def assert_same(a, b):
    for k in ("vh", "vh2d", "data_hist", "data_hist2d", "value_edges", "gradient_edges"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert (a.rays_hit, a.exit_transmittance, a.dropped_visibility) == (b.rays_hit, b.exit_transmittance,
                                                                        b.dropped_visibility)  # fmt: skip


def single(volume=VOL, views=VIEWS, **kw):
    return omni_histogram(volume, TF, views, settings=DET, device="cpu", **{**KW, **kw})


# --- several devices -------------------------------------------------------------------------------------------


def test_repeated_devices_and_more_devices_than_views():
    ref = single()
    assert_same(omni_histogram(VOL, TF, VIEWS, settings=DET, device=["cpu"] * 12, **KW), ref)
    float_one = omni_histogram(VOL, TF, VIEWS, device="cpu", **KW)
    float_two = omni_histogram(VOL, TF, VIEWS, device=("cpu", "cpu"), **KW)
    assert np.allclose(float_two.vh, float_one.vh, rtol=1e-12, atol=0) and float_two.rays_hit == float_one.rays_hit
    with pytest.raises(ValueError, match="'bogus' is not available"):
        omni_histogram(VOL, TF, VIEWS, device=["cpu", "bogus"], **KW)


def test_jitter_does_not_depend_on_how_the_views_are_split():
    """The jitter seed is the ray's index in its own view (it had been its index in the launch's view table, so
    another split of the views over launches, devices or shards jittered them differently)."""
    jit = vh.MarchSettings(deterministic=True, jitter=7)
    one = omni_histogram(VOL, TF, VIEWS, settings=jit, device="cpu", **KW)
    per_view = omni_histogram(VOL, TF, VIEWS, settings=jit, device="cpu", rays_per_launch=KW["rays"] ** 2, **KW)
    assert_same(per_view, one)
    assert not np.array_equal(one.vh, single().vh)  # the jitter is on


def racing(work, n: int = 8) -> list[str]:
    """Run ``work(t)`` in ``n`` threads released together, switching threads often (so that races show); the errors."""
    interval, errors = sys.getswitchinterval(), []
    barrier = threading.Barrier(n)

    def body(t):
        barrier.wait()
        try:
            work(t)
        except Exception as e:  # any failure counts
            errors.append(repr(e))

    sys.setswitchinterval(1e-6)
    try:
        threads = [threading.Thread(target=body, args=(t,)) for t in range(n)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    finally:
        sys.setswitchinterval(interval)
    return errors


def test_the_caches_are_thread_safe():
    """`_resources.cached` (view tables, TF tables, brick masks, table errors) is shared by the host threads of a
    multi-device march. Unlocked, one thread's eviction removed a key that another had just found or stored and was
    about to return: a KeyError once a store was full (8 threads on a store of 3: 7 of them failed)."""
    from collections import OrderedDict

    from warpvh._resources import cached

    store = OrderedDict()

    def work(t):
        for i in range(20000):
            key = (t, i % 5)
            assert cached(store, key, lambda key=key: key, 3) == key

    errors = racing(work)
    assert not errors and len(store) <= 3, errors[:3]


def test_threads_making_one_kernel_variant_get_one_kernel():
    """Kernel factories are `variant_cache`d under a lock: with `functools.cache`, threads that missed at once each
    made a kernel (a module to load each) for one variant (in 7-20 of 60 variants, 8 threads each), and on CPython
    3.11 threads making march kernels at once could fail in Warp's parse of the source (SystemError: AST
    constructor recursion depth mismatch)."""
    import warp as wp
    from warpvh.kernels import voxels as vk

    base = 1000  # variants no other test makes
    for r in range(60):
        flags = vk.VoxelFlags(vol_dtype=wp.float32, a0=True, n_gaussians=base + r)
        got = [None] * 8
        errors = racing(lambda t, got=got, flags=flags: got.__setitem__(t, vk.voxel_bins_kernel(flags)))
        assert not errors and len({id(k) for k in got}) == 1, (r, errors[:2])


def _device_threads(monkeypatch, on_launch=None, fail_first_block=False) -> tuple[list, threading.Semaphore]:
    """Count the launches of `multi_device`'s threads (``on_launch(count)`` after each), and release the semaphore
    as each thread's march ends; optionally fail the thread of the first block of views at its start."""
    from warpvh import engine

    launched, ended = [], threading.Semaphore(0)
    real_launch, real_views = engine.Marcher.launch, distributed.march_views

    def launch(self):
        real_launch(self)
        if threading.current_thread().name.startswith("warpvh-"):
            launched.append(1)
            if on_launch is not None:
                on_launch(len(launched))

    def march_views(volume, tf, views, *args, **kwargs):
        if not threading.current_thread().name.startswith("warpvh-"):  # the warm-up
            return real_views(volume, tf, views, *args, **kwargs)
        try:
            if fail_first_block and views[0] is PLACED[0]:
                raise RuntimeError("device 0 failed")
            return real_views(volume, tf, views, *args, **kwargs)
        finally:
            ended.release()

    monkeypatch.setattr(engine.Marcher, "launch", launch)
    monkeypatch.setattr(distributed, "march_views", march_views)
    return launched, ended


PLACED = viewsets.sphere(200).views(VOL, 8, 8)


def two_devices(**kw):
    """100 views a device, one launch each (after the warm-up)."""
    return omni_histogram(VOL, TF, PLACED, device=["cpu", "cpu"], rays=8, bins=16, rays_per_launch=64, **kw)


def test_a_failed_device_stops_the_others(monkeypatch):
    """The first error of a multi-device march stops the other devices at their next launch (`run_threads` sets
    ``stop``, `march_views` tests it): they had marched all their views (100 of 100) before the error came back."""
    launched, _ = _device_threads(monkeypatch, fail_first_block=True)
    with pytest.raises(RuntimeError, match="device 0 failed"):
        two_devices()
    assert len(launched) < 100


def test_ctrl_c_stops_the_device_threads(monkeypatch):
    """Ctrl-C in the wait for a multi-device march comes back at once and stops its threads at their next launch:
    they had gone on with every view (200 of 200) in the background, and the process had waited for them at exit."""
    import signal

    def interrupt(count):
        if count == 2:  # Ctrl-C while the caller waits
            signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)

    launched, ended = _device_threads(monkeypatch, on_launch=interrupt)
    handler = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            two_devices()
    finally:
        signal.signal(signal.SIGINT, handler)
        assert all(ended.acquire(timeout=60) for _ in range(2))  # both threads' marches have ended
    assert len(launched) < len(PLACED)


def test_a_multi_device_warning_comes_once_from_the_callers_line():
    """A warning of a multi-device march comes once, naming the caller's line, as a single device's: the warm-up had
    raised it naming a line of `independent`, then each device thread again, naming `run_threads` (4 warnings on 3
    devices under the "always" filter)."""
    import warnings

    from warpvh.engine import UndersamplingWarning

    data = np.zeros((8, 8, 8), np.uint8)
    data[2:6, 2:6, 2:6] = 200
    narrow = vh.gaussians([(1.0, 0.45, 1e-6)])  # far narrower than the change of x over one step
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        omni_histogram(vh.Volume(data), narrow, 3, device=["cpu"] * 3, rays=4, bins=8)
        line = sys._getframe().f_lineno - 1
    assert [(w.category, w.filename, w.lineno) for w in got] == [(UndersamplingWarning, __file__, line)]


# --- shards ----------------------------------------------------------------------------------------------------


def test_every_shard_count_merges_in_any_order_to_the_single_run(tmp_path):
    views = viewsets.sphere(4)
    ref = single(views=views)
    rng = random.Random(1)
    for count in range(1, 7):  # up to more shards than views: empty shards
        (tmp_path / str(count)).mkdir()
        paths = [p for p, _ in shards.run_shards(VOL, TF, views, count, tmp_path / str(count), device="cpu", **KW)]
        rng.shuffle(paths)
        merged, report = shards.merge_shards(paths)
        assert_same(merged, ref)
        assert report["merged"] == list(range(count)) and merged.settings["n_views"] == 4
        assert merged.settings["views"] == views.to_dict() and merged.settings["shards"]["count"] == count
        total = merged.vh.sum() + merged.exit_transmittance + merged.dropped_visibility
        assert abs(total - merged.rays_hit) < 1e-6 * merged.rays_hit


def test_merge_errors_name_the_files_by_their_path(tmp_path):
    """Shards of two runs in two folders have the same names: the message must say which folder is which."""
    for sub in ("run-a", "run-b"):
        (tmp_path / sub).mkdir()
    a = [p for p, _ in shards.run_shards(VOL, TF, VIEWS, 2, tmp_path / "run-a", device="cpu", **KW)]
    b = [p for p, _ in shards.run_shards(VOL, TF, viewsets.sphere(8), 2, tmp_path / "run-b", device="cpu", **KW)]
    assert a[1].name == b[1].name
    with pytest.raises(shards.ShardError) as e:
        shards.merge_shards([a[0], b[1]])
    assert "run-b" in str(e.value) and "run-a" in str(e.value) and "different views" in str(e.value)
    with pytest.raises(shards.ShardError, match="given twice") as e:
        shards.merge_shards([a[0], a[1], tmp_path / "run-b" / ".." / "run-a" / a[1].name])
    assert "run-a" in str(e.value)
    np.savez(b[0], x=np.zeros(2))
    with pytest.raises(shards.ShardError, match="not a warpvh shard") as e:
        shards.merge_shards([a[0], b[0]])
    assert "run-b" in str(e.value) and "\n" not in str(e.value)


# --- dask ------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def client():
    pytest.importorskip("distributed")
    from distributed import Client

    with distributed.local_cluster(2, processes=False) as c, Client(c) as cl:
        yield cl


def test_dask_uses_the_value_range_of_each_run(client):
    """Volumes that differ only by their value range have one digest: a worker must not reuse the first."""
    lo, hi = VOL.data_range
    other = vh.Volume(VOL.data, value_range=(lo, lo + 2.0 * (hi - lo)))
    assert other.digest == VOL.digest
    for volume in (VOL, other):
        h = distributed.dask_histogram(volume, TF, VIEWS, scheduler=client, views_per_task=4, device="cpu", **KW)
        assert_same(h, single(volume))


def test_dask_reads_a_rewritten_volume_file_again(client, tmp_path):
    path = tmp_path / "blob.npy"
    np.save(path, VOL.data)
    h = distributed.dask_histogram(str(path), TF, VIEWS, scheduler=client, device="cpu", **KW)
    assert_same(h, single())
    data = np.ascontiguousarray(VOL.data[::-1])  # same shape and size, other voxels
    np.save(path, data)
    st = os.stat(path)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    h = distributed.dask_histogram(str(path), TF, VIEWS, scheduler=client, device="cpu", **KW)
    assert_same(h, single(vh.Volume(data)))


def test_dask_refuses_a_worker_volume_that_is_not_the_clients(client, tmp_path):
    path = tmp_path / "blob.npy"
    np.save(path, VOL.data)
    other = vh.Volume(VOL.data, spacing=(1.0, 1.0, 2.0))
    with pytest.raises(ValueError, match="another volume than the client's"):
        distributed.dask_histogram(str(path), TF, VIEWS, scheduler=client, device="cpu", local_volume=other, **KW)


def test_dask_lists_the_workers_that_ran_tasks(client):
    h = distributed.dask_histogram(VOL, TF, VIEWS, scheduler=client, views_per_task=100, device="cpu", **KW)
    assert h.settings["tasks"] == 1 and len(h.settings["workers"]) == 1
    assert h.settings["workers"][0] in client.scheduler_info()["workers"]
    assert_same(h, single())


_CALLS: list = []
_RAN: list = []
_LOCK = threading.Lock()
_ORIGINAL_TASK = distributed._task


def _flaky_task(*args):
    """`distributed._task`, but the first call raises and the others are slow (module level: dask pickles it)."""
    with _LOCK:
        _CALLS.append(args[3])
        first = len(_CALLS) == 1
    if first:
        raise RuntimeError("worker exploded")
    time.sleep(0.25)
    _RAN.append(args[3])
    return _ORIGINAL_TASK(*args)


def test_a_failing_task_cancels_the_others_and_leaves_the_client_usable(client, monkeypatch):
    _CALLS.clear()
    _RAN.clear()
    original, flaky, ran = _ORIGINAL_TASK, _flaky_task, _RAN
    monkeypatch.setattr(distributed, "_task", flaky)
    with pytest.raises(RuntimeError, match="worker exploded"):
        distributed.dask_histogram(VOL, TF, VIEWS, scheduler=client, views_per_task=1, device="cpu", **KW)
    time.sleep(1.5)  # 8 more tasks of 0.25 s on 2 workers would all have run by now
    assert len(ran) <= 4, ran  # those running when it failed; without cancelling, all 8
    monkeypatch.setattr(distributed, "_task", original)
    h = distributed.dask_histogram(VOL, TF, VIEWS, scheduler=client, views_per_task=3, device="cpu", **KW)
    assert_same(h, single())
    with pytest.raises(ValueError, match="'bogus' is not available"):
        distributed.dask_histogram(VOL, TF, VIEWS, scheduler=client, device="bogus", **KW)


def _outcome(fn, timeout: float = 20.0):
    """``fn()``'s exception (None if it returned), failing the test if it has not finished within ``timeout``."""
    out: dict = {}

    def run():
        try:
            fn()
        except Exception as e:  # reported to the caller
            out["error"] = e

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout=timeout)
    assert not t.is_alive(), "dask_histogram waited forever"
    return out.get("error")


def test_workers_without_the_gpu_resource_are_refused_not_waited_for():
    pytest.importorskip("distributed")
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0") as c, Client(c) as cl:
        error = _outcome(lambda: distributed.dask_histogram(VOL, TF, VIEWS, scheduler=cl, device="cpu", **KW))
    assert isinstance(error, ValueError) and "GPU=1" in str(error)


def test_a_local_cluster_of_no_workers_is_refused():
    pytest.importorskip("distributed")
    error = _outcome(lambda: distributed.dask_histogram(VOL, TF, VIEWS, n_workers=0, device="cpu", **KW))
    assert isinstance(error, ValueError) and "n_workers" in str(error)


@pytest.mark.parametrize(
    "meta, message",
    [({"n_views": 3}, "n_views 3; shard 1/2 of 9 views holds 4"), ({"views_total": 10}, "views_total 10 is not")],
)
def test_shard_view_counts_must_match_the_view_set(tmp_path, meta, message):
    """The view counts are not in the job digest: a shard whose counts disagree would mislabel the merge."""
    a, b = (p for p, _ in shards.run_shards(VOL, TF, VIEWS, 2, tmp_path, device="cpu", **KW))
    with np.load(b) as f:
        arrays = {k: f[k] for k in f.files}
    m = json.loads(str(arrays.pop("meta"))) | meta
    np.savez(b, meta=np.array(json.dumps(m)), **arrays)
    with pytest.raises(shards.ShardError, match=f"not a valid shard .*{message}"):
        shards.merge_shards([a, b])


# --- int64 fixed point beyond 2^31 rays ----------------------------------------------------------------------------


def test_long_marches_read_their_totals_back_before_int64_fills(monkeypatch):
    """A march of more rays than one int64 fixed-point total holds reads its totals back on the way (here forced
    every two views): the same bits as one read-back, in deterministic and float mode."""
    import warpvh.independent as ind

    ref, ref_float = single(), omni_histogram(VOL, TF, VIEWS, device="cpu", **KW)
    monkeypatch.setattr(ind, "MAX_FIXED_RAYS", 2 * KW["rays"] ** 2)
    assert_same(single(), ref)
    drained = omni_histogram(VOL, TF, VIEWS, device="cpu", **KW)
    assert np.allclose(drained.vh, ref_float.vh, rtol=1e-12, atol=0)
    assert drained.exit_transmittance == ref_float.exit_transmittance  # the tally: fixed point in every mode


def test_fixed_point_sums_beyond_int64_stay_exact():
    """Sums of parts past int64 (4096 views of 1024^2 rays, say) had wrapped around silently; they are Python
    integers now, and the histogram is their exact value."""
    from warpvh.independent import Partial, fixed_sum, sum_partials

    big = np.array([(1 << 62) + 3, 5], dtype=np.int64)
    s = fixed_sum(big, big)
    assert s.tolist() == [(1 << 63) + 6, 10]
    assert fixed_sum(np.array([1, 2]), np.array([3, 4])).dtype == np.int64  # int64 while it fits
    part = Partial(vh=big, vh2d=None, tally=np.array([3, 1 << 62, 0], dtype=np.int64), n_views=1, fixed=True,
                   settings={}, width=1, height=1)  # fmt: skip
    total = sum_partials([part] * 4)
    vh, _ = total.histograms()
    assert vh.tolist() == [float(4 * ((1 << 62) + 3)) / 2**32, 20 / 2**32]
    assert total.tally.tolist() == [12, 1 << 64, 0]


def test_a_shard_of_more_rays_than_int64_holds_is_refused(monkeypatch):
    monkeypatch.setattr(shards, "MAX_FIXED_RAYS", 3 * KW["rays"] ** 2)
    with pytest.raises(ValueError, match="split the views into at least 3 shards"):
        shards.compute_shard(VOL, TF, VIEWS, 0, 1, device="cpu", **KW)
    shards.compute_shard(VOL, TF, VIEWS, 0, 3, device="cpu", **KW)
