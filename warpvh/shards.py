"""Shards of an omni-directional histogram: split a view set into N deterministic parts, merge them back.

Histograms add up, so a job over many views (a SLURM job array, say) can compute shard I of N anywhere and
write a partial result; `merge_shards` adds the parts. Shard I owns the views ``i`` with ``i % N == I`` (0-based
I, interleaved so that every shard samples the whole sphere and costs about the same).

A shard file (``.npz``, written atomically: a temporary file in the same folder, then a rename) holds

- ``vh``, ``vh2d``: int64 fixed-point sums (value * the ``fixed_point_scale`` of ``march``) of the shard's views,
  ``tally``: (3,) int64 (rays that hit, fixed-point exit transmittance, fixed-point dropped visibility);
- ``data_hist``, ``data_hist2d``, ``value_edges``, ``gradient_edges``: as in a histogram file, so a merge needs
  no volume;
- ``meta``: JSON with the job (volume digest, value range, TF digest, view-set description, ray grid, bins,
  mode, march settings) and its digest ``job``, the shard ``index`` and ``count``, the views it holds and the
  settings of its march (device, g_max, ...).

Shards always march with deterministic bins (``MarchSettings(deterministic=True)``): their int64 sums are
exact, so the merge of any complete set of shards is bit-identical to a single uninterrupted run of
`warpvh.independent.omni_histogram` with the same deterministic settings. `run_shard` skips a shard whose
file already exists for the same job (so a killed job array resumes where it stopped); it refuses to replace
a shard of another job. Hidden ``.NAME.*.tmp.npz`` files next to the shards are leftovers of killed runs and
are never read. A file at a shard's path that is not a readable shard is never replaced either (it may be
something else that was given the wrong name); it must be removed (or, in the CLI, replaced with --overwrite).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import os
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from warpvh import __version__
from warpvh._checks import is_int
from warpvh.engine import MarchSettings, VisibilityHistogram
from warpvh.histogram_io import to_jsonable
from warpvh.independent import MAX_FIXED_RAYS, Partial, _common, finish, fixed_sum, march_views
from warpvh.io import _atomic_write
from warpvh.tf import TransferFunction
from warpvh.viewsets import MAX_VIEWS, ViewSet
from warpvh.volume import Volume

log = logging.getLogger("warpvh")

SHARD_FORMAT = "warpvh-shard"
SHARD_VERSION = 1
#: Most shards of one job (as many as a view set may hold views; more shards than views are empty).
MAX_SHARDS = MAX_VIEWS
#: Settings of a march that may differ between shards of one job (where and with what it ran).
PER_SHARD_SETTINGS = ("device", "warpvh")
_ARRAYS = ("vh", "vh2d", "tally", "data_hist", "data_hist2d", "value_edges", "gradient_edges")
_SPEC = re.compile(r"^\s*(\d+)\s*/\s*(\d+)\s*$")
#: The meta keys that describe the job (hashed into ``job``).
_JOB_KEYS = ("volume", "value_range", "tf", "views", "rays", "bins", "gradient_bins", "mode", "gradient_range",
             "settings")  # fmt: skip
#: The meta keys a shard file must have, and their JSON types.
_META_TYPES = {"job": str, "index": int, "count": int, "n_views": int, "views_total": int, "volume": str,
               "value_range": list, "tf": str, "views": dict, "rays": list, "bins": int,
               "gradient_bins": (int, type(None)), "mode": str, "gradient_range": (list, type(None)),
               "settings": dict, "march": dict}  # fmt: skip
#: The fixed-point sums (integer arrays).
_SUMS = ("vh", "vh2d", "tally")


class ShardError(ValueError):
    """Shards that cannot be merged (mismatched, duplicated, missing) or a file that is not a shard."""


class BadShardFile(ShardError):
    """A file that is not a shard this warpvh can read; ``why`` says what is wrong (``"not a ..."``)."""

    def __init__(self, path: str | os.PathLike, why: str):
        self.path, self.why = Path(path), why
        super().__init__(f"{self.path}: {why}")


def parse_shard(spec: str) -> tuple[int, int]:
    """``"I/N"`` -> (I, N) with 0 <= I < N."""
    m = _SPEC.match(str(spec))
    if not m:
        raise ValueError(f"shard must be I/N (e.g. 3/16, I counted from 0), got {spec!r}")
    i, n = int(m[1]), int(m[2])
    check_shard(i, n)
    return i, n


def check_shard(index: int, count: int) -> None:
    """Refuse anything but integers (Python or NumPy, as the other counts of the API) with 0 <= index < count <=
    `MAX_SHARDS`."""
    if not (is_int(count) and 1 <= count <= MAX_SHARDS and is_int(index) and 0 <= index < count):
        raise ValueError(f"shard index must be in [0, count) with 1 <= count <= {MAX_SHARDS}, "
                         f"got {index!r}/{count!r}")  # fmt: skip


def shard_indices(n_views: int, index: int, count: int) -> list[int]:
    """The views of shard ``index`` of ``count``: i % count == index, ascending."""
    check_shard(index, count)
    return list(range(index, n_views, count))


def shard_path(directory: str | os.PathLike, index: int, count: int, prefix: str = "ovh") -> Path:
    """``DIRECTORY/PREFIX.shard-IIIII-of-NNNNN.npz``."""
    return Path(directory) / f"{prefix}.shard-{index:05d}-of-{count:05d}.npz"


def job_description(volume: Volume, tf: TransferFunction, views: ViewSet, width: int, height: int, bins: int,
                    gradient_bins: int | None, mode: str, gradient_range, settings: MarchSettings) -> dict:  # fmt: skip
    """What must agree between the shards of one job, and its SHA-256 digest under ``job``."""
    from warpvh.engine import classified

    d = to_jsonable({
        "volume": volume.digest, "value_range": list(classified(volume, tf).value_range), "tf": tf.digest,
        "views": views.to_dict(), "rays": [width, height], "bins": bins, "gradient_bins": gradient_bins,
        "mode": mode, "gradient_range": None if gradient_range is None else list(gradient_range),
        "settings": dataclasses.asdict(settings),
    })  # fmt: skip
    d["job"] = _job_digest(d)
    return d


def _job_digest(meta: dict) -> str:
    """SHA-256 of the job keys of ``meta`` (the ``job`` of `job_description`)."""
    return hashlib.sha256(json.dumps({k: meta.get(k) for k in _JOB_KEYS}, sort_keys=True).encode()).hexdigest()


def _prepare(
    volume,
    tf,
    views,
    *,
    rays=128,
    bins=256,
    gradient_bins=64,
    mode="post",
    gradient_range=None,
    settings=None,
    device=None,
):
    """Validated (settings, width, height, job) of a shard job: the settings with deterministic bins."""
    if not isinstance(views, ViewSet):
        raise TypeError(f"views must be a warpvh.viewsets.ViewSet, got {type(views).__name__}")
    settings = dataclasses.replace(settings or MarchSettings(), deterministic=True)
    settings, width, height, bins, gradient_bins = _common(
        volume, tf, rays, bins, gradient_bins, mode, gradient_range, settings, {}
    )
    job = job_description(volume, tf, views, width, height, bins, gradient_bins, mode, gradient_range, settings)
    return settings, width, height, job


@dataclass
class Shard:
    """One shard's partial result in memory (see the module docstring for the file)."""

    meta: dict
    arrays: dict

    @property
    def index(self) -> int:
        return int(self.meta["index"])

    @property
    def count(self) -> int:
        return int(self.meta["count"])


