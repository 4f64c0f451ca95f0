"""View-independent histograms: error against run time, the numbers to reach on the GPU, dask scale-out.

Run from the repository root:

    python benchmarks/bench_independent.py                        # CUDA if present: all parts, full sizes
    python benchmarks/bench_independent.py --quick --device cpu    # small CPU run (what RESULTS_INDEPENDENT.md
                                                                   # reports for the CPU)

Parts (``--parts error,targets,dask``):

- **error**: on nested_hemispheres (paper fig. 7) and eccentric_blob, the L1 distance (histograms normalised to
  sum 1, 0 <= L1 <= 2) of the OVH of n views (Fibonacci sphere, orthographic) from a dense OVH of
  ``--dense`` views, as n grows, and of the spherical/cylindrical RVH and the hybrid (8 and 27 centres)
  from that dense OVH; each with its median wall time.
- **targets**: the issue's numbers on a 256^3 volume: the OVH of 1024 views at 256x256 rays x ~256 steps
  (step 1 voxel) against a per-view Python loop over the PyTorch peer (`peers/torch_vh.py`, timed over
  ``--peer-views`` views and scaled to 1024: said so in the output); RVH and hybrid-8 at 256 radial steps.
  Wall time of the core (`warpvh.independent.march_views`: every launch and the one readback) and, on CUDA,
  the GPU time of the kernels; the wall time of the public call (which adds the host data histograms of
  the 256^3 volume) is reported too.
- **dask**: a 2-worker LocalCluster against a single process: bit-identity and the overhead per view.

Writes ``benchmarks/results/independent-<device>.json`` (+ ``.md`` table, and ``.png`` when matplotlib is
installed).
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C
from warpvh.data_gen import make, suggested_tf

import warpvh
from warpvh import independent as ind
from warpvh import viewsets
from warpvh._resources import resolve_device
from warpvh.camera import radial_frame
from warpvh.engine import MarchSettings

SCENES = ("nested_hemispheres", "eccentric_blob")
FULL = {"n": 64, "rays": 64, "dense": 4096, "counts": (4, 8, 16, 32, 64, 128, 256, 1024), "reps": 5,
        "radial_rays": (256, 128), "target_n": 256, "target_views": 1024, "target_rays": 256, "peer_views": 64,
        "dask_views": 256, "dask_rays": 32, "dask_n": 32}  # fmt: skip
QUICK = {"n": 24, "rays": 24, "dense": 1024, "counts": (4, 8, 16, 32, 64, 128, 256), "reps": 3,
         "radial_rays": (64, 32), "target_n": 48, "target_views": 64, "target_rays": 48, "peer_views": 8,
         "dask_views": 64, "dask_rays": 16, "dask_n": 24}  # fmt: skip
BINS, GBINS = 128, 32


def scene(name: str, n: int):
    vol = warpvh.Volume(make(name, n), name=name)
    tf = warpvh.gaussians([(a, mu, s) for mu, a, s in suggested_tf(name)])
    return vol, tf


def part_error(cfg, dev, out: dict) -> None:
    for name in SCENES:
        out[name] = error_scene(name, cfg, dev)


def error_scene(name: str, cfg, dev) -> dict:
    kw = dict(bins=BINS, gradient_bins=None, device=dev)
    reps = cfg["reps"]
    vol, tf = scene(name, cfg["n"])
    r = cfg["rays"]
    t = C.timed(lambda: ind.omni_histogram(vol, tf, viewsets.sphere(cfg["dense"]), rays=r, **kw), dev, 1)
    dense = t["last"]
    rows = [{"method": "ovh", "views": cfg["dense"], "ms": t["ms"], "l1": 0.0, "reference": True}]
    print(f"{name}: dense OVH of {cfg['dense']} views at {r}x{r} rays: {t['ms']:.1f} ms", flush=True)
    for n in cfg["counts"]:
        t = C.timed(lambda n=n: ind.omni_histogram(vol, tf, viewsets.sphere(n), rays=r, **kw), dev, reps)
        rows.append({"method": "ovh", "views": n, "ms": t["ms"], "l1": C.l1(t["last"].vh, dense.vh)})
    rr = cfg["radial_rays"]
    cases = {
        "rvh_spherical": lambda: ind.radial_histogram(vol, tf, "spherical", rays=rr, **kw),
        "rvh_cylindrical": lambda: ind.radial_histogram(vol, tf, "cylindrical", rays=rr, **kw),
        "hybrid_8": lambda: ind.hybrid_histogram(vol, tf, 8, rays=rr, **kw),
        "hybrid_27": lambda: ind.hybrid_histogram(vol, tf, 27, rays=rr, **kw),
        "hybrid_8_cylindrical": lambda: ind.hybrid_histogram(vol, tf, 8, "cylindrical", rays=rr, **kw),
    }
    for method, fn in cases.items():
        t = C.timed(fn, dev, reps)
        rows.append({"method": method, "views": None, "ms": t["ms"], "l1": C.l1(t["last"].vh, dense.vh)})
    # the view-dependent VH from one side, for scale (fig. 7: a view VH misses the occlusion elsewhere)
    t = C.timed(lambda: warpvh.visibility_histogram(vol, tf, warpvh.Camera(view="+z", orthographic=True),
                                                    rays=r, **kw), dev, reps)  # fmt: skip
    rows.append({"method": "view_vh_+z", "views": 1, "ms": t["ms"], "l1": C.l1(t["last"].vh, dense.vh)})
    for row in rows:
        print(f"  {row['method']:22s} {row['views'] or ''!s:>6s} {row['ms']:10.2f} ms  L1 {row['l1']:.4f}")
    return {"n": cfg["n"], "rays": r, "radial_rays": list(rr), "bins": BINS, "rows": rows,
            "dense_vh": dense.normalized().tolist()}  # fmt: skip


def part_targets(cfg, dev, out: dict, skipped: dict, args) -> None:
    n = cfg["target_n"]
    vol, tf = scene("nested_shells", n)
    r = cfg["target_rays"]
    nv = cfg["target_views"]
    settings = MarchSettings(step=1.0)  # ~n samples along an axis-aligned ray through the box
    vs = viewsets.sphere(nv)
    views = vs.views(vol, r, r)
    core_kw = dict(settings=settings, bins=256, gradient_bins=64, mode="post", gradient_range=None)
    reps = cfg["reps"]

    def core():
        return ind.march_views(vol, tf, views, r, r, device=dev, **core_kw)

    t = C.timed(core, dev, reps)
    part = t["last"]
    rec = {"views": nv, "rays": [r, r], "n": n, "step": 1.0, "wall_ms": t["ms"], "rays_hit": int(part.tally[0])}
    if "gpu_kernel_ms" in t:
        rec["gpu_kernel_ms"] = t["gpu_kernel_ms"]
        rec["kernels_ms"] = t["kernels_ms"]
    rec["tf_eval"], rec["table_error"] = part.settings["tf_eval"], part.settings["table_error"]
    analytic = {**core_kw, "settings": replace(settings, tf_eval="analytic")}
    ta = C.timed(lambda: ind.march_views(vol, tf, views, r, r, device=dev, **analytic), dev, reps)
    rec["analytic_tf"] = {"wall_ms": ta["ms"], "gpu_kernel_ms": ta.get("gpu_kernel_ms"),
                          "l1_vs_default": C.l1(part.vh, ta["last"].vh)}  # fmt: skip
    t2 = C.timed(lambda: ind.omni_histogram(vol, tf, vs, rays=r, settings=settings, device=dev), dev, max(2, reps // 2))
    rec["public_call_wall_ms"] = t2["ms"]
    out["ovh_1024"] = rec
    print(f"OVH {nv} views {r}x{r} rays on {n}^3: core {t['ms']:.1f} ms wall"
          + (f", GPU kernels {t['gpu_kernel_ms']:.1f} ms" if "gpu_kernel_ms" in t else "")
          + f"; public call {t2['ms']:.1f} ms", flush=True)  # fmt: skip

    # the PyTorch peer, one Python call per view
    why = None if dev.is_cuda else f"device {dev} is not CUDA (the PyTorch peer is a GPU peer)"
    if why is None and args.no_peer:
        why = "--no-peer"
    if why is None:
        try:
            import torch
            from peers.torch_vh import TorchVH
        except ImportError as e:
            why = f"torch or the peer is missing ({e})"
    if why:
        skipped["torch_peer_loop"] = why
        print(f"skipping the PyTorch peer: {why}", flush=True)
    else:
        try:
            settings_used = part.settings
            o = tf.opacity
            peer = TorchVH(vol.data, vol.spacing, vol.origin, tf.value_range or vol.value_range,
                           np.stack([o.a, o.mu, o.sigma], axis=1), settings_used["unit_distance"],
                           settings_used["gradient_max"], device=f"cuda:{dev.ordinal}")  # fmt: skip
            pv = min(cfg["peer_views"], nv)
            rays_t = []
            for v in views[:pv]:
                oo, dd = v.rays(r, r)
                rays_t.append((torch.as_tensor(oo.astype(np.float32), device=peer.device),
                               torch.as_tensor(dd.astype(np.float32), device=peer.device)))  # fmt: skip
            ds = settings_used["step_world"]

            def loop():
                acc = np.zeros(256)
                for oo, dd in rays_t:
                    acc += peer.histogram(oo, dd, ds, 256, 64, chunk=args.chunk)[0]
                return acc

            tp = C.timed_torch(loop, 1)
            warp_sub = ind.march_views(vol, tf, views[:pv], r, r, device=dev, **core_kw)
            per_view = tp["ms"] / pv
            rec_p = {"views_timed": pv, "ms_timed": tp["ms"], "ms_per_view": per_view, "ms_1024_scaled": per_view * nv,
                     "speedup_vs_core_wall": per_view * nv / t["ms"], "l1_vs_warp": C.l1(tp["last"], warp_sub.vh),
                     "torch": torch.__version__, "chunk": args.chunk}  # fmt: skip
            if "gpu_kernel_ms" in t:
                rec_p["speedup_vs_gpu_kernels"] = per_view * nv / t["gpu_kernel_ms"]
            out["torch_peer_loop"] = rec_p
            print(f"PyTorch peer loop: {per_view:.2f} ms/view -> {per_view * nv:.0f} ms for {nv} views (scaled from "
                  f"{pv}); warp core {rec_p['speedup_vs_core_wall']:.1f}x faster; L1 {rec_p['l1_vs_warp']:.2e}",
                  flush=True)  # fmt: skip
            del rays_t
            torch.cuda.empty_cache()
        except Exception as e:  # a failing peer must not lose the warp numbers
            skipped["torch_peer_loop"] = f"{type(e).__name__}: {e}"
            print(f"PyTorch peer failed: {skipped['torch_peer_loop']}", flush=True)

    # RVH and hybrid-8 at 256 radial steps (radial rays from R to the centre: step = R / 256 voxels)
    rr = (256, 128)
    for label, kind, centres in (("rvh", "spherical", None), ("hybrid_8", "spherical", 8)):
        pts = [vol.center] if centres is None else ind.octant_centers(vol, centres)
        frames = [radial_frame(vol, kind, p) for p in pts]
        R = frames[0].half_width
        step = R / 256 / min(vol.spacing)
        kw = dict(settings=MarchSettings(step=step), bins=256, gradient_bins=64, mode="post", gradient_range=None,
                  rays=kind)  # fmt: skip
        tr = C.timed(lambda frames=frames, kw=kw: ind.march_views(vol, tf, frames, rr[0], rr[1], device=dev, **kw),
                     dev, reps)  # fmt: skip
        rec = {"kind": kind, "centres": len(frames), "radial_rays": list(rr), "radius_voxels": R, "step": step,
               "radial_steps": 256, "wall_ms": tr["ms"]}  # fmt: skip
        if "gpu_kernel_ms" in tr:
            rec["gpu_kernel_ms"] = tr["gpu_kernel_ms"]
            rec["kernels_ms"] = tr["kernels_ms"]
        out[label] = rec
        print(
            f"{label}: {len(frames)} centre(s), {rr[0]}x{rr[1]} rays x 256 steps: {tr['ms']:.2f} ms wall"
            + (f", GPU kernels {tr['gpu_kernel_ms']:.3f} ms" if "gpu_kernel_ms" in tr else ""),
            flush=True,
        )


def part_dask(cfg, dev, out: dict, skipped: dict) -> None:
    try:
        from distributed import Client

        from warpvh import distributed
    except ImportError as e:
        skipped["dask"] = f"dask.distributed is not installed ({e})"
        print(f"skipping dask: {skipped['dask']}", flush=True)
        return
    vol, tf = scene("eccentric_blob", cfg["dask_n"])
    vs = viewsets.sphere(cfg["dask_views"])
    r = cfg["dask_rays"]
    det = MarchSettings(deterministic=True)
    kw = dict(rays=r, bins=BINS, gradient_bins=GBINS, settings=det)
    single = C.timed(lambda: ind.omni_histogram(vol, tf, vs, device=dev, **kw), dev, cfg["reps"])
    with distributed.local_cluster(2) as cluster, Client(cluster) as client:
        device = str(dev) if not dev.is_cuda else None
        fn = lambda: distributed.dask_histogram(vol, tf, vs, scheduler=client, device=device, **kw)  # noqa: E731
        t = C.timed_host(fn, cfg["reps"], warmup=1)
    h, s = t["last"], single["last"]
    same = bool(np.array_equal(h.vh, s.vh) and np.array_equal(h.vh2d, s.vh2d) and h.rays_hit == s.rays_hit
                and h.exit_transmittance == s.exit_transmittance)  # fmt: skip
    out["dask"] = {"workers": 2, "views": len(vs), "rays": [r, r], "n": cfg["dask_n"],
                   "views_per_task": distributed.VIEWS_PER_TASK, "single_ms": single["ms"], "dask_ms": t["ms"],
                   "overhead_ms_per_view": (t["ms"] - single["ms"]) / len(vs), "bit_identical": same}  # fmt: skip
    print(f"dask 2 workers: {t['ms']:.0f} ms vs single {single['ms']:.0f} ms for {len(vs)} views; overhead "
          f"{out['dask']['overhead_ms_per_view']:.2f} ms/view; bit-identical: {same}", flush=True)  # fmt: skip


def markdown(res: dict, meta: dict) -> str:
    lines = [f"Device: {meta['device_name']} ({meta['device']}), warpvh {meta['warpvh']}, commit "
             f"{meta['commit'][:10]}{' (dirty)' if meta.get('dirty') else ''}", ""]  # fmt: skip
    for name, e in res.get("error", {}).items():
        lines += [f"**{name}** ({e['n']}^3, {e['rays'][0] if isinstance(e['rays'], list) else e['rays']}^2 rays per "
                  f"view, radial {e['radial_rays'][0]}x{e['radial_rays'][1]}, {e['bins']} bins; L1 against the "
                  "dense OVH)", "", "| method | views | ms | L1 |", "|---|---:|---:|---:|"]  # fmt: skip
        for row in e["rows"]:
            lines.append(f"| {row['method']} | {row['views'] or ''} | {row['ms']:.2f} | {row['l1']:.4f} |")
        lines.append("")
    tg = res.get("targets", {})
    if tg:
        lines += ["| target case | wall ms | GPU kernel ms | notes |", "|---|---:|---:|---|"]
        o = tg.get("ovh_1024")
        if o:
            gpu = o.get("gpu_kernel_ms", float("nan"))
            lines.append(
                f"| OVH {o['views']} views, {o['rays'][0]}^2 rays, {o['n']}^3, step 1 | {o['wall_ms']:.1f} | "
                f"{gpu:.1f} | public call {o['public_call_wall_ms']:.1f} ms |"
            )
        p = tg.get("torch_peer_loop")
        if p:
            lines.append(
                f"| PyTorch peer, per-view loop (scaled from {p['views_timed']} views) | "
                f"{p['ms_1024_scaled']:.0f} | | warp {p['speedup_vs_core_wall']:.0f}x faster (wall), "
                f"L1 {p['l1_vs_warp']:.1e} |"
            )
        for k in ("rvh", "hybrid_8"):
            c = tg.get(k)
            if c:
                lines.append(
                    f"| {k} ({c['centres']} centre(s), {c['radial_rays'][0]}x{c['radial_rays'][1]} rays x 256 "
                    f"steps) | {c['wall_ms']:.2f} | {c.get('gpu_kernel_ms', float('nan')):.3f} | |"
                )
        lines.append("")
    d = res.get("dask")
    if d:
        lines += [
            f"dask LocalCluster, {d['workers']} workers, {d['views']} views of {d['rays'][0]}^2 rays on "
            f"{d['n']}^3: {d['dask_ms']:.0f} ms vs {d['single_ms']:.0f} ms in one process; overhead "
            f"{d['overhead_ms_per_view']:.2f} ms per view; bit-identical: {d['bit_identical']}",
            "",
        ]
    return "\n".join(lines) + "\n"


def plot(res: dict, path: Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    errs = res.get("error", {})
    if not errs:
        return False
    fig, axes = plt.subplots(1, len(errs), figsize=(5.5 * len(errs), 4), squeeze=False)
    for ax, (name, e) in zip(axes[0], errs.items()):
        ovh = [r for r in e["rows"] if r["method"] == "ovh" and not r.get("reference")]
        ax.loglog([r["ms"] for r in ovh], [max(r["l1"], 1e-5) for r in ovh], "o-", label="OVH (n views)")
        for r in ovh:
            ax.annotate(str(r["views"]), (r["ms"], max(r["l1"], 1e-5)), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")  # fmt: skip
        for r in e["rows"]:
            if r["method"] != "ovh":
                ax.loglog([r["ms"]], [max(r["l1"], 1e-5)], "s", label=r["method"])
        ax.set_xlabel("wall time (ms)")
        ax.set_ylabel("L1 vs dense OVH")
        ax.set_title(name)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default=None, help="warp device (default: cuda:0 if present, else cpu)")
    ap.add_argument("--quick", action="store_true", help="small sizes (a CPU run)")
    ap.add_argument("--parts", default="error,targets,dask", help="comma-separated: error, targets, dask")
    ap.add_argument("--out", type=Path, default=None, help="JSON path (default benchmarks/results/independent-<dev>)")
    ap.add_argument("--no-peer", action="store_true", help="skip the PyTorch peer")
    ap.add_argument("--chunk", type=int, default=65536, help="rays per chunk of the PyTorch peer")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    t0 = time.perf_counter()
    dev = resolve_device(args.device)
    cfg = QUICK if args.quick else FULL
    parts = {p.strip() for p in args.parts.split(",") if p.strip()}
    meta = C.metadata(dev)
    res: dict = {"config": {k: list(v) if isinstance(v, tuple) else v for k, v in cfg.items()}, "skipped": {}}
    if "error" in parts:
        res["error"] = {}
        part_error(cfg, dev, res["error"])
    if "targets" in parts:
        res["targets"] = {}
        part_targets(cfg, dev, res["targets"], res["skipped"], args)
    if "dask" in parts:
        part_dask(cfg, dev, res, res["skipped"])
    name = re.sub(r"[^a-z0-9]+", "-", dev.name.lower()).strip("-") + ("-quick" if args.quick else "")
    out = args.out or (C.RESULTS / f"independent-{name}.json")
    C.write_json(out, {"meta": meta, **res, "total_s": time.perf_counter() - t0})
    md = out.with_suffix(".md")
    md.write_text(markdown(res, meta))
    png = out.with_suffix(".png")
    drew = plot(res, png)
    print(f"\nwrote {out}, {md}{', ' + str(png) if drew else ''} ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
