"""Error against run time: VH L1 error (normalised histograms) of warpvh against a converged float64 reference.

Run from the repository root:

    python benchmarks/error_vs_time.py                # CUDA if present, the full sweep
    python benchmarks/error_vs_time.py --quick --device cpu

Scene: the 64^3 head phantom (float32, seed 0) with its suggested Gaussian TF (thin skin and muscle peaks,
sigma 0.004, make step and table resolution matter), a perspective view (azimuth 30, elevation 20), no early
ray termination, post-interpolated 1D (256 bins) and 2D (256 x 64) histograms.

The converged reference is `warpvh.reference.march` in float64 at step 0.125 voxel and 512^2 rays. Its own
convergence is reported (L1 between it and the reference at step 0.25, and at 256^2 rays). It takes ~2-3
minutes of NumPy on 2 CPU cores and is cached in ``benchmarks/results/error_reference*.npz`` (keyed by the
scene, TF, view and settings), so the GPU run reuses the one computed on the CPU. The float64 reference at
the *same* settings as the warp run (128^2 rays, every step) is cached too: it separates float32 and
implementation error from discretisation error.

Sweeps (warp timed as median of reps after a warm-up, wall per march call; on CUDA also the march kernel):
  A. step {0.25, 0.5, 1, 2, 4} x rays {64^2 ... 1024^2}, sampling array and texture, analytic TF.
  B. TF from tables of 256, 1024, 4096 entries vs analytic, every step, 512^2 rays, array and texture (each row
     records the table form "auto" took: the step table where it is as accurate as the opacity table).
  C. float32 warp vs the float64 reference at the same settings (128^2 rays, every step, array and texture).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C
from warpvh.data_gen import make, suggested_tf

import warpvh
from warpvh import engine, reference
from warpvh._resources import resolve_device, volume_resources
from warpvh.engine import MarchSettings

SCENE, SIZE = "head_phantom", 64
BINS, GBINS = 256, 64
FULL = {
    "steps": (0.25, 0.5, 1.0, 2.0, 4.0),
    "grids": (64, 128, 256, 512, 1024),
    "tables": (256, 1024, 4096),
    "table_grid": 512,
    "same_grid": 128,
    "ref_step": 0.125,
    "ref_rays": 512,
    "reps": 5,
}
QUICK = {
    "steps": (0.5, 2.0),
    "grids": (64, 128),
    "tables": (256,),
    "table_grid": 128,
    "same_grid": 64,
    "ref_step": 0.25,
    "ref_rays": 128,
    "reps": 2,
}


def scene():
    vol = warpvh.Volume(make(SCENE, SIZE, seed=0), name=f"{SCENE}_{SIZE}")
    peaks = [(a, v, s) for v, a, s in suggested_tf(SCENE)]
    tf = warpvh.gaussians(peaks, value_range=(0.0, 1.0), name=SCENE)
    cam = warpvh.Camera(azimuth=30.0, elevation=20.0)
    return vol, tf, cam


def ref_march(vol, tf, cam, step, rays, gmax):
    t = time.perf_counter()
    r = reference.march(
        vol,
        tf,
        cam.place(vol, rays, rays),
        rays,
        rays,
        step=step,
        bins=BINS,
        gradient_bins=GBINS,
        gradient_max=gmax,
        early_termination=0.0,
        dtype=np.float64,
    )
    return r["vh"], r["vh2d"], time.perf_counter() - t


def references(vol, tf, cam, cfg, gmax) -> dict:
    """The converged reference, its convergence checks and the same-settings references (cached)."""
    key_src = {
        "volume": vol.digest,
        "tf": tf.digest,
        "camera": cam.__dict__,
        "gmax": round(gmax, 9),
        "bins": [BINS, GBINS],
        "ref_step": cfg["ref_step"],
        "ref_rays": cfg["ref_rays"],
        "steps": list(cfg["steps"]),
        "same_grid": cfg["same_grid"],
    }
    key = hashlib.sha256(json.dumps(key_src, sort_keys=True, default=str).encode()).hexdigest()[:12]
    path = C.RESULTS / f"error_reference-{key}.npz"
    if path.exists():
        z = np.load(path)
        print(f"reference: cached {path.name}", flush=True)
        return {k: z[k] for k in z.files} | {"path": str(path), "cached": True}
    print(f"reference: computing (float64 NumPy, step {cfg['ref_step']}, {cfg['ref_rays']}^2 rays) ...", flush=True)
    out: dict = {}
    out["vh"], out["vh2d"], out["seconds"] = ref_march(vol, tf, cam, cfg["ref_step"], cfg["ref_rays"], gmax)
    out["half_step_vh"], out["half_step_vh2d"], _ = ref_march(vol, tf, cam, 2 * cfg["ref_step"], cfg["ref_rays"], gmax)
    out["half_grid_vh"], out["half_grid_vh2d"], _ = ref_march(vol, tf, cam, cfg["ref_step"], cfg["ref_rays"] // 2, gmax)
    for s in cfg["steps"]:
        out[f"same_{s}_vh"], out[f"same_{s}_vh2d"], _ = ref_march(vol, tf, cam, s, cfg["same_grid"], gmax)
    print(f"reference: {out['seconds']:.1f} s for the converged one", flush=True)
    store = {k: (v.astype(np.float32) if k.endswith("vh2d") else v) for k, v in out.items()}
    store["key"] = np.array(json.dumps(key_src, default=str))
    C.RESULTS.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **store)
    tmp.replace(path)
    return out | {"path": str(path), "cached": False}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default=None, help="warp device (default: cuda:0 if present, else cpu)")
    ap.add_argument("--quick", action="store_true", help="a small sweep and a small reference (CPU smoke run)")
    ap.add_argument("--out", type=Path, default=None, help="JSON path (default results/error_vs_time-<dev>.json)")
    ap.add_argument("--reps", type=int, default=0)
    ap.add_argument("--reference-only", action="store_true", help="compute and cache the reference, then stop")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    t0 = time.perf_counter()
    dev = resolve_device(args.device)
    cfg = dict(QUICK if args.quick else FULL)
    if args.reps:
        cfg["reps"] = args.reps
    vol, tf, cam = scene()
    gmax = volume_resources(vol, wp.get_device("cpu")).gradient_max
    ref = references(vol, tf, cam, cfg, gmax)
    conv = {
        "step_halving_l1": C.l1(ref["vh"], ref["half_step_vh"]),
        "step_halving_l1_2d": C.l1(ref["vh2d"], ref["half_step_vh2d"]),
        "grid_halving_l1": C.l1(ref["vh"], ref["half_grid_vh"]),
        "grid_halving_l1_2d": C.l1(ref["vh2d"], ref["half_grid_vh2d"]),
    }
    print(f"reference convergence: {conv}", flush=True)
    if args.reference_only:
        return 0

    rows = []

    def one(step, rays, sampling, tf_eval="analytic", table=4096, sweep=""):
        s = MarchSettings(step=step, early_termination=0.0, sampling=sampling, tf_eval=tf_eval, table_size=table)
        view = cam.place(vol, rays, rays)
        t = C.timed(
            lambda: engine.march(
                vol,
                tf,
                [view],
                rays,
                rays,
                settings=s,
                bins=BINS,
                gradient_bins=GBINS,
                gradient_range=(0.0, gmax),
                device=dev,
            ),
            dev,
            cfg["reps"],
        )
        r = t["last"]
        row = {
            "sweep": sweep,
            "step": step,
            "rays": rays,
            "sampling": sampling,
            "tf": tf_eval if tf_eval == "analytic" else f"table{table}",
            "table_form": r.settings["table_form"],
            "ms": t["ms"],
            "kernel_ms": C.march_kernel_ms(t),
            "l1": C.l1(r.vh, ref["vh"]),
            "l1_2d": C.l1(r.vh2d, ref["vh2d"]),
        }
        if rays == cfg["same_grid"] and f"same_{step}_vh" in ref:
            row["l1_same_settings_f64"] = C.l1(r.vh, ref[f"same_{step}_vh"])
            row["l1_2d_same_settings_f64"] = C.l1(r.vh2d, ref[f"same_{step}_vh2d"])
        rows.append(row)
        return row

    samplings = ["array", "texture"]
    for sampling in samplings:
        for step in cfg["steps"]:
            for rays in cfg["grids"]:
                try:
                    one(step, rays, sampling, sweep="A")
                except Exception as e:  # texture support differs by device: report, don't stop
                    print(f"skipped {sampling} step {step} rays {rays}: {type(e).__name__}: {e}", flush=True)
            if cfg["same_grid"] not in cfg["grids"]:
                one(step, cfg["same_grid"], sampling, sweep="C")
        for table in cfg["tables"]:
            for step in cfg["steps"]:
                one(step, cfg["table_grid"], sampling, "table", table, sweep="B")

    meta = C.metadata(dev)
    result = {
        "meta": meta,
        "config": {
            **cfg,
            "scene": f"{SCENE} {SIZE}^3 float32 seed 0",
            "bins": [BINS, GBINS],
            "gradient_max": gmax,
            "camera": cam.__dict__,
            "tf": tf.to_dict(),
            "early_termination": 0.0,
        },
        "reference": {
            "path": ref["path"],
            "cached": bool(ref["cached"]),
            "step": cfg["ref_step"],
            "rays": cfg["ref_rays"],
            "seconds": float(ref.get("seconds", np.nan)),
            **conv,
        },
        "rows": rows,
        "total_s": time.perf_counter() - t0,
    }
    name = re.sub(r"[^a-z0-9]+", "-", dev.name.lower()).strip("-") + ("-quick" if args.quick else "")
    out = args.out or (C.RESULTS / f"error_vs_time-{name}.json")
    C.write_json(out, result)
    md = markdown(result, cfg)
    out.with_suffix(".md").write_text(md)
    print(md)
    drew = plot(result, out.with_suffix(".png"))
    print(f"wrote {out}, {out.with_suffix('.md')}{' and the .png' if drew else ''} ({time.perf_counter() - t0:.1f} s)")
    return 0


def plot(result: dict, path: Path) -> bool:
    """Sweep A as error against time, one line a (sampling, step) over the ray grids, 1D and 2D side by side, with
    the reference's floor (its step halving); False without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import matplotlib.ticker
    except ImportError:
        return False
    rows, ref, meta = result["rows"], result["reference"], result["meta"]
    gpu = bool(rows) and rows[0]["kernel_ms"] is not None
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, key, floor, what in (
        (axes[0], "l1", "step_halving_l1", "1D"),
        (axes[1], "l1_2d", "step_halving_l1_2d", "2D"),
    ):
        for i, (sampling, style) in enumerate((("array", "o-"), ("texture", "s--"))):
            for j, step in enumerate(result["config"]["steps"]):
                line = [r for r in rows if r["sweep"] == "A" and r["sampling"] == sampling and r["step"] == step]
                line.sort(key=lambda r: r["rays"])
                if line:
                    t = [r["kernel_ms"] if gpu else r["ms"] for r in line]
                    ax.loglog(t, [r[key] for r in line], style, ms=4, alpha=0.8, color=f"C{j + 5 * i}",
                              label=f"{sampling}, step {step}")  # fmt: skip
        ax.axhline(ref[floor], color="k", ls=":", lw=0.8, label="reference floor (step halving)")
        ax.set_xlabel(f"{'march kernel' if gpu else 'wall'} time [ms], {meta['device_name']}")
        ax.set_ylabel(f"{what} VH L1 vs float64 reference")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=6, ncol=2, loc="lower left")
    grids = result["config"]["grids"]
    fig.suptitle(f"error_vs_time.py: {result['config']['scene']}, rays {grids[0]}^2..{grids[-1]}^2 along each line",
                 fontsize=8)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def _cell(row, key="l1") -> str:
    t = row["kernel_ms"] if row["kernel_ms"] is not None else row["ms"]
    return f"{row[key]:.2e} ({t:.3g} ms)"


