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
    if isinstance(obj, np.generic):  # np.float64 is a float, but a NaN of it must become None too
        return to_jsonable(obj.item())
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
        ValueError: unknown ending, ``meta`` sets ``format`` or ``version``, or the histogram's arrays are not
            finite or their shapes disagree (`read_histogram` would refuse the file).
        FileExistsError: ``path`` exists and ``overwrite`` is False.
        FileNotFoundError: the destination folder does not exist.
    """
    path, ext = _output_path(path, HISTOGRAM_EXTENSIONS, overwrite)
    reserved = sorted({"format", "version"} & set(meta or {}))
    if reserved:
        raise ValueError(f"meta may not set {', '.join(reserved)} (the file's own format and version)")
    m = histogram_meta(h, meta)
    arrays = {k: np.asarray(getattr(h, k), dtype=np.float64) for k in _ARRAYS if getattr(h, k) is not None}
    try:  # what read_histogram would refuse is not written
        _check({"meta": m, **arrays})
    except HistogramFormatError as e:
        raise ValueError(f"{path.name}: not written, the histogram is inconsistent ({e})") from None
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

    The file is checked as a whole: ``meta`` a JSON object of this format (and a version this code reads), the
    arrays finite and of matching shapes (``vh`` and ``data_hist`` (nbins,), ``value_edges`` (nbins + 1,), the
    2D arrays all or none, as many bins as ``meta`` records) and, in a ``.csv``, one row per bin in order with
    adjoining edges, so that a truncated or edited file is refused rather than read short.

    Returns:
        dict with ``meta`` (dict) and the arrays present (float64 numpy arrays; see the module docstring).

    Raises:
        FileNotFoundError: no such file.
        HistogramFormatError: the file is not a warpvh histogram.
    """
    import tokenize
    import zipfile
    import zlib

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    ext = path.suffix.lower()
    try:
        if ext == ".npz":
            out = _read_npz(path)
        elif ext == ".json":
            out = _read_json(path)
        elif ext == ".csv":
            out = _read_csv(path)
        else:
            raise ValueError(f"unknown ending {ext!r}; use {', '.join(HISTOGRAM_EXTENSIONS)}")
        _check(out)
    except HistogramFormatError as e:
        raise HistogramFormatError(f"{path.name}: not a warpvh histogram ({e})") from None
    except (ValueError, KeyError, OSError, TypeError, EOFError, RecursionError, SyntaxError, tokenize.TokenError,
            zipfile.BadZipFile, zlib.error, csv.Error) as e:  # fmt: skip
        if isinstance(e, FileNotFoundError | PermissionError | IsADirectoryError):
            raise
        text = " ".join(str(e).split()) or type(e).__name__
        raise HistogramFormatError(f"{path.name}: not a warpvh histogram ({text})") from None
    return out


def _read_npz(path: Path) -> dict:
    loaded = np.load(path, allow_pickle=False)
    if isinstance(loaded, np.ndarray):
        raise HistogramFormatError("a .npy array, not a .npz (zip) archive")
    with loaded as f:
        if "meta" not in f.files:
            raise HistogramFormatError("no 'meta' member")
        out = {k: np.asarray(f[k], np.float64) for k in _ARRAYS if k in f.files}
        meta = f["meta"]
        if meta.dtype.kind != "U" or meta.ndim != 0:
            raise HistogramFormatError(f"'meta' is not JSON text ({meta.dtype} of shape {meta.shape})")
        out["meta"] = json.loads(str(meta))
    return out


def _read_json(path: Path) -> dict:
    doc = json.loads(path.read_text(encoding="utf-8-sig"))
    if not isinstance(doc, dict) or "meta" not in doc:
        raise HistogramFormatError("not a JSON object with a 'meta' member")
    out = {}
    for k in _ARRAYS:
        if k in doc:
            if not isinstance(doc[k], list) or None in np.ravel(np.asarray(doc[k], dtype=object)):
                raise HistogramFormatError(f"{k!r} is not a list of numbers")  # np.asarray(None, float) is NaN
            out[k] = np.asarray(doc[k], np.float64)
    out["meta"] = doc["meta"]
    return out


