"""Helpers shared by the commands: error translation, output checks, staged writes, progress, summaries.

Exit codes: 2 for usage errors (bad option values, unknown presets, parameters the library rejects), 1 for
I/O errors (missing, unreadable or malformed files, outputs that exist or cannot be written). Messages are one
line; nothing is written unless the whole command succeeds.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import sys
import tempfile
from pathlib import Path

import click

log = logging.getLogger("warpvh")

#: Library argument names -> the CLI option that sets them (for usage-error hints).
PARAM_HINTS = {
    "step": "--step", "size": "--size", "rays": "--rays", "bins": "--bins", "gradient_bins": "--gradient-bins",
    "background": "--background", "device": "--device", "fov": "--fov", "zoom": "--zoom", "distance": "--distance",
    "azimuth": "--azimuth", "elevation": "--elevation", "view": "--view", "mode": "--mode", "dims": "--dims",
    "dtype": "--dtype", "endian": "--endian", "spacing": "--spacing", "origin": "--origin", "nan_as": "--nan-as",
    "value_range": "--value-range", "seed": "--seed", "name": "SCENE",
}  # fmt: skip


class OutputError(click.FileError):
    """An I/O problem (exit 1) whose message is printed as it is."""

    def __init__(self, message: str):
        super().__init__("", hint=message)

    def format_message(self) -> str:
        return self.message


def one_line(exc: BaseException | str) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 300 else text[:297] + "..."


def _hint(msg: str) -> str | None:
    """The CLI option of the first library argument a message names."""
    for word in re.findall(r"\w+", msg):
        if word in PARAM_HINTS:
            return PARAM_HINTS[word]
    return None


@contextlib.contextmanager
def library_errors(param_hint: str | None = None):
    """Turn library exceptions into click exceptions: file problems exit 1, parameter problems exit 2."""
    try:
        yield
    except click.ClickException:
        raise
    except ImportError as e:  # MissingExtraError names the extra to install
        raise click.ClickException(one_line(e)) from None
    except (FileNotFoundError, FileExistsError, IsADirectoryError, NotADirectoryError, PermissionError) as e:
        raise OutputError(one_line(e)) from None
    except ValueError as e:
        from warpvh.histogram_io import HistogramFormatError
        from warpvh.io import VolumeFormatError
        from warpvh.tf_io import TFFormatError

        if isinstance(e, VolumeFormatError | TFFormatError | HistogramFormatError):
            raise OutputError(one_line(e)) from None
        msg = one_line(e)
        raise click.BadParameter(msg, param_hint=param_hint or _hint(msg)) from None
    except TypeError as e:
        msg = one_line(e)
        raise click.BadParameter(msg, param_hint=param_hint or _hint(msg)) from None
    except OSError as e:
        raise OutputError(one_line(e)) from None


def check_output(path: Path, overwrite: bool, extensions: tuple[str, ...] | None = None, option: str = "--output"):
    """Refuse an output we cannot or may not write, before any work is done."""
    if path.is_dir():
        raise OutputError(f"{path}: is a directory")
    if extensions is not None:
        ext = "".join(path.suffixes[-1:]).lower()
        if ext not in extensions:
            raise click.BadParameter(f"{path.name}: unknown output format {ext or '(no extension)'!r}; use one of "
                                     f"{', '.join(extensions)}", param_hint=f"'{option}'")  # fmt: skip
    if path.exists() and not overwrite:
        raise OutputError(f"{path}: already exists; pass --overwrite to replace it")
    parent = path.parent
    if not parent.exists():
        raise OutputError(f"{parent}: output directory does not exist")
    if not parent.is_dir():
        raise OutputError(f"{parent}: not a directory")
    try:  # a real probe: os.access says yes to root even on read-only mounts
        fd, probe = tempfile.mkstemp(dir=parent, prefix=".warpvh-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputError(f"{parent}: output directory is not writable ({e.strerror or e})") from None


@contextlib.contextmanager
def staged_outputs():
    """Collect outputs as temporary files next to their destinations; rename them all only on success.

    Yields ``stage(path) -> temp_path``: write to the temporary path (same folder and ending). If the block
    raises, every temporary file is removed and no destination is touched.
    """
    staged: list[tuple[Path, Path]] = []

    def stage(path: Path) -> Path:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp" + path.suffix)
        os.close(fd)
        staged.append((Path(tmp), path))
        return Path(tmp)

    try:
        yield stage
        for tmp, final in staged:
            os.chmod(tmp, 0o644)
            os.replace(tmp, final)
    finally:
        for tmp, _ in staged:
            if tmp.exists():
                tmp.unlink()


def setup_warp(ctx):
    """Route Warp's messages to logging on stderr (stdout carries only results) at the verbosity asked for."""
    import warp as wp

    verbosity = ctx.obj.get("verbosity", 0) if ctx.obj else 0

    class _Logger:
        def debug(self, message):
            log.debug(message)

        def info(self, message):
            log.info(message)

        def warning(self, message, category=None, stacklevel=1):
            log.warning(message)

        def error(self, message):
            log.error(message)

    wp.set_logger(_Logger())
    wp.config.log_level = wp.LOG_DEBUG if verbosity >= 2 else wp.LOG_INFO if verbosity >= 1 else wp.LOG_WARNING
    wp.init()


