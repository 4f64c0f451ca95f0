"""``warpvh render``: a volume and a TF in, an EXR or PNG image out."""

from __future__ import annotations

import click
from warpvh.cli.options import (
    camera_options,
    cb_background,
    cb_positive,
    cb_size,
    device_opt,
    hemisphere_opt,
    json_opt,
    march_options,
    output_opt,
    overwrite_opt,
    tf_options,
    volume_arg,
    volume_options,
)

IMAGE_EXTENSIONS = (".exr", ".png")  # warpvh.image_io.IMAGE_EXTENSIONS


@click.command(short_help="Render a volume to an EXR or PNG image.")
@volume_arg
@tf_options
@output_opt(
    "Image file: .exr (float RGBA premultiplied, Z, transmittance, metadata) or .png (8-bit sRGB); "
    "with --views, the Cinema database folder to create."
)
@camera_options
@click.option("--views", type=int, callback=cb_positive, metavar="N",
              help="Render N viewpoints of a Fibonacci sphere into a Cinema database (-o NAME.cdb).")  # fmt: skip
@hemisphere_opt
@click.option(
    "--image-format",
    type=click.Choice(["png", "exr"]),
    default="png",
    show_default=True,
    help="--views: format of the database's images.",
)
@click.option("--size", default="512x512", show_default=True, callback=cb_size, metavar="WxH", help="Image size.")
@march_options
@click.option("--shading/--no-shading", default=True, show_default=True, help="Blinn-Phong shading (headlight).")
@click.option(
    "--jitter/--no-jitter",
    default=True,
    show_default=True,
    help="Start each ray at a seeded random offset within one step: noise instead of wood-grain banding.",
)
@click.option(
    "--background",
    default="transparent",
    show_default=True,
    callback=cb_background,
    metavar="NAME|R,G,B[,A]",
    help="Linear RGBA behind the volume: transparent, black, white or numbers.",
)
@click.option("--depth/--no-depth", default=True, show_default=True, help="EXR: write the Z channel.")
@click.option(
    "--transmittance/--no-transmittance", default=True, show_default=True, help="EXR: write the transmittance channel."
)
@volume_options
@device_opt
@overwrite_opt
@json_opt
@click.pass_context
def render(ctx, volume, output, size, step, shading, jitter, background, depth, transmittance, device, overwrite,
           as_json, views, hemisphere, image_format, **opts):  # fmt: skip
    """Render VOLUME under the transfer function -t to an image (-o).

    \b
    Examples:
      warpvh render ../shared/data/cthead_256x256x113_uint16_be.raw -t ct-bone --view +y -o head.png
      warpvh render ../shared/data/engine_256x256x128_uint8.raw.gz -t engine --azimuth 30 --elevation 20 \\
          --background black --size 800x600 -o engine.exr
      warpvh render ../shared/data/tooth.nrrd -t tooth --views 100 --size 256 -o tooth.cdb

    With --views N, renders N viewpoints of a Fibonacci sphere (--hemisphere: the upper half) into a Cinema
    database (Spec D: data.csv with phi,theta,FILE, and the images) that Cinema viewers open.
    """
    import time

    from warpvh.cli.helpers import (
        Progress,
        _given,
        check_device,
        check_image_memory,
        emit,
        library_errors,
        make_camera,
        make_settings,
        read_inputs,
        setup_warp,
        volume_summary,
    )
    from warpvh.cli.outputs import check_output, staged_outputs

    if views is not None:
        from warpvh.cli.helpers import render_sweep

        render_sweep(
            ctx,
            volume,
            output,
            views,
            hemisphere,
            image_format,
            size=size,
            step=step,
            jitter=jitter,
            shading=shading,
            background=background,
            device=device,
            overwrite=overwrite,
            as_json=as_json,
            opts=opts,
        )
        return
    if hemisphere:
        raise click.UsageError("--hemisphere needs --views")
    if _given(ctx, "image_format"):
        raise click.UsageError("--image-format needs --views (a single image's format is -o's extension)")
    check_output(output, overwrite, IMAGE_EXTENSIONS)
    check_image_memory(size)
    setup_warp(ctx)
    camera, settings, dev = make_camera(opts), make_settings(step, jitter, opts), check_device(device)
    with Progress(ctx, 4, "render") as bar:
        vol, tf = read_inputs(volume, opts, settings, camera)
        bar.step("read")
        import warpvh
        from warpvh.image_io import write_image

        t0 = time.perf_counter()
        with library_errors():
            image = warpvh.render(vol, tf, camera, size=size, shading=shading, background=background,
                                  settings=settings, device=dev)  # fmt: skip
        seconds = time.perf_counter() - t0
        bar.step("rendered")
        meta = {"volume_path": str(volume), "tf_spec": opts["tf_spec"]}
        with library_errors(), staged_outputs() as stage:
            write_image(image, stage(output), overwrite=True, depth=depth, transmittance=transmittance, metadata=meta)
        bar.step("written")
    summary = {"command": "render", "output": str(output), "volume": volume_summary(vol), "tf": opts["tf_spec"],
               "seconds": seconds, "settings": image.settings}  # fmt: skip
    w, h = size
    emit(ctx, summary, as_json, f"wrote {output} ({w}x{h}, {dev}, {seconds:.2f} s)")
