"""Options shared by the warpvh commands (and their parsing callbacks).

Nothing here imports warp or numpy, so ``warpvh --help`` stays instant. Choices that mirror library tables
(views, modes, scenes, dtypes) are spelled out here and checked against the library by the tests.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import click

#: `warpvh.camera.AXIS_VIEWS` keys.
VIEWS = ("+x", "-x", "+y", "-y", "+z", "-z")
#: `warpvh.engine.MODES` keys.
MODES = ("post", "fractional", "nearest")
#: `warpvh.data_gen.SCENES` keys.
SCENES = ("nested_shells", "nested_hemispheres", "head_phantom", "vortex", "eccentric_blob", "thin_shell", "slab",
          "constant")  # fmt: skip
#: `warpvh.data_gen.DTYPES`.
GEN_DTYPES = ("float32", "uint16", "uint8", "int16")
#: Named backgrounds for ``--background`` (linear RGBA).
BACKGROUNDS = {"transparent": (0.0, 0.0, 0.0, 0.0), "black": (0.0, 0.0, 0.0, 1.0), "white": (1.0, 1.0, 1.0, 1.0)}

_DEVICE_RE = re.compile(r"^(auto|cpu|cuda(:\d+|:all)?)$")
#: A decimal number as the list options write them (no nan or inf; 1e309, which float() makes inf, is refused by
#: `is_number`).
NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
#: Largest float32: values of float32 data (--nan-as) must stay below it.
FLOAT32_MAX = 3.4028234663852886e38


def is_number(text: str) -> bool:
    """``text`` is a finite decimal number (`NUMBER`)."""
    return re.fullmatch(NUMBER, text) is not None and math.isfinite(float(text))


def _numbers(value: str, n: tuple[int, ...], what: str, param) -> tuple[float, ...]:
    parts = [p for p in re.split(r"[,\s]+", value.strip()) if p]
    if len(parts) not in n or not all(is_number(p) for p in parts):
        counts = " or ".join(str(k) for k in n)
        raise click.BadParameter(f"expected {counts} comma-separated finite numbers ({what}), got {value!r}",
                                 param=param)  # fmt: skip
    return tuple(float(p) for p in parts)


class Real(click.ParamType):
    """A finite float within optional bounds (click's FloatRange lets NaN through: NaN compares False)."""

    name = "float"

    def __init__(self, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
                 hi_open: bool = False, what: str | None = None):  # fmt: skip
        self.lo, self.hi, self.lo_open, self.hi_open = lo, hi, lo_open, hi_open
        self.what = what or self._describe()

    def _describe(self) -> str:
        if self.lo is not None and self.hi is not None:
            return f"in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi_open else ']'}"
        if self.lo is not None:
            return f"{'>' if self.lo_open else '>='} {self.lo:g}"
        return "" if self.hi is None else f"{'<' if self.hi_open else '<='} {self.hi:g}"

    def convert(self, value, param, ctx):
        x = value if isinstance(value, float) else click.FLOAT.convert(value, param, ctx)
        low = self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo)
        high = self.hi is not None and (x >= self.hi if self.hi_open else x > self.hi)
        if not math.isfinite(x) or low or high:
            self.fail(f"must be a finite number{' ' * bool(self.what)}{self.what}, got {value!r}", param, ctx)
        return x


def cb_size(ctx, param, value):
    """``WxH`` or ``N`` -> (width, height) positive ints."""
    if value is None:
        return None
    m = re.fullmatch(r"\s*(\d+)\s*(?:[xX,]\s*(\d+)\s*)?", value)
    if not m:
        raise click.BadParameter(f"expected WIDTHxHEIGHT (e.g. 512x512) or one number, got {value!r}", param=param)
    w, h = int(m[1]), int(m[2] or m[1])
    if w < 1 or h < 1:
        raise click.BadParameter(f"width and height must be positive, got {value!r}", param=param)
    return w, h


def cb_dims(ctx, param, value):
    """``NXxNYxNZ`` (or one number for a cube) -> (nx, ny, nz) ints."""
    if value is None:
        return None
    parts = re.split(r"[xX,]", value.strip())
    if len(parts) not in (1, 3) or not all(p.strip().isdigit() for p in parts):
        raise click.BadParameter(f"expected NXxNYxNZ (e.g. 256x256x113) or one number, got {value!r}", param=param)
    dims = tuple(int(p) for p in parts) * (3 if len(parts) == 1 else 1)
    if min(dims) < 1:
        raise click.BadParameter(f"dims must be positive, got {value!r}", param=param)
    return dims


