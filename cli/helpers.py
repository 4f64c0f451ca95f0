"""Helpers shared by the commands: error translation, inputs, progress, summaries (outputs: `outputs.py`).

Exit codes: 2 for usage errors (bad option values, unknown presets, parameters the library rejects), 1 for
I/O errors (missing, unreadable or malformed files, outputs that exist or cannot be written). Messages are one
line; nothing is written unless the whole command succeeds.
"""

from __future__ import annotations

import contextlib
import json
import logging
import re
import sys
from pathlib import Path

import click
from warpvh.cli.outputs import OutputError, check_folder, one_line

log = logging.getLogger("warpvh")

#: Library argument names -> the CLI option that sets them (for usage-error hints).
PARAM_HINTS = {
    "step": "--step", "size": "--size", "rays": "--rays", "bins": "--bins", "gradient_bins": "--gradient-bins",
    "background": "--background", "device": "--device", "fov": "--fov", "zoom": "--zoom", "distance": "--distance",
    "azimuth": "--azimuth", "elevation": "--elevation", "view": "--view", "mode": "--mode", "dims": "--dims",
    "dtype": "--dtype", "endian": "--endian", "spacing": "--spacing", "origin": "--origin", "nan_as": "--nan-as",
    "value_range": "--value-range", "seed": "--seed", "name": "SCENE", "views": "--views", "roll": "--roll",
    "center": "--center", "tf": "--tf", "table_form": "--table-form", "tf_eval": "--tf-eval", "sampling": "--sampling",
    "hybrid": "--hybrid", "scheduler": "--scheduler",
}  # fmt: skip


def _hint(msg: str, hints: dict[str, str | tuple[str, ...]] | None = None) -> str | None:
    """The CLI option(s) of the first library argument a message names (``hints``: a command's own names), quoted as
    click quotes its own (``'--bins'``, ``'--views' / '--heights'``)."""
    names = PARAM_HINTS | (hints or {})
    for word in re.findall(r"\w+", msg):
        if word in names:
            opts = names[word]
            return " / ".join(f"'{o}'" for o in ((opts,) if isinstance(opts, str) else opts))
    return None


@contextlib.contextmanager
def library_errors(param_hint: str | None = None, hints: dict[str, str] | None = None):
    """Turn library exceptions into click exceptions: file problems exit 1, parameter problems exit 2 (naming the
    option: ``param_hint``, else the first argument of the message in `PARAM_HINTS` or ``hints``)."""
    try:
        yield
    except click.ClickException:
        raise
    except ImportError as e:  # MissingExtraError names the extra to install
        raise click.ClickException(one_line(e)) from None
    except MemoryError:
        raise OutputError("out of memory: the volume (or an array it needs) does not fit this machine") from None
    except (FileNotFoundError, FileExistsError, IsADirectoryError, NotADirectoryError, PermissionError) as e:
        raise OutputError(one_line(e)) from None
    except ValueError as e:
        from warpvh.histogram_io import HistogramFormatError
        from warpvh.io import VolumeFormatError
        from warpvh.tf_io import TFFormatError

        if isinstance(e, VolumeFormatError | TFFormatError | HistogramFormatError):
            raise OutputError(one_line(e)) from None
        msg = one_line(e)
        raise click.BadParameter(msg, param_hint=param_hint or _hint(msg, hints)) from None
    except TypeError as e:
        msg = one_line(e)
        raise click.BadParameter(msg, param_hint=param_hint or _hint(msg, hints)) from None
    except OSError as e:
        raise OutputError(one_line(e)) from None
    except Exception as e:  # a device, Warp or cluster failure (RuntimeError, dask's KilledWorker): one line
        log.debug("%s", type(e).__name__, exc_info=True)
        raise click.ClickException(f"{type(e).__name__}: {one_line(e)} (-vv shows the traceback)") from None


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
def cli_words():
    """Reword library advice in CLI terms (``nan_as=<value>`` -> ``--nan-as VALUE``, ...)."""
    try:
        yield
    except (ValueError, OSError) as e:
        text = str(e)
        for api, cli in (("pass nan_as=<value>", "pass --nan-as VALUE"), ("pass gaussians=N", "pass --gaussians N"),
                         ("gradient modulation (global", "--gradient-modulation (global"),
                         ("pass dims= and dtype=", "pass --dims and --dtype"),
                         ("pass overwrite=True", "pass --overwrite")):  # fmt: skip
            if api in text:
                e.args = (text.replace(api, cli),)
        raise