def _read_csv(path: Path) -> dict:
    lines = path.read_text(encoding="utf-8-sig").splitlines()
    if not lines or not lines[0].startswith("# meta: "):
        raise HistogramFormatError("missing '# meta:' line")
    reader = csv.DictReader(lines[1:])
    if tuple(reader.fieldnames or ()) != CSV_COLUMNS:
        raise HistogramFormatError(f"expected the columns {','.join(CSV_COLUMNS)}")
    rows = list(reader)
    for i, r in enumerate(rows):
        if None in r or None in r.values():
            raise HistogramFormatError(f"row {i + 1} does not have {len(CSV_COLUMNS)} values")
    col = {c: np.array([float(r[c]) for r in rows]) for c in CSV_COLUMNS}
    if not np.array_equal(col["bin"], np.arange(len(rows))):
        raise HistogramFormatError("the bins are not numbered 0, 1, 2, ... in order")
    if not np.array_equal(col["value_lo"][1:], col["value_hi"][:-1]):
        raise HistogramFormatError("a bin's value_lo is not the value_hi of the bin before")
    return {"meta": json.loads(lines[0][len("# meta: ") :]), "vh": col["vh"], "data_hist": col["data_hist"],
            "value_edges": np.append(col["value_lo"], col["value_hi"][-1:])}  # fmt: skip


def _check(out: dict) -> None:
    """The meta and the arrays of a histogram file agree with each other (`read_histogram`)."""
    meta = out["meta"]
    if not isinstance(meta, dict):
        raise HistogramFormatError(f"meta is a JSON {type(meta).__name__}, not an object")
    if meta.get("format") != FORMAT:
        raise HistogramFormatError(f"format {meta.get('format')!r}")
    version = meta.get("version")
    if not (isinstance(version, int) and not isinstance(version, bool) and 1 <= version <= FORMAT_VERSION):
        raise HistogramFormatError(f"version {version!r}; this warpvh reads version {FORMAT_VERSION}")
    for k in ("vh", "data_hist", "value_edges"):
        if k not in out:
            raise HistogramFormatError(f"no {k!r}")
    nb = out["vh"].shape[0] if out["vh"].ndim == 1 else 0
    shapes = {"vh": (nb,), "data_hist": (nb,), "value_edges": (nb + 1,)}
    two_d = [k for k in ("vh2d", "data_hist2d", "gradient_edges") if k in out]
    if two_d:
        if len(two_d) != 3:
            raise HistogramFormatError(f"{', '.join(two_d)} without the rest of the 2D histogram")
        gb = out["vh2d"].shape[1] if out["vh2d"].ndim == 2 else 0
        shapes |= {"vh2d": (nb, gb), "data_hist2d": (nb, gb), "gradient_edges": (gb + 1,)}
        if gb < 1:
            raise HistogramFormatError(f"vh2d has shape {out['vh2d'].shape}, not (bins, gradient bins)")
    if nb < 1:
        raise HistogramFormatError(f"vh has shape {out['vh'].shape}, not (bins,) with bins >= 1")
    for k, shape in shapes.items():
        if out[k].shape != shape:
            raise HistogramFormatError(f"{k} has shape {out[k].shape}, expected {shape}")
        if not np.isfinite(out[k]).all():
            raise HistogramFormatError(f"{k} holds NaN or Inf")
    for k, n in (("bins", nb), ("gradient_bins", shapes.get("vh2d", (0, None))[1])):
        recorded = meta.get(k)
        if n is not None and isinstance(recorded, int) and not isinstance(recorded, bool) and recorded != n:
            raise HistogramFormatError(f"{n} {k.replace('_', ' ')} where meta records {recorded}")