def markdown(result: dict, cfg: dict) -> str:
    meta, rows, ref = result["meta"], result["rows"], result["reference"]
    basis = "GPU time of the march kernel" if rows and rows[0]["kernel_ms"] is not None else "wall ms per call"
    lines = [
        f"# Error against run time on {meta['device_name']} ({meta['device']})",
        "",
        f"warpvh {meta['warpvh']}, commit {str(meta['commit'])[:10]}, warp {meta['warp']}, {meta['time']}. "
        f"Scene: {result['config']['scene']}, rays over the image, {BINS} x {GBINS} bins. "
        f"Cells: L1 of the normalised 1D VH against the converged float64 reference (time: {basis}).",
        "",
        f"Reference: float64 NumPy, step {ref['step']}, {ref['rays']}^2 rays. Convergence: L1 to step "
        f"{2 * ref['step']}: {ref['step_halving_l1']:.2e} (2D {ref['step_halving_l1_2d']:.2e}); to "
        f"{ref['rays'] // 2}^2 rays: {ref['grid_halving_l1']:.2e} (2D {ref['grid_halving_l1_2d']:.2e}).",
        "",
    ]
    for sampling in ("array", "texture"):
        sub = [r for r in rows if r["sweep"] == "A" and r["sampling"] == sampling]
        if not sub:
            continue
        for key, what in (("l1", "1D"), ("l1_2d", "2D")):
            lines += [
                f"## {sampling} sampling, analytic TF: {what} L1 (time)",
                "",
                "| step \\ rays | " + " | ".join(f"{g}^2" for g in cfg["grids"]) + " |",
                "|---" * (len(cfg["grids"]) + 1) + "|",
            ]
            for step in cfg["steps"]:
                cells = []
                for g in cfg["grids"]:
                    r = next((r for r in sub if r["step"] == step and r["rays"] == g), None)
                    cells.append(_cell(r, key) if r else "-")
                lines.append(f"| {step} | " + " | ".join(cells) + " |")
            lines.append("")
    lines += [
        f"## TF evaluation at {cfg['table_grid']}^2 rays: 1D L1 (time)",
        "",
        "| sampling, tf \\ step | " + " | ".join(str(s) for s in cfg["steps"]) + " |",
        "|---" * (len(cfg["steps"]) + 1) + "|",
    ]
    for sampling in ("array", "texture"):
        for tfe in ["analytic", *(f"table{t}" for t in cfg["tables"])]:
            cells = []
            for step in cfg["steps"]:
                r = next(
                    (
                        r
                        for r in rows
                        if r["sampling"] == sampling
                        and r["tf"] == tfe
                        and r["step"] == step
                        and r["rays"] == cfg["table_grid"]
                    ),
                    None,
                )
                cells.append(_cell(r) if r else "-")
            lines.append(f"| {sampling}, {tfe} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"## float32 warp vs float64 reference at the same settings ({cfg['same_grid']}^2 rays)",
        "",
        "| sampling | step | L1 1D | L1 2D | L1 1D vs converged |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        if "l1_same_settings_f64" in r and r["tf"] == "analytic":
            lines.append(
                f"| {r['sampling']} | {r['step']} | {r['l1_same_settings_f64']:.2e} | "
                f"{r['l1_2d_same_settings_f64']:.2e} | {r['l1']:.2e} |"
            )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