#: The volume arguments whose value a reader's geometry check can refuse (the message starts with the argument).
GEOMETRY_OVERRIDES = ("spacing", "origin")


def read_volume(path: Path, opts: dict):
    """Read the VOLUME argument with the shared volume options. A --spacing or --origin that the file's grid
    cannot take (a box beyond float32) is a usage error naming it, not a file problem."""
    from warpvh.io import VolumeFormatError
    from warpvh.io import read_volume as _read

    with library_errors(), cli_words():
        try:
            vol = _read(path, dims=opts["dims"], dtype=opts["dtype"], endian=opts["endian"], spacing=opts["spacing"],
                        origin=opts["origin"], nan_as=opts["nan_as"], value_range=opts["value_range"])  # fmt: skip
        except VolumeFormatError as e:
            word = str(e).partition(": ")[2].split(" ", 1)[0]
            if opts.get(word) is not None and word in GEOMETRY_OVERRIDES:
                raise click.BadParameter(one_line(e), param_hint=_hint(word)) from None
            raise
    warn_orientation(vol)
    return vol


def warn_orientation(vol) -> None:
    """A rotated, flipped or skewed grid is marched as if axis aligned (the readers keep its orientation for
    reports only): say so, since cameras and radial axes then refer to the grid's axes, not the scanner's."""
    import numpy as np

    rows = getattr(vol, "meta", {}).get("orientation")
    if rows is not None and not np.allclose(rows, np.eye(3), atol=1e-6):
        log.warning(f"{Path(vol.meta['path']).name}: its orientation (axis directions {np.round(rows, 4).tolist()}) "
                    "is not applied: views and centres are in the grid's own axes")  # fmt: skip


#: `warpvh.tf_io.read_tf` arguments for ParaView files only, as the CLI options that set them.
TF_FILE_OPTIONS = {"name": "--tf-name", "paraview_units": "--paraview-units"}


def load_tf(opts: dict):
    """Read -t/--tf (preset or file) with the shared TF options; unknown preset names are usage errors."""
    from warpvh.tf_io import PRESETS, TFFormatError, check_value_range, get_tf

    spec = opts["tf_spec"]
    with library_errors(param_hint="'--tf-range'"):
        check_value_range(opts["tf_range"])
    p = Path(spec)
    if spec not in PRESETS and not (p.exists() or p.suffix or len(p.parts) > 1):
        raise click.BadParameter(f"unknown preset {spec!r}; use one of {', '.join(PRESETS)} or a file path",
                                 param_hint="'--tf'")  # fmt: skip
    kwargs = {"value_range": opts["tf_range"], "name": opts["tf_name"]}
    if opts["paraview_units"] != "auto":  # the library refuses both for presets and warpvh-tf files
        kwargs["paraview_units"] = opts["paraview_units"]
    try:
        with library_errors(param_hint="'--tf'"):
            tf = get_tf(spec, **kwargs)
    except click.BadParameter as e:  # "name, paraview_units: only for ..." names the CLI options
        names, _, rest = e.message.partition(": ")
        given = [TF_FILE_OPTIONS.get(n) for n in names.split(", ")]
        if rest and all(given):
            raise click.BadParameter(rest, param_hint=" / ".join(f"'{g}'" for g in given)) from None
        raise
    except TFFormatError as e:  # pragma: no cover - translated above
        raise OutputError(one_line(e)) from None
    return tf


def check_tf_fits(tf, volume):
    """A TF that cannot show anything in this volume is a usage error (wrong preset or --tf-range)."""
    from warpvh.tf_io import check_tf_range

    msg = check_tf_range(tf, volume)
    if msg is not None:
        raise click.BadParameter(f"{msg}; pick a TF for this data or set --tf-range", param_hint="'--tf'")


def check_value_range_used(tf, opts: dict) -> None:
    """--value-range with a TF that spans data values of its own (a CT or 8-bit preset, a file's ``value_range``,
    --tf-range) is a usage error: the TF's range classifies the data, so --value-range had changed nothing."""
    if opts["value_range"] is not None and tf.value_range is not None:
        lo, hi = tf.value_range
        msg = f"this TF spans data values [{lo:g}, {hi:g}] of its own, which classify the data in its place"
        raise click.BadParameter(f"{msg}; set the TF's with --tf-range", param_hint="'--value-range'")


