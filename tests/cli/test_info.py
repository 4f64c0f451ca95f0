"""warpvh info, and the volume inputs every command shares (bad files exit 1, bad options exit 2)."""

from __future__ import annotations

import json

import pytest
from cli_util import N, one_line_error


def test_info_text(run, data_dir):
    r = run("info", data_dir / "head.npy")
    assert r.exit_code == 0, r.output
    assert f"{N} x {N} x {N}" in r.stdout and "float32" in r.stdout and "histogram" in r.stdout


def test_info_text_resolves_a_range_far_from_zero(run, tmp_path):
    """Values 1e6 + [0, 1) had printed as "1e+06 .. 1e+06" on every histogram row; the float32 conversion warns."""
    import numpy as np

    np.save(tmp_path / "off.npy", 1e6 + np.linspace(0.0, 1.0, 64).reshape(4, 4, 4))
    r = run("info", tmp_path / "off.npy", "--bins", "4")
    assert r.exit_code == 0, r.output
    assert "value range  1000000 .. 1000001" in r.stdout and "1000000.25 .. 1000000.5" in r.stdout
    assert "keeps ~16 distinct values" in r.stderr


@pytest.mark.parametrize("value", [1e7, 2.0**63])
def test_info_of_a_constant_volume_far_from_zero(run, tmp_path, value):
    """A constant float32 1e7 (or uint64 2^63) had been numpy's "Too many bins for data range" traceback."""
    import numpy as np

    np.save(tmp_path / "c.npy", np.full((2, 2, 2), value, np.float32 if value < 1e8 else np.uint64))
    r = run("info", tmp_path / "c.npy", "--json")
    assert r.exit_code == 0, r.output
    assert sum(json.loads(r.stdout)["histogram"]["counts"]) == 8
    np.save(tmp_path / "half.npy", np.linspace(0.0, 0.5, 8, dtype=np.float32).reshape(2, 2, 2))
    r = run("info", tmp_path / "half.npy", "--json")  # a range narrower than 1 keeps its own edges
    assert r.exit_code == 0 and json.loads(r.stdout)["histogram"]["edges"][-1] == 0.5


def test_info_json(run, data_dir):
    r = run("info", data_dir / f"head_{N}x{N}x{N}_uint8.raw", "--json", "--bins", "4")
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s["volume"]["dims"] == [N, N, N] and s["volume"]["dtype"] == "uint8"
    assert s["voxels"] == N**3 and sum(s["histogram"]["counts"]) == N**3
    assert len(s["histogram"]["counts"]) == 4


def test_info_raw_with_explicit_layout(run, data_dir):
    r = run("info", data_dir / "plain.raw", "--dims", f"{N}x{N}x{N}", "--dtype", "uint8", "--spacing", "1,1,2",
            "--json")  # fmt: skip
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["volume"]["spacing"] == [1.0, 1.0, 2.0]


def test_nan_as_masks(run, data_dir):
    r = run("info", data_dir / "nan.npy", "--nan-as", "0", "--json")
    assert r.exit_code == 0, r.output


@pytest.mark.parametrize(
    ("name", "extra", "code", "words"),
    [
        ("missing.npy", [], 1, "no such file"),
        ("garbage.npy", [], 1, "garbage.npy"),
        (f"short_{N}x{N}x{N}_uint8.raw", [], 1, "bytes"),  # truncated
        (f"head_{N}x{N}x{N}_uint8.raw", ["--dims", "8x8x8"], 1, "bytes"),  # dims do not match the size
        ("plain.raw", [], 1, "--dims and --dtype"),  # raw without a layout
        (".", [], 1, "not a regular file"),  # a folder is a file problem (click had made it a usage error)
        ("volume.xyz", [], 1, "unknown volume format"),
        ("nan.npy", [], 1, "--nan-as"),  # NaN voxels are refused without --nan-as
        (f"head_{N}x{N}x{N}_uint8.raw", ["--dtype", "uint7"], 2, "--dtype"),  # unknown dtype
        ("head.npy", ["--dims", "4x4x4"], 2, "--dims"),  # raw-only option
        ("head.npy", ["--endian", "big"], 2, "--endian"),  # it had been blamed on --dims
        ("head.npy", ["--spacing", "0"], 2, "--spacing"),
        ("head.npy", ["--value-range", "1"], 2, "--value-range"),
        ("head.npy", ["--value-range", "0.5,0.5"], 2, "--value-range"),  # zero width
        ("head.npy", ["--value-range", "1,0"], 2, "--value-range"),
    ],
)
def test_bad_volume_inputs(run, data_dir, name, extra, code, words):
    r = run("info", data_dir / name, *extra)
    assert r.exit_code == code, r.output
    assert words in one_line_error(r)


def test_an_orientation_that_is_not_applied_is_warned_about(run, tmp_path):
    """A rotated grid is marched as if axis aligned: the CLI says so (it had been silent)."""
    import numpy as np

    nrrd = pytest.importorskip("nrrd")
    data = np.arange(24, dtype=np.float32).reshape(4, 3, 2)  # pynrrd writes [x, y, z]
    rotated = {"space": "right-anterior-superior", "space directions": np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 2]]),
               "space origin": np.zeros(3)}  # fmt: skip
    nrrd.write(str(tmp_path / "rot.nrrd"), data, rotated)
    r = run("info", tmp_path / "rot.nrrd")
    assert r.exit_code == 0 and "orientation" in r.stderr and "is not applied" in r.stderr
    nrrd.write(str(tmp_path / "plain.nrrd"), data, {**rotated, "space directions": np.diag([1.0, 1.0, 2.0])})
    r = run("info", tmp_path / "plain.nrrd")
    assert r.exit_code == 0 and "is not applied" not in r.stderr
