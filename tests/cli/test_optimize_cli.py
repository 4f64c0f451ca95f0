"""``warpvh optimize`` through CliRunner."""

from __future__ import annotations

import csv
import json

import pytest
from cli_util import listing, one_line_error
from warpvh.cli.optimize import PLOT_FILES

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
        "--satisfaction-bins",
        512,
        "--tf-eval",
        "analytic",
        "--json",
    )
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["energy_final"] <= summary["energy_initial"]
    assert summary["problem"]["satisfaction_bins"] == 512 and summary["problem"]["tf_eval"] == "analytic"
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
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == sorted(PLOT_FILES)


@pytest.mark.parametrize(
    "args, words",
    [(["--weights", "1,-1,1"], "weights"), (["--weights", "1,1"], "three"), (["--weights", "0,0,0"], "not all 0"),
     (["--importance", "5,6"], "nothing to make visible"), (["--box", "a=0.6,0.5"], "infeasible"),
     (["--box", "a:1"], "NAME=LO,HI"), (["--freeze", "zz"], "'--freeze': freeze: unknown parameter"),
     (["--satisfaction-bins", "1"], "satisfaction-bins"), (["-t", "ramp"], "pass --gaussians N"),
     (["--weights", "1e308,1,1"], "at most 1e+300"), (["--tol", "inf"], "Invalid value for '--tol'"),
     (["--importance", "0.2,0.5,-1"], "must be >= 0"), (["--importance", "0,1,1e39"], "importance weights must be"),
     (["--importance", "0,1,1e-50"], "importance weights must be"),
     (["--omni", "sphere", "--views", "2", "--zoom", "1e-40"], "Invalid value for '--zoom'")],
)  # fmt: skip
def test_bad_options_exit_2(run, head, data_dir, tmp_path, args, words):
    assert_refused(run, head, data_dir, tmp_path, args, words)


def test_nothing_seen_names_what_to_check(run, head, data_dir, tmp_path):
    """Rays that meet no important value (here: a far camera, 1x2 rays, no --importance given) had been blamed on
    --importance alone; the message says to check the importance, the camera and the rays."""
    out = tmp_path / "o.json"
    r = run("optimize", head, "-t", data_dir / "tf.json", "-o", out, "--max-iter", 1, "--distance", 1e9, "--rays",
            "1x2")  # fmt: skip
    line = one_line_error(r)
    assert r.exit_code == 2 and not out.exists()
    assert "Invalid value" not in line and "check --importance, the camera (--view," in line and "--rays" in line


def assert_refused(run, head, data_dir, tmp_path, args, words):
    """``optimize`` with ``args`` exits 2 with one error line holding ``words`` and writes no output."""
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


def test_choices_mirror_the_library():
    from warpvh.cli import optimize as command

    from warpvh import energy, optimize

    assert command.METHODS == optimize.METHODS and command.MODULATION == energy.MODULATION
    assert command.SCALINGS == optimize.SCALINGS
    assert command.VISIBILITY == tuple(v for v in energy.VISIBILITY if v != "target")
    assert command.SATISFACTION == energy.SATISFACTION


def test_help_is_quick(run):
    r = run("optimize", "--help")
    assert r.exit_code == 0 and "--gradient-modulation" in r.stdout
    assert "--target FILE|uniform" in r.stdout and "KL" in r.stdout and "--radial" in r.stdout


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
     (["--center", "0,0,0"], "--center needs --radial"), (["--radial", "cylindrical", "--omni", "sphere"],
     "--omni cannot be combined"), (["--radial", "spherical", "--view", "+x"], "--view places one camera"),
     (["--radial", "spherical", "--center", "99,0,0"], "inside the volume")],
)  # fmt: skip
def test_bad_view_set_options_exit_2(run, head, data_dir, tmp_path, args, words):
    out = tmp_path / "o.json"
    r = run("optimize", head, "-t", data_dir / "tf.json", "-o", out, "--rays", RAYS, "--max-iter", 1, *args)
    assert r.exit_code == 2, r.output
    assert words in one_line_error(r)
    assert not out.exists()


# --- --target (KL divergence of the VH from a target distribution) and --radial --------------------------------

WANTED = [0.0, 0.0, 1.0, 1.0, 2.0, 1.0, 0.0, 0.0]


def write_target(path, weights=WANTED):
    if path.suffix == ".npy":
        import numpy as np

        np.save(path, np.asarray(weights))
    elif path.suffix == ".json":
        path.write_text(json.dumps(weights))
    else:
        path.write_text("weight\n" + "\n".join(map(str, weights)) + "\n")
    return path


