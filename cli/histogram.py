"""``warpvh histogram``: the visibility histogram of a volume under a TF from a viewpoint."""

from __future__ import annotations

from pathlib import Path

import click
from warpvh.cli.options import (
    MODES,
    camera_options,
    cb_size,
    device_option,
    independent_options,
    json_opt,
    march_options,
    output_opt,
    overwrite_opt,
    tf_options,
    volume_arg,
    volume_options,
)

HISTOGRAM_EXTENSIONS = (".npz", ".json", ".csv")  # warpvh.histogram_io.HISTOGRAM_EXTENSIONS
FIGURE_EXTENSIONS = (".png", ".pdf", ".svg")  # warpvh.plot.FIGURE_EXTENSIONS


@click.command(short_help="Compute 1D and 2D visibility histograms (and plot them).")
@volume_arg
@tf_options
@output_opt("Histogram file: .npz or .json (1D and 2D, with every setting) or .csv (1D only).")
@camera_options
@independent_options
@click.option("--rays", default="256x256", show_default=True, callback=cb_size, metavar="WxH", help="Ray grid.")
@click.option("--bins", type=int, default=256, show_default=True, help="Value bins.")
@click.option("--gradient-bins", type=int, default=64, show_default=True, help="Gradient-magnitude bins (2D).")
@click.option("--no-2d", is_flag=True, help="Skip the 2D (value x gradient magnitude) histogram.")
@click.option(
    "--mode",
    type=click.Choice(MODES),
    default="post",
    show_default=True,
    help="post: classify interpolated samples; fractional: split over the 8 voxels; nearest: nearest voxel.",
)
@march_options
@click.option("--deterministic/--no-deterministic", default=False, show_default=True,
              help="Bit-identical bins run to run on every device (int64 fixed point, ~1% slower on CUDA, whose "
                   "float atomics otherwise add in a launch-dependent order).")  # fmt: skip