def read_inputs(path: Path, opts: dict, settings=None, camera=None):
    """The VOLUME argument and the -t TF, checked to fit each other: (volume, tf). With the march ``settings``,
    --step is checked against the volume (a warning on stderr where it is so small that the longest rays are
    marched with longer steps); with the ``camera``, --distance (see `check_distance`)."""
    from warpvh.engine import MAX_STEPS, steps_capped

    vol = read_volume(path, opts)
    tf = load_tf(opts)
    check_value_range_used(tf, opts)
    check_tf_fits(tf, vol)
    if settings is not None:
        check_step(vol, settings)
        if steps_capped(vol, settings):
            log.warning(f"--step {settings.step:g}: the longest rays need more than {MAX_STEPS} samples; they are "
                        "marched with longer steps")  # fmt: skip
    if camera is not None:
        check_distance(camera, vol)
    return vol, tf


def check_step(vol, settings) -> None:
    """A --step longer than the volume's diagonal is a usage error: the library marches it as one segment a ray (the
    same for any longer step), which a user asking for it has mistaken for something else."""
    import numpy as np

    diagonal = 2.0 * vol.radius / float(np.min(vol.spacing))  # in voxels, as --step
    if settings.step > diagonal:
        raise click.BadParameter(f"{settings.step:g} voxels is longer than the volume's diagonal ({diagonal:.4g} "
                                 "voxels): every ray would take one sample at most", param_hint="'--step'")  # fmt: skip


def check_distance(camera, vol) -> None:
    """An orthographic --distance must put the image plane in front of the whole volume: its rays start on it, so
    one inside the volume had dropped what lies in front without a word."""
    import numpy as np

    from warpvh.camera import box_corners

    if not camera.orthographic or camera.distance is None:
        return
    with library_errors():
        view = camera.place(vol, 1, 1)
    corners = box_corners(vol)
    centre = view.eye + camera.distance * view.forward
    need = float(np.max((centre - corners) @ view.forward))
    if camera.distance < need:
        raise click.BadParameter(f"{camera.distance:g} puts the orthographic image plane inside the volume (its rays "
                                 f"start there and miss what lies in front); from this view it needs {need:.4g} "
                                 "or more, or leave it out", param_hint="'--distance'")  # fmt: skip


#: Host memory a render takes per pixel at its peak (image, depth and transmittance, the written file's buffers;
#: measured on the CPU: 4096x4096 to EXR 1.0 GB, 2048x2048 0.43 GB).
RENDER_BYTES_PER_PIXEL = 48


def check_image_memory(size: tuple[int, int]) -> None:
    """A --size whose image cannot fit this machine's memory is refused before any work (32768x32768, which the
    library takes, needs ~48 GiB: past the memory the system kills the process without a message)."""
    from warpvh.io._common import _memory_bytes

    w, h = size
    need, have = w * h * RENDER_BYTES_PER_PIXEL, _memory_bytes()
    if need > have:
        raise click.BadParameter(f"a {w}x{h} image needs about {need / 2**30:.3g} GiB of memory, more than this "
                                 f"machine's {have / 2**30:.3g} GiB", param_hint="'--size'")  # fmt: skip


def make_camera(opts: dict):
    import warpvh

    with library_errors():
        return warpvh.Camera(azimuth=opts["azimuth"], elevation=opts["elevation"], distance=opts["distance"],
                             fov=opts["fov"], orthographic=opts["orthographic"], view=opts["view"],
                             zoom=opts["zoom"], roll=opts["roll"])  # fmt: skip


#: The `MarchSettings` fields that CLI options set by name (besides --step and a render's jitter).
MARCH_KEYS = ("sampling", "tf_eval", "table_form", "shape_constants", "deterministic")


def make_settings(step: float, jitter: bool = False, opts: dict | None = None):
    """Settings for --step (and --sampling, --tf-eval, --table-form, --shape-constants, --deterministic where
    ``opts`` has them); renders pass ``jitter`` (a seeded per-ray start offset against banding)."""
    from warpvh.engine import MarchSettings
    from warpvh.rendering import RENDER_JITTER

    given = {k: v for k, v in (opts or {}).items() if k in MARCH_KEYS}
    with library_errors(param_hint="'--step'"):
        return MarchSettings(step=step, jitter=RENDER_JITTER if jitter else 0, **given)


