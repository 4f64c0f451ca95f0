"""Engine benchmark: visibility histograms, rendering, scatter variants, peers, empty-space skipping.

Run from the repository root (see benchmarks/RESULTS.md for what each case measures):

    python benchmarks/bench_engine.py                 # CUDA if present, full sizes (issue 2's benchmark)
    python benchmarks/bench_engine.py --quick --device cpu   # small CPU smoke run

Every case is the median of ``reps`` calls after a warm-up call (the first compile is never timed), each
bracketed by ``wp.synchronize_device``. Wall times are of one ``warpvh.engine.march`` call per view (launch,
small host allocations and the host readback of the per-ray outputs and the histogram included); on CUDA the
GPU time of the march kernel alone is measured as well (Warp's CUDA activity timing).
"""

from __future__ import annotations

import argparse
import math
import os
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
from warpvh import engine, reference
from warpvh._resources import resolve_device, volume_resources
from warpvh.engine import MarchSettings

#: Dense TF of the main case, (a, mu, sigma) over x in [0, 1]: a broad low base leaves every sample of the
#: nested shells (background included) non-transparent, small peaks at the four shell values; the exit
#: transmittance of a central ray stays well above 0, so rays traverse the whole volume.
DENSE_PEAKS = ((0.003, 0.0, 0.6), (0.01, 0.25, 0.03), (0.01, 0.45, 0.03), (0.01, 0.65, 0.03), (0.01, 0.85, 0.03))
#: Bone-revealing TF of the CT head over x = value / 3272: faint skin, opaque-ish bone.
CTHEAD_PEAKS = ((0.02, 0.32, 0.02), (0.5, 0.70, 0.06))
CTHEAD_RANGE = (0.0, 3272.0)
#: The engine block: the two materials.
ENGINE_PEAKS = ((0.05, 0.55, 0.04), (0.8, 0.88, 0.04))
ENGINE_RANGE = (0.0, 255.0)
SHELL_COLORS = warpvh.ColorMap(
    [0.0, 0.3, 0.6, 1.0], [[0.2, 0.3, 0.9], [0.2, 0.9, 0.4], [1.0, 0.8, 0.2], [1.0, 0.2, 0.1]]
)

FULL = {
    "n": 256,
    "rays": 512,
    "render": 1024,
    "skip_rays": 512,
    "reps": 20,
    "peer_reps": 5,
    "cpu_n": 64,
    "cpu_rays": 128,
    "cpu_reps": 3,
}
QUICK = {
    "n": 64,
    "rays": 128,
    "render": 256,
    "skip_rays": 128,
    "reps": 3,
    "peer_reps": 2,
    "cpu_n": 64,
    "cpu_rays": 128,
    "cpu_reps": 3,
}
STEP = 0.5
BINS, GBINS = 256, 64


def ortho_z(volume: warpvh.Volume, n: int):
    """An orthographic view along +z whose n x n rays exactly cover the box face (every ray hits)."""
    return warpvh.Camera(view="+z", orthographic=True, zoom=math.sqrt(3.0) * 1.001).place(volume, n, n)


def dense_scene(n: int):
    vol = warpvh.Volume(make("nested_shells", n), name=f"nested_shells_{n}")
    tf = warpvh.gaussians(DENSE_PEAKS, value_range=(0.0, 1.0), color=SHELL_COLORS, name="dense")
    return vol, tf


def vh_call(vol, tf, view, n, settings, dev, bins=BINS, gbins=GBINS, **kw):
    return lambda: engine.march(
        vol, tf, [view], n, n, settings=settings, bins=bins, gradient_bins=gbins, device=dev, **kw
    )


def record(results: dict, name: str, t: dict, **extra) -> dict:
    entry = {"ms": t["ms"], "ms_min": t["ms_min"], "reps": t["reps"]}
    if "gpu_kernel_ms" in t:
        entry["gpu_kernel_ms"] = t["gpu_kernel_ms"]
        entry["march_kernel_ms"] = C.march_kernel_ms(t)
        entry["kernels_ms"] = t["kernels_ms"]
    entry.update(extra)
    results[name] = entry
    return entry


