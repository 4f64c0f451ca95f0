"""Failures outside the library's ValueError/TypeError (a device, Warp or cluster error) are one line; --scheduler
gives --device to the workers."""

from __future__ import annotations

import pytest
from cli_util import RAYS, one_line_error


def test_a_device_failure_is_one_line(run, data_dir, tmp_path, monkeypatch):
    import warpvh

    def boom(*args, **kw):
        raise RuntimeError("Warp CUDA error 700: an illegal memory access\nwas encountered")

    monkeypatch.setattr(warpvh, "visibility_histogram", boom)
    r = run("histogram", data_dir / "head.npy", "-t", "ramp", "-o", tmp_path / "h.npz", "--rays", RAYS)
    assert r.exit_code == 1
    message = "RuntimeError: Warp CUDA error 700: an illegal memory access was encountered (-vv shows the traceback)"
    assert one_line_error(r) == "Error: " + message
    assert not (tmp_path / "h.npz").exists()


@pytest.mark.parametrize("device", [None, "cpu"])
def test_scheduler_gives_device_to_the_workers(run, data_dir, tmp_path, monkeypatch, device):
    """--device with --scheduler names the workers' device (it had been dropped: each worker picked its own)."""
    import warpvh.distributed

    seen = {}

    def fake(volume, tf, views, *, device, **kw):
        seen["device"] = device
        raise RuntimeError("no scheduler here")

    monkeypatch.setattr(warpvh.distributed, "dask_histogram", fake)
    extra = [] if device is None else ["--device", device]
    r = run("histogram", data_dir / "head.npy", "-t", "ramp", "-o", tmp_path / "h.npz", "--rays", RAYS,
            "--omni", "sphere", "--views", "4", "--scheduler", "tcp://127.0.0.1:1", *extra)  # fmt: skip
    assert r.exit_code == 1, r.output
    assert seen == {"device": device}
    assert "no scheduler here" in one_line_error(r)


def test_api_device_of_the_wrong_type_names_device():
    import numpy as np

    import warpvh

    vol = warpvh.Volume(np.zeros((4, 4, 4), np.float32) + np.arange(4, dtype=np.float32))
    with pytest.raises(TypeError, match="device must be a name"):
        warpvh.visibility_histogram(vol, warpvh.tf_io.get_tf("ramp"), warpvh.Camera(), rays=4, device=["cpu"])
