"""warpvh histogram --omni/--radial/--hybrid/--shard, warpvh merge and warpvh render --views (Cinema)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from cli_util import listing, one_line_error

from warpvh.histogram_io import read_histogram

RAYS = "8x8"


def _args(data_dir, *extra):
    return ["histogram", data_dir / "head.npy", "-t", data_dir / "tf.json", "--rays", RAYS, "--bins", "16",
            "--gradient-bins", "4", *extra]  # fmt: skip


@pytest.mark.parametrize(
    "extra, what",
    [
        (["--omni", "sphere", "--views", "5", "--orthographic"], "omni"),
        (["--omni", "cylinder", "--views", "3", "--heights", "2"], "omni"),
        (["--radial", "spherical", "--center", "7,8,9"], "radial"),
        (["--radial", "cylindrical"], "radial"),
        (["--hybrid", "8"], "hybrid"),
    ],
)
def test_independent_histograms(run, data_dir, tmp_path, extra, what):
    out = tmp_path / "h.npz"
    r = run(*_args(data_dir, *extra, "-o", out, "--json"))
    assert r.exit_code == 0, r.output
    h = read_histogram(out)
    assert h["meta"]["histogram"] == what and h["vh"].shape == (16,) and h["vh2d"].shape == (16, 4)
    assert h["vh"].sum() > 0
    if "--center" in extra:
        assert h["meta"]["center"] == [7.0, 8.0, 9.0]
    if "--views" in extra:
        assert h["meta"]["n_views"] == int(extra[extra.index("--views") + 1]) * (2 if "--heights" in extra else 1)


def test_shard_merge_equals_single_run(run, data_dir, tmp_path):
    parts = tmp_path / "parts"
    parts.mkdir()
    base = _args(data_dir, "--omni", "sphere", "--views", "7")
    for i in range(3):
        r = run(*base, "--shard", f"{i}/3", "-o", parts / f"p{i}.npz")
        assert r.exit_code == 0, r.output
    # a rerun keeps what is there (the job resumes)
    r = run(*base, "--shard", "1/3", "-o", parts / "p1.npz", "--json")
    assert r.exit_code == 0 and json.loads(r.stdout)["computed"] is False
    merged = tmp_path / "ovh.npz"
    r = run("merge", *sorted(parts.iterdir()), "-o", merged)
    assert r.exit_code == 0, r.output
    assert "merged 3 of 3 shards" in r.stdout
    # the single run, with the deterministic bins shards use: the python API (the CLI's plain run is float)
    from warpvh import independent, io, viewsets
    from warpvh.engine import MarchSettings
    from warpvh.tf_io import read_tf

    vol, tf = io.read_volume(data_dir / "head.npy"), read_tf(data_dir / "tf.json")
    single = independent.omni_histogram(
        vol,
        tf,
        viewsets.sphere(7, orthographic=False),
        rays=8,
        bins=16,
        gradient_bins=4,
        settings=MarchSettings(deterministic=True),
        device="cpu",
    )
    h = read_histogram(merged)
    assert np.array_equal(h["vh"], single.vh) and np.array_equal(h["vh2d"], single.vh2d)
    # missing and duplicated shards are refused with one line, exit 1, nothing written
    r = run("merge", parts / "p0.npz", parts / "p2.npz", "-o", tmp_path / "gap.npz")
    assert r.exit_code == 1 and "1 of 3 shards missing: 1" in one_line_error(r)
    r = run("merge", parts / "p0.npz", parts / "p0.npz", parts / "p1.npz", "-o", tmp_path / "dup.npz")
    assert r.exit_code == 1 and "twice" in one_line_error(r)
    r = run("merge", parts / "p0.npz", parts / "p2.npz", "-o", tmp_path / "gap.npz", "--allow-missing")
    assert r.exit_code == 0
    # a shard of another job is not replaced
    r = run(*_args(data_dir, "--omni", "sphere", "--views", "9"), "--shard", "0/3", "-o", parts / "p0.npz")
    assert r.exit_code == 1 and "another job" in one_line_error(r)
    assert listing(tmp_path) == ["gap.npz", "ovh.npz", "parts/p0.npz", "parts/p1.npz", "parts/p2.npz"]


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--views", "4"], "--views needs --omni"),
        (["--omni", "sphere", "--radial", "spherical"], "cannot be combined"),
        (["--omni", "cylinder", "--hemisphere"], "--hemisphere needs --omni sphere"),
        (["--hybrid", "8", "--center", "1,2,3"], "--center needs --radial"),
        (["--radial", "spherical", "--view", "+x"], "--view places one camera"),
        (["--shard", "0/2"], "--shard needs --omni"),
        (["--omni", "sphere", "--shard", "2/2"], "I/N"),
        (["--omni", "sphere", "--views", "0"], "positive"),
        (["--hybrid", "6"], "Invalid value for '--hybrid'"),
        (["--hybrid", "1000000"], "up to 4096"),
        (["--omni", "sphere", "--roll", "30"], "--roll does not apply to --omni"),
        (["--radial", "spherical", "--zoom", "2"], "--zoom does not apply to --radial"),
        (["--hybrid", "8", "--orthographic"], "--orthographic/--perspective does not apply to --hybrid"),
        (["--radial", "cylindrical", "--fov", "20"], "--fov does not apply"),
        # too many views of a cylinder: the fault of the options given (it had been --views always)
        (["--omni", "cylinder", "--views", "100", "--heights", "100000"], "for '--views' / '--heights': views x"),
        (["--omni", "cylinder", "--heights", "1048577"], "for '--heights': views x heights (64 x 1048577)"),
        (["--omni", "cylinder", "--views", "1048577"], "for '--views': views: a view set holds at most"),
        (["--omni", "sphere", "--views", "4", "--fov", "1e-36"], "Invalid value for '--fov'"),
        (["--omni", "sphere", "--scheduler", "garbage!!"], "Invalid value for '--scheduler'"),
        (["--tf-range", "0,1e-300"], "too narrow for float32"),
        (["--value-range", "-1e200,1e200"], "'--value-range': value_range [-1e+200, 1e+200] lies beyond float32"),
        (["--radial", "spherical", "--center", "1,2"], "x, y, z"),
        (["--radial", "spherical", "--device", "cuda:all"], "cuda:all"),
    ],
)
def test_bad_usage_exits_2_and_writes_nothing(run, data_dir, tmp_path, extra, message):
    r = run(*_args(data_dir, *extra, "-o", tmp_path / "h.npz"))
    assert r.exit_code == 2, r.output
    assert message in one_line_error(r)
    assert listing(tmp_path) == []


def test_shard_needs_npz_and_no_plots(run, data_dir, tmp_path):
    r = run(*_args(data_dir, "--omni", "sphere", "--shard", "0/2", "-o", tmp_path / "p.json"))
    assert r.exit_code == 2 and ".npz" in one_line_error(r)
    r = run(*_args(data_dir, "--omni", "sphere", "--shard", "0/2", "-o", tmp_path / "p.npz", "--plot",
                   tmp_path / "p.png"))  # fmt: skip
    assert r.exit_code == 2 and "partial result" in one_line_error(r)
    r = run("merge", tmp_path / "nothere.npz", "-o", tmp_path / "m.npz")
    assert r.exit_code in (1, 2)
    (tmp_path / "junk.npz").write_bytes(b"junk")
    r = run("merge", tmp_path / "junk.npz", "-o", tmp_path / "m.npz")
    assert r.exit_code == 1 and "not a warpvh shard" in one_line_error(r)
    assert listing(tmp_path) == ["junk.npz"]


def test_render_views_writes_a_cinema_database(run, data_dir, tmp_path):
    db = tmp_path / "head.cdb"
    r = run("render", data_dir / "head.npy", "-t", data_dir / "tf.json", "--size", "8x6", "--views", "5",
            "--hemisphere", "-o", db)  # fmt: skip
    assert r.exit_code == 0, r.output
    rows = list(csv.DictReader((db / "data.csv").read_text().splitlines()))
    assert list(rows[0]) == ["phi", "theta", "FILE"] and len(rows) == 5
    assert all((db / row["FILE"]).is_file() for row in rows)
    assert all(float(row["theta"]) >= 0 for row in rows)
    assert listing(tmp_path) == ["head.cdb/data.csv"] + [f"head.cdb/image/{i:06d}.png" for i in range(5)]
    r = run("render", data_dir / "head.npy", "-t", data_dir / "tf.json", "--views", "2", "-o", db)
    assert r.exit_code == 1 and "already exists" in one_line_error(r)
    r = run("render", data_dir / "head.npy", "-t", data_dir / "tf.json", "--views", "2", "--azimuth", "3", "-o",
            tmp_path / "x.cdb")  # fmt: skip
    assert r.exit_code == 2 and "--azimuth" in one_line_error(r)
    assert not (tmp_path / "x.cdb").exists()
    r = run("render", data_dir / "head.npy", "-t", data_dir / "tf.json", "--views", "2", "-o", tmp_path / "x.png")
    assert r.exit_code == 2 and ".cdb" in one_line_error(r)
    r = run("render", data_dir / "head.npy", "-t", data_dir / "tf.json", "--image-format", "exr", "-o",
            tmp_path / "x.png")  # fmt: skip
    assert r.exit_code == 2 and "--image-format needs --views" in one_line_error(r)
    assert not (tmp_path / "x.png").exists()


def test_choices_mirror_the_library():
    from warpvh.cli import options

    from warpvh import independent, viewsets

    assert options.OMNI_KINDS == viewsets.KINDS and options.RADIAL_KINDS == independent.RADIAL_KINDS


def test_scheduler_runs_on_a_dask_cluster(run, data_dir, tmp_path):
    pytest.importorskip("distributed")
    from warpvh.distributed import local_cluster

    out = tmp_path / "ovh.npz"
    with local_cluster(2, processes=False) as cluster:
        r = run(*_args(data_dir, "--omni", "sphere", "--views", "6", "--scheduler", cluster.scheduler_address,
                       "-o", out))  # fmt: skip
    assert r.exit_code == 0, r.output
    h = read_histogram(out)
    assert h["meta"]["backend"] == "dask" and h["meta"]["n_views"] == 6 and h["vh"].sum() > 0


def test_shard_output_that_is_not_a_shard_is_kept(run, data_dir, tmp_path):
    precious, notes = tmp_path / "precious.npz", tmp_path / "notes.npz"
    assert run(*_args(data_dir, "-o", precious)).exit_code == 0
    notes.write_text("my notes\n")
    shard = [*_args(data_dir, "--omni", "sphere", "--views", "4"), "--shard", "0/2", "-o"]
    for path in (precious, notes):
        before = path.read_bytes()
        r = run(*shard, path)
        assert r.exit_code == 1 and "exists and is not a warpvh shard" in one_line_error(r)
        assert "pass --overwrite to replace it" in one_line_error(r) and path.read_bytes() == before
    r = run(*shard, precious, "--overwrite")
    assert r.exit_code == 0, r.output
    r = run(*shard, precious, "--json")  # a shard of the same job: kept
    assert r.exit_code == 0 and json.loads(r.stdout)["computed"] is False


def test_shard_count_is_capped(run, data_dir, tmp_path):
    for spec in ("0/99999999999999999999", "0/1048577"):
        r = run(*_args(data_dir, "--omni", "sphere", "--views", "4"), "--shard", spec, "-o", tmp_path / "p.npz")
        assert r.exit_code == 2 and "--shard" in one_line_error(r) and "1048576" in one_line_error(r)
    assert listing(tmp_path) == []


def test_merge_refuses_an_output_among_its_inputs(run, data_dir, tmp_path):
    base = _args(data_dir, "--omni", "sphere", "--views", "4")
    parts = [tmp_path / f"p.{i}.npz" for i in range(2)]
    for i, p in enumerate(parts):
        assert run(*base, "--shard", f"{i}/2", "-o", p).exit_code == 0
    before = [p.read_bytes() for p in parts]
    (tmp_path / "link.npz").symlink_to(parts[1])
    (tmp_path / "sub").mkdir()
    for out in (parts[0], tmp_path / "sub" / ".." / "p.1.npz", tmp_path / "link.npz"):
        r = run("merge", *parts, "-o", out, "--overwrite")
        assert r.exit_code == 2 and "'-o'" in one_line_error(r) and "one of the shards" in one_line_error(r)
    assert [p.read_bytes() for p in parts] == before


def test_merge_refuses_a_hand_edited_shard(run, data_dir, tmp_path):
    base = _args(data_dir, "--omni", "sphere", "--views", "4")
    parts = [tmp_path / f"p.{i}.npz" for i in range(2)]
    for i, p in enumerate(parts):
        assert run(*base, "--shard", f"{i}/2", "-o", p).exit_code == 0
    with np.load(parts[1]) as f:
        arrays = {k: f[k] for k in f.files}
    np.savez(parts[1], **(arrays | {"vh": arrays["vh"][:5]}))  # short vh
    r = run("merge", *parts, "-o", tmp_path / "m.npz")
    assert r.exit_code == 1 and "p.1.npz: not a valid shard" in one_line_error(r) and "'vh'" in one_line_error(r)
    assert not (tmp_path / "m.npz").exists()
