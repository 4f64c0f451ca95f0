"""The target-visibility objective: ``E_V = KL(q || p(theta))`` (Ruiz et al. 2011, "Automatic transfer functions
based on informational divergence").

``p`` is the normalised 1D visibility histogram over ``nb`` value bins (the VH mass ``V_b``, summed over every
view, divided by its total ``S``) and ``q`` the user's target distribution over the same bins. Bins where
``q_b = 0`` add nothing (``0 log 0 = 0``). ``p`` is smoothed as ``p_b = (V_b / S + eps) / (1 + nb eps)``
(``eps = TARGET_EPS``): a target bin with no visibility costs ``q_b log(q_b (1 + nb eps) / eps)``, large but
finite. A VH with ``S = 0`` (a transparent TF) shows nothing: ``V / S`` is taken as 0, so ``p_b = eps / (1 + nb
eps)`` and ``E = sum_b q_b log(q_b (1 + nb eps) / eps)``, the largest value E takes (any visible sample lowers
it: E jumps at ``S = 0``, so an optimiser never settles on a TF that hides everything). The gradient there is
that of the smoothed ``p`` at ``V / S = 0`` with ``S = 1``, ``dE/dV_c = -q_c / eps``: finite, and downhill it
raises the bins that ``q`` wants.

The VH gradient: with ``u = V / S``, ``r_b = q_b / p_b``,
``dE/dV_c = -(r_c - sum_b r_b u_b) / ((1 + nb eps) S)``.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

import numpy as np

from warpvh._checks import is_int

#: Smoothing of the normalised VH (see the module docstring).
TARGET_EPS = 1e-6
#: Bins of ``target="uniform"`` unless given.
TARGET_BINS = 64
MAX_TARGET_BINS = 1 << 16
TARGET_EXTENSIONS = (".npy", ".json", ".csv")
#: Target files larger than this are refused unread (65536 weights take far less in any format).
MAX_TARGET_FILE_BYTES = 64 << 20


def target_distribution(target, bins: int | None = None) -> np.ndarray:
    """The target distribution q (float64, sums to 1) from bin weights or ``"uniform"``.

    Args:
        target: ``"uniform"``, or non-negative finite weights per value bin (not all 0), normalised here.
        bins: the number of bins nb (default: the weights' length, `TARGET_BINS` for "uniform"); weights of
            another length are refused.
    """
    if bins is not None and not (is_int(bins) and 2 <= bins <= MAX_TARGET_BINS):
        raise ValueError(f"target_bins must be an integer in [2, {MAX_TARGET_BINS}], got {bins!r}")
    if isinstance(target, str):
        if target != "uniform":
            raise ValueError(f"target must be 'uniform' or bin weights, got {target!r}")
        nb = TARGET_BINS if bins is None else int(bins)
        return np.full(nb, 1.0 / nb)
    try:
        q = np.asarray(target, dtype=np.float64)
    except OverflowError:  # a Python int beyond float64
        raise ValueError("target weights must be finite and >= 0") from None
    except (TypeError, ValueError):
        raise TypeError(f"target must be 'uniform' or a sequence of bin weights, got {type(target).__name__}") from None
    if q.ndim != 1:
        raise ValueError(f"target must be one weight per value bin (a 1D array), got shape {q.shape}")
    if not 2 <= q.size <= MAX_TARGET_BINS:
        raise ValueError(f"target must have between 2 and {MAX_TARGET_BINS} bins, got {q.size}")
    if bins is not None and q.size != bins:
        raise ValueError(f"target has {q.size} bins but target_bins is {bins}")
    if not np.isfinite(q).all() or q.min() < 0:
        raise ValueError("target weights must be finite and >= 0")
    if not q.max() > 0:
        raise ValueError("target weights are all 0: nothing to aim at")
    with np.errstate(over="ignore"):
        s = q.sum()
    if not np.isfinite(s):  # weights near the float64 maximum: their sum overflows, q / s would be all 0
        q = q / q.max()
        s = q.sum()
    return q / s


def kl_divergence(vh: np.ndarray, q: np.ndarray, eps: float = TARGET_EPS, grad: bool = True):
    """``KL(q || p)`` of the smoothed normalised VH p of raw bins ``vh`` and ``dKL/dvh`` (float64, or None)."""
    vh = np.asarray(vh, dtype=np.float64)
    nb = q.size
    s = float(vh.sum())
    u = vh / s if s > 0 else np.zeros(nb)
    z = 1.0 + nb * eps
    p = (u + eps) / z
    on = q > 0
    e = float((q[on] * (np.log(q[on]) - np.log(p[on]))).sum())
    if not grad:
        return e, None
    r = q / p
    g = -(r - float(r @ u)) / (z * (s if s > 0 else 1.0))
    return e, g


def read_target(path: str | os.PathLike) -> np.ndarray:
    """Bin weights from a file: ``.npy`` (a 1D array), ``.json`` (a list of numbers) or ``.csv`` (one column or one
    row of numbers, an optional header first), UTF-8 text with or without a byte-order mark. The weights are
    checked as `target_distribution` checks them (2 to `MAX_TARGET_BINS` finite weights >= 0, not all 0), with
    errors that name the file, but not normalised.

    Raises:
        FileNotFoundError/OSError: the file cannot be read; ValueError: it holds no valid list of weights.
    """
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in TARGET_EXTENSIONS:
        raise ValueError(f"{p.name}: unknown target format {ext or '(no extension)'!r}; use .npy, .json or .csv")
    size = p.stat().st_size
    if size > MAX_TARGET_FILE_BYTES:
        raise ValueError(f"{p.name}: {size / 2**20:.3g} MiB is too big for a target file (at most {MAX_TARGET_BINS} "
                         f"bins, {MAX_TARGET_FILE_BYTES >> 20} MiB)")  # fmt: skip
    w = _read_npy(p) if ext == ".npy" else _read_text(p, ext)
    try:
        target_distribution(w)
    except ValueError as e:
        raise ValueError(f"{p.name}: {e}") from None
    return w


def _read_npy(p: Path) -> np.ndarray:
    import tokenize

    try:
        a = np.load(p, allow_pickle=False)
    except (ValueError, EOFError, SyntaxError, tokenize.TokenError) as e:  # the header is Python text
        raise ValueError(f"{p.name}: not a NumPy .npy array ({' '.join(str(e).split())})") from None
    if not isinstance(a, np.ndarray):  # np.load opened a .npz (zip) archive
        a.close()
        raise ValueError(f"{p.name}: a .npz (zip) archive, not a .npy array")
    if a.dtype.kind not in "iuf" or a.ndim != 1:
        raise ValueError(f"{p.name}: expected a 1D numeric array, got {a.dtype} of shape {a.shape}")
    return a.astype(np.float64)


def _read_text(p: Path, ext: str) -> np.ndarray:
    try:
        text = p.read_text(encoding="utf-8-sig")  # a byte-order mark (spreadsheets write one) is not a header
    except UnicodeDecodeError as e:
        raise ValueError(f"{p.name}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    if ext == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"{p.name}: not valid JSON ({e.msg} at line {e.lineno})") from None
        except RecursionError:
            raise ValueError(f"{p.name}: not a JSON list of numbers (nested too deeply)") from None
        if not (isinstance(data, list) and all(isinstance(v, int | float) and not isinstance(v, bool) for v in data)):
            raise ValueError(f"{p.name}: expected a JSON list of numbers (one weight per bin)")
        try:
            return np.asarray(data, dtype=np.float64)
        except OverflowError:
            raise ValueError(f"{p.name}: a weight is beyond the float64 range (weights must be finite)") from None
    try:
        rows = [[c.strip() for c in r] for r in csv.reader(io.StringIO(text)) if any(c.strip() for c in r)]
    except csv.Error as e:
        raise ValueError(f"{p.name}: not CSV numbers ({e})") from None
    if rows and not _numbers(rows[0]):
        rows = rows[1:]  # a header
    if not rows or not all(_numbers(r) for r in rows):
        raise ValueError(f"{p.name}: expected CSV numbers, one per bin (one column or one row)")
    if len(rows) > 1 and any(len(r) != 1 for r in rows):
        raise ValueError(f"{p.name}: expected one column or one row of numbers, got {len(rows)} rows of several")
    return np.asarray([float(c) for r in rows for c in r], dtype=np.float64)


def _numbers(row: list[str]) -> bool:
    try:
        [float(c) for c in row]
    except ValueError:
        return False
    return bool(row)
