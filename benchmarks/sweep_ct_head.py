"""Weight sweep of visibility-driven TF optimisation on the real CT head (issue 5, paper fig. 12).

The CT head of ``../shared/data`` (256 x 256 x 113 uint16, spacing 1:1:2 from its sidecar), the
``ct-skin-muscle-bone`` preset as the user's TF (fitted by 16 Gaussians as the start), importance on bone
(1900-2600 data units), one view of the face (``Camera(view="+y", roll=180, zoom=1.6)``). For weights
b = (b1, 1, 1) with b1 log-spaced from 1e4 (satisfaction) to 1 (visibility) it runs CG with visibility
"contribution" (and, as a second row set, the paper's "transmittance", b1 = 1000 to 1 and (1, 10, 1)); E_S
(~1e-3) is ~1e3 x smaller than E_V (~-1), so the trade-off sits at b1 ~ 1e2-1e3. It records the bone share of
the normalised VH (VH mass in 1900-2600 / total) before and after, E_S and E_V after, iterations, wall time and
the stop reason. It renders the preset and every
optimised TF (256 x 256, black background) and assembles one figure per visibility mode. ``--jobs 2`` runs
the optimisations in two processes (on CPU, Warp runs a kernel on one core). ``--continuation`` runs each
mode's b1 values in the given order, each optimisation starting from the previous one's result (a path through
the weights instead of independent runs from the preset).

Writes ``sweep-cthead-<device>.json`` and ``sweep-cthead-<mode>.png`` into ``--out-dir``.

    python benchmarks/sweep_ct_head.py --device cpu --rays 96 --jobs 2
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import warp as wp

import warpvh
from warpvh.energy import VisibilityEnergy
from warpvh.image_io import to_png_pixels
from warpvh.io import read_volume
from warpvh.optimize import minimize
from warpvh.tf_io import get_tf

REPO = Path(__file__).resolve().parent.parent
DATA = REPO.parent / "shared" / "data" / "cthead_256x256x113_uint16_be.raw"
PRESET = "ct-skin-muscle-bone"
#: Value bins of the "target" rows' target distribution (uniform over the bone interval, 0 elsewhere).
TARGET_BINS = 64
BONE = (1900.0, 2600.0)
# b1 log-spaced from satisfaction (left) to visibility (right); E_S (~1e-3) is ~1e3 x smaller than E_V (~-1), so
# the trade-off sits at b1 ~ 1e2-1e3, not around 1.
SWEEPS = {
    "contribution": [(b1, 1.0, 1.0) for b1 in (1e4, 1e3, 5e2, 3e2, 1e2, 10.0, 1.0)],
    "transmittance": [(1e3, 1.0, 1.0), (1e2, 1.0, 1.0), (10.0, 1.0, 1.0), (1.0, 1.0, 1.0), (1.0, 10.0, 1.0)],
}


def bone_share(vol, tf, view, rays, device) -> float:
    """VH mass in the bone interval over the total (256 value bins over the TF's range)."""
    h = warpvh.visibility_histogram(vol, tf, view, rays=rays, bins=256, gradient_bins=None, device=device)
    centres = 0.5 * (h.value_edges[1:] + h.value_edges[:-1])
    return float(h.normalized()[(centres >= BONE[0]) & (centres <= BONE[1])].sum())


def render(vol, tf, camera, device) -> np.ndarray:
    img = warpvh.render(vol, tf, camera, size=256, background=(0.0, 0.0, 0.0), device=device)
    return to_png_pixels(img.rgba)[..., :3]


def wlabel(w) -> str:
    return "(" + ", ".join(f"{x:g}" for x in w) + ")"


def figure(path: Path, mode: str, before, rows) -> int:
    """One row: the preset render, then the optimised render per weight, bone share under each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = 1 + len(rows)
    fig, axes = plt.subplots(1, n, figsize=(2.0 * n, 2.8), dpi=100)
    panels = [(before["image"], "before (preset)", f"bone share {before['bone_share']:.3f}")]
    for r in rows:
        sub = f"bone {r['bone_share_after']:.3f} (x{r['gain']:.1f})\nE_S {r['E_S_after']:.3g}"
        panels.append((r["image"], f"b = {wlabel(r['weights'])}", sub))
    for ax, (im, title, sub) in zip(axes, panels):
        ax.imshow(im, interpolation="nearest")
        ax.set_title(title, fontsize=8)
        ax.set_xlabel(sub, fontsize=7)
        ax.set_xticks([])
        ax.set_yticks([])
    aim = "target uniform on" if mode == "target" else "importance on"
    fig.suptitle(f"CT head, {aim} bone {BONE[0]:g}-{BONE[1]:g}, visibility={mode!r}: "
                 "satisfaction (left) to visibility (right)", fontsize=8)  # fmt: skip
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path.stat().st_size


_CTX: dict = {}


def _context(device: str, rays: int, gaussians: int) -> dict:
    """Per-process volume, preset, camera and view (built once in each worker)."""
    key = (device, rays, gaussians)
    if _CTX.get("key") != key:
        wp.config.quiet = True
        wp.init()
        vol = read_volume(DATA)  # dims, dtype, byte order and spacing (1, 1, 2) from the sidecar
        camera = warpvh.Camera(view="+y", roll=180, zoom=1.6)
        _CTX.update(key=key, vol=vol, tf=get_tf(PRESET), camera=camera, view=camera.place(vol, rays, rays))
    return _CTX


def bone_target(tf, bins: int = TARGET_BINS) -> np.ndarray:
    """Target distribution for visibility "target": uniform over the value bins whose centres lie in BONE."""
    lo, hi = tf.value_range
    centres = lo + (np.arange(bins) + 0.5) / bins * (hi - lo)
    return ((centres >= BONE[0]) & (centres <= BONE[1])).astype(np.float64)


def problem(ctx, weights, mode, rays, gaussians, device) -> VisibilityEnergy:
    kw = {"target": bone_target(ctx["tf"])} if mode == "target" else {"importance": [BONE]}
    return VisibilityEnergy(ctx["vol"], ctx["tf"], [ctx["view"]], rays, rays, weights=weights, visibility=mode,
                            gaussians=gaussians, device=device, **kw)  # fmt: skip


def run_one(job, theta0: np.ndarray | None = None) -> dict:
    """One CG optimisation for (mode, weights), from ``theta0`` (default: the fitted preset); returns its row (with
    the render under "image" and the optimum under "theta")."""
    mode, w, before_share, device, rays, gaussians, max_iter, tol = job
    ctx = _context(device, rays, gaussians)
    vol, view = ctx["vol"], ctx["view"]
    e = problem(ctx, w, mode, rays, gaussians, device)
    t = time.perf_counter()
    r = minimize(e, method="cg", max_iter=max_iter, tol=tol, theta0=theta0)
    seconds = time.perf_counter() - t
    p0, p = r.iterations[0], r.iterations[-1]
    share = bone_share(vol, r.tf, view, rays, device)
    row = {"visibility": mode, "weights": w, "bone_share_before": before_share, "bone_share_after": share,
           "gain": share / before_share if before_share > 0 else float("nan"),
           "E_S_before": p0.satisfaction, "E_V_before": p0.visibility, "E_S_after": p.satisfaction,
           "E_V_after": p.visibility, "E_C_after": p.context, "energy_before": p0.energy,
           "energy_after": p.energy, "iterations": len(r.iterations) - 1, "evaluations": r.evaluations,
           "seconds": seconds, "reason": r.reason, "converged": r.converged,
           "max_amplitude": float(np.max(r.theta[e.layout.group("a")])), "tf": r.tf.to_dict(),
           "theta": r.theta.tolist(), "warm_start": theta0 is not None}  # fmt: skip
    print(f"  {mode:13s} b={wlabel(w):13s} bone {before_share:.4f} -> {share:.4f} "
          f"(x{row['gain']:.2f}), E_S {p.satisfaction:.4g}, E_V {p.visibility:.4g}, "
          f"{row['iterations']} it, {seconds:.1f} s; {r.reason}", flush=True)  # fmt: skip
    row["image"] = render(vol, r.tf, ctx["camera"], device)
    return row


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--rays", type=int, default=128)
    ap.add_argument("--out-dir", type=Path, default=REPO / "benchmarks" / "results")
    ap.add_argument("--max-iter", type=int, default=50)
    ap.add_argument("--tol", type=float, default=1e-5)
    ap.add_argument("--gaussians", type=int, default=16)
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (CPU: Warp runs a kernel on one core)")
    ap.add_argument("--modes", default=",".join(SWEEPS), help="comma-separated: contribution, transmittance, target")
    ap.add_argument("--b1", default=None, help="comma-separated b1 values (b = (b1, 1, 1)) instead of the defaults")
    ap.add_argument("--tag", default="", help="suffix of the output names (keeps the default sweep's files)")
    ap.add_argument(
        "--continuation",
        action="store_true",
        help="each b1 starts from the previous b1's optimum (in the order given; one process)",
    )
    args = ap.parse_args(argv)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    sweeps = {m: SWEEPS.get(m, [(b1, 1.0, 1.0) for b1 in (1e3, 1e2, 10.0)]) for m in modes}
    if args.b1:
        sweeps = {m: [(float(b1), 1.0, 1.0) for b1 in args.b1.split(",")] for m in modes}
    tag = f"-{args.tag}" if args.tag else ""
    wp.config.quiet = True
    wp.init()
    device = str(wp.get_device(args.device))
    args.out_dir.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()

    ctx = _context(device, args.rays, args.gaussians)
    vol, tf, camera, view = ctx["vol"], ctx["tf"], ctx["camera"], ctx["view"]
    start_tf = problem(ctx, (1.0, 1.0, 1.0), "contribution", args.rays, args.gaussians, device)
    start_tf = start_tf.to_tf(start_tf.theta0)
    before = {"bone_share": bone_share(vol, tf, view, args.rays, device), "image": render(vol, tf, camera, device)}
    start_share = bone_share(vol, start_tf, view, args.rays, device)
    print(f"[{device}] bone share: preset {before['bone_share']:.4f}, {args.gaussians}-Gaussian start "
          f"{start_share:.4f}")  # fmt: skip
    out: dict = {
        "meta": {"device": device, "platform": platform.platform(), "processor": platform.processor(),
                 "warp": wp.config.version, "warpvh": warpvh.__version__},
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "volume": {"file": str(DATA.name), "shape_zyx": list(vol.data.shape), "spacing": list(vol.spacing),
                   "value_range": list(vol.value_range)},
        "tf": PRESET, "bone_interval": BONE, "camera": {"view": "+y", "roll": 180, "zoom": 1.6},
        "method": "cg",
        "bone_share_before_preset": before["bone_share"], "bone_share_before_fitted_start": start_share,
        "sweeps": {},
    }  # fmt: skip
    jobs = [(mode, w, before["bone_share"], device, args.rays, args.gaussians, args.max_iter, args.tol)
            for mode, weights in sweeps.items() for w in weights]  # fmt: skip
    if args.continuation:
        results = []
        for mode in sweeps:
            theta = None
            for job in (j for j in jobs if j[0] == mode):
                results.append(run_one(job, theta))
                theta = np.asarray(results[-1]["theta"])
    elif args.jobs > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("spawn")) as pool:
            results = list(pool.map(run_one, jobs))
    else:
        results = [run_one(job) for job in jobs]
    for mode in sweeps:
        rows = sorted(
            (row for row in results if row["visibility"] == mode), key=lambda r: (-r["weights"][0], r["weights"][1])
        )
        png = args.out_dir / f"sweep-cthead-{mode}{'' if args.tag == mode else tag}.png"
        size = figure(png, mode, before, rows)
        print(f"  wrote {png} ({size / 1024:.0f} KB)")
        for row in rows:
            del row["image"]
        out["sweeps"][mode] = {"figure": png.name, "figure_bytes": size, "rows": rows}
    out["total_seconds"] = time.perf_counter() - t_all
    path = args.out_dir / f"sweep-cthead-{device.replace(':', '')}{tag}.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path} (total {out['total_seconds']:.0f} s)")
    return out


if __name__ == "__main__":
    main()
