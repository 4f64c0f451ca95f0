"""Write and read visibility histograms: ``.npz``, ``.json`` and (1D only) ``.csv``.

Every format holds the same things:

- ``vh``: (nbins,) float64 visibility per value bin; ``data_hist``: (nbins,) float64 voxel counts;
- ``value_edges``: (nbins + 1,) bin edges in data units;
- ``vh2d``, ``data_hist2d``: (nbins, gbins) float64 indexed ``[value_bin, gradient_bin]`` and
  ``gradient_edges``: (gbins + 1,) in data units per world unit, when a 2D histogram was computed (absent
  otherwise; CSV never has them);
- ``meta``: every setting the histogram was computed with (`VisibilityHistogram.settings`, the per-ray
  bookkeeping ``rays_hit``, ``exit_transmittance``, ``dropped_visibility`` and whatever the caller adds), as
  JSON text in ``.npz``, a JSON object in ``.json`` and ``# meta: <json>`` on the first line of ``.csv``.

Writes go to a temporary file in the destination folder, then are renamed into place.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

import numpy as np

from warpvh.io import _atomic_write, _output_path

#: File endings `write_histogram` understands.
HISTOGRAM_EXTENSIONS = (".npz", ".json", ".csv")
FORMAT = "warpvh-visibility-histogram"
FORMAT_VERSION = 1
_ARRAYS = ("vh", "vh2d", "data_hist", "data_hist2d", "value_edges", "gradient_edges")
CSV_COLUMNS = ("bin", "value_lo", "value_hi", "vh", "vh_fraction", "data_hist", "data_fraction")


class HistogramFormatError(ValueError):
    """A file cannot be read as a visibility histogram."""


def to_jsonable(obj):
    """``obj`` with numpy scalars and arrays, tuples and paths turned into plain JSON types."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def histogram_meta(h, extra: dict | None = None) -> dict:
    """The settings and per-ray bookkeeping of a `VisibilityHistogram`, JSON-ready."""
    return to_jsonable({
        "format": FORMAT,
        "version": FORMAT_VERSION,
        **h.settings,
        "rays_hit": h.rays_hit,
        "exit_transmittance": h.exit_transmittance,
        "dropped_visibility": h.dropped_visibility,
        **(extra or {}),
    })  # fmt: skip


def _csv_text(h, meta: dict) -> str:
    buf = io.StringIO()
    buf.write("# meta: " + json.dumps(meta, sort_keys=True) + "\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    vh, data = np.asarray(h.vh, np.float64), np.asarray(h.data_hist, np.float64)
    vs, ds = vh.sum(), data.sum()
    e = np.asarray(h.value_edges, np.float64)
    for i in range(vh.size):
        w.writerow([i, repr(float(e[i])), repr(float(e[i + 1])), repr(float(vh[i])),
                    repr(float(vh[i] / vs)) if vs > 0 else "0.0", repr(float(data[i])),
                    repr(float(data[i] / ds)) if ds > 0 else "0.0"])  # fmt: skip
    return buf.getvalue()


def write_histogram(h, path: str | os.PathLike, *, overwrite: bool = False, meta: dict | None = None) -> Path:
    """Write a `VisibilityHistogram` atomically; the format comes from the ending (`HISTOGRAM_EXTENSIONS`).

    Args:
        h: the `VisibilityHistogram`.
        path: destination ``.npz``, ``.json`` or ``.csv`` file (CSV holds the 1D histogram only).
        overwrite: replace an existing file.
        meta: more JSON-serialisable settings to store (input file names, TF spec, ...).

    Returns:
        The path written.

    Raises:
        ValueError: unknown ending.
        FileExistsError: ``path`` exists and ``overwrite`` is False.
        FileNotFoundError: the destination folder does not exist.
    """
    path, ext = _output_path(path, HISTOGRAM_EXTENSIONS, overwrite)
    m = histogram_meta(h, meta)
    arrays = {k: np.asarray(getattr(h, k), dtype=np.float64) for k in _ARRAYS if getattr(h, k) is not None}
    if ext == ".npz":
        text = np.array(json.dumps(m, sort_keys=True))
        _atomic_write(path, lambda fh: np.savez_compressed(fh, meta=text, **arrays))
    elif ext == ".json":
        doc = {"meta": m, **{k: v.tolist() for k, v in arrays.items()}}
        _atomic_write(path, lambda fh: fh.write(json.dumps(doc).encode() + b"\n"))
    else:
        text = _csv_text(h, m)
        _atomic_write(path, lambda fh: fh.write(text.encode()))
    return path


def read_histogram(path: str | os.PathLike) -> dict:
    """Read a file written by `write_histogram`.

    Returns:
        dict with ``meta`` (dict) and the arrays present (float64 numpy arrays; see the module docstring).

    Raises:
        FileNotFoundError: no such file.
        HistogramFormatError: the file is not a warpvh histogram.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    ext = path.suffix.lower()
    try:
        if ext == ".npz":
            with np.load(path, allow_pickle=False) as f:
                out = {k: np.asarray(f[k], np.float64) for k in _ARRAYS if k in f}
                out["meta"] = json.loads(str(f["meta"]))
        elif ext == ".json":
            doc = json.loads(path.read_text())
            out = {k: np.asarray(doc[k], np.float64) for k in _ARRAYS if k in doc}
            out["meta"] = doc["meta"]
        elif ext == ".csv":
            lines = path.read_text().splitlines()
            if not lines or not lines[0].startswith("# meta: "):
                raise ValueError("missing '# meta:' line")
            rows = list(csv.DictReader(lines[1:]))
            col = {c: np.array([float(r[c]) for r in rows]) for c in CSV_COLUMNS}
            out = {"meta": json.loads(lines[0][len("# meta: ") :]), "vh": col["vh"], "data_hist": col["data_hist"],
                   "value_edges": np.append(col["value_lo"], col["value_hi"][-1:])}  # fmt: skip
        else:
            raise ValueError(f"unknown ending {ext!r}; use {', '.join(HISTOGRAM_EXTENSIONS)}")
    except (ValueError, KeyError, OSError, TypeError) as e:
        raise HistogramFormatError(f"{path.name}: not a warpvh histogram ({' '.join(str(e).split())})") from None
    if out["meta"].get("format") != FORMAT:
        raise HistogramFormatError(f"{path.name}: not a warpvh histogram (format {out['meta'].get('format')!r})")
    return out
