"""``warpvh optimize``: a visibility-driven TF (paper section 4) from a user TF, by exact-gradient optimisation."""

from __future__ import annotations

import contextlib
import re
from pathlib import Path

import click
from warpvh.cli.options import (
    NUMBER,
    OMNI_KINDS,
    RADIAL_KINDS,
    Real,
    camera_options,
    cb_positive,
    cb_size,
    cb_triple,
    device_opt,
    hemisphere_opt,
    is_number,
    json_opt,
    output_opt,
    overwrite_opt,
    step_opt,
    tf_eval_opt,
    tf_options,
    views_opt,
    volume_arg,
    volume_options,
)

#: `warpvh.optimize.METHODS`, `SCALINGS`, `warpvh.energy.MODULATION`, `VISIBILITY` (but "target": --target selects
#: it), `SATISFACTION`.
METHODS = ("cg", "sd", "lbfgs")
SCALINGS = ("width", "none")
MODULATION = ("none", "global", "per-gaussian")
VISIBILITY = ("transmittance", "contribution")
SATISFACTION = ("data", "uniform")
LOG_EXTENSIONS = (".json", ".csv")
#: warn where the optimised TF keeps less than this share of the important values' opacity
OPACITY_KEPT_WARNING = 0.05
PLOT_FILES = ("energy.png", "vh-before.png", "vh-after.png", "render-before.png", "render-after.png")
PLOT_RENDER_SIZE = 512
#: The library arguments of `warpvh.optimize.optimize` that its errors name, as this command's options.
OPTIMIZE_HINTS = {"freeze": "--freeze", "boxes": "--box", "direction": "--refine", "weights": "--weights",
                  "tol": "--tol", "importance": "--importance", "satisfaction_bins": "--satisfaction-bins"}  # fmt: skip


@contextlib.contextmanager
def _nothing_seen():
    """The energy's `NOTHING_SEEN` has three causes (importance, camera, rays): a usage error naming what to check,
    not the one option that `library_errors` would find in it (it had blamed --importance, given or not)."""
    try:
        yield
    except ValueError as e:
        from warpvh.energy import NOTHING_SEEN

        if not str(e).startswith(NOTHING_SEEN):
            raise
        raise click.UsageError(f"{NOTHING_SEEN}: check --importance, the camera (--view, --azimuth, --elevation, "
                               "--distance, --zoom; --omni, --radial, --center) and --rays") from None  # fmt: skip


def cb_weights(ctx, param, value):
    parts = [p for p in re.split(r"[,\s]+", value.strip()) if p]
    if len(parts) != 3 or not all(is_number(p) for p in parts):
        raise click.BadParameter(f"expected three comma-separated finite numbers b1,b2,b3, got {value!r}", param=param)
    w = tuple(float(p) for p in parts)
    if min(w) < 0 or max(w) == 0:
        raise click.BadParameter(f"weights must be >= 0 and not all 0, got {value!r}", param=param)
    return w


def cb_intervals(ctx, param, values):
    out = []
    for v in values:
        parts = [p for p in re.split(r"[,\s]+", v.strip()) if p]
        if len(parts) not in (2, 3) or not all(is_number(p) for p in parts):
            raise click.BadParameter(f"expected LO,HI[,WEIGHT] (finite numbers) in data units, got {v!r}", param=param)
        out.append(tuple(float(p) for p in parts))
    return out


def cb_boxes(ctx, param, values):
    out = {}
    for v in values:
        m = re.fullmatch(rf"\s*(\w+)\s*=\s*({NUMBER})\s*,\s*({NUMBER})\s*", v)
        if not (m and is_number(m[2]) and is_number(m[3])):
            raise click.BadParameter(
                f"expected NAME=LO,HI of finite numbers (e.g. a=0.05,1 or a2=0.1,0.5), got {v!r}", param=param
            )
        out[m[1]] = (float(m[2]), float(m[3]))
    return out


def cb_direction(ctx, param, value):
    """--refine: NAME (downhill along it) or a user direction NAME=V[,NAME=V...] (a dict)."""
    if value is None or "=" not in value:
        return value.strip() if value else value
    out = {}
    for part in value.split(","):
        m = re.fullmatch(rf"\s*(\w+)\s*=\s*({NUMBER})\s*", part)
        if not (m and is_number(m[2])):
            raise click.BadParameter(f"expected NAME or NAME=V[,NAME=V...] (e.g. a2 or a1=1,mu2=-0.5), got {value!r}",
                                     param=param)  # fmt: skip
        if m[1] in out:
            raise click.BadParameter(f"{m[1]} is given twice in {value!r}", param=param)
        out[m[1]] = float(m[2])
    return out


