"""``warpvh optimize`` through CliRunner."""

from __future__ import annotations

import csv
import json

import pytest
from cli_util import listing, one_line_error

RAYS = "8x8"


@pytest.fixture
def head(data_dir):
    return data_dir / "head.npy"


def test_optimize_writes_tf_preset_and_log(run, head, data_dir, tmp_path):
    out = tmp_path / "opt.json"
    r = run(
        "optimize",
        head,
        "-t",
        data_dir / "tf.json",
        "-o",
        out,
        "--rays",
        RAYS,
        "--max-iter",
        4,
        "--importance",
        "0.3,0.7",
        "--visibility",
        "contribution",
        "--log",
        tmp_path / "conv.csv",
        "--json",
    )
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["energy_final"] <= summary["energy_initial"]
    tf = json.loads(out.read_text())
    assert tf["format"] == "warpvh-tf" and tf["opacity"]["type"] == "gaussians"
    assert isinstance(json.loads((tmp_path / "opt.paraview.json").read_text()), list)
    rows = list(csv.DictReader((tmp_path / "conv.csv").open()))
    assert rows[0]["iteration"] == "0" and len(rows) == summary["iterations"] + 1
    assert not [p for p in listing(tmp_path) if p.startswith(".")]  # no temporaries left


@pytest.mark.parametrize("views", [[], ["--omni", "sphere", "--views", 4]])
def test_optimize_plots(run, head, data_dir, tmp_path, views):
    pytest.importorskip("matplotlib")
    r = run(
        "optimize",
        head,
        "-t",
        data_dir / "tf.json",
        "-o",
        tmp_path / "o.json",
        "--rays",
        RAYS,
        "--max-iter",
        2,
        "--plot",
        tmp_path / "plots",
        *views,
    )
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == ["energy.png", "vh-after.png", "vh-before.png"]


@pytest.mark.parametrize(
    "args, words",
    [(["--weights", "1,-1,1"], "weights"), (["--weights", "1,1"], "three"), (["--weights", "0,0,0"], "not all 0"),
     (["--importance", "5,6"], "nothing to make visible"), (["--box", "a=0.6,0.5"], "infeasible"),
     (["--box", "a:1"], "NAME=LO,HI"), (["--freeze", "zz"], "unknown parameter")],
)  # fmt: skip
def test_bad_options_exit_2(run, head, data_dir, tmp_path, args, words):
    out = tmp_path / "o.json"
    r = run("optimize", head, "-t", data_dir / "tf.json", "-o", out, "--rays", RAYS, "--max-iter", 1, *args)
    assert r.exit_code == 2, r.output
    assert words in one_line_error(r)
    assert not out.exists()


def test_refuses_to_overwrite(run, head, data_dir, tmp_path):
    out = tmp_path / "o.json"
    out.write_text("{}")
    r = run("optimize", head, "-t", data_dir / "tf.json", "-o", out, "--rays", RAYS)
    assert r.exit_code == 1 and "--overwrite" in one_line_error(r)


def test_help_is_quick(run):
    r = run("optimize", "--help")
    assert r.exit_code == 0 and "--gradient-modulation" in r.stdout


@pytest.mark.parametrize("omni", [["--omni", "sphere", "--hemisphere"], ["--omni", "cylinder", "--heights", 2]])
def test_optimize_over_a_view_set(run, head, data_dir, tmp_path, omni):
    """--omni: E_V sums over the view set (4 views of 8x8 rays); the TF is written and the log names n_views."""
    out, log = tmp_path / "omni.json", tmp_path / "conv.json"
    views = 2 if "cylinder" in omni else 4  # cylinder: azimuths per height
    r = run("optimize", head, "-t", data_dir / "tf.json", "-o", out, "--rays", RAYS, "--max-iter", 2,
            "--importance", "0.3,0.7", "--visibility", "contribution", *omni, "--views", views, "--log", log,
            "--json")  # fmt: skip
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["n_views"] == 4 and summary["problem"]["views"] == 4
    assert json.loads(out.read_text())["opacity"]["type"] == "gaussians"
    problem = json.loads(log.read_text())["problem"]
    assert problem["views"] == 4 and problem["viewset"]["n_views"] == 4
    assert problem["viewset"]["kind"] == omni[1]


def test_optimize_text_names_the_views(run, head, data_dir, tmp_path):
    r = run("optimize", head, "-t", data_dir / "tf.json", "-o", tmp_path / "o.json", "--rays", RAYS,
            "--max-iter", 1, "--omni", "sphere", "--views", 4)  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "4 views" in r.stdout


@pytest.mark.parametrize(
    "args, words",
    [(["--views", "4"], "--views needs --omni"), (["--omni", "cylinder", "--hemisphere"], "--hemisphere needs"),
     (["--omni", "sphere", "--heights", "2"], "--heights needs"), (["--omni", "sphere", "--azimuth", "30"],
     "--azimuth places one camera"), (["--omni", "sphere", "--views", "0"], "positive"),
     (["--radial", "spherical"], "--radial")],
)  # fmt: skip
def test_bad_view_set_options_exit_2(run, head, data_dir, tmp_path, args, words):
    out = tmp_path / "o.json"
    r = run("optimize", head, "-t", data_dir / "tf.json", "-o", out, "--rays", RAYS, "--max-iter", 1, *args)
    assert r.exit_code == 2, r.output
    assert words in one_line_error(r)
    assert not out.exists()