class Progress:
    """Stage progress on stderr (tqdm), shown only on a TTY and without -q."""

    def __init__(self, ctx, total: int, desc: str):
        quiet = (ctx.obj or {}).get("verbosity", 0) < 0
        self.bar = None
        if not quiet and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=desc, file=sys.stderr, leave=False, unit="step")

    def step(self, what: str):
        log.info(what)
        if self.bar is not None:
            self.bar.set_postfix_str(what, refresh=False)
            self.bar.update(1)

    def close(self):
        if self.bar is not None:
            self.bar.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def emit(ctx, summary: dict, as_json: bool, text: str):
    """The result on stdout: JSON with --json, else ``text`` unless -q."""
    from warpvh.histogram_io import to_jsonable

    if as_json:
        click.echo(json.dumps(to_jsonable(summary), indent=2, sort_keys=True))
    elif (ctx.obj or {}).get("verbosity", 0) >= 0:
        click.echo(text)


@contextlib.contextmanager
def _cli_words():
    """Reword library advice in CLI terms (``nan_as=<value>`` -> ``--nan-as VALUE``)."""
    try:
        yield
    except ValueError as e:
        text = str(e)
        if "nan_as=<value>" in text:
            e.args = (text.replace("pass nan_as=<value>", "pass --nan-as VALUE"),)
        raise


def read_volume(path: Path, opts: dict):
    """Read the VOLUME argument with the shared volume options."""
    from warpvh.io import read_volume as _read

    with library_errors(), _cli_words():
        return _read(path, dims=opts["dims"], dtype=opts["dtype"], endian=opts["endian"], spacing=opts["spacing"],
                     origin=opts["origin"], nan_as=opts["nan_as"], value_range=opts["value_range"])  # fmt: skip


def load_tf(opts: dict):
    """Read -t/--tf (preset or file) with the shared TF options; unknown preset names are usage errors."""
    from warpvh.tf_io import PRESETS, TFFormatError, get_tf

    spec = opts["tf_spec"]
    p = Path(spec)
    if spec not in PRESETS and not (p.exists() or p.suffix or len(p.parts) > 1):
        raise click.BadParameter(f"unknown preset {spec!r}; use one of {', '.join(PRESETS)} or a file path",
                                 param_hint="'--tf'")  # fmt: skip
    kwargs = {"paraview_units": opts["paraview_units"], "value_range": opts["tf_range"], "name": opts["tf_name"]}
    if spec in PRESETS:
        kwargs = {}
    try:
        with library_errors(param_hint="'--tf'"):
            tf = get_tf(spec, **kwargs)
    except click.BadParameter:
        raise
    except TFFormatError as e:  # pragma: no cover - translated above
        raise OutputError(one_line(e)) from None
    if spec in PRESETS and opts["tf_range"] is not None:
        import dataclasses

        with library_errors(param_hint="'--tf-range'"):
            tf = dataclasses.replace(tf, value_range=tuple(opts["tf_range"]), _digest=[])
    return tf


def check_tf_fits(tf, volume):
    """A TF that cannot show anything in this volume is a usage error (wrong preset or --tf-range)."""
    from warpvh.tf_io import check_tf_range

    msg = check_tf_range(tf, volume)
    if msg is not None:
        raise click.BadParameter(f"{msg}; pick a TF for this data or set --tf-range", param_hint="'--tf'")


def make_camera(opts: dict):
    import warpvh

    with library_errors():
        return warpvh.Camera(azimuth=opts["azimuth"], elevation=opts["elevation"], distance=opts["distance"],
                             fov=opts["fov"], orthographic=opts["orthographic"], view=opts["view"],
                             zoom=opts["zoom"])  # fmt: skip


def make_settings(step: float):
    from warpvh.engine import MarchSettings

    with library_errors(param_hint="'--step'"):
        return MarchSettings(step=step)


def check_device(device):
    from warpvh._resources import resolve_device

    with library_errors(param_hint="'--device'"):
        return str(resolve_device(device))


def volume_summary(volume) -> dict:
    meta = getattr(volume, "meta", {})
    return {"name": volume.name, "path": meta.get("path"), "format": meta.get("format"), "dims": list(volume.dims),
            "dtype": str(volume.data.dtype), "spacing": list(volume.spacing), "origin": list(volume.origin),
            "data_range": list(volume.data_range), "value_range": list(volume.value_range)}  # fmt: skip
