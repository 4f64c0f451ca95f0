"""Every option of every command fed nonsense: exit 1 or 2 with one ``Error:`` line, no traceback, no output left
behind, and nothing accepted that has no documented meaning.

The options are enumerated from click's own parameter objects, so a new option is fuzzed without a word here; the
battery's values that an option may take (``ACCEPTED``) are listed below, and any other value it takes fails the
test. Then the values that had been accepted as silent garbage, each with the number it had given.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from cli_util import listing, one_line_error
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


@pytest.mark.parametrize("box", ["a=0,1e309", "mu0=-1e400,1"])
def test_a_box_bound_must_be_finite(run, inputs, tmp_path, box):
    """1e309 is inf to float(): --box a=0,1e309 had been taken (the other list options' numbers are checked by the
    library)."""
    r = run("optimize", inputs / "v.npy", "-t", "gaussians-4", "--rays", "4", "--max-iter", "1", "--box", box,
            "-o", tmp_path / "t.json")  # fmt: skip
    assert r.exit_code == 2 and "'--box': expected NAME=LO,HI of finite numbers" in one_line_error(r)
    assert listing(tmp_path) == []