def run(args) -> dict:
    dev = resolve_device(args.device)
    cfg = dict(QUICK if args.quick else FULL)
    for key in ("reps", "n", "rays"):
        if getattr(args, key):
            cfg[key] = getattr(args, key)
    reps = cfg["reps"]
    cases: dict = {}
    skipped: dict = {}
    n, nr = cfg["n"], cfg["rays"]
    print(
        f"device {dev} ({dev.name}); scene nested_shells {n}^3, {nr}x{nr} rays, step {STEP}, bins {BINS}x{GBINS}",
        flush=True,
    )
    vol, tf = dense_scene(n)
    view = ortho_z(vol, nr)
    dense = MarchSettings(step=STEP, early_termination=0.0, sampling="array", skip_empty=False)

    # a. VH 1D + 2D per view
    t = C.timed(vh_call(vol, tf, view, nr, dense, dev), dev, reps)
    base = t["last"]
    hit = base.state != 0
    samples = float(np.ceil((n - 1.0) / STEP) * hit.sum())  # the +z view: chord n - 1 voxels
    record(
        cases,
        "a_vh_1d2d",
        t,
        rays_hit=int(hit.sum()),
        mean_exit_T=float(base.transmittance[hit].mean()),
        min_exit_T=float(base.transmittance[hit].min()),
        samples_per_view=samples,
        gsamples_per_s=samples / (t["ms"] * 1e6),
        gradient_max=base.settings["gradient_max"],
    )
    gmax = base.settings["gradient_max"]

    # a2. the same with the analytic TF ("auto", the default, tabulates a TF whose table error is < TABLE_RTOL)
    t = C.timed(vh_call(vol, tf, view, nr, replace(dense, tf_eval="analytic"), dev), dev, reps)
    record(cases, "a2_vh_analytic_tf", t, default_tf_eval=base.settings["tf_eval"],
           default_table_form=base.settings["table_form"], table_error=base.settings["table_error"],
           l1_vs_a=C.l1(t["last"].vh, base.vh), l1_2d_vs_a=C.l1(t["last"].vh2d, base.vh2d))  # fmt: skip
    analytic = t["last"]

    # a3. the table of opacities instead of full steps (what a gradient-modulated TF gets)
    t = C.timed(vh_call(vol, tf, view, nr, replace(dense, table_form="opacity"), dev), dev, reps)
    record(cases, "a3_vh_opacity_table", t, table_error=t["last"].settings["table_error"],
           l1_vs_analytic=C.l1(t["last"].vh, analytic.vh), l1_a_vs_analytic=C.l1(base.vh, analytic.vh))  # fmt: skip

    # b. the same march, no scatter at all (the floor)
    t = C.timed(vh_call(vol, tf, view, nr, dense, dev, bins=0, gbins=0), dev, reps)
    record(cases, "b_no_scatter", t)

    # c. naive global atomics (no replicated bins)
    saved = engine.CUDA_REPLICAS_1D, engine.CUDA_REPLICAS_2D
    try:
        engine.CUDA_REPLICAS_1D = engine.CUDA_REPLICAS_2D = 1
        t = C.timed(vh_call(vol, tf, view, nr, dense, dev), dev, reps)
    finally:
        engine.CUDA_REPLICAS_1D, engine.CUDA_REPLICAS_2D = saved
    record(
        cases,
        "c_naive_atomics",
        t,
        l1_vs_a=C.l1(t["last"].vh, base.vh),
        note="CUDA only: no bin replicas (CPU uses per-thread outputs either way)",
    )

    # d. deterministic mode
    det = MarchSettings(step=STEP, early_termination=0.0, sampling="array", skip_empty=False, deterministic=True)
    t = C.timed(vh_call(vol, tf, view, nr, det, dev), dev, reps)
    again = vh_call(vol, tf, view, nr, det, dev)()
    plain_again = vh_call(vol, tf, view, nr, dense, dev)()
    record(
        cases,
        "d_deterministic",
        t,
        l1_vs_a=C.l1(t["last"].vh, base.vh),
        bitwise_repeatable=bool(np.array_equal(again.vh, t["last"].vh) and np.array_equal(again.vh2d, t["last"].vh2d)),
        default_bitwise_repeatable=bool(
            np.array_equal(plain_again.vh, base.vh) and np.array_equal(plain_again.vh2d, base.vh2d)
        ),
    )

    # e. texture vs array sampling
    tex = MarchSettings(step=STEP, early_termination=0.0, sampling="texture", skip_empty=False)
    try:
        t = C.timed(vh_call(vol, tf, view, nr, tex, dev), dev, reps)
        record(
            cases,
            "e_texture",
            t,
            l1_vs_array=C.l1(t["last"].vh, base.vh),
            l1_2d_vs_array=C.l1(t["last"].vh2d, base.vh2d),
        )
    except Exception as e:
        skipped["e_texture"] = f"{type(e).__name__}: {e}"

    # f. PyTorch peer on CUDA
    why = torch_unavailable(dev)
    if why:
        skipped["f_torch_peer"] = why
        print(f"skipping the PyTorch peer: {why}", flush=True)
    else:
        try:
            import torch
            from peers.torch_vh import TorchVH

            peer = TorchVH(
                vol.data,
                vol.spacing,
                vol.origin,
                tf.value_range,
                np.stack([tf.opacity.a, tf.opacity.mu, tf.opacity.sigma], axis=1),
                base.settings["unit_distance"],
                gmax,
                device=f"cuda:{dev.ordinal}",
            )
            o, d = view.rays(nr, nr)
            o_t = torch.as_tensor(o.astype(np.float32), device=peer.device)
            d_t = torch.as_tensor(d.astype(np.float32), device=peer.device)
            ds = base.settings["step_world"]
            for name, scatter in (("f_torch_peer", "bincount"), ("f2_torch_peer_scatter_add", "scatter_add")):
                t = C.timed_torch(
                    lambda s=scatter: peer.histogram(o_t, d_t, ds, BINS, GBINS, chunk=args.chunk, scatter=s),
                    cfg["peer_reps"],
                )
                pvh, pvh2d = t["last"]
                record(
                    cases,
                    name,
                    t,
                    l1_vs_warp=C.l1(pvh, base.vh),
                    l1_2d_vs_warp=C.l1(pvh2d, base.vh2d),
                    chunk_rays=args.chunk,
                    scatter=scatter,
                    torch=torch.__version__,
                )
            torch.cuda.empty_cache()
        except Exception as e:  # a failing peer must not lose the warp numbers
            skipped["f_torch_peer"] = f"{type(e).__name__}: {e}"
            print(f"PyTorch peer failed: {skipped['f_torch_peer']}", flush=True)

    # g. CPU: warpvh vs the vectorised NumPy reference (float32)
    cn, cr = cfg["cpu_n"], cfg["cpu_rays"]
    cvol, ctf = dense_scene(cn)
    cview = ortho_z(cvol, cr)
    cpu = wp.get_device("cpu")
    tw = C.timed(vh_call(cvol, ctf, cview, cr, dense, cpu), cpu, max(cfg["cpu_reps"], 3))
    cg = tw["last"].settings["gradient_max"]

    def numpy_peer():
        return reference.march(
            cvol,
            ctf,
            cview,
            cr,
            cr,
            step=STEP,
            bins=BINS,
            gradient_bins=GBINS,
            gradient_max=cg,
            early_termination=0.0,
            dtype=np.float32,
        )

    tn = C.timed_host(numpy_peer, cfg["cpu_reps"])
    record(cases, "g_cpu_warp", tw, size=f"{cn}^3, {cr}x{cr} rays", cpu_threads=min(2, os.cpu_count() or 1))
    record(
        cases,
        "g_cpu_numpy_peer",
        tn,
        size=f"{cn}^3, {cr}x{cr} rays",
        l1_vs_warp=C.l1(tn["last"]["vh"], tw["last"].vh),
        l1_2d_vs_warp=C.l1(tn["last"]["vh2d"], tw["last"].vh2d),
    )

    # h. render with shading
    rn = cfg["render"]
    rcam = warpvh.Camera(azimuth=30.0, elevation=20.0)
    rview = rcam.place(vol, rn, rn)
    peaks = [(a, v, s) for v, a, s in suggested_tf("nested_shells")]
    rtf = warpvh.gaussians(peaks, value_range=(0.0, 1.0), color=SHELL_COLORS, name="shells")
    rset = MarchSettings(step=STEP)
    for name, the_tf in (("h_render_shaded", rtf), ("h_render_shaded_dense_tf", tf)):
        t = C.timed(
            lambda the_tf=the_tf: engine.march(
                vol, the_tf, [rview], rn, rn, settings=rset, render=True, shading=True, device=dev
            ),
            dev,
            reps,
        )
        tr = C.timed_host(
            lambda the_tf=the_tf: warpvh.render(vol, the_tf, rcam, size=rn, shading=True, step=STEP, device=dev),
            max(3, reps // 4),
            warmup=1,
        )
        record(cases, name, t, size=rn, render_api_ms=tr["ms"], mean_alpha=float(1 - t["last"].transmittance.mean()))

    # i. empty-space skipping on real data
    data_dir = C.find_data_dir(args.data)
    if data_dir is None:
        skipped["i_skip"] = f"no data folder (tried --data {args.data!r}, ../shared/data, shared/data)"
    else:
        sr = cfg["skip_rays"]
        specs = [
            (
                "cthead",
                "cthead_256x256x113_uint16_be.raw",
                (113, 256, 256),
                ">u2",
                (1.0, 1.0, 2.0),
                False,
                CTHEAD_PEAKS,
                CTHEAD_RANGE,
            ),
            (
                "engine",
                "engine_256x256x128_uint8.raw.gz",
                (128, 256, 256),
                "u1",
                (1.0, 1.0, 1.0),
                True,
                ENGINE_PEAKS,
                ENGINE_RANGE,
            ),
        ]
        for label, fname, shape, dt, spacing, gz, pk, vr in specs:
            path = data_dir / fname
            if not path.exists():
                skipped[f"i_skip_{label}"] = f"{path} missing"
                continue
            svol, how = C.load_ct(path, shape, dt, spacing, gz)
            stf = warpvh.gaussians(pk, value_range=vr, name=label)
            sview = warpvh.Camera(azimuth=30.0, elevation=20.0).place(svol, sr, sr)
            out = {}
            for skip in (False, True):
                s = MarchSettings(step=STEP, sampling="array", skip_empty=skip)
                out[skip] = C.timed(vh_call(svol, stf, sview, sr, s, dev), dev, reps)
            off, on = out[False], out[True]
            try:
                res = volume_resources(svol, dev)
                bricks = engine._brick_mask(res, engine.classified(svol, stf), stf, dev).numpy()
                visible = float(bricks.mean())
            except Exception:
                visible = None
            record(cases, f"i_{label}_skip_off", off, reader=how)
            record(
                cases,
                f"i_{label}_skip_on",
                on,
                speedup=off["ms"] / on["ms"],
                kernel_speedup=(C.march_kernel_ms(off) / C.march_kernel_ms(on)) if dev.is_cuda else None,
                l1_vs_off=C.l1(on["last"].vh, off["last"].vh),
                l1_2d_vs_off=C.l1(on["last"].vh2d, off["last"].vh2d),
                visible_brick_fraction=visible,
                rays=sr,
            )
    return {
        "cases": cases,
        "skipped": skipped,
        "config": {
            **cfg,
            "step": STEP,
            "bins": BINS,
            "gradient_bins": GBINS,
            "quick": args.quick,
            "dense_peaks": DENSE_PEAKS,
            "device": str(dev),
        },
    }


def torch_unavailable(dev) -> str | None:
    if not dev.is_cuda:
        return f"device {dev} is not CUDA (the PyTorch peer is a GPU peer)"
    try:
        import torch
    except ImportError as e:
        return f"torch is not installed ({e})"
    if not torch.cuda.is_available():
        return "torch has no CUDA"
    return None


def summary(cases: dict, cuda: bool) -> dict:
    def get(name, key="ms"):
        return cases.get(name, {}).get(key)

    key = "march_kernel_ms" if cuda else "ms"
    out = {"timing_basis": "GPU time of the march kernel" if cuda else "wall time per march call"}
    a, b, c = get("a_vh_1d2d", key), get("b_no_scatter", key), get("c_naive_atomics", key)
    out["vh_1d2d_ms"] = a
    out["vh_1d2d_wall_ms"] = get("a_vh_1d2d")
    out["no_scatter_ms"] = b
    out["analytic_tf_ms"] = get("a2_vh_analytic_tf", key)
    out["analytic_tf_l1"] = get("a2_vh_analytic_tf", "l1_vs_a")
    out["table_form"] = get("a2_vh_analytic_tf", "default_table_form")
    out["opacity_table_ms"] = get("a3_vh_opacity_table", key)
    out["vh_over_no_scatter"] = a / b if a and b else None
    out["naive_atomics_ms"] = c
    out["naive_over_vh"] = c / a if a and c else None
    d = get("d_deterministic", key)
    out["deterministic_over_default"] = d / a if a and d else None
    e = get("e_texture", key)
    out["texture_over_array"] = e / a if a and e else None
    out["texture_l1"] = get("e_texture", "l1_vs_array")
    peers = [v for v in (get("f_torch_peer"), get("f2_torch_peer_scatter_add")) if v]
    p = min(peers) if peers else None  # the faster of the two scatter forms is the peer
    out["torch_peer_ms"] = p
    out["torch_peer_scatter_add_ms"] = get("f2_torch_peer_scatter_add")
    out["warp_speedup_vs_torch_wall"] = p / get("a_vh_1d2d") if p else None
    out["warp_speedup_vs_torch_kernel"] = p / a if p and cuda and a else None
    out["torch_l1"] = get("f_torch_peer", "l1_vs_warp")
    gw, gn = get("g_cpu_warp"), get("g_cpu_numpy_peer")
    out["cpu_speedup_vs_numpy"] = gn / gw if gw and gn else None
    out["render_ms"] = get("h_render_shaded", key)
    out["render_dense_tf_ms"] = get("h_render_shaded_dense_tf", key)
    for label in ("cthead", "engine"):
        out[f"skip_speedup_{label}"] = get(f"i_{label}_skip_on", "speedup")
    return out


def print_table(cases: dict, skipped: dict, summ: dict) -> None:
    print(f"\n{'case':28s} {'wall ms':>10s} {'kernel ms':>10s}  notes")
    for name, c in cases.items():
        notes = []
        for k in (
            "l1_vs_array",
            "l1_vs_warp",
            "l1_vs_off",
            "l1_vs_a",
            "speedup",
            "mean_exit_T",
            "size",
            "bitwise_repeatable",
            "gsamples_per_s",
        ):
            if c.get(k) is not None:
                v = c[k]
                notes.append(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}")
        k = c.get("march_kernel_ms")
        print(f"{name:28s} {c['ms']:10.3f} {(f'{k:.3f}' if k else '-'):>10s}  {' '.join(notes)}")
    for name, why in skipped.items():
        print(f"{name:28s} skipped: {why}")
    print("\nsummary (" + summ["timing_basis"] + "):")
    for k, v in summ.items():
        if k != "timing_basis" and v is not None:
            print(f"  {k:32s} {v:.4g}" if isinstance(v, float) else f"  {k:32s} {v}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default=None, help="warp device (default: cuda:0 if present, else cpu)")
    ap.add_argument("--quick", action="store_true", help="small sizes: a CPU smoke run")
    ap.add_argument("--out", type=Path, default=None, help="JSON path (default benchmarks/results/engine-<dev>.json)")
    ap.add_argument("--data", default=None, help="folder with the shared data (default ../shared/data or shared/data)")
    ap.add_argument("--reps", type=int, default=0, help="timed repetitions per case (default 20, quick 3)")
    ap.add_argument("--n", type=int, default=0, help="edge of the nested-shells volume (default 256, quick 64)")
    ap.add_argument("--rays", type=int, default=0, help="rays per side of the VH cases (default 512, quick 128)")
    ap.add_argument("--chunk", type=int, default=65536, help="rays per chunk of the PyTorch peer")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    t0 = time.perf_counter()
    dev = resolve_device(args.device)
    meta = C.metadata(dev)
    res = run(args)
    summ = summary(res["cases"], dev.is_cuda)
    print_table(res["cases"], res["skipped"], summ)
    name = re.sub(r"[^a-z0-9]+", "-", dev.name.lower()).strip("-") + ("-quick" if args.quick else "")
    out = args.out or (C.RESULTS / f"engine-{name}.json")
    C.write_json(out, {"meta": meta, **res, "summary": summ, "total_s": time.perf_counter() - t0})
    print(f"\nwrote {out} ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