def check_device(device, allow_all: bool = False):
    """The device name to use; "cuda:all" only where ``allow_all`` (then every CUDA device must be there)."""
    from warpvh._resources import resolve_device

    if device == "cuda:all":
        if not allow_all:
            raise click.BadParameter("cuda:all spreads the views of `warpvh histogram --omni` (not --shard) over every "
                                     "GPU; name one device here", param_hint="'--device'")  # fmt: skip
        from warpvh.distributed import resolve_devices

        with library_errors(param_hint="'--device'"):
            resolve_devices(device)
        return device
    with library_errors(param_hint="'--device'"):
        return str(resolve_device(device))


def volume_summary(volume) -> dict:
    meta = getattr(volume, "meta", {})
    return {"name": volume.name, "path": meta.get("path"), "format": meta.get("format"), "dims": list(volume.dims),
            "dtype": str(volume.data.dtype), "spacing": list(volume.spacing), "origin": list(volume.origin),
            "data_range": list(volume.data_range), "value_range": list(volume.value_range)}  # fmt: skip


# --- view-independent histograms ---------------------------------------------------------------------------

_CAMERA_PLACEMENT = ("view", "azimuth", "elevation", "distance")


def _given(ctx, name: str) -> bool:
    src = ctx.get_parameter_source(name)
    return src is not None and src.name == "COMMANDLINE"


def check_independent(ctx, opts: dict) -> str | None:
    """Usage checks of --omni/--radial/--hybrid and their companions; returns "omni", "radial", "hybrid" or None."""
    omni, radial, hybrid = opts["omni"], opts["radial"], opts["hybrid"]
    kind = "omni" if omni else "hybrid" if hybrid else "radial" if radial else None
    if omni and (radial or hybrid):
        raise click.UsageError("--omni cannot be combined with --radial or --hybrid")
    rules = [
        ("views", omni, "--views needs --omni"),
        ("hemisphere", omni == "sphere", "--hemisphere needs --omni sphere"),
        ("heights", omni == "cylinder", "--heights needs --omni cylinder"),
        ("center", radial and not hybrid, "--center needs --radial (the hybrid VH has its own centres)"),
        ("shard", omni, "--shard needs --omni"),
        ("scheduler", omni, "--scheduler needs --omni"),
    ]
    for name, ok, msg in rules:
        if _given(ctx, name) and not ok:
            raise click.UsageError(msg)
    if opts["shard"] and opts["scheduler"]:
        raise click.UsageError("--shard and --scheduler are two ways of splitting the views; pick one")
    if kind is not None:
        for name in _CAMERA_PLACEMENT:
            if _given(ctx, name):
                raise click.UsageError(f"--{name} places one camera; --{kind} histograms do not use it")
        for name in ("roll",) + (("zoom", "fov", "orthographic") if kind != "omni" else ()):  # radial rays: no camera
            if _given(ctx, name):
                flag = "--orthographic/--perspective" if name == "orthographic" else f"--{name}"
                raise click.UsageError(f"{flag} does not apply to --{kind} histograms")
    return kind


def independent_histogram(kind: str, vol, tf, opts: dict, *, rays, bins, gbins, mode, settings, device):
    """The one library call of ``warpvh histogram --omni/--radial/--hybrid`` (not sharded)."""
    from warpvh import independent

    kw = dict(rays=rays, bins=bins, gradient_bins=gbins, mode=mode, settings=settings)
    if kind == "radial":
        return independent.radial_histogram(vol, tf, opts["radial"], opts["center"], device=device, **kw)
    if kind == "hybrid":
        return independent.hybrid_histogram(vol, tf, opts["hybrid"], opts["radial"] or "spherical", device=device,
                                            **kw)  # fmt: skip
    views = make_viewset(opts)
    if opts["scheduler"]:
        from dataclasses import replace

        from warpvh.distributed import dask_histogram

        det = replace(settings, deterministic=True)
        return dask_histogram(vol, tf, views, scheduler=opts["scheduler"], device=device, **{**kw, "settings": det})
    return independent.omni_histogram(vol, tf, views, device=device, **kw)


