"""Static sm_90 SASS of the march kernel's sample loop, per `bench_variants.py` case, with no GPU.

The H100 march is limited by instructions per sample (benchmarks/RESULTS.md), so the size of the compiled sample
loop is a first check of a kernel change before it is timed on the GPU machine. Each case's kernel is compiled
ahead of time by Warp's NVRTC for sm_90 (the H100's and H200's architecture; the CUDA flags: float32 bins) and
disassembled. A loop is the range from a backward branch's target to the last branch back to it; the sample loop is
the largest loop that stores nothing to global memory (no STG): a ray's outputs (transmittance, state, pixel) are
stored once, after its samples, so the grid-stride loop over rays (2D VH, render) holds those stores, and the loops
inside the sample loop (the points of an analytic piecewise TF, the terms of a Gaussian mixture) are smaller than it.
The shortest backward branch, taken before, was the 16-instruction point loop of a piecewise TF. The loop's static
length counts every path once (the rare flushes and partial-segment logs included), so compare cases, not samples;
``inner`` counts the loops inside it.

Needs ``cuobjdump`` and ``nvdisasm`` on PATH (``pip install nvidia-cuda-cuobjdump nvidia-cuda-nvdisasm``: their
``nvidia/cu13/bin``).

    python benchmarks/sass_loop.py                       # every case at 256^3
    python benchmarks/sass_loop.py --cases vh1d2d,vh1d,noscatter --size 64
"""

from __future__ import annotations

import argparse
import collections
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_variants import CASES, marchers
from warpvh.kernels.march import march_kernel

SASS_LINE = re.compile(r"\s*/\*([0-9a-f]{4,})\*/\s+(.*?)\s*;")
BRANCH = re.compile(r"\bBRA\b.*?(0x[0-9a-f]+)")


def sass(kernel, workdir: Path) -> list[tuple[int, str]]:
    """(address, instruction) of ``kernel`` compiled for sm_90."""
    paths = wp.compile_aot_module(kernel.module, arch=90, module_dir=workdir, use_ptx=False)
    (cubin,) = [p for p in map(Path, paths) if p.suffix == ".cubin"]
    text = subprocess.run(["cuobjdump", "-sass", str(cubin)], capture_output=True, text=True, check=True).stdout
    return [(int(m.group(1), 16), m.group(2)) for m in map(SASS_LINE.match, text.splitlines()) if m]


def loops(code: list[tuple[int, str]]) -> list[tuple[int, int]]:
    """(first, last) address of each loop: a backward branch's target and the farthest branch back to it."""
    last: dict[int, int] = {}
    for addr, ins in code:
        m = BRANCH.search(ins)
        if m and int(m.group(1), 16) < addr:
            target = int(m.group(1), 16)
            last[target] = max(last.get(target, addr), addr)
    return sorted(last.items())


def sample_loop(code: list[tuple[int, str]]) -> tuple[list[str], int]:
    """The instructions of the largest loop without a global store (the sample loop, see the module docstring), and
    the number of loops inside it."""

    def body(span):
        return [ins for addr, ins in code if span[0] <= addr <= span[1]]

    spans = [s for s in loops(code) if not any(opcode(ins) == "STG" for ins in body(s))]
    if not spans:
        return [], 0
    lo, hi = max(spans, key=lambda s: len(body(s)))
    return body((lo, hi)), sum(lo <= a and b <= hi and (a, b) != (lo, hi) for a, b in loops(code))


def opcode(ins: str) -> str:
    return re.sub(r"^@!?U?P\w+\s+", "", ins).split()[0].split(".")[0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    ap.add_argument("--size", type=int, default=256, help="volume edge (only the *_dims cases' constants use it)")
    ap.add_argument("--opcodes", action="store_true", help="also print each case's loop opcode counts")
    args = ap.parse_args(argv)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    if unknown := sorted(set(cases) - set(CASES)):
        ap.error(f"unknown cases {unknown}: use {', '.join(CASES)}")
    if missing := [t for t in ("cuobjdump", "nvdisasm") if shutil.which(t) is None]:
        ap.error(f"{' and '.join(missing)} not on PATH: pip install nvidia-cuda-cuobjdump nvidia-cuda-nvdisasm")
    wp.config.quiet = True
    make = marchers(args.size, wp.get_device("cpu"))
    print(f"{'case':14s} {'kernel':>6s} {'loop':>5s} {'LDG':>4s} {'TEX':>4s} {'RED':>4s} {'MUFU':>4s} {'inner':>5s}")
    with tempfile.TemporaryDirectory() as tmp:
        for name in cases:
            flags = replace(make[name]().flags, hist_f64=False)  # the CUDA flags of the same scene
            code = sass(march_kernel(flags), Path(tmp) / name)
            loop, inner = sample_loop(code)
            ops = collections.Counter(map(opcode, loop))
            counts = f"{ops['LDG']:4d} {ops['TEX']:4d} {ops['RED'] + ops['REDG']:4d} {ops['MUFU']:4d} {inner:5d}"
            print(f"{name:14s} {len(code):6d} {len(loop):5d} {counts}")
            if args.opcodes:
                print("    " + ", ".join(f"{k} {v}" for k, v in ops.most_common()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
