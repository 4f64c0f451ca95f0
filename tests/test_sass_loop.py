"""benchmarks/sass_loop.py's choice of the sample loop in a disassembly (no GPU or CUDA tools needed)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import sass_loop

#: A grid-stride kernel's shape: the loop over rays (stores a ray's outputs), inside it the sample loop (a `continue`
#: branches back to its head too), inside that a TF's loop over its points; then the kernel's closing self-branch.
CODE = [
    (0x000, "S2R R0, SR_TID.X"),
    (0x010, "IMAD R1, R0, R0, RZ"),  # ray loop
    (0x020, "FMUL R3, R1, R1"),  # sample loop
    (0x030, "LDG.E R4, desc[UR4][R2.64]"),
    (0x040, "LDG.E R5, desc[UR4][R6.64]"),  # point loop
    (0x050, "@P1 BRA 0x40"),
    (0x060, "@P2 BRA 0x20"),
    (0x070, "FADD R3, R3, R4"),
    (0x080, "@!P0 BRA 0x20"),
    (0x090, "STG.E desc[UR4][R8.64], R3"),
    (0x0A0, "@!P3 BRA 0x10"),
    (0x0B0, "EXIT"),
    (0x0C0, "BRA 0xc0"),
]


def test_loops_are_the_targets_of_backward_branches_with_their_farthest_branch():
    assert sass_loop.loops(CODE) == [(0x10, 0xA0), (0x20, 0x80), (0x40, 0x50)]


def test_sample_loop_is_the_largest_loop_without_a_global_store():
    """Not the ray loop (it stores), not the point loop inside (the shortest backward branch, taken before: a piecewise
    TF's 16-instruction point loop had been reported as the sample loop)."""
    loop, inner = sass_loop.sample_loop(CODE)
    assert loop == [ins for addr, ins in CODE if 0x20 <= addr <= 0x80] and inner == 1
    flat = [(a, i) for a, i in CODE if a not in (0x10, 0x90, 0xA0)]  # no ray loop (a one-ray-a-thread launch)
    assert sass_loop.sample_loop(flat) == (loop, 1)
    assert sass_loop.sample_loop(CODE[:2]) == ([], 0)