@click.command(short_help="Optimise a TF for the visibility of important values (paper section 4).")
@volume_arg
@tf_options
@output_opt("Optimised TF (warpvh-tf JSON); a ParaView preset is written next to it (.paraview.json).")
@click.option(
    "--weights",
    default="1,1,1",
    show_default=True,
    callback=cb_weights,
    metavar="B1,B2,B3",
    help="Weights of satisfaction E_S, visibility E_V and context E_C (eq. 12).",
)
@click.option(
    "--method",
    type=click.Choice(METHODS),
    default="cg",
    show_default=True,
    help="cg: Polak-Ribiere+ conjugate gradient; sd: steepest descent; lbfgs: scipy L-BFGS-B.",
)
@click.option(
    "--scaling",
    type=click.Choice(SCALINGS),
    default="width",
    show_default=True,
    help="Optimiser coordinates: width (centres and widths in units of each initial width) or none (raw, as in the "
    "paper).",
)
@click.option("--max-iter", type=click.IntRange(0, 100000), default=50, show_default=True, help="Iterations at most.")
@click.option(
    "--tol",
    type=Real(0.0, 1.0, hi_open=True),
    default=1e-5,
    show_default=True,
    help="Stop when the relative decrease per iteration stays below this (0: only when it is 0; 1 or more would "
    "stop any run after two iterations).",
)
@click.option(
    "--importance",
    multiple=True,
    callback=cb_intervals,
    metavar="LO,HI[,W]",
    help="Important data-value interval (repeatable); default: the TF's own opacity (paper eq. 10).",
)
@click.option(
    "--visibility",
    type=click.Choice(VISIBILITY),
    default="transmittance",
    show_default=True,
    help="transmittance: sum of w T (paper eq. 10; it rewards transparency everywhere, so it needs b1, --box or "
    "--importance to keep context: a TF left with < 5% of its important opacity is warned about); contribution: "
    "sum of w T alpha (the VH mass).",
)
@click.option(
    "--target",
    "target_spec",
    metavar="FILE|uniform",
    help="Target-visibility objective instead of --visibility: E_V = KL(q || p), the divergence of the normalised "
    "VH p (over the target's value bins, all views) from the distribution q of bin weights in FILE (.npy array, "
    ".json list or .csv column/row of numbers; normalised), or 'uniform'. Not with --importance.",
)
@click.option(
    "--target-bins",
    type=click.IntRange(2, 1 << 16),
    metavar="N",
    help="--target: value bins (default: the file's length; 64 for uniform).",
)
@click.option(
    "--satisfaction",
    type=click.Choice(SATISFACTION),
    default="data",
    show_default=True,
    help="E_S over the voxels (data histogram) or uniformly over values.",
)
@click.option("--satisfaction-bins", type=click.IntRange(2, 1 << 16), default=256, show_default=True, metavar="N",
              help="Value bins of E_S: 256 is within ~0.5% of the exact voxel mean on a 12-bit CT phantom, 4096 "
                   "exact for 12-bit data, at ~10x the host cost per evaluation.")  # fmt: skip
