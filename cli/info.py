"""``warpvh info``: what a volume file holds."""

from __future__ import annotations

import click
from warpvh.cli.options import json_opt, volume_arg, volume_options

#: Width of the text bars of the data histogram.
BAR_WIDTH = 40


def _summary(volume, bins: int) -> dict:
    import numpy as np

    data = volume.data
    lo, hi = volume.data_range
    # float64 edges over the data range; a constant (or unresolvable) range gets width 1 or more (a constant 1e7 or
    # 2^63 had been numpy's "too many bins" in the data's own dtype)
    tiny = abs(lo) * 2.0**-40
    edges = np.linspace(lo, hi if hi - lo > tiny else lo + max(1.0, tiny), bins + 1)
    flat, chunk = data.ravel(), 1 << 22
    counts = sum(np.histogram(flat[i : i + chunk].astype(np.float64), bins=edges)[0]
                 for i in range(0, flat.size, chunk))  # fmt: skip
    pct = np.percentile(data, [1, 5, 50, 95, 99])
    return {
        "voxels": int(data.size),
        "mean": float(data.mean(dtype=np.float64)),
        "std": float(data.std(dtype=np.float64)),
        "percentiles": {p: float(v) for p, v in zip(("1", "5", "50", "95", "99"), pct)},
        "zero_fraction": float(np.count_nonzero(data == 0) / data.size),
        "histogram": {"edges": edges.tolist(), "counts": counts.tolist()},
    }


def _digits(lo: float, hi: float, step: float) -> int:
    """Significant digits that tell values ``step`` apart in [lo, hi] (4 at least): a range far from 0 needs more."""
    import math

    big = max(abs(lo), abs(hi))
    return 4 if not (step > 0 and big > 0) else max(4, math.ceil(math.log10(big / step)) + 2)


def _orientation(rows) -> str:
    if rows is None:
        return "none stored"
    return "; ".join(", ".join(f"{c:g}" for c in r) for r in rows)


def _text(volume, s: dict) -> str:
    meta = getattr(volume, "meta", {})
    nx, ny, nz = volume.dims
    orient = meta.get("orientation")
    lo, hi = volume.data_range
    n = _digits(lo, hi, (hi - lo) / 1000)  # values to a thousandth of the range
    lines = [
        f"{meta.get('path', volume.name)}  ({meta.get('format', '?')})",
        f"  dims         {nx} x {ny} x {nz} (x, y, z), {s['voxels']:,} voxels",
        f"  dtype        {volume.data.dtype} (in file: {meta.get('dtype_in_file', '?')})",
        f"  spacing      {', '.join(f'{v:g}' for v in volume.spacing)}",
        f"  origin       {', '.join(f'{v:g}' for v in volume.origin)}",
        f"  orientation  {_orientation(orient)}",
        f"  value range  {lo:.{n}g} .. {hi:.{n}g}",
        f"  mean, std    {s['mean']:.{max(n, 6)}g}, {s['std']:.6g}",
        "  percentiles  " + ", ".join(f"{p}%: {v:.{n}g}" for p, v in s["percentiles"].items()),
        f"  zeros        {s['zero_fraction']:.2%}",
        "  histogram",
    ]
    counts, edges = s["histogram"]["counts"], s["histogram"]["edges"]
    top = max(max(counts), 1)
    n = _digits(edges[0], edges[-1], edges[1] - edges[0])
    for c, a, b in zip(counts, edges[:-1], edges[1:]):
        bar = "#" * round(BAR_WIDTH * c / top)
        lines.append(f"    {a:>10.{n}g} .. {b:<10.{n}g} {bar:<{BAR_WIDTH}} {c / s['voxels']:6.2%}")
    return "\n".join(lines)


@click.command(short_help="Dims, dtype, spacing, value range and histogram of a volume.")
@volume_arg
@volume_options
@click.option("--bins", type=click.IntRange(1, 1000), default=16, show_default=True,
              help="Bins of the printed data histogram.")  # fmt: skip
@json_opt
@click.pass_context
def info(ctx, volume, bins, as_json, **opts):
    """Describe VOLUME: grid, voxel type, spacing, orientation, value range and a data histogram.

    \b
    Example:
      warpvh info ../shared/data/cthead_256x256x113_uint16_be.raw
    """
    from warpvh.cli.helpers import emit, read_volume, volume_summary

    vol = read_volume(volume, opts)
    s = _summary(vol, bins)
    meta = getattr(vol, "meta", {})
    summary = {"command": "info", "volume": {**volume_summary(vol), "orientation": meta.get("orientation"),
                                             "dtype_in_file": meta.get("dtype_in_file")}, **s}  # fmt: skip
    emit(ctx, summary, as_json, _text(vol, s))
