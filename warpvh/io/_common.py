"""Shared pieces of the volume readers and writers: the two error types, file-name helpers, checks of user
arguments and header numbers, `_decompress_whole` (whole gzip, bzip2 or zlib streams), `_make_volume` (which every
reader ends with), and the atomic output helpers `_output_path` and `_atomic_write` (also used by the image, plot,
histogram and shard writers)."""

from __future__ import annotations

import contextlib
import logging
import os
import re
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from warpvh.volume import Volume


class VolumeFormatError(ValueError):
    """A file cannot be read as a scalar volume (unreadable, truncated, malformed or unsupported)."""


class MissingExtraError(ImportError):
    """Reading a format needs an optional dependency; the message names the pip extra."""


def _ext(path: Path) -> str:
    """The format-defining ending of ``path`` in lower case ('.raw.gz', '.nii.gz', '.nrrd', ...)."""
    name = path.name.lower()
    for double in (".raw.gz", ".nii.gz"):
        if name.endswith(double):
            return double
    return path.suffix.lower()


def _bare_stem(path: Path) -> str:
    """File name without its format ending."""
    ext = _ext(path)
    return path.name[: len(path.name) - len(ext)] if ext else path.name


def _fail(path: Path, problem: str) -> VolumeFormatError:
    return VolumeFormatError(f"{path.name}: {problem}")


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def _memory_bytes() -> int:
    """This machine's physical memory in bytes (tests replace it)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 1 << 40


def _check_memory(path: Path, nbytes: int, what: str) -> None:
    """Refuse, before allocating, data that cannot fit in memory (numpy and VTK would crash or abort)."""
    if nbytes > _memory_bytes():
        raise _fail(path, f"{what} needs {nbytes / 2**30:.3g} GiB, more than this machine's memory")


def _decompress_whole(path: Path, blob: bytes, encoding: str) -> bytes:
    """Decompress whole streams, one after another as gzip and bzip2 tools do (trailing zero bytes are padding);
    one cut short, or bytes after one that start no other, are errors. ``encoding``: 'gzip' (or 'gz'), 'bzip2'
    (or 'bz2'), or 'zlib' (a zlib or gzip stream, told by its header, as MetaImage readers take it)."""
    import bz2
    import zlib

    wbits = {"gzip": zlib.MAX_WBITS | 16, "gz": zlib.MAX_WBITS | 16, "zlib": zlib.MAX_WBITS | 32}.get(encoding)
    parts = []
    while blob.strip(b"\0") or not parts:
        stream = bz2.BZ2Decompressor() if wbits is None else zlib.decompressobj(wbits)
        try:
            parts.append(stream.decompress(blob))
        except (zlib.error, OSError, ValueError, EOFError) as exc:
            after = f" after {len(parts)} whole stream(s)" if parts else ""
            raise _fail(path, f"corrupt {encoding} data{after} ({_one_line(exc)})") from None
        if not stream.eof:
            raise _fail(path, f"truncated {encoding} data: the stream ends before its end marker")
        blob = stream.unused_data
    return b"".join(parts)


@contextlib.contextmanager
def _quiet(logger: str):
    """Silence a reader library's logger for the block: the problems it logs (and the fixes it makes) on stderr are
    reported by us in one line, or not at all."""
    log = logging.getLogger(logger)
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        log.setLevel(level)


def _need(module: str, extra: str, path: Path):
    """Import an optional module or raise MissingExtraError naming the pip extra."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtraError(
            f"{path.name}: reading {_ext(path)} files needs {module}: pip install 'warpvh[{extra}]'"
        ) from None


def _user_triple(value, name: str) -> tuple[float, float, float] | None:
    """Check a user-given spacing/origin early, so argument errors are not blamed on the file."""
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be one number or three numbers (x, y, z), got {value!r}") from None
    if arr.ndim == 0:
        arr = np.repeat(arr, 3)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be one number or three finite numbers (x, y, z), got {value!r}")
    return tuple(float(v) for v in arr)


def _dims_arg(dims) -> tuple[int, int, int] | None:
    """Three positive integers; 4.5 or "4" are refused (``int()`` had truncated dims=(4.5, 3, 2) to 4)."""
    import operator

    if dims is None:
        return None
    try:
        if isinstance(dims, (str, bytes)) or any(isinstance(d, (bool, np.bool_)) for d in dims):
            raise TypeError
        out = tuple(operator.index(d) for d in dims)
    except TypeError:
        raise TypeError(f"dims must be three integers (nx, ny, nz), got {dims!r}") from None
    if len(out) != 3 or min(out) < 1:
        raise ValueError(f"dims must be three positive integers (nx, ny, nz), got {dims!r}")
    return out


_INT_RE = re.compile(r"[+-]?[0-9]+")


