"""warpvh demo: every artefact, on a small phantom."""

from __future__ import annotations

import json

import pytest
from cli_util import listing, one_line_error
from warpvh.cli.demo import FILES


def test_demo_writes_everything(run, tmp_path):
    out = tmp_path / "demo"
    r = run("demo", "-o", out, "--size", "24", "--json")
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert sorted(listing(out)) == sorted(FILES.values())
    assert s["rays_hit"] > 0 and 0.0 < s["vh_sum"] <= s["rays_hit"]
    assert json.loads((out / "summary.json").read_text())["tissues"].keys() == s["tissues"].keys()
    # the files it wrote work with the other commands
    r = run("info", out / FILES["volume"], "--json")
    assert r.exit_code == 0 and json.loads(r.stdout)["volume"]["dims"] == [24, 24, 24]
    # a second run refuses to clobber, then replaces with --overwrite
    r = run("demo", "-o", out, "--size", "24")
    assert r.exit_code == 1 and "--overwrite" in one_line_error(r)
    assert run("-q", "demo", "-o", out, "--size", "24", "--overwrite").exit_code == 0


def test_demo_needs_existing_parent(run, tmp_path):
    r = run("demo", "-o", tmp_path / "a" / "b")
    assert r.exit_code == 1 and "does not exist" in one_line_error(r)
    assert listing(tmp_path) == []


def test_failed_write_leaves_no_directory(run, tmp_path, monkeypatch):
    """The output directory made for a run that then fails is removed again: a refused run leaves nothing."""
    import warpvh.plot

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(warpvh.plot, "save_figure", boom)
    r = run("demo", "-o", tmp_path / "demo", "--size", "16")
    assert r.exit_code == 1 and "disk full" in one_line_error(r)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.filterwarnings("always")  # not the suite's ignore of this one
def test_a_warning_is_logged_once(run, tmp_path):
    """The render and the histogram of one scene raise the same library warning (here the TF's narrowest feature,
    undersampled on a 24^3 phantom) from two call sites: the command logs it once, as one line."""
    r = run("demo", "-o", tmp_path / "demo", "--size", "24")
    assert r.exit_code == 0, r.output
    lines = [s for s in r.stderr.splitlines() if "narrower than the change of x over one step" in s]
    assert len(lines) == 1 and lines[0].startswith("warpvh: ")


@pytest.mark.filterwarnings("always")
def test_the_default_demo_resolves_its_tf(run, tmp_path):
    """The README's first command: its step resolves every feature of its TF on the default phantom (no warning)."""
    r = run("demo", "-o", tmp_path / "demo")
    assert r.exit_code == 0, r.output
    assert "narrower than the change of x" not in r.stderr