@click.option(
    "--gradient-modulation",
    type=click.Choice(MODULATION),
    default="none",
    show_default=True,
    help="Also optimise a gradient-magnitude exponent: one k, or one K_i per Gaussian (section 4.5).",
)
@click.option(
    "--box",
    "boxes",
    multiple=True,
    callback=cb_boxes,
    metavar="NAME=LO,HI",
    help="Context box for E_C (repeatable): a, mu, sigma, k, the 2D widgets' wa, wx, wg, wsx, wsg or one "
    "parameter (a2, sigma0, wx1, ...).",
)
@click.option(
    "--freeze",
    multiple=True,
    metavar="NAME",
    help="Keep parameters fixed (repeatable): a, mu, sigma, k, wa, wx, wg, wsx, wsg, a2, wsx0...",
)
@click.option("--gaussians", type=click.IntRange(1, 256), help="Fit this many Gaussians to a non-Gaussian TF first.")
@click.option(
    "--refine",
    "refine_along",
    metavar="NAME|NAME=V,...",
    callback=cb_direction,
    help="Instead of minimising: single-direction refinement (paper section 4.4), the first minimum of the "
    "energy downhill along these parameters (a, mu, sigma, k, a2, ...), or along a user direction (a1=1,mu2=-0.5), "
    "over --refine-steps scan points, bisected on the exact directional derivative. Not with --method, "
    "--max-iter, --tol, --scaling.",
)
@click.option(
    "--refine-steps", type=click.IntRange(1, 10000), default=16, show_default=True, help="--refine: scan points."
)
@camera_options
@click.option(
    "--omni",
    type=click.Choice(OMNI_KINDS),
    help="E_V over a viewpoint set on a sphere (Fibonacci) or a cylinder instead of one camera (paper section 3.3).",
)
@views_opt
@hemisphere_opt
@click.option("--heights", type=int, default=1, show_default=True, callback=cb_positive,
              help="--omni cylinder: rings of views at this many heights.")  # fmt: skip
@click.option(
    "--radial",
    type=click.Choice(RADIAL_KINDS),
    help="E_V over radial rays from the bounding sphere/cylinder inward, Jacobian-weighted (paper eq. 7), instead "
    "of a camera; --rays is azimuth x polar angle (or height).",
)
@click.option("--center", callback=cb_triple, metavar="X,Y,Z",
              help="--radial: centre in world units [default: the volume centre].")  # fmt: skip