def cb_triple(ctx, param, value):
    """``X,Y,Z`` or one number -> 3 floats."""
    if value is None:
        return None
    nums = _numbers(value, (1, 3), "x, y, z", param)
    nums = nums * 3 if len(nums) == 1 else nums
    if param is not None and param.name == "spacing" and min(nums) <= 0:
        raise click.BadParameter(f"spacing must be positive, got {value!r}", param=param)
    return nums


def cb_range(ctx, param, value):
    """``LO,HI`` -> 2 floats with LO < HI (a zero-width range would map every value to 0)."""
    if value is None:
        return None
    lo, hi = _numbers(value, (2,), "lo, hi", param)
    if not lo < hi:
        raise click.BadParameter(f"need LO < HI, got {value!r}", param=param)
    return lo, hi


def cb_background(ctx, param, value):
    """A name from `BACKGROUNDS` or ``R,G,B[,A]`` in [0, 1] (range checked by the library)."""
    if value.lower() in BACKGROUNDS:
        return BACKGROUNDS[value.lower()]
    return _numbers(value, (3, 4), f"r, g, b[, a] in [0, 1], or one of {', '.join(BACKGROUNDS)}", param)


def cb_device(ctx, param, value):
    """auto | cpu | cuda | cuda:N | cuda:all -> None (auto) or the device name (availability checked later)."""
    value = value.strip().lower()
    if not _DEVICE_RE.match(value):
        raise click.BadParameter(f"expected auto, cpu, cuda, cuda:N or cuda:all, got {value!r}", param=param)
    return None if value == "auto" else value


# --- arguments and options ---------------------------------------------------------------------------------

volume_arg = click.argument("volume", type=click.Path(path_type=Path))  # a folder: the reader's file error (exit 1)


def device_option(all_gpus: bool = False):
    """--device; ``all_gpus``: the command spreads views over every GPU with cuda:all (`warpvh histogram --omni`).
    Elsewhere cuda:all is not offered, and `check_device` refuses it with a message."""
    every = "; cuda:all: every GPU, for --omni (not --shard)" if all_gpus else ""
    return click.option(
        "--device",
        default="auto",
        show_default=True,
        callback=cb_device,
        metavar="auto|cpu|cuda[:N]" + "|cuda:all" * all_gpus,
        help=f"Where the kernels run (auto: the first CUDA device if present, else the CPU{every}).",
    )


device_opt = device_option()
json_opt = click.option("--json", "as_json", is_flag=True, help="Print a machine-readable JSON summary on stdout.")
overwrite_opt = click.option("--overwrite", is_flag=True, help="Replace output files that already exist.")
verbose_opt = click.option("--verbose", "-v", count=True, help="More log output on stderr (repeatable).")
quiet_opt = click.option("--quiet", "-q", count=True, help="Less output: no progress bars, no summary.")


def output_opt(help_text: str, required: bool = True, default=None):
    return click.option("--output", "-o", type=click.Path(path_type=Path), required=required, default=default,
                        show_default=default is not None, help=help_text)  # fmt: skip


#: --nan-as: a value float32 data can hold (1e39 had become Inf voxels).
NAN_AS = Real(-FLOAT32_MAX, FLOAT32_MAX, what=f"within float32 (+-{FLOAT32_MAX:.3g})")


def volume_options(f):
    """How to read the VOLUME file (raw layout, geometry overrides, NaN handling)."""
    opts = [
        click.option("--dims", callback=cb_dims, metavar="NXxNYxNZ",
                     help="Raw files: grid size (default: from an Open SciVis name or a JSON sidecar)."),
        click.option("--dtype", metavar="TYPE",
                     help="Raw files: voxel type, e.g. uint8, uint16, float32 (default: the name's or sidecar's)."),
        click.option("--endian", type=click.Choice(["little", "big"]),
                     help="Raw files: byte order (default: a name's _be / _le, else the sidecar's, else little)."),
        click.option("--spacing", callback=cb_triple, metavar="SX,SY,SZ",
                     help="Voxel size in world units (overrides the file's)."),
        click.option("--origin", callback=cb_triple, metavar="X,Y,Z",
                     help="World position of the first voxel (overrides the file's)."),
        click.option("--nan-as", type=NAN_AS, metavar="VALUE",
                     help="Replace NaN/Inf voxels by VALUE (without it such volumes are refused)."),
        click.option("--value-range", callback=cb_range, metavar="LO,HI",
                     help="Data values classified as 0 and 1 (default: the data's min and max); not with a TF of "
                          "its own range (the CT and 8-bit presets, --tf-range), which sets them."),
    ]  # fmt: skip
    for opt in reversed(opts):
        f = opt(f)
    return f


