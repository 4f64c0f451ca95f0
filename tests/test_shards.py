"""Shards: deterministic split, merge bit-identical to one run, refusal of mismatched sets, resume after a kill."""

from __future__ import annotations

import json

import numpy as np
import pytest
from support import scene_tf
from warpvh.data_gen import make

import warpvh as vh
from warpvh import shards, viewsets
from warpvh.independent import omni_histogram

VOL = vh.Volume(make("nested_hemispheres", 16))
TF = scene_tf("nested_hemispheres")
VIEWS = viewsets.sphere(10)
KW = dict(rays=10, bins=32, gradient_bins=8)


def single_run(device):
    return omni_histogram(VOL, TF, VIEWS, settings=vh.MarchSettings(deterministic=True), device=device, **KW)


def assert_same(a: vh.VisibilityHistogram, b: vh.VisibilityHistogram) -> None:
    for k in ("vh", "vh2d", "data_hist", "data_hist2d", "value_edges", "gradient_edges"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert (a.rays_hit, a.exit_transmittance, a.dropped_visibility) == (b.rays_hit, b.exit_transmittance,
                                                                        b.dropped_visibility)  # fmt: skip


def test_split_is_deterministic_and_complete():
    parts = [shards.shard_indices(10, i, 3) for i in range(3)]
    assert parts == [[0, 3, 6, 9], [1, 4, 7], [2, 5, 8]]
    assert shards.parse_shard("2/16") == (2, 16)
    for bad in ("16/16", "1", "a/b", "-1/4", "0/0"):
        with pytest.raises(ValueError, match="shard"):
            shards.parse_shard(bad)


@pytest.mark.parametrize("count", [1, 3, 12])
def test_shard_and_merge_equals_the_single_run_exactly(device, tmp_path, count):
    done = shards.run_shards(VOL, TF, VIEWS, count, tmp_path, device=device, **KW)
    assert all(computed for _, computed in done)
    merged, report = shards.merge_shards(reversed([p for p, _ in done]))
    assert report["missing"] == [] and report["merged"] == list(range(count))
    assert_same(merged, single_run(device))
    assert merged.settings["n_views"] == 10


def test_merged_shards_write_as_a_histogram(device, tmp_path):
    from warpvh.histogram_io import read_histogram, write_histogram

    done = shards.run_shards(VOL, TF, VIEWS, 2, tmp_path, device=device, **KW)
    merged, _ = shards.merge_shards([p for p, _ in done])
    out = write_histogram(merged, tmp_path / "ovh.npz")
    back = read_histogram(out)
    assert np.array_equal(back["vh"], merged.vh) and back["meta"]["shards"]["count"] == 2


def test_mismatched_duplicate_and_missing_shards_are_refused(device, tmp_path):
    for sub in "abcd":
        (tmp_path / sub).mkdir()
    a = shards.run_shards(VOL, TF, VIEWS, 3, tmp_path / "a", device=device, **KW)
    other_tf = scene_tf("nested_hemispheres", unit_distance=2.0)
    b = shards.run_shards(VOL, other_tf, VIEWS, 3, tmp_path / "b", indices=[1], device=device, **KW)
    with pytest.raises(shards.ShardError, match="different tf"):
        shards.merge_shards([a[0][0], b[0][0], a[2][0]])
    with pytest.raises(shards.ShardError, match="given twice"):
        shards.merge_shards([a[0][0], a[1][0], a[1][0], a[2][0]])
    with pytest.raises(shards.ShardError, match=r"1 of 3 shards missing: 1"):
        shards.merge_shards([a[0][0], a[2][0]])
    partial, report = shards.merge_shards([a[0][0], a[2][0]], allow_missing=True)
    assert report["missing"] == [1] and partial.settings["n_views"] == 7
    c = shards.run_shards(VOL, TF, viewsets.sphere(11), 3, tmp_path / "c", indices=[1], device=device, **KW)
    with pytest.raises(shards.ShardError, match="views"):
        shards.merge_shards([a[0][0], c[0][0], a[2][0]])
    d = shards.run_shards(VOL, TF, VIEWS, 3, tmp_path / "d", indices=[1], device=device, **{**KW, "bins": 16})
    with pytest.raises(shards.ShardError, match=r"different bins$"):  # not a broadcast error of 32 and 16 bins
        shards.merge_shards([a[0][0], d[0][0], a[2][0]])
    junk = tmp_path / "junk.npz"
    np.savez(junk, x=np.zeros(3))
    with pytest.raises(shards.ShardError, match="not a warpvh shard"):
        shards.merge_shards([junk])


def test_killed_and_resumed_run_gives_the_same_result(device, tmp_path):
    paths = [p for p, _ in shards.run_shards(VOL, TF, VIEWS, 4, tmp_path, device=device, **KW)]
    stamps = {p: p.stat().st_mtime_ns for p in paths}
    # the "kill": shard 1 never finished (only a half-written temporary is left), shard 3 is truncated
    paths[1].unlink()
    (tmp_path / f".{paths[1].name}.abc123.tmp.npz").write_bytes(b"PK\x03\x04 half a zip")
    paths[3].write_bytes(truncated := paths[3].read_bytes()[:100])
    # the rerun recomputes shard 1, then stops at shard 3: a file that is not a readable shard is not replaced
    # (it may be something else given a shard's name); removed, it is recomputed
    with pytest.raises(shards.ShardError, match=r"exists and is not a warpvh shard.*--overwrite"):
        shards.run_shards(VOL, TF, VIEWS, 4, tmp_path, device=device, **KW)
    assert paths[1].is_file() and paths[3].read_bytes() == truncated
    paths[3].unlink()
    done = shards.run_shards(VOL, TF, VIEWS, 4, tmp_path, device=device, **KW)
    assert [computed for _, computed in done] == [False, False, False, True]
    assert paths[0].stat().st_mtime_ns == stamps[paths[0]] and paths[2].stat().st_mtime_ns == stamps[paths[2]]
    merged, _ = shards.merge_shards(paths)
    assert_same(merged, single_run(device))


def test_a_shard_of_another_job_is_not_overwritten(device, tmp_path):
    ((path, _),) = shards.run_shards(VOL, TF, VIEWS, 2, tmp_path, indices=[0], device=device, **KW)
    before = path.read_bytes()
    with pytest.raises(shards.ShardError, match="another job"):
        shards.run_shard(VOL, TF, viewsets.sphere(12), 0, 2, path, device=device, **KW)
    assert path.read_bytes() == before
    meta = shards.read_shard(path).meta
    assert meta["volume"] == VOL.digest and meta["tf"] == TF.digest and meta["index"] == 0
    assert json.loads(json.dumps(meta)) == meta


def test_a_file_that_is_not_a_shard_is_not_replaced(device, tmp_path):
    from warpvh.histogram_io import write_histogram

    histogram = write_histogram(single_run(device), tmp_path / "precious.npz")
    notes = tmp_path / "notes.npz"
    notes.write_text("not an archive\n")
    for path in (histogram, notes):
        before = path.read_bytes()
        with pytest.raises(shards.ShardError, match=r"exists and is not a warpvh shard.*pass --overwrite"):
            shards.run_shard(VOL, TF, VIEWS, 0, 2, path, device=device, **KW)
        assert path.read_bytes() == before


def test_the_shard_count_is_capped():
    cap = viewsets.MAX_VIEWS  # as many shards as a view set may hold views (more than its views: empty shards)
    for bad in (f"0/{cap + 1}", "0/99999999999999999999"):
        with pytest.raises(ValueError, match=f"count <= {cap}"):
            shards.parse_shard(bad)
    with pytest.raises(ValueError, match="shard"):
        shards.compute_shard(VOL, TF, VIEWS, 0, 10**20, **KW)
    with pytest.raises(ValueError, match="shard"):
        shards.check_shard(True, 2)
    assert shards.MAX_SHARDS == cap and shards.parse_shard(f"{cap - 1}/{cap}") == (cap - 1, cap)


def _edit(path, meta=None, drop=(), **arrays):
    """Rewrite the shard file at ``path`` by hand: meta keys and arrays replaced, those named in ``drop`` removed."""
    with np.load(path) as f:
        old = {k: f[k] for k in f.files}
    m = json.loads(str(old.pop("meta"))) | (meta or {})
    m = {k: v for k, v in m.items() if k not in drop}
    new = {k: v for k, v in old.items() if k not in drop} | arrays
    np.savez(path, meta=np.array(json.dumps(m)), **new)


@pytest.mark.parametrize(
    "edit, message",
    [
        (dict(meta={"version": 99}), "format version 99"),
        (dict(drop=("bins",)), "meta key 'bins' missing"),
        (dict(meta={"index": "0"}), "meta key 'index' has the wrong type"),
        (dict(meta={"index": 7}), "shard index 7 out of range for 2 shards"),
        (dict(meta={"count": 10**20}), "count .* out of range"),
        (dict(meta={"bins": 16}), "job digest"),
        (dict(vh=np.zeros(10, np.int64)), r"'vh' has shape \(10,\), expected \(32,\)"),
        (dict(vh=np.zeros(32)), "'vh' has the wrong type float64"),
        (dict(drop=("vh2d",)), "'vh2d' missing"),
    ],
)
def test_hand_edited_shards_are_refused(device, tmp_path, edit, message):
    a, b = (p for p, _ in shards.run_shards(VOL, TF, VIEWS, 2, tmp_path, device=device, **KW))
    _edit(b, **edit)
    with pytest.raises(shards.ShardError, match=f"{b.name}: not a valid shard .*{message}"):
        shards.merge_shards([a, b])
    with pytest.raises(shards.ShardError, match="exists and is not a valid shard"):
        shards.run_shard(VOL, TF, VIEWS, 1, 2, b, device=device, **KW)