def compute_shard(
    volume: Volume,
    tf: TransferFunction,
    views: ViewSet,
    index: int,
    count: int,
    *,
    rays: int | tuple[int, int] = 128,
    bins: int = 256,
    gradient_bins: int | None = 64,
    mode: str = "post",
    gradient_range: tuple[float, float] | None = None,
    settings: MarchSettings | None = None,
    device=None,
) -> Shard:
    """March the views of shard ``index`` of ``count`` (deterministic bins; arguments as `omni_histogram`)."""
    settings, width, height, job = _prepare(
        volume,
        tf,
        views,
        rays=rays,
        bins=bins,
        gradient_bins=gradient_bins,
        mode=mode,
        gradient_range=gradient_range,
        settings=settings,
    )
    check_shard(index, count)
    index, count = int(index), int(count)  # the meta is JSON
    idx = shard_indices(len(views), index, count)
    if len(idx) * width * height > MAX_FIXED_RAYS:  # a shard file holds int64 sums
        raise ValueError(f"shard {index}/{count} holds {len(idx)} views of {width}x{height} rays, more than the "
                         f"{MAX_FIXED_RAYS:.3g} rays whose sums a shard holds exactly: split the views into at least "
                         f"{-(-len(views) * width * height // MAX_FIXED_RAYS)} shards")  # fmt: skip
    kw = dict(settings=settings, bins=bins, gradient_bins=gradient_bins or 0, mode=mode,
              gradient_range=gradient_range)  # fmt: skip
    if idx:
        part = march_views(volume, tf, views.views(volume, width, height, idx), width, height, device=device, **kw)
    else:  # more shards than views: an empty shard still has the data histograms and the settings
        part = march_views(volume, tf, views.views(volume, 1, 1, [0]), 1, 1, device=device, **kw)
        part = dataclasses.replace(part, vh=np.zeros_like(part.vh) if part.vh is not None else None,
                                   vh2d=np.zeros_like(part.vh2d) if part.vh2d is not None else None,
                                   tally=np.zeros_like(part.tally), n_views=0, width=width, height=height)  # fmt: skip
    h = finish(volume, tf, part, bins, gradient_bins, mode, device, {})
    meta = to_jsonable({"format": SHARD_FORMAT, "version": SHARD_VERSION, **job, "index": index, "count": count,
                        "n_views": len(idx), "views_total": len(views), "march": part.settings,
                        "warpvh": __version__})  # fmt: skip
    arrays = {
        "vh": part.vh,
        "vh2d": part.vh2d,
        "tally": part.tally,
        "data_hist": h.data_hist,
        "data_hist2d": h.data_hist2d,
        "value_edges": h.value_edges,
        "gradient_edges": h.gradient_edges,
    }
    return Shard(meta, {k: np.asarray(v) for k, v in arrays.items() if v is not None})


