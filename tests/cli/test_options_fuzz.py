"""Every option of every command fed nonsense: exit 1 or 2 with one ``Error:`` line, no traceback, no output left
behind, and nothing accepted that has no documented meaning.

The options are enumerated from click's own parameter objects, so a new option is fuzzed without a word here; the
battery's values that an option may take (``ACCEPTED``) are listed below, and any other value it takes fails the
test. Then the values that had been accepted as silent garbage, each with the number it had given.
"""

from __future__ import annotations

import json

import click
import numpy as np
import pytest
from cli_util import listing, one_line_error
from warpvh.cli.main import cli
from warpvh.data_gen import make

#: Nonsense for any option: zeros and signs, NaN and infinities (1e309 is inf to float()), extremes, empty, wrong
#: arity, text, a long string, unicode.
BATTERY = ("0", "-1", "-0", "nan", "inf", "-inf", "1e309", "1e300", "-1e300", "1e-300", "1e9", "", "1,2", "1,2,3,4,5",
           "abc", "0x5", "3/2", "é∞", "x" * 3000)  # fmt: skip
#: The battery's values each option may take, with their meaning (the rest must be refused).
_SMALL = {"0", "-1", "-0", "1e-300"}  # numbers any coordinate or angle may be
ACCEPTED = {
    "--azimuth": _SMALL, "--elevation": _SMALL, "--roll": _SMALL,  # degrees
    "--origin": _SMALL | {"1e9"},  # world units
    "--center": {"0", "-0", "1e-300"},  # the box's first corner (0, 0, 0) is inside it
    "--nan-as": _SMALL | {"1e9"},  # a float32 value (the volume has no NaN: nothing is replaced)
    "--distance": {"1e-300", "1e9"},  # perspective: the eye at the centre (a fly-through), or far away
    "--zoom": {"1e9", "1e300"},  # a tiny part of the volume, magnified (every ray the same)
    "--step": {"1e-300"},  # marched with the longest steps that MAX_STEPS allows, and a warning
    "--spacing": {"1e9"},
    "--size": {"1,2"}, "--rays": {"1,2"},  # 1x2
    "--value-range": {"1,2"}, "--tf-range": {"1,2"},
    "--tol": {"0", "-0", "1e-300"},  # 0: stop only where an iteration makes no progress
    "--seed": {"0", "-0", "1e9"}, "--max-iter": {"0", "-0"},  # 0 iterations: the initial TF and its energy
}  # fmt: skip
#: Options that only act with these companions (without them the command refuses the option itself).
COMPANIONS = {
    "--views": ["--omni", "sphere"], "--heights": ["--omni", "cylinder"], "--center": ["--radial", "spherical"],
    "--shard": ["--omni", "sphere", "--views", "4"], "--scheduler": ["--omni", "sphere", "--views", "2"],
    "--target-bins": ["--target", "uniform"], "--refine-steps": ["--refine", "a"],
}  # fmt: skip
#: render's --views and --image-format write a Cinema database.
RENDER_SWEEP = {"--views": [], "--image-format": ["--views", "2"]}
#: optimize's error where the camera (a --distance of 1e9, --rays 1x2) sees no important value: not the option's.
NOTHING_SEEN = "no ray meets any important value from these views"
#: Options fuzzed by their own tests (paths, and the TF spec: any text may name a file).
SKIP = {"--output", "--plot", "--plot-2d", "--log", "--tf"}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz-inputs")
    np.save(d / "v.npy", make("head_phantom", 8, dtype="float32"))
    make("head_phantom", 8, dtype="uint8").tofile(d / "v_8x8x8_uint8.raw")
    nan = make("slab", 8, dtype="float32")
    nan[2, 3, 4] = np.nan
    np.save(d / "nan.npy", nan)
    return d


def base(command: str, volume, out) -> list:
    """A cheap run of ``command`` that succeeds (8^3 volume, 4x4 rays, one iteration)."""
    return {
        "info": ["info", volume],
        "render": ["render", volume, "-t", "ramp", "--size", "4", "-o", out / "r.png"],
        "histogram": ["histogram", volume, "-t", "ramp", "--rays", "4", "--bins", "8", "--gradient-bins", "4",
                      "-o", out / "h.npz"],
        "gen": ["gen", "slab", "--size", "4", "-o", out / "g.npz"],
        "demo": ["demo", "--size", "16", "-o", out / "demo"],
        "merge": ["merge", volume, "-o", out / "m.npz"],
        "optimize": ["optimize", volume, "-t", "gaussians-4", "--rays", "4", "--max-iter", "1", "-o", out / "t.json"],
    }[command]  # fmt: skip


