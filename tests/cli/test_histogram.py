"""warpvh histogram: npz/json/csv contents, plots, and bad inputs (nothing left behind)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from cli_util import RAYS, listing, one_line_error

from warpvh.histogram_io import read_histogram


def _args(data_dir, *extra):
    return ["histogram", data_dir / "head.npy", "-t", data_dir / "tf.json", "--rays", RAYS, "--bins", "32",
            "--gradient-bins", "8", *extra]  # fmt: skip


def test_npz_json_and_plots(run, data_dir, tmp_path):
    npz, js = tmp_path / "h.npz", tmp_path / "h.json"
    r = run(*_args(data_dir, "-o", npz, "--plot", tmp_path / "h.png", "--plot-2d", tmp_path / "h2.png", "--json"))
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    h = read_histogram(npz)
    assert h["vh"].shape == (32,) and h["vh2d"].shape == (32, 8) and h["value_edges"].shape == (33,)
    assert h["data_hist"].sum() == 16**3 and h["gradient_edges"].shape == (9,)
    m = h["meta"]
    assert m["bins"] == 32 and m["gradient_bins"] == 8 and m["mode"] == "post" and m["rays"] == [16, 16]
    assert m["step"] == 0.5 and m["tf_spec"].endswith("tf.json") and "camera" in m
    # per-ray bookkeeping: vh + exits + dropped == rays hit
    assert np.isclose(h["vh"].sum() + m["exit_transmittance"] + m["dropped_visibility"], m["rays_hit"], rtol=1e-4)
    np.testing.assert_allclose(h["vh2d"].sum(axis=1), h["vh"], rtol=1e-4, atol=1e-6)
    assert s["rays_hit"] == m["rays_hit"]
    r = run(*_args(data_dir, "-o", js))
    assert r.exit_code == 0, r.output
    hj = read_histogram(js)
    np.testing.assert_allclose(hj["vh"], h["vh"])
    assert hj["vh2d"].shape == (32, 8)
    assert listing(tmp_path) == ["h.json", "h.npz", "h.png", "h2.png"]


def test_sampling_and_tf_eval_options_reach_the_settings(run, data_dir, tmp_path):
    metas = {}
    for tf_eval in ("analytic", "table"):
        out = tmp_path / f"{tf_eval}.npz"
        r = run(*_args(data_dir, "-o", out, "--tf-eval", tf_eval, "--sampling", "array"))
        assert r.exit_code == 0, r.output
        metas[tf_eval] = read_histogram(out)
    for tf_eval, h in metas.items():
        assert h["meta"]["tf_eval"] == tf_eval and h["meta"]["sampling"] == "array"
    assert np.abs(metas["table"]["vh"] - metas["analytic"]["vh"]).sum() < 1e-2 * metas["analytic"]["vh"].sum()
    r = run(*_args(data_dir, "-o", tmp_path / "bad.npz", "--tf-eval", "exact"))
    assert r.exit_code == 2 and "--tf-eval" in r.output and not (tmp_path / "bad.npz").exists()


@pytest.mark.parametrize("name", ["shape-constants", "deterministic"])
def test_flags_reach_the_settings(run, data_dir, tmp_path, name):
    """--shape-constants and --deterministic reach the settings (said in meta); on the CPU the histograms are the
    same bit for bit (deterministic bins: within their 2^-32 fixed point)."""
    hs = {}
    for flag in (f"--{name}", f"--no-{name}"):
        r = run(*_args(data_dir, "-o", tmp_path / f"{flag}.npz", flag))
        assert r.exit_code == 0, r.output
        hs[flag] = read_histogram(tmp_path / f"{flag}.npz")
    on, off, key = hs[f"--{name}"], hs[f"--no-{name}"], name.replace("-", "_")
    assert on["meta"][key] is True and off["meta"][key] is False and on["vh"].sum() > 0
    tol = 1e-7 if name == "deterministic" else 0.0  # fixed point: 2^-32 per add, a few hundred adds a bin
    assert np.abs(on["vh"] - off["vh"]).max() <= tol and np.abs(on["vh2d"] - off["vh2d"]).max() <= tol


def test_table_form_reaches_the_settings(run, data_dir, tmp_path):
    for form in ("opacity", "step"):
        out = tmp_path / f"{form}.npz"
        r = run(*_args(data_dir, "-o", out, "--tf-eval", "table", "--table-form", form))
        assert r.exit_code == 0, r.output
        assert read_histogram(out)["meta"]["table_form"] == form
    modulated = json.loads((data_dir / "tf.json").read_text()) | {"gradient_modulation": {"k": 1.0}}
    (tmp_path / "mod.json").write_text(json.dumps(modulated))
    bad = tmp_path / "bad.npz"
    r = run("histogram", data_dir / "head.npy", "-t", tmp_path / "mod.json", "--rays", RAYS, "--table-form", "step",
            "-o", bad)  # fmt: skip
    assert r.exit_code == 2 and "--table-form" in r.output and "Traceback" not in r.output and not bad.exists()
    assert len([ln for ln in r.output.splitlines() if "Error" in ln]) == 1


def test_csv_is_1d(run, data_dir, tmp_path):
    out = tmp_path / "h.csv"
    r = run("histogram", data_dir / "head.npy", "-t", data_dir / "tf.json", "--rays", RAYS, "--bins", "16",
            "--mode", "nearest", "--view", "+z", "-o", out)  # fmt: skip
    assert r.exit_code == 0, r.output
    h = read_histogram(out)
    assert h["vh"].shape == (16,) and "vh2d" not in h and h["meta"]["mode"] == "nearest"
    assert h["meta"]["gradient_bins"] is None


def test_no_2d_npz(run, data_dir, tmp_path):
    out = tmp_path / "h.npz"
    r = run("histogram", data_dir / "head.npy", "-t", data_dir / "tf.json", "--rays", RAYS, "--bins", "16",
            "--no-2d", "--plot", tmp_path / "p.png", "--log", "-o", out)  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "vh2d" not in read_histogram(out)


@pytest.mark.parametrize(
    ("extra", "code", "words"),
    [
        (["--bins", "0"], 2, "bins"),
        (["--bins", "100000"], 2, "bins"),
        (["--gradient-bins", "0"], 2, "gradient_bins"),
        (["--rays", "0x0"], 2, "--rays"),
        (["--step", "0"], 2, "--step"),
        (["--mode", "average"], 2, "--mode"),
        (["--no-2d", "--plot-2d", "{tmp}/p.png"], 2, "--plot-2d"),
        (["--plot", "{tmp}/p.bmp"], 2, "--plot"),
        (["--plot", "{tmp}/nowhere/p.png"], 1, "does not exist"),
        (["--plot", "{tmp}/p.png", "--plot-2d", "{tmp}/p.png"], 2, "different files"),
        (["-t", "{data}/far.json"], 2, "outside the data range"),
        (["-t", "{data}/broken.json"], 1, "broken.json"),
    ],
)
def test_bad_histogram_inputs(run, data_dir, tmp_path, extra, code, words):
    extra = [e.replace("{tmp}", str(tmp_path)).replace("{data}", str(data_dir)) for e in extra]
    tf = [] if "-t" in extra else ["-t", data_dir / "tf.json"]
    r = run("histogram", data_dir / "head.npy", *tf, "--rays", "8x8", "-o", tmp_path / "h.npz", *extra)
    assert r.exit_code == code, r.output
    assert words in one_line_error(r)
    assert listing(tmp_path) == []


def test_csv_refuses_explicit_gradient_bins(run, data_dir, tmp_path):
    r = run(*_args(data_dir, "-o", tmp_path / "h.csv"))
    assert r.exit_code == 2 and "CSV" in one_line_error(r)
    assert listing(tmp_path) == []


def test_existing_plot_blocks_all_outputs(run, data_dir, tmp_path):
    (tmp_path / "p.png").write_bytes(b"keep")
    r = run(*_args(data_dir, "-o", tmp_path / "h.npz", "--plot", tmp_path / "p.png"))
    assert r.exit_code == 1 and "--overwrite" in one_line_error(r)
    assert listing(tmp_path) == ["p.png"] and (tmp_path / "p.png").read_bytes() == b"keep"


def test_failed_write_leaves_nothing(run, data_dir, tmp_path, monkeypatch):
    """A failure while writing the second output removes the first: outputs appear all together or not at all."""
    import warpvh.plot

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(warpvh.plot, "save_figure", boom)
    r = run(*_args(data_dir, "-o", tmp_path / "h.npz", "--plot", tmp_path / "p.png"))
    assert r.exit_code == 1 and "disk full" in one_line_error(r)
    assert listing(tmp_path) == []


@pytest.mark.parametrize(
    ("content", "words"),
    [
        ('[{"Name": "a", "RGBPoints": [0, 0, 0, 0, 1%s, 1, 1, 1]}]' % ("0" * 400), "RGBPoints: number"),
        ('{"format": "warpvh-tf", "opacity": {"type": "piecewise", "points": [[0, 0], [1e39, 1]]}}', "float32"),
        ('{"format": "warpvh-tf", "opacity": {"type": "piecewise", "points": [[0, false], [1, 1]]}}', "numbers only"),
    ],
    ids=["huge-int", "beyond-float32", "boolean"],
)
def test_bad_numbers_in_tf_file_are_file_problems(run, data_dir, tmp_path, content, words):
    tf = tmp_path / "bad.json"
    tf.write_text(content)
    r = run("histogram", data_dir / "head.npy", "-t", tf, "--rays", "8x8", "-o", tmp_path / "h.npz")
    assert r.exit_code == 1, r.output
    msg = one_line_error(r)
    assert str(tf) in msg and words in msg
    assert listing(tmp_path) == ["bad.json"]


@pytest.mark.parametrize("tf_range, words", [("0,1e400", "finite numbers"), ("0,1e39", "value_range override")])
def test_bad_tf_range_with_a_file_is_a_usage_error(run, data_dir, tmp_path, tf_range, words):
    r = run("histogram", data_dir / "head.npy", "-t", data_dir / "tf.json", "--tf-range", tf_range,
            "--rays", "8x8", "-o", tmp_path / "h.npz")  # fmt: skip
    assert r.exit_code == 2, r.output
    msg = one_line_error(r)
    assert "--tf-range" in msg and words in msg and "tf.json" not in msg
    assert listing(tmp_path) == []