@click.option(
    "--rays", default="128x128", show_default=True, callback=cb_size, metavar="WxH", help="Ray grid (per view)."
)
@step_opt
@tf_eval_opt
@click.option(
    "--log",
    "log_path",
    type=click.Path(path_type=Path),
    metavar="FILE",
    help="Convergence log: .json (everything) or .csv (one row per iteration).",
)
@click.option(
    "--plot",
    "plot_dir",
    type=click.Path(path_type=Path, file_okay=False),
    metavar="DIR",
    help="Write energy.png (energy vs iteration), vh-before.png / vh-after.png (the VH over the TF) and "
    f"render-before.png / render-after.png ({PLOT_RENDER_SIZE}^2, the camera options' view) into DIR.",
)
@volume_options
@device_opt
@overwrite_opt
@json_opt
@click.pass_context
def optimize(ctx, volume, output, weights, method, scaling, max_iter, tol, importance, visibility, target_spec,
             target_bins, satisfaction, satisfaction_bins, gradient_modulation, boxes, freeze, gaussians,
             refine_along, refine_steps, rays, step, log_path, plot_dir, device, overwrite, as_json,
             **opts):  # fmt: skip
    """Optimise the opacity of the TF -t for VOLUME seen by the camera and write it to -o.

    Minimises b1 E_S + b2 E_V + b3 E_C over a Gaussian mixture (eqs. 9-13), and the TF's 2D widgets where it has
    them, with exact gradients. With --omni,
    E_V sums over --views viewpoints (the camera options --orthographic/--perspective, --fov and --zoom apply to
    each; --rays is per view); with --radial, over radial rays about --center. With --target, E_V is the KL
    divergence of the normalised VH from a target distribution over value bins (Ruiz et al. 2011).

    \b
    Examples:
      warpvh optimize head.npy -t gaussians-4 -o head-opt.json --importance 0.5,0.7 --visibility contribution
      warpvh optimize ../shared/data/cthead_256x256x113_uint16_be.raw -t ct-skin-muscle-bone -o o.json \\
          --gaussians 16 --importance 1900,2600 --weights 1000,1,1
      warpvh optimize head.npy -t gaussians-4 -o head-omni.json --omni sphere --views 16 --visibility contribution
      warpvh optimize head.npy -t gaussians-4 -o head-flat.json --target uniform --target-bins 32
      warpvh optimize head.npy -t gaussians-4 -o head-kl.json --target wanted.csv --radial spherical
    """
    import time

    from warpvh.cli.helpers import (
        Progress,
        _given,
        check_device,
        check_independent,
        cli_words,
        emit,
        library_errors,
        log,
        make_camera,
        make_settings,
        make_viewset,
        read_inputs,
        setup_warp,
        volume_summary,
    )
    from warpvh.cli.outputs import (
        check_distinct,
        check_folder,
        check_not_inputs,
        check_output,
        input_files,
        staged_outputs,
    )

    kind = check_independent(ctx, {**opts, "hybrid": None, "shard": None, "scheduler": None})
    if refine_along is None and _given(ctx, "refine_steps"):
        raise click.UsageError("--refine-steps needs --refine")
    clash = [f"--{n.replace('_', '-')}" for n in ("method", "max_iter", "tol", "scaling") if _given(ctx, n)]
    if refine_along is not None and clash:
        raise click.UsageError(f"--refine searches one direction instead of minimising: drop {', '.join(clash)}")
    viewset = make_viewset(opts) if kind == "omni" else None
    radial = opts["radial"]
    target = _target(ctx, target_spec, target_bins)
    check_output(output, overwrite, (".json",))
    preset = output.with_name(output.stem + ".paraview.json")
    outputs = [output, preset]
    check_output(preset, overwrite, (".json",))
    if log_path is not None:
        check_output(log_path, overwrite, LOG_EXTENSIONS, option="--log")
        outputs.append(log_path)
    plots = []
    if plot_dir is not None:
        from warpvh.plot import require

        with library_errors():
            require()
        plots = [plot_dir / n for n in PLOT_FILES]
        if plot_dir.is_dir():
            for p in plots:
                check_output(p, overwrite, (".png",), option="--plot")
        else:  # made only when the plots are written (in an existing folder), so a refused run leaves nothing
            check_folder(plot_dir.parent)
        outputs += plots
    check_distinct(outputs, "-o, its ParaView preset, --log and --plot files must be different")
    options = ["'-o' / '--output'"] * 2 + ["'--log'"] * (log_path is not None) + ["'--plot'"] * len(plots)
    target_file = Path(target_spec) if target_spec not in (None, "uniform") else None
    check_not_inputs(list(zip(outputs, options, strict=True)), input_files(volume, opts, target_file))
    setup_warp(ctx)
    camera, settings, dev = make_camera(opts), make_settings(step, opts=opts), check_device(device)
    vol, tf = read_inputs(volume, opts, settings, camera)
    with library_errors():
        views = None if radial else camera if viewset is None else viewset.views(vol, *rays)
    n_views = 1 if viewset is None else len(viewset)

    from warpvh.optimize import optimize as run_optimize
    from warpvh.tf_io import write_paraview, write_tf

    with Progress(ctx, max_iter + 1 if refine_along is None else refine_steps + 2, "optimize") as bar:

        def step_cb(it):
            bar.step(f"iteration {it.iteration}: E = {it.energy:.6g}")

        t0 = time.perf_counter()
        with library_errors(hints=OPTIMIZE_HINTS), cli_words(), _nothing_seen():
            r = run_optimize(vol, tf, views, rays=rays, weights=weights, method=method, scaling=scaling,
                             max_iter=max_iter, tol=tol, importance=importance or None,
                             visibility=None if target is not None else visibility,
                             target=target, target_bins=target_bins, satisfaction=satisfaction,
                             satisfaction_bins=satisfaction_bins,
                             modulation=gradient_modulation, boxes=boxes, freeze=freeze, gaussians=gaussians,
                             radial=radial, center=opts["center"], settings=settings, device=dev,
                             callback=step_cb, refine_along=refine_along, refine_steps=refine_steps)  # fmt: skip
        seconds = time.perf_counter() - t0
    if viewset is not None:
        r.problem["viewset"] = viewset.to_dict()  # the log names the view set (and its n_views)
    with library_errors(), staged_outputs() as stage:
        write_tf(r.tf, stage(output), overwrite=True)
        write_paraview(r.tf, stage(preset), overwrite=True)
        if log_path is not None:
            text = r.log_csv() if log_path.suffix.lower() == ".csv" else r.log_json()
            stage(log_path).write_text(text)
        if plots:
            stage.mkdir(plot_dir)  # removed again if the run fails while it is empty
            seen = ("radial", radial, opts["center"]) if radial else camera if viewset is None else viewset
            _plots(vol, tf, r, seen, camera, rays, settings, dev, plots, stage)
    if r.opacity_kept is not None and r.opacity_kept < OPACITY_KEPT_WARNING:
        transmittance = r.problem.get("visibility") == "transmittance"
        log.warning(
            f"the optimised TF keeps {r.opacity_kept:.1%} of the important values' opacity"
            + (" (E_V's transmittance form rewards transparency, theirs included)" if transmittance else "")
            + ": for context raise b1 (--weights) or bound the opacities (--box a=LO,HI, paper eq. 11)"
            + (", or use --visibility contribution" if transmittance else "")
        )
    summary = {"command": "optimize", "outputs": [str(p) for p in outputs], "volume": volume_summary(vol),
               "tf": opts["tf_spec"], "target": target_spec, "method": r.method, "seconds": seconds, "reason": r.reason,
               "converged": r.converged,
               "iterations": len(r.iterations) - 1, "evaluations": r.evaluations, "n_views": n_views,
               "energy_initial": r.iterations[0].energy, "energy_final": r.energy, "opacity_kept": r.opacity_kept,
               "problem": r.problem}  # fmt: skip
    rays_text = f"{radial} radial rays" if radial else f"{n_views} view{'s' * (n_views > 1)}"
    text = (
        f"wrote {', '.join(map(str, outputs))}: E {r.iterations[0].energy:.6g} -> {r.energy:.6g} in "
        f"{len(r.iterations) - 1} iterations ({r.evaluations} evaluations, {rays_text}, {seconds:.2f} s, {dev}); "
        f"{r.reason}"
    )
    emit(ctx, summary, as_json, text)