def fuzzed_options():
    for name, command in cli.commands.items():
        for p in command.params:
            if isinstance(p, click.Option) and not p.is_flag and p.opts[0] not in SKIP:
                yield pytest.param(name, p.opts[0], id=f"{name}{p.opts[0]}")


def invoke(run, args, out):
    """Run; return (exit code, the error line or None); check what a failure must be."""
    r = run(*args)
    if r.exit_code == 0:
        return 0, None
    line = one_line_error(r)  # one "Error:" line at the end of stderr, no traceback
    assert r.exit_code in (1, 2), r.output
    assert listing(out) == [], f"{args}: a failed run left {listing(out)}"
    return r.exit_code, line


@pytest.mark.parametrize("command, option", list(fuzzed_options()))
def test_every_option_refuses_nonsense(run, inputs, tmp_path, command, option):
    volume = inputs / ("v_8x8x8_uint8.raw" if option in ("--dims", "--endian", "--dtype") else "v.npy")
    accepted, wrong = set(), []
    for i, value in enumerate(BATTERY):
        out = tmp_path / str(i)
        out.mkdir()
        args = base(command, volume, out)
        if command == "render" and option in RENDER_SWEEP:
            args = [out / "r.cdb" if a == out / "r.png" else a for a in args] + RENDER_SWEEP[option]
        else:
            args += COMPANIONS.get(option, [])
        code, line = invoke(run, [*args, option, value], out)
        if code == 0:
            accepted.add(value)
        elif code == 2 and option not in line and NOTHING_SEEN not in line:
            wrong.append((value, line))  # a usage error names the option
    extra = accepted - ACCEPTED.get(option, set())
    assert not extra, f"{command} {option} accepts {sorted(extra)}"
    assert not wrong, wrong[:3]


# --- values that had been taken as silent garbage (8^3 head phantom under ramp, 8x8 rays, 1D only) ---------------


def vh_sum(run, inputs, tmp_path, *extra) -> tuple[int, float | None]:
    out = tmp_path / "h.npz"
    r = run("histogram", inputs / "v.npy", "-t", "ramp", "--rays", "8", "--no-2d", "-o", out, "--json", *extra)
    if r.exit_code:
        assert listing(tmp_path) == [] and one_line_error(r)
        return r.exit_code, None
    out.unlink()
    return 0, json.loads(r.stdout)["vh_sum"]


def test_a_step_longer_than_the_volume_is_refused(run, inputs, tmp_path):
    """--step 1e39 had given an empty histogram (vh_sum 0 where 16 rays hit: the step left float32) and --step 20
    one sample per ray (vh_sum 12.47 against 11.22); the diagonal of 8^3 is 12.1 voxels."""
    for step in ("1e39", "20", "12.2"):
        r = run("histogram", inputs / "v.npy", "-t", "ramp", "--rays", "8", "--step", step, "-o", tmp_path / "h.npz")
        assert r.exit_code == 2 and "'--step'" in one_line_error(r) and "diagonal (12.12 voxels)" in r.stderr
    assert vh_sum(run, inputs, tmp_path, "--step", "12")[0] == 0
    assert listing(tmp_path) == []


def test_an_orthographic_eye_inside_the_volume_is_refused(run, inputs, tmp_path):
    """Orthographic rays start on the image plane: --distance 1 had dropped what lies in front of it without a word
    (vh_sum 9.88 against 11.22). The box is 7 wide, so from the side it needs 3.5; a perspective eye inside is a
    fly-through."""
    code, default = vh_sum(run, inputs, tmp_path, "--orthographic")
    assert code == 0
    for distance in ("1", "3.49"):
        r = run("histogram", inputs / "v.npy", "-t", "ramp", "--rays", "8", "--orthographic", "--distance", distance,
                "-o", tmp_path / "h.npz")  # fmt: skip
        assert r.exit_code == 2 and "needs 3.5 or more" in one_line_error(r) and "'--distance'" in r.stderr
    assert vh_sum(run, inputs, tmp_path, "--orthographic", "--distance", "3.5") == (0, pytest.approx(default))
    assert vh_sum(run, inputs, tmp_path, "--orthographic", "--distance", "5", "--elevation", "30")[0] == 0
    assert vh_sum(run, inputs, tmp_path, "--distance", "1")[0] == 0  # perspective


