"""Helpers of the CLI tests (imported by name: tests/cli is on sys.path)."""

from __future__ import annotations

import re

#: Small enough for a few kernel variants and a quick suite.
N = 16
RAYS = "16x16"


def listing(path) -> list[str]:
    """Every file under ``path`` (hidden temporaries included), relative, sorted."""
    return sorted(str(p.relative_to(path)) for p in path.rglob("*") if p.is_file())


def one_line_error(result) -> str:
    """The error message of a failed run: its one line (after any ``warpvh:`` warnings; no usage lines), less a usage
    error's closing help hint."""
    lines = [line for line in result.stderr.splitlines() if line.strip() and not line.startswith("Warp CUDA")]
    assert lines, result.output
    assert lines[-1].startswith("Error:") and all(ln.startswith("warpvh:") for ln in lines[:-1]), lines
    assert "Traceback" not in result.output
    return re.sub(r" \('[^']* -h' for help\)$", "", lines[-1])