@pytest.mark.parametrize("target", ["t.csv", "t.json", "t.npy", "uniform"])
def test_optimize_towards_a_target(run, head, data_dir, tmp_path, target):
    spec = "uniform" if target == "uniform" else write_target(tmp_path / target)
    bins = ["--target-bins", 12] if target == "uniform" else []
    out, log = tmp_path / "kl.json", tmp_path / "conv.json"
    r = run("optimize", head, "-t", data_dir / "tf.json", "-o", out, "--rays", RAYS, "--max-iter", 3,
            "--target", spec, *bins, "--log", log, "--json")  # fmt: skip
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["energy_final"] <= summary["energy_initial"] and summary["target"] == str(spec)
    problem = json.loads(log.read_text())["problem"]
    assert problem["visibility"] == "target" and problem["target"]["bins"] == (12 if bins else len(WANTED))
    assert json.loads(out.read_text())["opacity"]["type"] == "gaussians"


@pytest.mark.parametrize(
    "args, words",
    [(["--target", "uniform", "--visibility", "contribution"], "drop --visibility"),
     (["--target", "uniform", "--importance", "0.3,0.7"], "drop --importance"),
     (["--target-bins", "8"], "--target-bins needs --target"), (["--target", "TARGET", "--target-bins", "9"],
     "t.csv: target has"), (["--target", "NEGATIVE"], ">= 0"), (["--target", "ZERO"], "all 0"),
     (["--target", "BROKEN"], "not valid JSON"), (["--target", "TABLE"], "one column or one row"),
     (["--target", "t.txt"], "unknown target format"), (["--target", "uniform", "--target-bins", "1"], "2<=x")],
)  # fmt: skip
def test_bad_targets_exit_2(run, head, data_dir, tmp_path, args, words):
    files = {"TARGET": write_target(tmp_path / "t.csv"), "NEGATIVE": write_target(tmp_path / "n.json", [1, -1]),
             "ZERO": write_target(tmp_path / "z.npy", [0.0, 0.0]), "BROKEN": tmp_path / "b.json",
             "TABLE": tmp_path / "table.csv"}  # fmt: skip
    files["BROKEN"].write_text("[1, 2")
    files["TABLE"].write_text("1,2\n3,4\n")
    assert_refused(run, head, data_dir, tmp_path, [str(files.get(a, a)) for a in args], words)


def test_missing_target_file_exits_1(run, head, data_dir, tmp_path):
    r = run("optimize", head, "-t", data_dir / "tf.json", "-o", tmp_path / "o.json", "--target", tmp_path / "no.csv")
    assert r.exit_code == 1 and "no.csv" in one_line_error(r)


@pytest.mark.parametrize("radial", [["--radial", "spherical"], ["--radial", "cylindrical", "--center", "0,0,0.1"]])
def test_optimize_over_radial_rays(run, head, data_dir, tmp_path, radial):
    pytest.importorskip("matplotlib")
    log = tmp_path / "conv.json"
    r = run("optimize", head, "-t", data_dir / "tf.json", "-o", tmp_path / "o.json", "--rays", RAYS, "--max-iter", 2,
            "--importance", "0.3,0.7", "--visibility", "contribution", *radial, "--log", log,
            "--plot", tmp_path / "plots")  # fmt: skip
    assert r.exit_code == 0, r.output
    assert f"{radial[1]} radial rays" in r.stdout
    assert json.loads(log.read_text())["problem"]["ray_kind"] == radial[1]
    assert (tmp_path / "plots" / "vh-after.png").exists()


def test_refused_run_leaves_no_plot_directory(run, head, tmp_path):
    """--plot DIR is made only when the plots are written: a run refused on its inputs leaves nothing behind."""
    plots = tmp_path / "plots"
    r = run("optimize", head, "-t", "ramp", "-o", tmp_path / "o.json", "--plot", plots)
    assert r.exit_code == 2, r.output
    assert not plots.exists()


@pytest.mark.parametrize("visibility", ["transmittance", "contribution"])
def test_transparent_optimum_warns(run, head, tmp_path, visibility):
    """Eq. 10 as it stands (the TF's own opacity as importance, equal weights) optimises to a transparent TF: the
    run succeeds, reports opacity_kept and warns with the remedies; the contribution form keeps the opacity."""
    r = run("optimize", head, "-t", "gaussians-4", "-o", tmp_path / "o.json", "--rays", RAYS, "--max-iter", 30,
            "--visibility", visibility, "--json")  # fmt: skip
    assert r.exit_code == 0, r.output
    kept = json.loads(r.stdout)["opacity_kept"]
    if visibility == "transmittance":
        assert kept < 0.05 and "keeps" in r.stderr and "--visibility contribution" in r.stderr
    else:
        assert kept > 0.5 and "keeps" not in r.stderr