def make_viewset(opts: dict):
    from warpvh import viewsets

    # a cylinder holds --views x --heights views: too many is the fault of those given (it had blamed --views alone)
    given = tuple(f"--{n}" for n, on in (("views", opts["views"] is not None), ("heights", opts["heights"] > 1)) if on)
    with library_errors(hints={"views": given} if opts["omni"] == "cylinder" and given else None):
        if opts["omni"] == "cylinder":
            return viewsets.cylinder(opts["views"] or 64, opts["heights"], orthographic=opts["orthographic"],
                                     fov=opts["fov"], zoom=opts["zoom"])  # fmt: skip
        return viewsets.sphere(opts["views"] or 64, hemisphere=opts["hemisphere"], orthographic=opts["orthographic"],
                               fov=opts["fov"], zoom=opts["zoom"])  # fmt: skip


@contextlib.contextmanager
def shard_errors():
    """Shard files that do not fit (another job, duplicates, gaps, not a shard) are file problems: exit 1."""
    from warpvh.shards import ShardError

    try:
        yield
    except ShardError as e:
        raise OutputError(one_line(e)) from None


def write_shard(ctx, vol, tf, views, shard, output: Path, overwrite: bool, opts: dict, *, as_json: bool, t0: float,
                device, **kw):  # fmt: skip
    """``warpvh histogram --omni ... --shard I/N -o OUT``: compute the shard unless OUT already holds it."""
    import time

    from warpvh import shards

    index, count = shard
    with library_errors(), shard_errors():
        if overwrite:
            shards.write_shard(shards.compute_shard(vol, tf, views, index, count, device=device, **kw), output)
            computed = True
        else:
            _, computed = shards.run_shard(vol, tf, views, index, count, output, device=device, **kw)
        seconds = time.perf_counter() - t0
        meta = shards.read_shard(output).meta
    summary = {"command": "histogram", "output": str(output), "shard": [index, count], "computed": computed,
               "n_views": meta["n_views"], "views_total": meta["views_total"], "job": meta["job"],
               "seconds": seconds}  # fmt: skip
    what = "wrote" if computed else "kept (already computed for this job)"
    emit(ctx, summary, as_json, f"{what} shard {index}/{count} in {output} ({meta['n_views']} of "
                                f"{meta['views_total']} views, {seconds:.2f} s)")  # fmt: skip


def render_sweep(ctx, volume: Path, output: Path, views: int, hemisphere: bool, image_format: str, *, size, step,
                 jitter, shading, background, device, overwrite: bool, as_json: bool, opts: dict):  # fmt: skip
    """``warpvh render --views N -o DIR``: one image per viewpoint and a Cinema database (Spec D)."""
    import time

    for name in (*_CAMERA_PLACEMENT, "roll"):
        if _given(ctx, name):
            raise click.UsageError(f"--{name} places one camera; --views renders a sphere of viewpoints")
    if output.suffix.lower() != ".cdb":
        raise click.BadParameter(f"{output}: with --views, -o names the Cinema database folder (NAME.cdb)",
                                 param_hint="'-o' / '--output'")  # fmt: skip
    if output.exists() and not output.is_dir():
        raise OutputError(f"{output}: exists and is not a directory")
    if output.exists() and not overwrite:
        raise OutputError(f"{output}: already exists; pass --overwrite to replace it")
    check_folder(output.parent)
    check_image_memory(size)
    setup_warp(ctx)
    settings, dev = make_settings(step, jitter, opts), check_device(device)
    with library_errors():
        from warpvh import viewsets

        vs = viewsets.sphere(views, hemisphere=hemisphere, orthographic=opts["orthographic"], fov=opts["fov"],
                             zoom=opts["zoom"])  # fmt: skip
    with Progress(ctx, 2, "render") as bar:
        vol, tf = read_inputs(volume, opts, settings)
        bar.step("read")
        from warpvh.cinema import render_sweep as sweep

        t0 = time.perf_counter()
        with library_errors():
            csv_path = sweep(vol, tf, vs, output, size=size, shading=shading, background=background,
                             image_format=image_format, settings=settings, overwrite=overwrite, device=dev)  # fmt: skip
        seconds = time.perf_counter() - t0
        bar.step("written")
    summary = {"command": "render", "output": str(output), "database": str(csv_path), "views": len(vs),
               "volume": volume_summary(vol), "tf": opts["tf_spec"], "seconds": seconds}  # fmt: skip
    w, h = size
    emit(ctx, summary, as_json, f"wrote {len(vs)} {w}x{h} images and {csv_path} ({dev}, {seconds:.2f} s)")