@click.option(
    "--plot",
    "plot_path",
    type=click.Path(path_type=Path),
    metavar="PNG",
    help="Also plot the 1D VH over the opacity TF and the data histogram (paper fig. 1).",
)
@click.option(
    "--plot-2d",
    "plot2d_path",
    type=click.Path(path_type=Path),
    metavar="PNG",
    help="Also plot the 2D VH as a heat map over the 2D data histogram (paper fig. 4).",
)
@click.option("--log/--linear", "log_scale", default=False, show_default=True, help="Log scale of the 1D plot.")
@volume_options
@device_option(all_gpus=True)
@overwrite_opt
@json_opt
@click.pass_context
def histogram(ctx, volume, output, rays, bins, gradient_bins, no_2d, mode, step, plot_path, plot2d_path, log_scale,
              device, overwrite, as_json, **opts):  # fmt: skip
    """Compute the visibility histogram of VOLUME under the TF -t and write it to -o.

    The 1D histogram sums, per value bin, how much each sample contributes to the image (T * alpha);
    the 2D one also bins the gradient magnitude. Plots need matplotlib (pip install 'warpvh[plot]').

    View-independent histograms (paper section 3.3): --omni sums the VHs of --views viewpoints (the camera
    options --orthographic/--perspective, --fov and --zoom apply to each; --rays is per view); --radial
    marches rays inward from the bounding sphere or cylinder (--rays is azimuth x polar angle or height);
    --hybrid K sums radial VHs about K centres. --shard I/N computes one part of an --omni job; merge the
    parts with `warpvh merge`.

    \b
    Examples:
      warpvh histogram ../shared/data/tooth.nrrd -t tooth --view -y -o tooth-vh.npz --plot tooth-vh.png
      warpvh histogram ../shared/data/cthead_256x256x113_uint16_be.raw -t ct-skin-muscle-bone \\
          --view +y --no-2d --bins 128 -o head-vh.csv
      warpvh histogram ../shared/data/tooth.nrrd -t tooth --omni sphere --views 256 -o tooth-ovh.npz
      warpvh histogram ../shared/data/tooth.nrrd -t tooth --hybrid 8 -o tooth-hybrid.npz
      warpvh histogram ../shared/data/tooth.nrrd -t tooth --omni sphere --views 4096 \\
          --shard $SLURM_ARRAY_TASK_ID/64 -o parts/tooth.$SLURM_ARRAY_TASK_ID.npz   # after mkdir -p parts
    """
    import time

    from warpvh.cli.helpers import (
        Progress,
        check_device,
        check_independent,
        emit,
        independent_histogram,
        library_errors,
        make_camera,
        make_settings,
        make_viewset,
        read_inputs,
        setup_warp,
        volume_summary,
    )
    from warpvh.cli.outputs import check_distinct, check_not_inputs, check_output, input_files, staged_outputs

    if output.suffix.lower() == ".csv" and not no_2d and plot2d_path is None:
        if ctx.get_parameter_source("gradient_bins").name == "COMMANDLINE":
            raise click.UsageError("CSV holds the 1D histogram only; write .npz or .json for the 2D one, or drop "
                                   "--gradient-bins")  # fmt: skip
        no_2d = True
    if no_2d and plot2d_path is not None:
        raise click.UsageError("--plot-2d needs the 2D histogram; drop --no-2d")
    kind, shard = check_independent(ctx, opts), opts["shard"]
    if shard and (plot_path is not None or plot2d_path is not None):
        raise click.UsageError("--shard writes a partial result; plot the merged histogram instead")
    # a shard that is already there for the same job is kept (reruns resume), so it is not an overwrite
    check_output(output, overwrite or bool(shard), (".npz",) if shard else HISTOGRAM_EXTENSIONS)
    outputs, options = [output], ["'-o' / '--output'"]
    for path, opt in ((plot_path, "--plot"), (plot2d_path, "--plot-2d")):
        if path is not None:
            check_output(path, overwrite, FIGURE_EXTENSIONS, option=opt)
            outputs.append(path)
            options.append(f"'{opt}'")
    check_distinct(outputs, "-o, --plot and --plot-2d must be different files")
    check_not_inputs(list(zip(outputs, options, strict=True)), input_files(volume, opts))
    setup_warp(ctx)
    gbins = None if no_2d else gradient_bins
    with library_errors():
        from warpvh.histogram import check_bins

        check_bins(bins, gbins, mode, None)
    if plot_path is not None or plot2d_path is not None:
        from warpvh.plot import require

        with library_errors():
            require()
    camera, settings = make_camera(opts), make_settings(step, opts=opts)
    # with --scheduler, --device names the workers' device (None: each worker picks its own), checked there
    dev = device if opts["scheduler"] else check_device(device, allow_all=kind == "omni" and not shard)
    with Progress(ctx, 4, "histogram") as bar:
        vol, tf = read_inputs(volume, opts, settings, camera)
        bar.step("read")
        import warpvh
        from warpvh.histogram_io import write_histogram

        t0 = time.perf_counter()
        if shard:
            from warpvh.cli.helpers import write_shard

            write_shard(
                ctx,
                vol,
                tf,
                make_viewset(opts),
                shard,
                output,
                overwrite,
                opts,
                rays=rays,
                bins=bins,
                gradient_bins=gbins,
                mode=mode,
                settings=settings,
                device=dev,
                as_json=as_json,
                t0=t0,
            )
            return
        with library_errors():
            if kind is None:
                h = warpvh.visibility_histogram(vol, tf, camera, rays=rays, bins=bins, gradient_bins=gbins, mode=mode,
                                                settings=settings, device=dev)  # fmt: skip
            else:
                h = independent_histogram(kind, vol, tf, opts, rays=rays, bins=bins, gbins=gbins, mode=mode,
                                          settings=settings, device=dev)  # fmt: skip
        seconds = time.perf_counter() - t0
        bar.step("computed")
        meta = {"volume_path": str(volume), "volume_name": vol.name, "tf_spec": opts["tf_spec"],
                "tf_json": tf.to_dict(), "seconds": seconds}  # fmt: skip
        label = f"{vol.name} · {tf.name}"
        with library_errors(), staged_outputs() as stage:
            write_histogram(h, stage(output), overwrite=True, meta=meta)
            if plot_path is not None or plot2d_path is not None:
                from warpvh.plot import plot_vh, plot_vh2d, save_figure

                if plot_path is not None:
                    fig = plot_vh(h, tf, log=log_scale, title=f"Visibility histogram — {label}")
                    save_figure(fig, stage(plot_path), overwrite=True)
                if plot2d_path is not None:
                    fig = plot_vh2d(h, tf, title=f"2D visibility histogram — {label}")
                    save_figure(fig, stage(plot2d_path), overwrite=True)
            bar.step("written")
    hit = max(h.rays_hit, 1)
    where = f"dask workers {h.settings.get('workers')}" if opts["scheduler"] else dev
    summary = {"command": "histogram", "outputs": [str(p) for p in outputs], "volume": volume_summary(vol),
               "tf": opts["tf_spec"], "seconds": seconds, "rays_hit": h.rays_hit, "vh_sum": float(h.vh.sum()),
               "exit_transmittance": h.exit_transmittance, "dropped_visibility": h.dropped_visibility,
               "settings": h.settings}  # fmt: skip
    text = (f"wrote {', '.join(map(str, outputs))} ({bins} bins{'' if gbins is None else f' x {gbins}'}, "
            f"{rays[0]}x{rays[1]} rays, {where}, {seconds:.2f} s); {h.rays_hit} rays hit, "
            f"{float(h.vh.sum()) / hit:.1%} of their light absorbed")  # fmt: skip
    emit(ctx, summary, as_json, text)
