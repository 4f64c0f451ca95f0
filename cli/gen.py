"""``warpvh gen``: write a synthetic `warpvh.data_gen` scene to a volume file."""

from __future__ import annotations

import click
from warpvh.cli.options import GEN_DTYPES, SCENES, cb_dims, cb_triple, json_opt, output_opt, overwrite_opt

VOLUME_EXTENSIONS = (".npy", ".npz", ".nrrd", ".raw")  # warpvh.io.WRITABLE_EXTENSIONS


@click.command(short_help="Write a synthetic scene (data_gen) to a volume file.")
@click.argument("scene", type=click.Choice(SCENES), metavar="SCENE")
@output_opt("Volume file: .nrrd, .npz, .npy, or .raw named name_XxYxZ_dtype.raw (with a JSON sidecar).")
@click.option("--size", default="64", show_default=True, callback=cb_dims, metavar="N|NXxNYxNZ", help="Grid size.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed (seeded scenes only).")
@click.option(
    "--dtype",
    type=click.Choice(GEN_DTYPES),
    default="float32",
    show_default=True,
    help="Voxel type: float32 in [0, 1]; uint16 0..4095 (CT units); uint8 0..255; int16 about HU.",
)
@click.option(
    "--spacing",
    callback=cb_triple,
    metavar="SX,SY,SZ",
    help="Voxel size stored in the file (not .npy, which holds the array only) [default: 1].",
)
@overwrite_opt
@json_opt
@click.pass_context
def gen(ctx, scene, output, size, seed, dtype, spacing, overwrite, as_json):
    """Write the data_gen SCENE to the volume file -o.

    SCENE is one of: nested_shells, nested_hemispheres, head_phantom, vortex, eccentric_blob, thin_shell,
    slab, constant.

    \b
    Examples:
      warpvh gen head_phantom --size 128 --dtype uint16 -o head.nrrd
      warpvh gen vortex --size 64x64x32 -o vortex_64x64x32_float32.raw
    """
    from warpvh.cli.helpers import cli_words, emit, library_errors, volume_summary
    from warpvh.cli.outputs import check_output, staged_outputs

    check_output(output, overwrite, VOLUME_EXTENSIONS)
    from warpvh.data_gen import make

    import warpvh
    from warpvh.io import _bare_stem, _ext, write_volume

    if spacing is not None and _ext(output) == ".npy" and tuple(spacing) != (1.0, 1.0, 1.0):
        raise click.BadParameter(
            "a .npy file holds the array only, not the spacing: write .npz, .nrrd or .raw (with its JSON sidecar)",
            param_hint="'--spacing'",
        )
    outputs = [output]
    if _ext(output) == ".raw":  # and its JSON sidecar (spacing, origin)
        outputs.append(output.with_name(_bare_stem(output) + ".json"))
        check_output(outputs[1], overwrite)
    with library_errors():
        data = make(scene, size, seed=seed, dtype=dtype)
        vol = warpvh.Volume(data, spacing=spacing if spacing is not None else 1.0, name=scene)
    # a .raw name that does not describe the volume is refused (a usage error); the raw file and its sidecar are
    # written under their own names into a hidden folder, then renamed into place together (or neither is)
    with library_errors(param_hint="'--output'"), cli_words(), staged_outputs() as stage:
        for sidecar in outputs[1:]:
            stage(sidecar, keep_name=True)
        write_volume(vol, stage(output, keep_name=True), overwrite=True)
    summary = {"command": "gen", "scene": scene, "seed": seed, "output": str(output), "volume": volume_summary(vol)}
    nx, ny, nz = vol.dims
    emit(ctx, summary, as_json, f"wrote {output} ({scene}, {nx}x{ny}x{nz} {vol.data.dtype})")
