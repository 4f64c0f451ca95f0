"""The group: help, version, option tables in step with the library."""

from __future__ import annotations

import pytest
from cli_util import one_line_error
from warpvh.cli import options


def test_help_lists_commands(run):
    r = run("--help")
    assert r.exit_code == 0
    for cmd in ("info", "render", "histogram", "gen", "demo"):
        assert cmd in r.stdout


@pytest.mark.parametrize("cmd", ["info", "render", "histogram", "gen", "demo"])
def test_command_help(run, cmd):
    r = run(cmd, "--help")
    assert r.exit_code == 0
    assert "Usage:" in r.stdout


def test_version(run):
    r = run("--version")
    assert r.exit_code == 0 and r.stdout.startswith("warpvh ")


def test_unknown_command_is_usage_error(run):
    assert run("frobnicate").exit_code == 2


@pytest.mark.parametrize(
    "args, message",
    [(["render"], "Missing argument 'VOLUME'."),
     (["render", "v.npy", "--step", "-1"], "Invalid value for '--step': must be a finite number > 0, got '-1'"),
     (["render", "--bogus"], "No such option '--bogus'."),
     (["frobnicate"], "No such command 'frobnicate'.")],
)  # fmt: skip
def test_usage_errors_are_one_line(run, args, message):
    """Click printed a usage line and a help hint before a usage error's message (four lines of stderr); the README
    promises one line: the message, then the hint on the same line."""
    r = run(*args)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith("Warp CUDA")]
    where = "cli" if args[0] == "frobnicate" else "cli render"
    assert r.exit_code == 2 and lines == [f"Error: {message} ('{where} -h' for help)"]


def test_no_command_shows_the_help(run):
    r = run()
    assert r.exit_code == 2 and "Commands:" in r.output and "Error" not in r.output


def test_choices_match_library():
    from warpvh.cli import gen, histogram, render

    from warpvh import data_gen, histogram_io, image_io, io, plot
    from warpvh.camera import AXIS_VIEWS
    from warpvh.engine import MODES, SAMPLING, TABLE_FORMS, TF_EVAL
    from warpvh.tf_io import PRESETS

    assert set(options.VIEWS) == set(AXIS_VIEWS)
    assert set(options.MODES) == set(MODES)
    assert options.SAMPLING == SAMPLING and options.TF_EVAL == TF_EVAL and options.TABLE_FORMS == TABLE_FORMS
    assert set(options.SCENES) == set(data_gen.SCENES)
    assert set(options.GEN_DTYPES) == set(data_gen.DTYPES)
    assert set(render.IMAGE_EXTENSIONS) == set(image_io.IMAGE_EXTENSIONS)
    assert set(histogram.HISTOGRAM_EXTENSIONS) == set(histogram_io.HISTOGRAM_EXTENSIONS)
    assert set(histogram.FIGURE_EXTENSIONS) == set(plot.FIGURE_EXTENSIONS)
    assert set(gen.VOLUME_EXTENSIONS) == set(io.WRITABLE_EXTENSIONS)
    for name in PRESETS:  # every preset is listed in the --tf help text
        assert name in _tf_help()


def _tf_help() -> str:
    import click

    @click.command()
    @options.tf_options
    def f(**kw):
        pass

    return " ".join(p.help or "" for p in f.params)


@pytest.mark.parametrize("cmd", ["render", "optimize", "demo", "histogram"])
def test_device_help_offers_cuda_all_only_where_it_is_taken(run, data_dir, tmp_path, cmd):
    """Every --device help had offered cuda:all "for --omni", which only histogram takes: optimize --omni refused it."""
    offered = "cuda:all" in run(cmd, "--help").stdout
    args = {"render": ["-t", "ramp", "-o", tmp_path / "a.png"], "demo": ["-o", tmp_path / "d"],
            "optimize": ["-t", "gaussians-4", "-o", tmp_path / "a.json", "--omni", "sphere"],
            "histogram": ["-t", "ramp", "-o", tmp_path / "a.npz", "--radial", "spherical"]}[cmd]  # fmt: skip
    volume = [] if cmd == "demo" else [data_dir / "head.npy"]
    refused = run(cmd, *volume, *args, "--device", "cuda:all")
    assert refused.exit_code == 2 and "cuda:all" in one_line_error(refused)
    assert offered == (cmd == "histogram")


@pytest.mark.parametrize(
    ("cb", "value", "expected"),
    [
        (options.cb_size, "512x256", (512, 256)),
        (options.cb_size, "64", (64, 64)),
        (options.cb_dims, "256x256x113", (256, 256, 113)),
        (options.cb_dims, "8", (8, 8, 8)),
        (options.cb_range, "0,4095", (0.0, 4095.0)),
        (options.cb_background, "white", (1.0, 1.0, 1.0, 1.0)),
        (options.cb_background, "0.1,0.2,0.3", (0.1, 0.2, 0.3)),
        (options.cb_device, "auto", None),
        (options.cb_device, "cuda:1", "cuda:1"),
    ],
)
def test_parsers(cb, value, expected):
    assert cb(None, None, value) == expected


@pytest.mark.parametrize(
    ("cb", "value"),
    [(options.cb_size, "0x4"), (options.cb_size, "-3"), (options.cb_size, "wide"), (options.cb_dims, "2x3"),
     (options.cb_range, "1"), (options.cb_background, "pink"), (options.cb_device, "gpu")],
)  # fmt: skip
def test_parsers_refuse(cb, value):
    import click

    with pytest.raises(click.BadParameter):
        cb(None, None, value)


def test_python_m_runs_the_group(tmp_path):
    """`python -m warpvh.cli.main` had imported the group and exited 0 with no output (no __main__ guard). Run outside
    the source tree: there `-m` finds its `warpvh/`, which holds no `cli` (the package maps it from `cli/`)."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "warpvh.cli.main", "--version"], capture_output=True, text=True,
                       timeout=120, cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0 and r.stdout.startswith("warpvh "), (r.stdout, r.stderr)
