"""March kernel variants on the engine benchmark's main scene: kernel time and registers, for same-run A/Bs.

Run from the repository root, once per tree to compare, in one session on one card (install each tree into its
own target and put it first on PYTHONPATH):

    python benchmarks/bench_variants.py --device cuda:0 --tag base
    python benchmarks/bench_variants.py --device cuda:0 --tag work --cases vh1d2d,render

Cases (`bench_engine.py`'s scene: nested shells 256^3, dense TF, 512^2 orthographic rays, step 0.5, no early
termination, no skipping; the render as there: 1024^2 shaded, azimuth 30, elevation 20, skipping on):
vh1d2d (256 x 64 bins), vh1d, noscatter (the floor), render, render_noskip, the first three with the volume's
shape compiled in (``*_dims``, `MarchSettings.shape_constants`), vh1d_piecewise (an analytic piecewise-linear
opacity of 14 points, tents at the dense TF's peaks: a loop over the points in the sample loop) and the 1D and 2D VH
through textures (vh1d_texture, vh1d2d_texture). Prints one line a case (the march kernel's median GPU ms and, on
CUDA, its registers per thread) and writes them to ``--out`` as JSON.
"""

from __future__ import annotations

import argparse
import ctypes
import sys
from dataclasses import replace
from pathlib import Path

import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C
import bench_engine as B
from warpvh.data_gen import suggested_tf

import warpvh
from warpvh._resources import resolve_device
from warpvh.engine import Marcher, MarchSettings

CASES = ("vh1d2d", "vh1d", "noscatter", "render", "render_noskip", "vh1d2d_dims", "vh1d_dims", "noscatter_dims",
         "vh1d_piecewise", "vh1d_texture", "vh1d2d_texture")  # fmt: skip
#: The piecewise case's opacity: a floor of 0.003 and tents of 0.01 (half-width 0.06) at the dense TF's peaks.
TENTS = ((0.0, 0.003), *((x + dx, 0.003 + 0.01 * (dx == 0)) for x in (0.25, 0.45, 0.65, 0.85)
                         for dx in (-0.06, 0.0, 0.06)), (1.0, 0.003))  # fmt: skip
CU_FUNC_ATTRIBUTE_NUM_REGS = 4


def registers(kernel, device) -> int | None:
    """Registers per thread of ``kernel``'s forward function on a CUDA ``device`` (None on the CPU)."""
    if not device.is_cuda:
        return None
    hooks = kernel.module.get_kernel_hooks(kernel, device)
    n = ctypes.c_int()
    ctypes.CDLL("libcuda.so.1").cuFuncGetAttribute(ctypes.byref(n), CU_FUNC_ATTRIBUTE_NUM_REGS,
                                                   ctypes.c_void_p(hooks.forward))  # fmt: skip
    return n.value


def marchers(n: int, device) -> dict:
    """Case name -> a set-up `Marcher` (n: volume edge; rays 2n, render 4n, as the benchmark's 256 / 512 / 1024)."""
    vol, tf = B.dense_scene(n)
    view = B.ortho_z(vol, 2 * n)
    dense = MarchSettings(step=B.STEP, early_termination=0.0, sampling="array", skip_empty=False)
    dims = replace(dense, shape_constants=True)
    texture = replace(dense, sampling="texture")
    ptf = warpvh.piecewise(TENTS, value_range=(0.0, 1.0), name="tents")
    rview = warpvh.Camera(azimuth=30.0, elevation=20.0).place(vol, 4 * n, 4 * n)
    peaks = [(a, v, s) for v, a, s in suggested_tf("nested_shells")]
    rtf = warpvh.gaussians(peaks, value_range=(0.0, 1.0), color=B.SHELL_COLORS, name="shells")
    shaded = dict(render=True, shading=True)
    spec = {
        "vh1d2d": (tf, view, 2 * n, dense, dict(bins=B.BINS, gradient_bins=B.GBINS)),
        "vh1d": (tf, view, 2 * n, dense, dict(bins=B.BINS)),
        "noscatter": (tf, view, 2 * n, dense, {}),
        "vh1d2d_dims": (tf, view, 2 * n, dims, dict(bins=B.BINS, gradient_bins=B.GBINS)),
        "vh1d_dims": (tf, view, 2 * n, dims, dict(bins=B.BINS)),
        "noscatter_dims": (tf, view, 2 * n, dims, {}),
        "vh1d_piecewise": (ptf, view, 2 * n, replace(dense, tf_eval="analytic"), dict(bins=B.BINS)),
        "vh1d_texture": (tf, view, 2 * n, texture, dict(bins=B.BINS)),
        "vh1d2d_texture": (tf, view, 2 * n, texture, dict(bins=B.BINS, gradient_bins=B.GBINS)),
        "render": (rtf, rview, 4 * n, MarchSettings(step=B.STEP), shaded),
        "render_noskip": (rtf, rview, 4 * n, MarchSettings(step=B.STEP, skip_empty=False), shaded),
    }
    return {k: (lambda t=t, v=v, r=r, s=s, kw=kw: Marcher(vol, t, [v], r, r, settings=s, device=device, **kw))
            for k, (t, v, r, s, kw) in spec.items()}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default=None, help="warp device (default: cuda:0 if present, else cpu)")
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    ap.add_argument("--size", type=int, default=256, help="volume edge (rays 2x, render 4x)")
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--tag", default="", help="a name for this tree in the output")
    ap.add_argument("--out", type=Path, default=None, help="JSON path (default: none)")
    args = ap.parse_args(argv)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        ap.error(f"unknown cases {unknown}: use {', '.join(CASES)}")
    wp.config.quiet = True
    dev = wp.get_device(resolve_device(args.device))
    make = marchers(args.size, dev)
    rows = {}
    for name in cases:
        m = make[name]()
        t = C.timed(m.launch, dev, args.reps)
        ms = C.march_kernel_ms(t) or t["ms"]
        rows[name] = {"kernel_ms" if dev.is_cuda else "wall_ms": ms, "registers": registers(m.kernel, dev)}
        print(f"{args.tag:8s} {name:14s} {ms:8.4f} ms  registers {rows[name]['registers']}", flush=True)
    if args.out is not None:
        C.write_json(args.out, {"meta": C.metadata(dev), "tag": args.tag, "size": args.size, "cases": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
