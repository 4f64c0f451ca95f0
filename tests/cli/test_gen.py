"""warpvh gen: scenes to volume files, read back by warpvh info."""

from __future__ import annotations

import json

import pytest
from cli_util import listing, one_line_error


@pytest.mark.parametrize("name", ["v.nrrd", "v.npz", "v.npy", "vortex_12x10x8_uint8.raw"])
def test_gen_round_trip(run, tmp_path, name):
    out = tmp_path / name
    r = run("gen", "vortex", "--size", "12x10x8", "--dtype", "uint8", "--seed", "3", "-o", out, "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["volume"]["dims"] == [12, 10, 8]
    r = run("info", out, "--json")
    assert r.exit_code == 0, r.output
    v = json.loads(r.stdout)["volume"]
    assert v["dims"] == [12, 10, 8] and v["dtype"] == "uint8"


def test_gen_spacing_survives(run, tmp_path):
    out = tmp_path / "s.nrrd"
    assert run("gen", "slab", "--size", "8", "--spacing", "1,2,3", "-o", out).exit_code == 0
    assert json.loads(run("info", out, "--json").stdout)["volume"]["spacing"] == [1.0, 2.0, 3.0]


@pytest.mark.parametrize(
    ("args", "code", "words"),
    [
        (["nope", "-o", "{tmp}/a.nrrd"], 2, "SCENE"),
        (["slab", "--dtype", "float64", "-o", "{tmp}/a.nrrd"], 2, "--dtype"),
        (["slab", "--size", "1", "-o", "{tmp}/a.nrrd"], 2, "size"),
        (["slab", "--seed", "-1", "-o", "{tmp}/a.nrrd"], 2, "seed"),
        (["slab", "-o", "{tmp}/a.vti"], 2, "unknown output format"),
        (["slab", "--size", "8", "-o", "{tmp}/slab.raw"], 2, "slab_8x8x8_float32.raw"),
        (["slab", "-o", "{tmp}/missing/a.nrrd"], 1, "does not exist"),
    ],
)
def test_bad_gen_inputs(run, tmp_path, args, code, words):
    r = run("gen", *[a.replace("{tmp}", str(tmp_path)) for a in args])
    assert r.exit_code == code, r.output
    assert words in one_line_error(r)
    assert listing(tmp_path) == []


def test_gen_refuses_to_overwrite(run, tmp_path):
    out = tmp_path / "a.npy"
    assert run("gen", "slab", "--size", "8", "-o", out).exit_code == 0
    r = run("gen", "slab", "--size", "8", "-o", out)
    assert r.exit_code == 1 and "--overwrite" in one_line_error(r)
    assert run("gen", "slab", "--size", "8", "-o", out, "--overwrite").exit_code == 0