def write_shard(shard: Shard, path: str | os.PathLike) -> Path:
    """Write atomically (replaces an existing file: callers decide; see `run_shard`)."""
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{path.parent}: no such directory")
    text = np.array(json.dumps(shard.meta, sort_keys=True))
    _atomic_write(path, lambda fh: np.savez(fh, meta=text, **shard.arrays))
    return path


def read_shard(path: str | os.PathLike) -> Shard:
    """Read a shard file.

    Raises:
        FileNotFoundError: no such file.
        ShardError: the file is not a complete warpvh shard.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    if not zipfile.is_zipfile(path):
        raise BadShardFile(path, "not a warpvh shard (not an .npz archive)")
    try:
        with np.load(path, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"]))
            arrays = {k: np.asarray(f[k]) for k in _ARRAYS if k in f}
    except (ValueError, KeyError, OSError, EOFError, TypeError, zipfile.BadZipFile) as e:
        raise BadShardFile(path, f"not a warpvh shard ({' '.join(str(e).split())})") from None
    if not isinstance(meta, dict) or meta.get("format") != SHARD_FORMAT:
        raise BadShardFile(path, "not a warpvh shard")
    problem = _meta_problem(meta) or _array_problem(meta, arrays)
    if problem:
        raise BadShardFile(path, f"not a valid shard ({problem})")
    return Shard(meta, arrays)


def _meta_problem(meta: dict) -> str | None:
    """What is wrong with the meta of a shard file (hand-edited, another version), or None."""
    if meta.get("version") != SHARD_VERSION:
        return f"format version {meta.get('version')!r}; this warpvh reads version {SHARD_VERSION}"
    for key, types in _META_TYPES.items():
        if key not in meta:
            return f"meta key {key!r} missing"
        value = meta[key]
        if not isinstance(value, types) or isinstance(value, bool):
            return f"meta key {key!r} has the wrong type {type(value).__name__}"
    if meta["job"] != _job_digest(meta):
        return "the job digest does not match the job it describes"
    index, count = meta["index"], meta["count"]
    if not 1 <= count <= MAX_SHARDS:
        return f"shard count {count} out of range [1, {MAX_SHARDS}]"
    if not 0 <= index < count:
        return f"shard index {index} out of range for {count} shards"
    if meta["bins"] < 1 or (meta["gradient_bins"] is not None and meta["gradient_bins"] < 1):
        return "bins and gradient_bins must be positive"
    # the view counts are not part of the job digest: they must agree with the view set and the shard's place
    total = meta["views"].get("n_views")
    if not isinstance(total, int) or isinstance(total, bool) or meta["views_total"] != total:
        return f"views_total {meta['views_total']} is not the view set's {total} views"
    expected = len(range(index, total, count))
    if meta["n_views"] != expected:
        return f"n_views {meta['n_views']}; shard {index}/{count} of {total} views holds {expected}"
    return None


def _array_problem(meta: dict, arrays: dict) -> str | None:
    """What is wrong with the arrays of a shard file (missing, extra, wrong shape or type), or None."""
    bins, gbins = meta["bins"], meta["gradient_bins"]
    shapes = {"vh": (bins,), "tally": (3,), "data_hist": (bins,), "value_edges": (bins + 1,)}
    if gbins:
        shapes |= {"vh2d": (bins * gbins,), "data_hist2d": (bins, gbins), "gradient_edges": (gbins + 1,)}
    for key in _ARRAYS:
        if key not in shapes:
            if key in arrays:
                return f"unexpected array {key!r} without gradient bins"
            continue
        if key not in arrays:
            return f"array {key!r} missing"
        a = arrays[key]
        if a.shape != shapes[key]:
            return f"array {key!r} has shape {a.shape}, expected {shapes[key]}"
        if a.dtype.kind not in ("i" if key in _SUMS else "iuf"):
            return f"array {key!r} has the wrong type {a.dtype}"
    return None


def run_shard(volume: Volume, tf: TransferFunction, views: ViewSet, index: int, count: int,
              path: str | os.PathLike, **kwargs) -> tuple[Path, bool]:  # fmt: skip
    """Compute shard ``index`` of ``count`` into ``path`` unless it is already there.

    A readable shard of the same job and index is kept (returns computed=False). Any other file is refused and
    left as it is: a shard of another job or index, and a file that is not a readable shard (another result
    given a shard's name, a truncated copy, a shard of another format version).

    Returns:
        (path, computed).

    Raises:
        ShardError: ``path`` holds a shard of another job or another index, or is not a readable shard.
    """
    path = Path(path)
    if path.exists():
        try:
            old = read_shard(path)
        except BadShardFile as e:
            raise ShardError(f"{path}: exists and is {e.why}; remove it or pass --overwrite to replace it") from None
        job = _prepare(volume, tf, views, **kwargs)[3]
        if old.meta["job"] != job["job"] or (old.index, old.count) != (index, count):
            raise ShardError(f"{path}: holds shard {old.index}/{old.count} of another job or index; "
                             "remove it or write elsewhere")  # fmt: skip
        log.info("%s: shard %d/%d already computed, skipped", path, index, count)
        return path, False
    shard = compute_shard(volume, tf, views, index, count, **kwargs)
    write_shard(shard, path)
    return path, True


def run_shards(volume: Volume, tf: TransferFunction, views: ViewSet, count: int, directory: str | os.PathLike,
               indices=None, prefix: str = "ovh", **kwargs) -> list[tuple[Path, bool]]:  # fmt: skip
    """`run_shard` for each of ``indices`` (default all) into ``directory`` (`shard_path` names)."""
    idx = range(count) if indices is None else indices
    return [run_shard(volume, tf, views, i, count, shard_path(directory, i, count, prefix), **kwargs) for i in idx]


def _key(meta: dict) -> dict:
    """What must agree between shards of one job (the job and the march settings that decide the samples)."""
    march = {k: v for k, v in meta.get("march", {}).items() if k not in PER_SHARD_SETTINGS}
    return {"job": meta.get("job"), "count": meta.get("count"), "march": march}


def _differences(a: dict, b: dict) -> list[str]:
    out = []
    for k in ("volume", "value_range", "tf", "views", "rays", "bins", "gradient_bins", "mode", "gradient_range",
              "settings", "count"):  # fmt: skip
        if a.get(k) != b.get(k):
            out.append(k)
    ma, mb = _key(a)["march"], _key(b)["march"]
    out += [f"march.{k}" for k in sorted(set(ma) | set(mb)) if ma.get(k) != mb.get(k)]
    return out or ["job"]


def merge_shards(paths, *, allow_missing: bool = False) -> tuple[VisibilityHistogram, dict]:
    """Add the shards at ``paths`` into one histogram.

    Args:
        paths: shard files (any order).
        allow_missing: merge an incomplete set (the result's settings list the missing shards) instead of
            refusing it.

    Returns:
        (histogram, report) where report has ``count``, ``merged`` (indices), ``missing`` (indices) and ``job``.

    Raises:
        ShardError: a file is not a shard, shards of different jobs (naming what differs), the same shard
            twice, or missing shards (listed) without ``allow_missing``.
        FileNotFoundError: a path does not exist.
    """
    paths = [Path(p) for p in paths]
    if not paths:
        raise ShardError("no shards to merge")
    shards = [read_shard(p) for p in paths]
    first, first_path = shards[0], paths[0]
    seen: dict[int, Path] = {}
    for s, p in zip(shards, paths):
        if _key(s.meta) != _key(first.meta):
            raise ShardError(f"{p} does not belong with {first_path}: different "
                             f"{', '.join(_differences(s.meta, first.meta))}")  # fmt: skip
        if s.index in seen:
            raise ShardError(f"shard {s.index}/{s.count} given twice: {seen[s.index]} and {p}")
        seen[s.index] = p
    count = first.count
    missing = [i for i in range(count) if i not in seen]
    if missing and not allow_missing:
        shown = ", ".join(map(str, missing[:20])) + (" ..." if len(missing) > 20 else "")
        raise ShardError(f"{len(missing)} of {count} shards missing: {shown}")
    order = sorted(range(len(shards)), key=lambda i: shards[i].index)
    total = {k: functools.reduce(fixed_sum, (shards[i].arrays[k].astype(np.int64) for i in order))
             for k in ("vh", "vh2d", "tally") if k in first.arrays}  # fmt: skip
    meta = first.meta
    part = Partial(vh=total.get("vh"), vh2d=total.get("vh2d"), tally=total["tally"], n_views=0, fixed=True,
                   settings=meta["march"], width=0, height=0)  # fmt: skip
    vh, vh2d = part.histograms()
    bins, gbins = meta["bins"], meta["gradient_bins"]
    a = first.arrays
    n_views = sum(int(s.meta["n_views"]) for s in shards)
    devices = sorted({str(s.meta.get("march", {}).get("device")) for s in shards})
    settings = {**meta["march"], "device": devices[0] if len(devices) == 1 else devices, "bins": bins,
                "gradient_bins": gbins, "mode": meta["mode"], "rays": meta["rays"], "n_views": n_views,
                "volume": meta["volume"], "value_range": meta["value_range"], "tf": meta["tf"],
                "histogram": "omni", "views": meta["views"],
                "shards": {"count": count, "merged": sorted(seen), "missing": missing}}  # fmt: skip
    h = VisibilityHistogram(
        vh=vh,
        vh2d=vh2d.reshape(bins, gbins) if vh2d is not None else None,
        data_hist=a["data_hist"].astype(np.float64),
        data_hist2d=a["data_hist2d"].astype(np.float64) if "data_hist2d" in a else None,
        value_edges=a["value_edges"].astype(np.float64),
        gradient_edges=a["gradient_edges"].astype(np.float64) if "gradient_edges" in a else None,
        rays_hit=int(part.tally[0]),
        exit_transmittance=float(part.tally[1]) / float(2**32),
        dropped_visibility=float(part.tally[2]) / float(2**32),
        settings=settings,
    )
    return h, {"count": count, "merged": sorted(seen), "missing": missing, "job": meta["job"]}
