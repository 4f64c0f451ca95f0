"""Shared helpers of the benchmarks: timing, metadata, histogram errors, test scenes and data files."""

from __future__ import annotations

import gzip
import json
import os
import platform
import statistics
import subprocess
import time
from pathlib import Path

import numpy as np
import warp as wp

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "benchmarks" / "results"


def timed(fn, device, reps: int, warmup: int = 1) -> dict:
    """Median wall time of ``fn()`` over ``reps`` calls after ``warmup`` calls (compiles happen there).

    Each call is bracketed by ``wp.synchronize_device``. On CUDA a second set of ``reps`` calls records the
    GPU time of every kernel launched (Warp's CUDA activity timing), reported per call by kernel name.

    Returns:
        {"ms": median wall ms, "ms_min", "reps", "kernels_ms": {name: median GPU ms per call} (CUDA only),
        "gpu_kernel_ms": median summed GPU kernel ms per call (CUDA only), "last": the last return value}.
    """
    dev = wp.get_device(device)
    out = None
    for _ in range(warmup):
        out = fn()
    wp.synchronize_device(dev)
    walls = []
    for _ in range(reps):
        wp.synchronize_device(dev)
        t = time.perf_counter()
        out = fn()
        wp.synchronize_device(dev)
        walls.append((time.perf_counter() - t) * 1e3)
    res = {"ms": statistics.median(walls), "ms_min": min(walls), "reps": reps, "last": out}
    if dev.is_cuda:
        per_name: dict[str, list[float]] = {}
        totals = []
        for _ in range(reps):
            wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
            fn()
            results = wp.timing_end()
            call: dict[str, float] = {}
            for r in results:
                call[r.name] = call.get(r.name, 0.0) + r.elapsed
            for k, v in call.items():
                per_name.setdefault(k, []).append(v)
            totals.append(sum(call.values()))
        res["kernels_ms"] = {k: statistics.median(v) for k, v in per_name.items()}
        res["gpu_kernel_ms"] = statistics.median(totals)
    return res


def march_kernel_ms(t: dict) -> float | None:
    """GPU time of the march kernel alone (CUDA), from `timed`'s per-kernel times."""
    ks = t.get("kernels_ms") or {}
    vals = [v for k, v in ks.items() if "march" in k]
    return sum(vals) if vals else None


def sync_torch():
    import torch

    if torch.cuda.is_available():
        torch.cuda.synchronize()


def timed_torch(fn, reps: int, warmup: int = 1) -> dict:
    """Median wall time of a torch function, bracketed by ``torch.cuda.synchronize``."""
    out = None
    for _ in range(warmup):
        out = fn()
    walls = []
    for _ in range(reps):
        sync_torch()
        t = time.perf_counter()
        out = fn()
        sync_torch()
        walls.append((time.perf_counter() - t) * 1e3)
    return {"ms": statistics.median(walls), "ms_min": min(walls), "reps": reps, "last": out}


def timed_host(fn, reps: int, warmup: int = 0) -> dict:
    out = None
    for _ in range(warmup):
        out = fn()
    walls = []
    for _ in range(reps):
        t = time.perf_counter()
        out = fn()
        walls.append((time.perf_counter() - t) * 1e3)
    return {"ms": statistics.median(walls), "ms_min": min(walls), "reps": reps, "last": out}


def l1(a, b) -> float:
    """L1 distance of two histograms after normalising each to sum 1 (0 <= l1 <= 2)."""
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    sa, sb = a.sum(), b.sum()
    a = a / sa if sa > 0 else a
    b = b / sb if sb > 0 else b
    return float(np.abs(a - b).sum())


def git_commit() -> dict:
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=10,
        )
        if head.returncode == 0:
            return {"commit": head.stdout.strip(), "dirty": bool(dirty.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        pass
    return {"commit": os.environ.get("WARPVH_COMMIT", "unknown"), "dirty": None}


def metadata(device) -> dict:
    import warpvh

    dev = wp.get_device(device)
    meta = {
        "device": str(dev),
        "device_name": dev.name,
        "warpvh": warpvh.__version__,
        "warp": wp.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "host": platform.node(),
        "cpu_count": os.cpu_count(),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        **git_commit(),
    }
    try:
        import torch

        meta["torch"] = torch.__version__
    except ImportError:
        meta["torch"] = None
    return meta


def clean(obj):
    """JSON-safe copy: numpy scalars to Python, arrays to lists, drops the "last" return values."""
    if isinstance(obj, dict):
        return {str(k): clean(v) for k, v in obj.items() if k != "last"}
    if isinstance(obj, list | tuple):
        return [clean(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def write_json(path: Path, obj) -> None:
    """Write atomically (temporary file + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(clean(obj), indent=1) + "\n")
    os.replace(tmp, path)


def find_data_dir(given: str | None) -> Path | None:
    """The shared data folder: ``given``, else ../shared/data or shared/data relative to the repo root."""
    cands = [Path(given)] if given else []
    cands += [REPO.parent / "shared" / "data", REPO / "shared" / "data"]
    for c in cands:
        c = c if c.is_absolute() else (Path.cwd() / c)
        if c.is_dir():
            return c.resolve()
    return None


def load_ct(path: Path, shape_zyx, dtype: str, spacing, gz: bool = False):
    """A `warpvh.Volume` from a raw file: `warpvh.io.read_volume` if it works, else np.fromfile."""
    import warpvh

    try:
        from warpvh.io import read_volume

        vol = read_volume(path)
        if vol.shape == tuple(shape_zyx):
            return vol, "warpvh.io.read_volume"
    except Exception as e:  # the reader is being finished elsewhere: fall back, and say so
        why = f"{type(e).__name__}: {e}"
    else:
        why = f"read_volume gave shape {vol.shape}"
    raw = gzip.open(path).read() if gz else path.read_bytes()
    data = np.frombuffer(raw, dtype=np.dtype(dtype)).reshape(shape_zyx)
    return warpvh.Volume(data, spacing=spacing, name=path.name.split("_")[0]), f"np.frombuffer ({why})"