def tf_options(f):
    """The transfer function: a preset or a file, with ParaView unit handling."""
    opts = [
        click.option("--tf", "-t", "tf_spec", required=True, metavar="PRESET|FILE",
                     help="Transfer function: a preset (ramp, gaussians-4, ct-bone, ct-skin-muscle-bone, ct-surfaces, "
                          "tooth, engine) or a warpvh-tf / ParaView preset JSON file."),
        click.option("--tf-range", callback=cb_range, metavar="LO,HI",
                     help="Data values the TF's x = 0 and 1 stand for (overrides the file's)."),
        click.option("--paraview-units", type=click.Choice(["auto", "normalized", "data"]), default="auto",
                     show_default=True, help="ParaView presets: points in [0, 1] or in data units."),
        click.option("--tf-name", metavar="NAME", help="ParaView preset lists: which preset (default: the first)."),
    ]  # fmt: skip
    for opt in reversed(opts):
        f = opt(f)
    return f


class Angle(Real):
    """Degrees within +-`warpvh.camera.MAX_ANGLE`, imported at the first conversion (the camera brings numpy, which
    ``--help`` does not need)."""

    def convert(self, value, param, ctx):
        if self.hi is None:
            from warpvh.camera import MAX_ANGLE

            self.lo, self.hi = -MAX_ANGLE, MAX_ANGLE
            self.what = self._describe()
        return super().convert(value, param, ctx)


#: Angles (degrees) of the camera options: any turn, within the library's bound.
ANGLE = Angle()


def camera_options(f):
    """Camera placement (see `warpvh.Camera`)."""
    opts = [
        click.option("--view", type=click.Choice(VIEWS), help="Look along an axis (ParaView's convention)."),
        click.option("--azimuth", type=ANGLE, default=0.0, show_default=True,
                     help="Degrees about the up axis (orbits from --view if given)."),
        click.option("--elevation", type=ANGLE, default=0.0, show_default=True, help="Degrees towards the up axis."),
        click.option("--distance", type=Real(0.0, lo_open=True),
                     help="Eye to centre in world units [default: fit the volume]; orthographic: outside the volume."),
        click.option("--orthographic/--perspective", default=False, show_default=True, help="Projection."),
        click.option("--fov", type=Real(0.0, 180.0, lo_open=True, hi_open=True), default=30.0, show_default=True,
                     help="Field of view, degrees (shorter side)."),
        click.option("--zoom", type=Real(0.0, lo_open=True), default=1.0, show_default=True,
                     help="Magnification (2 shows half)."),
        click.option("--roll", type=ANGLE, default=0.0, show_default=True,
                     help="Degrees the image turns about the viewing direction (180: upside down)."),
    ]  # fmt: skip
    for opt in reversed(opts):
        f = opt(f)
    return f


step_opt = click.option("--step", type=Real(0.0, lo_open=True), default=0.5, show_default=True,
                        help="Sample spacing along rays, in units of the smallest voxel spacing (at most the volume's "
                             "diagonal).")  # fmt: skip
#: `warpvh.engine.SAMPLING`, `warpvh.engine.TF_EVAL` and `warpvh.engine.TABLE_FORMS`.
SAMPLING = ("auto", "array", "texture")
TF_EVAL = ("auto", "analytic", "table")
TABLE_FORMS = ("auto", "opacity", "step")


tf_eval_opt = click.option(
    "--tf-eval", type=click.Choice(TF_EVAL), default="auto", show_default=True,
    help="auto: an 8192-entry opacity table where its error is below 1e-4 of the peak, else the analytic TF; the "
         "output's settings say which was used.",
)  # fmt: skip


