"""``warpvh demo``: the whole job on a built-in head phantom, no download needed."""

from __future__ import annotations

from pathlib import Path

import click
from warpvh.cli.options import device_opt, json_opt, overwrite_opt

#: What the demo writes into DIR.
FILES = {
    "volume": "head_phantom.nrrd",
    "tf": "tf.json",
    "png": "render.png",
    "exr": "render.exr",
    "npz": "vh.npz",
    "plot": "vh.png",
    "plot2d": "vh2d.png",
    "summary": "summary.json",
}
#: The scene, its TF and the view.
SCENE, PRESET = "head_phantom", "ct-skin-muscle-bone"
CAMERA = {"azimuth": 35.0, "elevation": 25.0, "zoom": 1.4}
IMAGE_SIZE, RAYS, BINS, GRADIENT_BINS = (256, 256), (128, 128), 128, 64
BACKGROUND = (0.02, 0.02, 0.03, 1.0)
#: Sample spacing in voxels. On the default 96^3 phantom the TF's features need < 0.22 (`warpvh.engine.undersampling`):
#: the bone peak (x 0.66-0.81) is met only across the skull's one-voxel jump in value, which changes x by ~0.68 a
#: voxel; the library default, 0.5, hits or misses it and the skin-muscle ramp's top (x 0.258-0.264) at random.
STEP = 0.2
#: CT value intervals reported in the summary (the phantom's tissues, `warpvh.data_gen.STRUCTURE`).
TISSUES = {"skin and muscle": (1000.0, 1250.0), "vessels": (1250.0, 1650.0), "bone": (1650.0, 4096.0)}


def _shares(h) -> dict[str, float]:
    """Fraction of the visibility (and of the voxels) in each tissue interval, by bin centre."""
    import numpy as np

    centres = 0.5 * (h.value_edges[:-1] + h.value_edges[1:])
    vs, ds = max(float(h.vh.sum()), 1e-300), max(float(h.data_hist.sum()), 1e-300)
    out = {}
    for name, (lo, hi) in TISSUES.items():
        m = (centres >= lo) & (centres < hi)
        out[name] = {"visibility": float(np.sum(h.vh[m]) / vs), "voxels": float(np.sum(h.data_hist[m]) / ds)}
    return out


@click.command(short_help="Render, compute and plot VHs of a built-in head phantom.")
@click.option("--output", "-o", type=click.Path(path_type=Path, file_okay=False), default="demo-out",
              show_default=True, help="Folder for the results (created if missing).")  # fmt: skip
@click.option("--size", type=click.IntRange(16, 512), default=96, show_default=True, help="Phantom grid size.")
@device_opt
@overwrite_opt
@json_opt
@click.pass_context
def demo(ctx, output, size, device, overwrite, as_json):
    """Run the main job on a synthetic CT head (no download): write the phantom, its TF, a shaded render
    (PNG and EXR), the 1D and 2D visibility histograms (.npz) and both plots into DIR.

    \b
    Then try the same on the files it wrote, for example:
      warpvh histogram demo-out/head_phantom.nrrd -t ct-bone -o bone.npz --plot bone.png
    """
    import time

    from warpvh.cli.helpers import Progress, check_device, emit, library_errors, setup_warp
    from warpvh.cli.outputs import OutputError, check_folder, check_output, staged_outputs

    if output.exists() and not output.is_dir():
        raise OutputError(f"{output}: exists and is not a directory")
    paths = {k: output / v for k, v in FILES.items()}
    if output.is_dir():
        for p in paths.values():
            check_output(p, overwrite)
    else:  # made when the results are written
        check_folder(output.parent)
    with library_errors(param_hint="'--output'"):
        from warpvh.plot import require

        require()
    setup_warp(ctx)
    dev = check_device(device)
    t_start = time.perf_counter()
    with Progress(ctx, 6, "demo") as bar:
        from warpvh.data_gen import make

        import warpvh
        from warpvh.histogram_io import write_histogram
        from warpvh.image_io import write_image
        from warpvh.io import write_volume
        from warpvh.plot import plot_vh, plot_vh2d, save_figure
        from warpvh.tf_io import get_tf, write_tf

        vol = warpvh.Volume(make(SCENE, size, seed=0, dtype="uint16"), name=SCENE)
        tf = get_tf(PRESET)
        camera = warpvh.Camera(**CAMERA)
        settings = warpvh.MarchSettings(step=STEP)
        bar.step("phantom")
        t0 = time.perf_counter()
        image = warpvh.render(vol, tf, camera, size=IMAGE_SIZE, background=BACKGROUND, settings=settings, device=dev)
        t_render = time.perf_counter() - t0
        bar.step("rendered")
        t0 = time.perf_counter()
        h = warpvh.visibility_histogram(
            vol, tf, camera, rays=RAYS, bins=BINS, gradient_bins=GRADIENT_BINS, settings=settings, device=dev
        )
        t_vh = time.perf_counter() - t0
        bar.step("histograms")
        shares = _shares(h)
        label = f"{SCENE} {size}³ · {PRESET}"
        fig1 = plot_vh(h, tf, title=f"Visibility histogram — {label}", value_label="CT value")
        fig2 = plot_vh2d(h, tf, title=f"2D visibility histogram — {label}", value_label="CT value")
        bar.step("plots")
        summary = {
            "command": "demo", "output": str(output), "scene": SCENE, "size": size, "tf": PRESET, "step": STEP,
            "device": dev, "files": {k: str(p) for k, p in paths.items()}, "render_seconds": t_render,
            "histogram_seconds": t_vh, "rays_hit": h.rays_hit, "vh_sum": float(h.vh.sum()), "tissues": shares,
        }  # fmt: skip
        import json

        from warpvh.histogram_io import to_jsonable

        # every file is staged first, then all are renamed into place, or (on a failure, even during the renames,
        # or Ctrl-C) none: an --overwrite run leaves the old set or the new one, never a mix (`staged_outputs`
        # tells the residual window: a kill that cannot be caught during the renames themselves). DIR, if made
        # for this run, is removed again on failure.
        with library_errors(), staged_outputs() as stage:
            stage.mkdir(output)
            write_volume(vol, stage(paths["volume"]), overwrite=True)
            write_tf(tf, stage(paths["tf"]), overwrite=True)
            write_image(image, stage(paths["png"]), overwrite=True)
            write_image(image, stage(paths["exr"]), overwrite=True)
            write_histogram(h, stage(paths["npz"]), overwrite=True, meta={"scene": SCENE, "tf_spec": PRESET})
            save_figure(fig1, stage(paths["plot"]), overwrite=True)
            save_figure(fig2, stage(paths["plot2d"]), overwrite=True)
            stage(paths["summary"]).write_text(json.dumps(to_jsonable(summary), indent=2) + "\n")
        bar.step("written")
    summary["seconds"] = time.perf_counter() - t_start
    lines = [f"wrote {len(paths)} files to {output}/ in {summary['seconds']:.1f} s on {dev}:"]
    lines += [f"  {p.name}" for p in paths.values()]
    lines.append(f"visibility from azimuth {CAMERA['azimuth']:g}°, elevation {CAMERA['elevation']:g}° ({PRESET}):")
    for name, s in shares.items():
        lines.append(f"  {name:<16} {s['visibility']:6.1%} of the visibility, {s['voxels']:6.1%} of the voxels")
    lines.append(f"next: warpvh histogram {paths['volume']} -t ct-bone -o bone.npz --plot bone.png")
    emit(ctx, summary, as_json, "\n".join(lines))