@pytest.mark.parametrize("command", ["info", "render"])
@pytest.mark.parametrize("value", ["1e39", "-1e300", "nan"])
def test_nan_as_must_fit_float32(run, inputs, tmp_path, command, value):
    """--nan-as 1e39 over a float32 volume's NaN had become Inf voxels: a traceback from info ("cannot convert float
    NaN to integer"), an OverflowError from render; nan had been a file error (exit 1)."""
    extra = ["-t", "ramp", "--size", "4", "-o", tmp_path / "r.png"] if command == "render" else []
    r = run(command, inputs / "nan.npy", "--nan-as", value, *extra)
    assert r.exit_code == 2 and "'--nan-as': must be a finite number within float32" in one_line_error(r)
    assert listing(tmp_path) == []


def test_nan_as_beyond_float32_is_refused_by_the_library():
    import warpvh

    data = np.zeros((2, 2, 2), np.float32)
    data[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match=r"^nan_as must be finite and within float32"):
        warpvh.Volume(data, nan_as=1e39)
    assert warpvh.Volume(data, nan_as=3e38).data_range == (0.0, pytest.approx(3e38))


@pytest.mark.parametrize("option, value", [("--spacing", "1e40"), ("--spacing", "1e-40"), ("--origin", "1e40,0,0")])
def test_geometry_overrides_beyond_float32_are_usage_errors(run, inputs, tmp_path, option, value):
    """The reader's geometry check names the file (exit 1), but here the option is at fault: exit 2 naming it."""
    r = run("info", inputs / "v.npy", option, value)
    assert r.exit_code == 2 and one_line_error(r).startswith(f"Error: Invalid value for '{option}': v.npy: ")


def test_a_files_own_geometry_stays_a_file_error(run, tmp_path):
    np.savez(tmp_path / "far.npz", volume=np.zeros((2, 2, 2), np.float32), spacing=[1e40, 1, 1], origin=[0, 0, 0])
    r = run("info", tmp_path / "far.npz")
    assert r.exit_code == 1 and "far.npz: spacing" in one_line_error(r)
    r = run("info", tmp_path / "far.npz", "--origin", "1,2,3")  # not the option at fault
    assert r.exit_code == 1 and "far.npz: spacing" in one_line_error(r)


def test_spacings_too_anisotropic_for_the_kernels_name_the_spacing(run, inputs, tmp_path):
    """A spacing whose anisotropy leaves the kernels' float32 positions garbage is refused naming it: --spacing (exit
    2), or the file's own (exit 1) even with --origin given (its message had blamed the origin: exit 2 naming
    --origin); one that leaves them visibly off is warned about before anything else (the step cap's warning)."""
    r = run("info", inputs / "v.npy", "--spacing", "1e-6,1,1e6")
    assert r.exit_code == 2 and one_line_error(r).startswith("Error: Invalid value for '--spacing': v.npy: spacing ")
    np.savez(tmp_path / "needle.npz", volume=make("head_phantom", 8, dtype="float32"), spacing=[1e-6, 1, 1e6])
    r = run("info", tmp_path / "needle.npz", "--origin", "0,0,0")
    assert r.exit_code == 1 and "needle.npz: spacing (1e-06, 1.0, 1000000.0) puts" in one_line_error(r)
    r = run("render", inputs / "v.npy", "--spacing", "1e-5,1,1", "-t", "ramp", "--size", "4", "-o", tmp_path / "a.png")
    warned = [line for line in r.stderr.splitlines() if line.startswith("warpvh: ")]
    assert r.exit_code == 0 and len(warned) == 2, r.output
    assert "float32 positions are off by ~0.03 of a voxel" in warned[0] and "longer steps" in warned[1]


@pytest.fixture
def paraview(tmp_path):
    path = tmp_path / "pv.json"
    preset = {"Name": "one", "RGBPoints": [0, 1, 0, 0, 1, 0, 0, 1], "Points": [0, 0, 0.5, 0, 1, 1, 0.5, 0]}
    path.write_text(json.dumps([preset]))
    return path


@pytest.mark.parametrize("extra, hint", [(["--tf-name", "zzz"], "'--tf-name'"),
                                         (["--paraview-units", "data"], "'--paraview-units'"),
                                         (["--tf-name", "a", "--paraview-units", "data"],
                                          "'--tf-name' / '--paraview-units'")])  # fmt: skip
