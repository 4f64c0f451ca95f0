"""Wall time of host-bound calls: the part of a call that is not kernel time (set-up, launch, readbacks).

Times, median of ``--reps`` calls after warm-up, each bracketed by ``wp.synchronize_device``: `engine.march` of
`bench_engine.py`'s main scene (1D+2D VH) with and without per-ray outputs, `warpvh.visibility_histogram`, a
shaded render, and one energy+gradient evaluation of `bench_optimize.py`'s 16-Gaussian problem. Run it under two
trees on one machine for an A/B of host-side changes (the kernel times are in `bench_engine.py`).

    python benchmarks/bench_wall.py --device cuda:0     # 256^3, 512^2 rays, 1024^2 render
    python benchmarks/bench_wall.py --device cpu        # 32^3, 16^2 rays, 32^2 render
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, metadata, write_json
from bench_engine import STEP, dense_scene, ortho_z
from bench_optimize import BONE
from warpvh.data_gen import make

import warpvh
from warpvh import engine
from warpvh.energy import VisibilityEnergy
from warpvh.engine import MarchSettings
from warpvh.tf_io import get_tf


def wall_ms(fn, device, reps: int) -> float:
    for _ in range(3):
        fn()
    walls = []
    for _ in range(reps):
        wp.synchronize_device(device)
        t = time.perf_counter()
        fn()
        wp.synchronize_device(device)
        walls.append((time.perf_counter() - t) * 1e3)
    return statistics.median(walls)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default=None)
    ap.add_argument("--reps", type=int, default=50)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    wp.config.quiet = True
    wp.init()
    dev = str(wp.get_device(args.device or ("cuda:0" if wp.is_cuda_available() else "cpu")))
    gpu = dev != "cpu"
    size, n, image = (256, 512, 1024) if gpu else (32, 16, 32)
    vol, tf = dense_scene(size)
    view = ortho_z(vol, n)
    kw = dict(settings=MarchSettings(step=STEP, early_termination=0.0, skip_empty=False), bins=256, gradient_bins=64,
              device=dev)  # fmt: skip
    cam = warpvh.Camera(view="+z")
    head = warpvh.Volume(make("head_phantom", size, dtype="uint16"), name="head_phantom")
    hview = warpvh.Camera(azimuth=30.0, elevation=10.0).place(head, 256, 256)
    e = VisibilityEnergy(head, get_tf("ct-skin-muscle-bone"), [hview], 256, 256, importance=[BONE],
                         visibility="contribution", gaussians=16, device=dev)  # fmt: skip
    calls = {
        "march_vh_per_ray": lambda: engine.march(vol, tf, [view], n, n, **kw),
        "march_vh_no_per_ray": lambda: engine.march(vol, tf, [view], n, n, per_ray=False, **kw),
        "visibility_histogram": lambda: warpvh.visibility_histogram(vol, tf, cam, rays=n, gradient_bins=64, device=dev),
        "render_shaded": lambda: warpvh.render(vol, tf, cam, size=image, shading=True, device=dev),
        "energy_gradient": lambda: e(e.theta0),
    }
    out = {"meta": metadata(dev), "sizes": {"volume": size, "rays": n, "image": image}, "wall_ms": {}}
    for name, fn in calls.items():
        out["wall_ms"][name] = wall_ms(fn, dev, args.reps if name != "render_shaded" else max(args.reps // 2, 1))
        print(f"  {name:24s} {out['wall_ms'][name]:8.3f} ms")
    write_json(args.out or RESULTS / f"wall-{'cuda' if gpu else 'cpu'}.json", out)
    return out


if __name__ == "__main__":
    main()
