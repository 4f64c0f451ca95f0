"""``warpvh merge``: add the shards of an omni-directional histogram into one histogram file."""

from __future__ import annotations

from pathlib import Path

import click
from warpvh.cli.options import json_opt, output_opt, overwrite_opt

HISTOGRAM_EXTENSIONS = (".npz", ".json", ".csv")  # warpvh.histogram_io.HISTOGRAM_EXTENSIONS


@click.command(short_help="Merge the shards of a --shard I/N histogram job.")
@click.argument("parts", nargs=-1, required=True, type=click.Path(path_type=Path, dir_okay=False))
@output_opt("Histogram file: .npz or .json (1D and 2D) or .csv (1D only).")
@click.option("--allow-missing", is_flag=True, help="Merge an incomplete set of shards (the result lists the gaps).")
@overwrite_opt
@json_opt
@click.pass_context
def merge(ctx, parts, output, allow_missing, overwrite, as_json):
    """Add the shard files PARTS (from `warpvh histogram --omni ... --shard I/N`) into -o.

    Shards of different jobs (volume, TF, views, rays, bins, settings), the same shard twice and missing
    shards are refused. The merge of a complete set is bit-identical to one uninterrupted --deterministic run.

    \b
    Example:
      warpvh merge parts/tooth.*.npz -o tooth-ovh.npz
    """
    from warpvh.cli.helpers import emit, library_errors, shard_errors
    from warpvh.cli.outputs import check_output, staged_outputs

    check_not_an_input(output, parts)
    check_output(output, overwrite, HISTOGRAM_EXTENSIONS)
    log_2d = "the 2D histogram is not written to CSV" if output.suffix.lower() == ".csv" else None
    from warpvh.histogram_io import write_histogram
    from warpvh.shards import merge_shards

    with library_errors(), shard_errors():
        h, report = merge_shards(parts, allow_missing=allow_missing)
    with library_errors(), staged_outputs() as stage:
        write_histogram(h, stage(output), overwrite=True, meta={"merged_from": [str(p) for p in parts]})
    summary = {"command": "merge", "output": str(output), **report, "n_views": h.settings["n_views"],
               "rays_hit": h.rays_hit, "vh_sum": float(h.vh.sum())}  # fmt: skip
    gaps = f"; {len(report['missing'])} missing" if report["missing"] else ""
    note = f" ({log_2d})" if log_2d and h.vh2d is not None else ""
    emit(ctx, summary, as_json, f"merged {len(report['merged'])} of {report['count']} shards "
                                f"({h.settings['n_views']} views) into {output}{gaps}{note}")  # fmt: skip


def check_not_an_input(output: Path, parts) -> None:
    """Refuse an -o that is one of the shards (it would be replaced by the merge, even with --overwrite)."""
    from warpvh.cli.outputs import same_file

    for part in parts:
        if same_file(output, part):
            raise click.BadParameter(f"{output} is also one of the shards to merge; write the merged histogram "
                                     "elsewhere", param_hint="'-o' / '--output'")  # fmt: skip