def _int_words(
    path: Path, field: str, text: str, count: int | None = None, minimum: int = 1, prefix: str = ""
) -> list[int]:
    """The whitespace-separated integers of a header field, each at least ``minimum`` (``count`` of them when
    given); errors start with ``prefix``. Only integer spellings pass: pynrrd had read 'sizes: 4.5 4 4' as 4, 4, 4
    (and '4e0' or '0_4' as 4)."""
    words = text.split()
    good = bool(words) and count in (None, len(words)) and all(_INT_RE.fullmatch(w) for w in words)
    if good and min(int(w) for w in words) >= minimum:
        return [int(w) for w in words]
    what = {1: "positive integer", 0: "non-negative integer"}.get(minimum, f"integer >= {minimum}")
    if count == 1:
        noun = ("an " if what[0] in "aeiou" else "a ") + what
    else:
        noun = f"{count} {what}s" if count else f"{what}s"
    raise _fail(path, f"{prefix}{field} must be {noun}, got {text!r}")


def _ascii_values(path: Path, tokens: list, dt: np.dtype, what: str) -> np.ndarray:
    """ASCII voxel values as ``dt`` (native order). numpy's string-to-integer conversion refuses '5.5' and, for
    uint8, '300' or '-1', which parsing as float and casting had truncated or wrapped without a word."""
    try:
        return np.array(tokens).astype(dt.newbyteorder("="))
    except (ValueError, OverflowError) as exc:
        text = re.sub(r"np\.(?:str|bytes)_\(b?('[^']*')\)", r"\1", _one_line(exc))  # np.bytes_(b'x') -> 'x'
        raise _fail(path, f"bad {what} value ({text})") from None


def _orientation(directions) -> list[list[float]] | None:
    """Rows = unit world directions of grid axes x, y, z; None if not a finite 3x3 matrix."""
    if directions is None:
        return None
    m = np.asarray(directions, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        return None
    norms = np.linalg.norm(m, axis=1)
    if np.any(norms == 0):
        return None
    return (m / norms[:, None]).tolist()


def _scalar_grid(path: Path, data: np.ndarray, leading: bool = False) -> np.ndarray:
    """Check that ``data`` is a 3D numeric array [z, y, x]. Squeeze singleton axes beyond three: trailing ones
    (one component per voxel) and, when the format's axis order says the first axis is the slowest non-spatial
    one (``leading``), leading ones (one time point)."""
    while data.ndim > 3 and data.shape[-1] == 1:
        data = data[..., 0]
    while leading and data.ndim > 3 and data.shape[0] == 1:
        data = data[0]
    if data.ndim > 3:
        raise _fail(path, f"only scalar 3D volumes are supported, got an array of shape {data.shape}")
    if data.ndim != 3:
        raise _fail(path, f"expected a 3D volume, got an array of shape {data.shape}")
    if data.dtype.kind not in "biuf":
        raise _fail(path, f"unsupported voxel type {data.dtype}")
    return data


def _make_volume(
    path: Path, fmt: str, data: np.ndarray, geometry: dict, args: dict, name: str, leading: bool = False, **meta
) -> Volume:
    """Build the Volume: user arguments override the file's geometry; Volume errors name the file. ``leading``:
    see `_scalar_grid`."""
    data = _scalar_grid(path, data, leading)
    spacing = args["spacing"] if args["spacing"] is not None else geometry.get("spacing", 1.0)
    origin = args["origin"] if args["origin"] is not None else geometry.get("origin", (0.0, 0.0, 0.0))
    try:
        vol = Volume(
            data, spacing=spacing, origin=origin, value_range=args["value_range"], nan_as=args["nan_as"], name=name
        )
    except (ValueError, TypeError) as exc:
        raise _fail(path, _one_line(exc)) from None
    vol.meta = {
        "path": str(path),
        "format": fmt,
        "orientation": geometry.get("orientation"),
        "dtype_in_file": data.dtype.newbyteorder("=").name,
        **meta,
    }
    return vol


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _output_path(
    path: str | os.PathLike, extensions: Sequence[str], overwrite: bool, what: str = ""
) -> tuple[Path, str]:
    """Check an output file before writing it: a known ending (lower case, returned), ``overwrite`` for an
    existing file, an existing folder. ``what`` names the kind of file in the error ("images", "plots")."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in extensions:
        noun = f" {what}" if what else ""
        raise ValueError(f"{path.name}: cannot write {ext or '(no extension)'!r}{noun}; use {', '.join(extensions)}")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: already exists; pass overwrite=True to replace it")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{path.parent}: no such directory")
    return path, ext


def _atomic_write(path: Path, write, by_name: bool = False) -> None:
    """Call ``write`` on a temporary file next to ``path`` (an open binary file, or its name if ``by_name``),
    then rename it over ``path``; the temporary file is removed on failure."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp" + _ext(path))
    try:
        if by_name:
            os.close(fd)
            write(tmp)
        else:
            with os.fdopen(fd, "wb") as fh:
                write(fh)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600 files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
