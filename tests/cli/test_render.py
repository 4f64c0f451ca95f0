"""warpvh render: EXR/PNG outputs and every bad input (nothing left behind)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from cli_util import listing, one_line_error

from warpvh.image_io import read_image

SIZE = "16x12"


def test_render_png_and_exr(run, data_dir, tmp_path):
    png, exr = tmp_path / "a.png", tmp_path / "a.exr"
    common = [data_dir / "head.npy", "-t", data_dir / "tf.json", "--size", SIZE, "--azimuth", "30", "--json"]
    r = run("render", *common, "-o", png, "--background", "black")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["output"] == str(png)
    pixels, channels, _ = read_image(png)
    assert pixels.shape == (12, 16, 3) and pixels.dtype == np.uint8 and channels == ["R", "G", "B"]
    r = run("render", *common, "-o", exr)
    assert r.exit_code == 0, r.output
    pixels, channels, attrs = read_image(exr)
    assert channels == ["R", "G", "B", "A", "Z", "transmittance"] and pixels.dtype == np.float32
    # premultiplied: colour never exceeds alpha; alpha + transmittance == 1 over a transparent background
    assert np.all(pixels[..., :3] <= pixels[..., 3:4] + 1e-5)
    np.testing.assert_allclose(pixels[..., 3] + pixels[..., 5], 1.0, atol=1e-5)
    assert pixels[..., 3].max() > 0.1  # something was drawn
    s = attrs["warpvh:settings"]
    assert s["step"] == 0.5 and s["camera"]["azimuth"] == 30 and len(s["tf"]) == 64 and s["tf_spec"]
    assert "warpvh:version" in attrs and listing(tmp_path) == ["a.exr", "a.png"]


def test_a_transparent_png_holds_the_exr_colours(run, data_dir, tmp_path):
    """Straight alpha: OpenImageIO had divided the already un-premultiplied colours by alpha a second time (every
    semi-transparent pixel too bright). The PNG's stored pixels are the EXR's, un-premultiplied and in sRGB."""
    from warpvh.image_io import to_png_pixels

    common = [data_dir / "head.npy", "-t", data_dir / "tf.json", "--size", SIZE, "--no-jitter"]
    for out in (tmp_path / "t.png", tmp_path / "t.exr"):
        assert run("render", *common, "-o", out).exit_code == 0
    png, exr = read_image(tmp_path / "t.png")[0], read_image(tmp_path / "t.exr")[0]
    expected = to_png_pixels(exr[..., :4])
    partial = (expected[..., 3] > 10) & (expected[..., 3] < 245)
    assert png.shape == expected.shape and partial.sum() > 5
    assert np.abs(png.astype(int) - expected.astype(int)).max() <= 1


def test_render_exr_without_extra_channels(run, data_dir, tmp_path):
    out = tmp_path / "b.exr"
    r = run("render", data_dir / "head.npy", "-t", "gaussians-4", "--size", SIZE, "--no-depth", "--no-transmittance",
            "--no-shading", "-o", out)  # fmt: skip
    assert r.exit_code == 0, r.output
    assert read_image(out)[1] == ["R", "G", "B", "A"]


def test_refuses_to_overwrite(run, data_dir, tmp_path):
    out = tmp_path / "c.png"
    out.write_bytes(b"precious")
    args = ["render", data_dir / "head.npy", "-t", data_dir / "tf.json", "--size", SIZE, "-o", out]
    r = run(*args)
    assert r.exit_code == 1 and "--overwrite" in one_line_error(r)
    assert out.read_bytes() == b"precious"
    r = run(*args, "--overwrite")
    assert r.exit_code == 0, r.output
    assert out.read_bytes() != b"precious" and listing(tmp_path) == ["c.png"]


@pytest.mark.parametrize(
    ("extra", "code", "words"),
    [
        (["--size", "0x16"], 2, "--size"),
        (["--size", "-4"], 2, "--size"),
        (["--step", "0"], 2, "--step"),
        (["--step", "-0.5"], 2, "--step"),
        (["--fov", "0"], 2, "fov"),
        (["--distance", "1e300"], 2, "--distance"),  # beyond the kernels' float32
        (["--zoom", "1e-300"], 2, "--zoom"),
        (["--background", "2,0,0"], 2, "background"),
        (["--device", "gpu"], 2, "--device"),
        (["--device", "cuda:7"], 2, "--device"),
        (["--view", "+w"], 2, "--view"),
        (["-t", "no-such-preset"], 2, "unknown preset"),
        (["-t", "{data}/empty.json"], 1, "empty"),
        (["-t", "{data}/broken.json"], 1, "invalid JSON"),
        (["-t", "{data}/missing.json"], 1, "not found"),
        (["-t", "{data}/far.json"], 2, "outside the data range"),  # TF value range outside the data
        (["-t", "ct-bone"], 2, "--tf"),  # 12-bit CT preset on [0, 1] data: nothing to see
    ],
)
def test_bad_render_inputs(run, data_dir, tmp_path, extra, code, words):
    extra = [e.replace("{data}", str(data_dir)) for e in extra]
    tf = [] if "-t" in extra else ["-t", data_dir / "tf.json"]
    r = run("render", data_dir / "head.npy", *tf, "--size", "8x8", "-o", tmp_path / "x.png", *extra)
    assert r.exit_code == code, r.output
    assert words in one_line_error(r)
    assert listing(tmp_path) == []


@pytest.mark.parametrize(
    ("output", "code", "words"),
    [
        ("{tmp}/nowhere/x.png", 1, "does not exist"),
        ("{tmp}/afile/x.png", 1, "not a directory"),
        ("/proc/x.png", 1, "not writable"),
        ("{tmp}/x.tga", 2, "unknown output format"),
        ("{tmp}/adir", 1, "is a directory"),
    ],
)
def test_bad_render_outputs(run, data_dir, tmp_path, output, code, words):
    (tmp_path / "afile").write_text("")
    (tmp_path / "adir").mkdir()
    r = run("render", data_dir / "head.npy", "-t", data_dir / "tf.json", "--size", "8x8", "-o",
            output.replace("{tmp}", str(tmp_path)))  # fmt: skip
    assert r.exit_code == code, r.output
    assert words in one_line_error(r)
    assert listing(tmp_path) == ["afile"]


def test_missing_volume_leaves_nothing(run, tmp_path):
    r = run("render", tmp_path / "nope.nrrd", "-t", "ramp", "-o", tmp_path / "x.png")
    assert r.exit_code == 1 and "no such file" in one_line_error(r)
    assert listing(tmp_path) == []


def test_a_step_too_small_for_the_longest_rays_is_warned_about(run, data_dir, tmp_path):
    args = ("render", data_dir / "head.npy", "-t", data_dir / "tf.json", "--size", "4")
    r = run(*args, "-o", tmp_path / "fine.png", "--step", "1e-6")  # the diagonal needs ~2.7e7 samples
    assert r.exit_code == 0, r.output
    assert "longer steps" in r.stderr and "1048576" in r.stderr
    r = run(*args, "-o", tmp_path / "plain.png")
    assert r.exit_code == 0 and "longer steps" not in r.stderr


@pytest.mark.parametrize(
    "command",
    [
        ["render", "--size", "8"],
        ["histogram", "--rays", "4", "--bins", "8"],
        ["optimize", "--rays", "4", "--max-iter", "1"],
    ],
)
def test_value_range_with_a_tf_range_of_its_own_is_refused(run, data_dir, tmp_path, command):
    """--value-range with a TF that spans data values of its own (--tf-range, a file's value_range, the CT and 8-bit
    presets) had been ignored without a word: `-t ct-bone --value-range 5000,6000` rendered the CT head as without it.
    Without a TF range it still sets the classification."""
    out = tmp_path / ("t.json" if command[0] == "optimize" else "x.npz" if command[0] == "histogram" else "x.png")
    args = [command[0], data_dir / "head.npy", "-t", data_dir / "tf.json", *command[1:], "-o", out, "--json"]
    r = run(*args, "--tf-range", "0,1", "--value-range", "0,0.5")
    assert r.exit_code == 2 and "'--value-range': this TF spans data values [0, 1] of its own" in one_line_error(r)
    assert listing(tmp_path) == []
    r = run(*args, "--value-range", "0,0.5")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["volume"]["value_range"] == [0.0, 0.5]


def test_render_help_describes_its_own_views(run):
    """render's --views help was histogram's ("--omni sphere: N views; cylinder: N azimuths per height", "[default:
    64]"): render has no --omni, and without --views it renders one image."""
    text = " ".join(run("render", "--help").stdout.split())
    views = text.partition("Options:")[2].partition("--views N")[2].partition("--hemisphere")[0]
    assert "Cinema database" in views and "--omni" not in views and "default" not in views