def test_refine_along_one_parameter(run, head, tmp_path):
    out = tmp_path / "r.json"
    r = run("optimize", head, "-t", "gaussians-4", "-o", out, "--rays", RAYS, "--visibility", "contribution",
            "--refine", "a1", "--refine-steps", 4, "--json")  # fmt: skip
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s["method"] == "refine" and s["energy_final"] <= s["energy_initial"] and out.exists()
    r = run("optimize", head, "-t", "gaussians-4", "-o", out, "--rays", RAYS, "--refine", "a1=-1,sigma2=0.5",
            "--overwrite", "--json")  # fmt: skip
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["energy_final"] <= json.loads(r.stdout)["energy_initial"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--refine", "a1", "--method", "sd"], "drop --method"),
        (["--refine", "a1", "--max-iter", 3, "--tol", 0.1], "drop --max-iter, --tol"),
        (["--refine-steps", 3], "--refine-steps needs --refine"),
        (["--refine", "a99"], "Invalid value for '--refine': direction: unknown parameter 'a99'"),
        (["--refine", "k"], "'--refine': direction: parameter 'k' needs --gradient-modulation (global"),
        (["--refine", "a1=up"], "expected NAME or NAME=V"),
        (["--refine", "a1=1,a1=2"], "a1 is given twice"),
        (["--refine", "a1=0"], "non-zero component"),
    ],
)
def test_refine_usage_errors(run, head, tmp_path, args, message):
    r = run("optimize", head, "-t", "gaussians-4", "-o", tmp_path / "r.json", "--rays", RAYS, *args)
    assert r.exit_code != 0 and message in one_line_error(r)
    assert listing(tmp_path) == []


def test_2d_tf_keeps_its_table(run, head, data_dir, tmp_path):
    """A TF with a 2D table: its mixture is optimised under the table, the output keeps the table, and the
    ParaView preset's loss of it is one warning line."""
    import numpy as np

    tf = json.loads((data_dir / "tf.json").read_text())
    table = np.clip(0.2 + 0.8 * np.linspace(0, 1, 5)[None, :] * np.ones((9, 1)), 0, 1)
    tf["opacity_2d"] = table.tolist()
    src = tmp_path / "tf2d.json"
    src.write_text(json.dumps(tf))
    out = tmp_path / "o.json"
    r = run("optimize", head, "-t", src, "-o", out, "--rays", RAYS, "--max-iter", 2, "--importance", "0.3,0.7",
            "--visibility", "contribution", "--json")  # fmt: skip
    assert r.exit_code == 0, r.output
    assert json.loads(out.read_text())["opacity_2d"] == table.tolist()
    assert any(line.startswith("warpvh: ParaView presets cannot hold opacity_2d: ") for line in r.stderr.splitlines())
    assert json.loads(r.stdout)["energy_final"] <= json.loads(r.stdout)["energy_initial"]


def test_widgets_are_optimised(run, head, data_dir, tmp_path):
    """A TF of 2D widgets over a fixed 1D ramp: the widgets are the parameters (named in --freeze / --box), the
    output keeps the ramp and writes the new widgets; widget names are checked like the others."""
    ramp = {"type": "piecewise", "points": [[0, 0.4], [1, 0.9]]}
    widgets = [[0.6, 0.45, 0.2, 0.1, 0.15], [0.5, 0.7, 0.4, 0.08, 0.2]]
    src = tmp_path / "w.json"
    src.write_text(json.dumps({"format": "warpvh-tf", "opacity": ramp, "widgets_2d": widgets}))
    out = tmp_path / "o.json"
    r = run("optimize", head, "-t", src, "-o", out, "--rays", RAYS, "--max-iter", 3, "--importance", "0.3,0.7",
            "--visibility", "contribution", "--freeze", "wsg", "--box", "wa=0,0.8", "--json")  # fmt: skip
    assert r.exit_code == 0, r.output
    d = json.loads(out.read_text())
    assert d["opacity"] == ramp
    got = [row for row in d["widgets_2d"]]
    assert [row[4] for row in got] == [w[4] for w in widgets]  # frozen
    assert got != widgets
    s = json.loads(r.stdout)
    assert s["energy_final"] < s["energy_initial"] and s["problem"]["widgets_2d"] == 2
    assert any(line.startswith("warpvh: ParaView presets cannot hold widgets_2d: ") for line in r.stderr.splitlines())
    r = run("optimize", head, "-t", src, "-o", tmp_path / "p.json", "--rays", RAYS, "--freeze", "wq1")
    assert r.exit_code == 2 and "'--freeze': freeze: unknown parameter 'wq1'" in r.output
    r = run("optimize", head, "-t", src, "-o", tmp_path / "p.json", "--rays", RAYS, "--gradient-modulation",
            "per-gaussian")  # fmt: skip
    assert r.exit_code == 2 and "needs a Gaussian mixture" in r.output