def _target(ctx, spec: str | None, bins: int | None):
    """The --target distribution (None without it): 'uniform' or the bin weights of a file, validated."""
    from warpvh.cli.helpers import _given, library_errors

    if spec is None:
        if bins is not None:
            raise click.UsageError("--target-bins needs --target")
        return None
    for name, why in (("visibility", "--target replaces --visibility (E_V is the KL divergence)"),
                      ("importance", "--target weighs the VH bins; --importance is not used with it")):  # fmt: skip
        if _given(ctx, name):
            raise click.UsageError(f"{why}: drop --{name}")
    from warpvh.target import read_target, target_distribution

    with library_errors(param_hint="'--target'"):
        weights = "uniform" if spec == "uniform" else read_target(Path(spec))
        try:
            target_distribution(weights, bins)
        except ValueError as e:  # the file's length against --target-bins: name the file
            raise ValueError(str(e) if spec == "uniform" else f"{Path(spec).name}: {e}") from None
    return weights


def _plots(vol, tf0, r, camera, render_camera, rays, settings, dev, paths, stage):
    """Energy vs iteration (paper fig. 11), the VH over the TF before and after (omni-directional for a set,
    radial for ``("radial", kind, center)``) and renders before and after from ``render_camera``, each written to
    ``stage(path)`` (staged as it is written, so that a write error names its file)."""
    import warpvh
    from warpvh.image_io import write_image
    from warpvh.plot import _matplotlib, plot_vh, save_figure
    from warpvh.viewsets import ViewSet

    _, Figure = _matplotlib()
    fig = Figure(figsize=(5, 3.5))
    ax = fig.add_subplot()
    ax.plot([it.iteration for it in r.iterations], [it.energy for it in r.iterations], marker="o", ms=3)
    ax.set_xlabel("iteration")
    ax.set_ylabel("energy")
    ax.set_title(f"{r.method}: {r.reason}", fontsize=8)
    save_figure(fig, stage(paths[0]), overwrite=True)
    for tf, path, label in ((tf0, paths[1], "before"), (r.tf, paths[2], "after")):
        if isinstance(camera, tuple):
            h = warpvh.radial_histogram(vol, tf, camera[1], camera[2], rays=rays, gradient_bins=None,
                                        settings=settings, device=dev)  # fmt: skip
        elif isinstance(camera, ViewSet):
            h = warpvh.omni_histogram(vol, tf, camera, rays=rays, gradient_bins=None, settings=settings, device=dev)
        else:
            h = warpvh.visibility_histogram(vol, tf, camera, rays=rays, gradient_bins=None, settings=settings,
                                            device=dev)  # fmt: skip
        save_figure(plot_vh(h, tf, title=f"Visibility histogram, {label}"), stage(path), overwrite=True)
    for tf, path in ((tf0, paths[3]), (r.tf, paths[4])):
        image = warpvh.render(vol, tf, render_camera, size=PLOT_RENDER_SIZE, step=settings.step, device=dev)
        write_image(image, stage(path), overwrite=True)