@pytest.mark.parametrize("tf", ["ramp", "file"])
def test_paraview_options_for_other_tfs_are_refused(run, inputs, tmp_path, tf, extra, hint):
    """--tf-name and --paraview-units pick and read ParaView presets: with a built-in preset or a warpvh-tf file they
    had been dropped without a word (the TF the user thought they had picked was not the one used)."""
    spec = tf
    if tf == "file":
        spec = tmp_path / "tf.json"
        spec.write_text(json.dumps({"format": "warpvh-tf", "opacity": {"type": "points", "points": [[0, 0], [1, 1]]}}))
    out = tmp_path / "out"
    out.mkdir()
    r = run("histogram", inputs / "v.npy", "-t", spec, "--rays", "4", "-o", out / "h.npz", *extra)
    assert r.exit_code == 2, r.output
    line = one_line_error(r)
    assert line.startswith(f"Error: Invalid value for {hint}: only for ") and listing(out) == []
    assert ("tf.json" in line) == (tf == "file")


def test_paraview_options_with_a_paraview_file_work(run, inputs, tmp_path, paraview):
    out = tmp_path / "h.npz"
    r = run("histogram", inputs / "v.npy", "-t", paraview, "--tf-name", "one", "--paraview-units", "normalized",
            "--rays", "4", "-o", out)  # fmt: skip
    assert r.exit_code == 0, r.output
    r = run("histogram", inputs / "v.npy", "-t", paraview, "--tf-name", "two", "--rays", "4", "-o", tmp_path / "x.npz")
    assert r.exit_code == 1 and "no preset named 'two'" in one_line_error(r)


def test_read_tf_refuses_paraview_arguments_for_a_warpvh_tf(tmp_path):
    from warpvh.tf_io import read_tf

    path = tmp_path / "tf.json"
    path.write_text(json.dumps({"format": "warpvh-tf", "opacity": {"type": "points", "points": [[0, 0], [1, 1]]}}))
    with pytest.raises(TypeError, match=r"^name: only for ParaView preset files, not for the warpvh-tf file tf.json"):
        read_tf(path, name="x")
    with pytest.raises(TypeError, match=r"^paraview_units: only for ParaView"):
        read_tf(path, paraview_units="data")


def test_a_raw_dtype_numpy_cannot_parse_names_dtype(inputs):
    """np.dtype("1/0") raises ValueError ("format number 1 of '1/0' is not recognized"), not TypeError: it had
    reached the user without the option's name."""
    from warpvh.io import read_volume

    with pytest.raises(ValueError, match=r"^unknown dtype '1/0'"):
        read_volume(inputs / "v_8x8x8_uint8.raw", dtype="1/0")


def test_an_image_beyond_this_machines_memory_is_refused(run, inputs, tmp_path, monkeypatch):
    """32768x32768, which the library takes, needs ~48 GiB: past the physical memory the system kills the process
    without a message. Here the machine is made 1 MiB."""
    from warpvh.io import _common

    monkeypatch.setattr(_common, "_memory_bytes", lambda: 1 << 20)
    for out in (tmp_path / "r.png", tmp_path / "r.cdb"):
        sweep = ["--views", "2"] if out.suffix == ".cdb" else []
        r = run("render", inputs / "v.npy", "-t", "ramp", "--size", "256", "-o", out, *sweep)
        assert r.exit_code == 2 and one_line_error(r) == (
            "Error: Invalid value for '--size': a 256x256 image needs about 0.00293 GiB of memory, more than this "
            "machine's 0.000977 GiB"
        )
    assert listing(tmp_path) == []
    assert run("render", inputs / "v.npy", "-t", "ramp", "--size", "128", "-o", tmp_path / "r.png").exit_code == 0


@pytest.mark.parametrize("box", ["a=0,1e309", "mu0=-1e400,1"])
def test_a_box_bound_must_be_finite(run, inputs, tmp_path, box):
    """1e309 is inf to float(): --box a=0,1e309 had been taken (the other list options' numbers are checked by the
    library)."""
    r = run("optimize", inputs / "v.npy", "-t", "gaussians-4", "--rays", "4", "--max-iter", "1", "--box", box,
            "-o", tmp_path / "t.json")  # fmt: skip
    assert r.exit_code == 2 and "'--box': expected NAME=LO,HI of finite numbers" in one_line_error(r)
    assert listing(tmp_path) == []
