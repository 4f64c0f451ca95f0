"""CLI fixtures: tiny volumes and TF files on tmp_path, and a runner that keeps stdout and stderr apart."""

from __future__ import annotations

import json

import numpy as np
import pytest
from cli_util import N
from click.testing import CliRunner
from warpvh.cli.main import cli


@pytest.fixture
def run():
    runner = CliRunner()

    def invoke(*args, **kw):
        return runner.invoke(cli, [str(a) for a in args], catch_exceptions=False, **kw)

    return invoke


@pytest.fixture(scope="session")
def data_dir(tmp_path_factory):
    """Input files shared by the tests (read-only by convention)."""
    from warpvh.data_gen import make

    d = tmp_path_factory.mktemp("cli-inputs")
    np.save(d / "head.npy", make("head_phantom", N, dtype="float32"))
    make("head_phantom", N, dtype="uint8").tofile(d / f"head_{N}x{N}x{N}_uint8.raw")
    make("head_phantom", N, dtype="uint8")[:-1].tofile(d / f"short_{N}x{N}x{N}_uint8.raw")  # truncated
    (d / "plain.raw").write_bytes(make("slab", N, dtype="uint8").tobytes())  # no layout in the name
    nan = make("slab", N, dtype="float32")
    nan[2, 3, 4] = np.nan
    np.save(d / "nan.npy", nan)
    (d / "garbage.npy").write_bytes(b"not a numpy file at all")
    (d / "volume.xyz").write_bytes(b"\0" * 64)
    (d / "empty.json").write_text("")
    (d / "broken.json").write_text('{"format": "warpvh-tf", "opacity": [')
    tf = {"format": "warpvh-tf", "version": 1, "name": "peaks",
          "opacity": {"type": "gaussians", "gaussians": [[0.6, 0.35, 0.05], [0.9, 0.56, 0.05]]},
          "color": {"points": [[0, 1, 0.5, 0.3], [1, 1, 1, 1]]}}  # fmt: skip
    (d / "tf.json").write_text(json.dumps(tf))
    (d / "far.json").write_text(json.dumps({**tf, "value_range": [500, 900]}))
    return d
