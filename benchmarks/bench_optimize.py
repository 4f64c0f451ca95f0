"""Benchmark of visibility-driven TF optimisation (issue 5): convergence, gradient cost, full-run time, effect.

Runs on the head phantom (uint16, 12-bit CT units) with a 16-Gaussian TF fitted to the ct-skin-muscle-bone
preset, importance on bone (1900-2600 CT), one view. Measures, in one process:

- convergence of CG, SD (and scipy L-BFGS-B when scipy is installed): energy per iteration and per second,
  iterations to within 1e-3 (relative) of each run's final energy and of the best final energy;
- the cost of one energy+gradient evaluation (both passes of the adjoint march) and of the energy alone, against
  one forward 1D VH march of the same rays (`warpvh.engine.Marcher.launch`);
- one full optimisation (CG to tolerance) wall time;
- the effect: normalised VH mass in the bone interval and E_S before and after, over a weight sweep from
  satisfaction to visibility (paper fig. 12);
- 2D widgets as the parameters: the preset as widgets over (value, |gradient|), bone share before and after, and
  its gradient cost against a fixed-2D-table peer.

Needs numpy and warp only (scipy optional). Writes ``benchmarks/results/optimize-<device>[-quick].json``.

    python benchmarks/bench_optimize.py --device cuda:0              # 256^3, 256x256 rays
    python benchmarks/bench_optimize.py --device cpu --quick         # 48^3, 48x48 rays
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, metadata, timed, write_json
from warpvh.data_gen import make

import warpvh
from warpvh.energy import VisibilityEnergy
from warpvh.engine import Marcher, MarchSettings
from warpvh.optimize import minimize
from warpvh.tf import PiecewiseLinear, TransferFunction, Widgets2D
from warpvh.tf_io import get_tf

BONE = (1900.0, 2600.0)
SWEEP = {"satisfaction": (10.0, 1.0, 1.0), "uniform": (1.0, 1.0, 1.0), "visibility": (1.0, 10.0, 1.0)}


def reach(E: np.ndarray, target: float, rel: float = 1e-3) -> int | None:
    ok = np.abs(E - target) <= rel * abs(target)
    return int(np.argmax(ok)) if ok.any() else None


def convergence(runs: dict) -> dict:
    """Per method: energy per iteration and per second, iterations to 1e-3 of its own and of the best final energy."""
    best = min(r.energy for r in runs.values())
    conv = {}
    for m, r in runs.items():
        E = r.energies
        conv[m] = {"reason": r.reason, "iterations": len(E) - 1, "evaluations": r.evaluations, "seconds": r.seconds,
                   "energy_initial": float(E[0]), "energy_final": float(E[-1]),
                   "iterations_to_1e-3_of_own_final": reach(E, E[-1]), "iterations_to_1e-3_of_best": reach(E, best),
                   "energies": E.tolist(), "times": [it.seconds for it in r.iterations]}  # fmt: skip
        print(f"  {m:5s}: E {E[0]:.5f} -> {E[-1]:.5f}, {len(E) - 1} it, {r.evaluations} evals, {r.seconds:.3f} s, "
              f"to 1e-3 of own final: {reach(E, E[-1])}, of best: {reach(E, best)}; {r.reason}")  # fmt: skip
    return conv


def sd_over_cg(conv: dict) -> float | str | None:
    """SD's iterations to 1e-3 of the best energy over CG's: None where CG never gets there, "never" where only SD
    does not."""
    cg, sd = (conv[m]["iterations_to_1e-3_of_best"] for m in ("cg", "sd"))
    return None if not cg else "never" if sd is None else sd / cg


def bone_share(vol, tf, camera, rays, settings, device) -> float:
    h = warpvh.visibility_histogram(vol, tf, camera, rays=rays, bins=256, gradient_bins=None, settings=settings,
                                    device=device)  # fmt: skip
    centres = 0.5 * (h.value_edges[1:] + h.value_edges[:-1])
    return float(h.normalized()[(centres >= BONE[0]) & (centres <= BONE[1])].sum())


def widgets_tf() -> TransferFunction:
    """The ct-skin-muscle-bone preset as 2D widgets over a flat 1D opacity: one widget per Gaussian at its value
    (widths at least 0.01), centred at g / g_max = 0.3, sigma_g 0.4."""
    preset = get_tf("ct-skin-muscle-bone")
    pre, n = preset.opacity, preset.opacity.a.size
    w = Widgets2D(pre.a, pre.mu, [0.3] * n, np.maximum(pre.sigma, 0.01), [0.4] * n)
    return replace(preset, opacity=PiecewiseLinear([0, 1], [1, 1]), opacity_2d=w)


def widgets_effect(vol, camera, view, args, settings, device) -> dict:
    """2D widgets as the parameters (optional in issue 5): bone share and E_S before and after CG from the widget
    TF, and the cost of its energy+gradient against the same TF with the widgets frozen into a fixed 2D table
    (the same march and |gradient| fetch, no widget adjoint) in the same run."""
    tf = widgets_tf()
    share0 = bone_share(vol, tf, camera, args.rays, settings, device)
    out = {"initial": {"bone_share": share0}, "widgets": tf.widgets.to_dict()}

    def problem(t, weights=(1.0, 1.0, 1.0), **kw):
        return VisibilityEnergy(vol, t, [view], args.rays, args.rays, weights=weights, importance=[BONE],
                                visibility=args.visibility, settings=settings, device=device, **kw)  # fmt: skip

    e = problem(tf)
    fixed = problem(replace(tf, opacity_2d=tf.table_2d().clip(0.0, 1.0)), gaussians=1)
    for key, energy in (("energy_gradient", e), ("energy_gradient_fixed_table", fixed)):
        out[key] = {k: v for k, v in timed(lambda en=energy: en(en.theta0), device, args.reps).items() if k != "last"}
    print(
        f"  widgets: energy+gradient {out['energy_gradient']['ms']:.2f} ms, fixed-table peer "
        f"{out['energy_gradient_fixed_table']['ms']:.2f} ms ({e.layout.size} vs {fixed.layout.size} parameters)"
    )
    for w in ((1.0, 1.0, 1.0), (100.0, 1.0, 1.0)):
        t = time.perf_counter()
        en = problem(tf, w)
        setup = time.perf_counter() - t
        r = minimize(en, method="cg", max_iter=args.max_iter, tol=1e-5)
        wp.synchronize_device(device)
        seconds = time.perf_counter() - t - setup
        p = r.iterations[-1]
        share = bone_share(vol, r.tf, camera, args.rays, settings, device)
        out[f"b1={w[0]:g}"] = {"bone_share": share, "E_S": p.satisfaction, "iterations": len(r.iterations) - 1,
                               "setup_s": setup, "seconds": seconds, "reason": r.reason,
                               "widgets": r.tf.widgets.to_dict()}  # fmt: skip
        print(f"  widgets, weights {w}: bone share {share0:.4f} -> {share:.4f}, E_S {p.satisfaction:.4g}, "
              f"{len(r.iterations) - 1} iterations, set-up {setup:.2f} s, CG {seconds:.2f} s")  # fmt: skip
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default=None)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--rays", type=int, default=256)
    ap.add_argument("--gaussians", type=int, default=16)
    ap.add_argument("--visibility", default="contribution", choices=("transmittance", "contribution"))
    ap.add_argument("--max-iter", type=int, default=100)
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--quick", action="store_true", help="48^3 volume, 48x48 rays")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.quick:
        args.size, args.rays, args.reps = 48, 48, 3
    wp.config.quiet = True
    wp.init()
    device = str(wp.get_device(args.device or ("cuda:0" if wp.is_cuda_available() else "cpu")))
    vol = warpvh.Volume(make("head_phantom", args.size, dtype="uint16"), name="head_phantom")
    tf = get_tf("ct-skin-muscle-bone")
    camera = warpvh.Camera(azimuth=30.0, elevation=10.0)
    view = camera.place(vol, args.rays, args.rays)
    settings = MarchSettings()
    out: dict = {"meta": metadata(device), "args": vars(args) | {"out": str(args.out)}, "bone_interval": BONE}

    def problem(weights=(1.0, 1.0, 1.0)):
        return VisibilityEnergy(vol, tf, [view], args.rays, args.rays, weights=weights, importance=[BONE],
                                visibility=args.visibility, gaussians=args.gaussians, settings=settings,
                                device=device)  # fmt: skip

    e = problem()
    out["problem"] = e.describe()
    # --- cost of one gradient vs one forward VH
    marcher = Marcher(vol, e.to_tf(e.theta0), [view], args.rays, args.rays, settings=settings, bins=256,
                      device=device)  # fmt: skip
    t_vh = timed(marcher.launch, device, args.reps)
    t_grad = timed(lambda: e._launch(e.theta0, True), device, args.reps)
    t_energy = timed(lambda: e._launch(e.theta0, False), device, args.reps)
    t_full = timed(lambda: e(e.theta0, grad=True), device, args.reps)
    # peers in the same run: the analytic model (every Gaussian per sample) for the march and the adjoint
    exact = replace(settings, tf_eval="analytic")
    marcher_a = Marcher(vol, e.to_tf(e.theta0), [view], args.rays, args.rays, settings=exact, bins=256,
                        device=device)  # fmt: skip
    e_a = VisibilityEnergy(vol, tf, [view], args.rays, args.rays, importance=[BONE], visibility=args.visibility,
                           gaussians=args.gaussians, settings=exact, device=device)  # fmt: skip
    t_vh_a = timed(marcher_a.launch, device, args.reps)
    t_grad_a = timed(lambda: e_a._launch(e_a.theta0, True), device, args.reps)
    (E_t, g_t, _), (E_a, g_a, _) = e(e.theta0), e_a(e_a.theta0)
    cost = {"forward_vh_ms": t_vh["ms"], "energy_and_gradient_ms": t_grad["ms"], "energy_only_ms": t_energy["ms"],
            "evaluation_with_host_terms_ms": t_full["ms"], "gradient_over_vh": t_grad["ms"] / t_vh["ms"],
            "uses_table": e.uses_table(e.theta0), "forward_vh_analytic_ms": t_vh_a["ms"],
            "energy_and_gradient_analytic_ms": t_grad_a["ms"], "table_energy_rel_error": abs(E_t - E_a) / abs(E_a),
            "table_gradient_rel_error": float(np.abs(g_t - g_a).max() / np.abs(g_a).max())}  # fmt: skip
    timings = (("forward_vh", t_vh), ("energy_and_gradient", t_grad), ("energy_and_gradient_analytic", t_grad_a))
    for name, t in timings:
        if "gpu_kernel_ms" in t:
            cost[f"{name}_gpu_kernel_ms"] = t["gpu_kernel_ms"]
    out["cost"] = cost
    print(f"[{device}] forward VH {t_vh['ms']:.2f} ms, energy+gradient {t_grad['ms']:.2f} ms "
          f"({cost['gradient_over_vh']:.2f}x, table model: {cost['uses_table']}), energy only {t_energy['ms']:.2f} ms; "
          f"analytic model: forward VH {t_vh_a['ms']:.2f} ms, energy+gradient {t_grad_a['ms']:.2f} ms; table vs "
          f"analytic: energy {cost['table_energy_rel_error']:.1e}, "
          f"gradient {cost['table_gradient_rel_error']:.1e}")  # fmt: skip

    # --- convergence
    methods = ["cg", "sd"]
    try:
        import scipy  # noqa: F401

        methods.append("lbfgs")
    except ImportError:
        out["lbfgs"] = "skipped: scipy not installed"
    runs = {}
    for m in methods:
        minimize(e, method=m, max_iter=2)  # warm-up (compiles, caches)
        runs[m] = minimize(e, method=m, max_iter=args.max_iter, tol=1e-7)
    out["convergence"] = convergence(runs)
    out["sd_over_cg_iterations"] = sd_over_cg(out["convergence"])
    # the same in the paper's raw parameters (scaling="none"), for the comparison with its fig. 11
    print("  raw parameters (scaling none):")
    raw = {m: minimize(e, method=m, max_iter=args.max_iter, tol=1e-7, scaling="none") for m in ("cg", "sd")}
    out["convergence_raw"] = convergence(raw)
    out["sd_over_cg_iterations_raw"] = sd_over_cg(out["convergence_raw"])

    # --- one full optimisation to tolerance, and the set-up of its problem (kernels cached)
    t = time.perf_counter()
    problem()
    setup = time.perf_counter() - t
    t = time.perf_counter()
    r = minimize(e, method="cg", max_iter=args.max_iter, tol=1e-5)
    wp.synchronize_device(device)
    out["full_optimisation"] = {"seconds": time.perf_counter() - t, "iterations": len(r.iterations) - 1,
                                "evaluations": r.evaluations, "reason": r.reason, "setup_s": setup}  # fmt: skip
    print(f"  full CG optimisation (tol 1e-5): {out['full_optimisation']['seconds'] * 1e3:.1f} ms, "
          f"{len(r.iterations) - 1} iterations; problem set-up {setup * 1e3:.0f} ms")  # fmt: skip

    # --- effect: weight sweep (fig. 12)
    share0 = bone_share(vol, tf, camera, args.rays, settings, device)
    sweep = {"initial": {"bone_share": share0}}
    for name, w in SWEEP.items():
        ew = problem(w)
        r = minimize(ew, method="cg", max_iter=args.max_iter, tol=1e-5)
        p = r.iterations[-1]
        share = bone_share(vol, r.tf, camera, args.rays, settings, device)
        sweep[name] = {"weights": w, "bone_share": share, "gain": share / share0 if share0 > 0 else None,
                       "E_S": p.satisfaction, "E_V": p.visibility, "iterations": len(r.iterations) - 1,
                       "tf": r.tf.to_dict()}  # fmt: skip
        print(f"  weights {w}: bone share {share0:.4f} -> {share:.4f} (x{share / max(share0, 1e-300):.1f}), "
              f"E_S {p.satisfaction:.4g}, E_V {p.visibility:.4g}")  # fmt: skip
    out["sweep"] = sweep
    out["widgets_2d"] = widgets_effect(vol, camera, view, args, settings, device)
    path = args.out or RESULTS / f"optimize-{device.replace(':', '')}{'-quick' if args.quick else ''}.json"
    write_json(path, out)
    print(f"wrote {path}")
    return out


if __name__ == "__main__":
    main()