def march_options(f):
    """--step, --sampling, --tf-eval, --table-form and --shape-constants: how rays sample the volume and the TF
    (`warpvh.MarchSettings`)."""
    opts = [
        step_opt,
        click.option("--sampling", type=click.Choice(SAMPLING), default="auto", show_default=True,
                     help="array (what auto takes): trilinear in float32 on every device; texture: hardware "
                          "filtering on CUDA, ~1.4x faster, 8-bit weights (see benchmarks/RESULTS.md)."),
        tf_eval_opt,
        click.option("--table-form", type=click.Choice(TABLE_FORMS), default="auto", show_default=True,
                     help="What a TF table holds: opacity, or step (a full step's opacity and transparency: no "
                          "log or exp per sample; TFs without gradient modulation only); auto: step where it is "
                          "as accurate."),
        click.option("--shape-constants/--no-shape-constants", default=False, show_default=True,
                     help="Compile the volume's shape into the march kernel: 1-12% less kernel time (H100), one "
                          "more compile (~0.35 s on CUDA, cached on disk) per volume shape."),
    ]  # fmt: skip
    for opt in reversed(opts):
        f = opt(f)
    return f


# --- view-independent histograms, shards, sweeps -----------------------------------------------------------

#: `warpvh.viewsets.KINDS` keys as the CLI names them.
OMNI_KINDS = ("sphere", "cylinder")
#: `warpvh.independent.RADIAL_KINDS`.
RADIAL_KINDS = ("spherical", "cylindrical")
_SHARD_RE = re.compile(r"^\s*(\d+)\s*/\s*(\d+)\s*$")


def cb_shard(ctx, param, value):
    """``I/N`` with 0 <= I < N <= 2^20 (`warpvh.shards.MAX_SHARDS`) -> (I, N)."""
    if value is None:
        return None
    m = _SHARD_RE.match(value)
    if not m or not int(m[1]) < int(m[2]) <= 1 << 20:
        raise click.BadParameter(f"expected I/N with 0 <= I < N <= 1048576 (I counted from 0), got {value!r}",
                                 param=param)  # fmt: skip
    return int(m[1]), int(m[2])


def cb_address(ctx, param, value):
    """A non-empty address (an empty one had been taken as no --scheduler, the views then run here)."""
    if value is not None and not value.strip():
        raise click.BadParameter("expected an address such as tcp://host:8786, got ''", param=param)
    return value if value is None else value.strip()


def cb_positive(ctx, param, value):
    if value is not None and value < 1:
        raise click.BadParameter(f"must be a positive integer, got {value}", param=param)
    return value


views_opt = click.option("--views", type=int, callback=cb_positive, metavar="N",
                         help="Number of viewpoints (--omni sphere: N views; cylinder: N azimuths per height) "
                              "[default: 64].")  # fmt: skip
hemisphere_opt = click.option("--hemisphere", is_flag=True, help="Sphere views: only the upper half (elevation >= 0).")


def independent_options(f):
    """View-independent histograms (paper section 3.3) and how to spread their views."""
    opts = [
        click.option("--omni", type=click.Choice(OMNI_KINDS),
                     help="Omni-directional VH: the sum over views on a sphere (Fibonacci) or a cylinder."),
        views_opt,
        hemisphere_opt,
        click.option("--heights", type=int, default=1, show_default=True, callback=cb_positive,
                     help="--omni cylinder: rings of views at this many heights."),
        click.option("--radial", type=click.Choice(RADIAL_KINDS),
                     help="Radial VH: rays from the bounding sphere/cylinder inward, Jacobian-weighted."),
        click.option("--center", callback=cb_triple, metavar="X,Y,Z",
                     help="--radial: centre in world units [default: the volume centre]."),
        click.option("--hybrid", type=int, callback=cb_positive, metavar="K",
                     help="Hybrid VH: the sum of radial VHs about K = m^3 centres (8: the octant centres); "
                          "spherical unless --radial cylindrical."),
        click.option("--shard", callback=cb_shard, metavar="I/N",
                     help="--omni: compute shard I of N only and write a partial result (.npz) to -o; an -o of "
                          "the same job is kept (reruns resume). Merge with `warpvh merge`."),
        click.option("--scheduler", callback=cb_address, metavar="ADDRESS",
                     help="--omni: run on a dask cluster (tcp://host:8786; needs warpvh[dask])."),
    ]  # fmt: skip
    for opt in reversed(opts):
        f = opt(f)
    return f
