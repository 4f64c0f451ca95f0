"""Reading, writing and built-in presets of transfer functions.

Two file formats are understood:

- **warpvh-tf** (ours): the JSON written by `TransferFunction.to_dict` / `write_tf`, recognised by
  ``"format": "warpvh-tf"``. Positions are classification values x in [0, 1] unless the file says
  ``"units": "data"`` (then they are data values, converted with ``value_range``).
- **ParaView presets**: a JSON list of preset dicts (as ParaView's "Export" writes) or one preset dict, with
  ``"RGBPoints"`` ``[x, r, g, b, ...]`` and optionally ``"Points"`` ``[x, opacity, midpoint, sharpness, ...]``.
  Colours are interpolated in RGB whatever the preset's ``"ColorSpace"`` says (an approximation for
  ``"Diverging"``/``"Lab"`` maps); ``"NanColor"``, annotations and indexed colours are ignored.

Built-in presets (`PRESETS`, `get_tf`), with the value range each one is defined over:

=======================  ==============  ========================================================
name                     value_range     what
=======================  ==============  ========================================================
``ramp``                 None            linear opacity 0 -> 1, grey-scale colour
``gaussians-4``          None            4 equal Gaussians at x = 1/8, 3/8, 5/8, 7/8, rainbow colour
``ct-bone``              (0, 4095)       12-bit CT: bone only (ramp 1600 -> 2400, ivory)
``ct-skin-muscle-bone``  (0, 4095)       12-bit CT: skin (tan), muscle (red), bone (ivory)
``ct-surfaces``          (0, 4095)       12-bit CT, 2D widgets: the skin and bone surfaces (high gradient)
``tooth``                (0, 255)        the 8-bit "tooth" CT: dentine and enamel
``engine``               (0, 255)        the 8-bit "engine" CT: the two metal classes
=======================  ==============  ========================================================

The CT presets are in 12-bit CT units as stored in the "cthead" volume (air ~0-100, soft tissue and brain
~1000-1100, bone ~1900-2600, max ~3300) and in `warpvh.data_gen`'s head phantom (uint16: air 24, fat 930,
brain 1030, skin 1070, muscle 1100, vessel 1450, bone 2300). They do not suit data in other units (e.g. the
float32 phantom, whose values are ``ct / 4095``); `check_tf_range` detects that.

All problems with a file raise `TFFormatError` (a ValueError) with a one-line message naming the file; a bad
``value_range`` argument raises a plain ValueError (`check_value_range`). Every number must fit float32 (the kernels').
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from warpvh.tf import (
    WHITE,
    ColorMap,
    GaussianMixture,
    PiecewiseLinear,
    TransferFunction,
    Widgets2D,
    float32_range_problem,
)

__all__ = [
    "GRADIENT_EXPONENT_MAX",
    "PRESETS",
    "TFFormatError",
    "check_tf_range",
    "check_value_range",
    "get_tf",
    "paraview_preset",
    "read_tf",
    "tf_from_dict",
    "tf_from_paraview",
    "write_paraview",
    "write_tf",
]

#: Upper bound accepted for gradient-modulation exponents read from a file.
GRADIENT_EXPONENT_MAX = 1e3
#: Samples per ParaView opacity segment whose midpoint / sharpness make it non-linear.
PARAVIEW_SEGMENT_SAMPLES = 64
#: Most points that resampling non-linear ParaView opacity segments may add (about 2000 segments; bounds time
#: and memory, and the size of every output that stores the TF).
PARAVIEW_MAX_EXTRA_POINTS = 1 << 17
#: Uniform samples used to write a Gaussian mixture as ParaView opacity points (plus a few around each peak).
PARAVIEW_GAUSSIAN_SAMPLES = 256
#: Extra samples per Gaussian, spread over +-4 sigma, so narrow peaks survive the conversion.
PARAVIEW_PEAK_SAMPLES = 17
#: ParaView midpoints are moved this far away from 0 and 1 (as vtkPiecewiseFunction does).
_MIDPOINT_EPS = 1e-5
#: Gaussian centres +- this many sigmas count when a data-unit value range is inferred from the points.
_INFER_SIGMAS = 3.0

_FORMAT = "warpvh-tf"
_VERSION = 1
_DICT_SOURCE = "<dict>"
#: Largest magnitude accepted for any number (the kernels compute in float32).
_FLOAT32_MAX = float(np.finfo(np.float32).max)


class TFFormatError(ValueError):
    """A transfer-function file or dict is malformed; the message is one line naming the source."""


def _err(src: str, msg: str) -> TFFormatError:
    return TFFormatError(f"{src}: {msg}" if src else msg)


# ----------------------------------------------------------------------------------------------------------------
# validation helpers


def _table(value, cols: int | None, where: str, src: str, layout: str) -> np.ndarray:
    """A non-empty list of rows of ``cols`` (None: any equal number of) finite numbers as float64 (n, cols)."""
    if not isinstance(value, list) or not value:
        raise _err(src, f"{where} must be a non-empty list of {layout} rows")
    if not all(isinstance(row, list | tuple) or (isinstance(row, np.ndarray) and row.ndim == 1) for row in value):
        raise _err(src, f"{where} must be a list of {layout} rows, got a flat list")
    lengths = {len(row) for row in value}
    if len(lengths) > 1:
        raise _err(src, f"{where} must be a list of {layout} rows (rows of unequal length)")
    width = lengths.pop()
    if cols is not None and width != cols:
        raise _err(src, f"{where} must be a list of {layout} rows, got shape {[len(value), width]}")
    flat = [v for row in value for v in row]
    if not _all_numbers(flat):
        raise _err(src, f"{where} must hold numbers only ({layout} rows)")
    return _finite(_floats(flat, where, src).reshape(len(value), width), where, src)


def _flat(value, stride: int, where: str, src: str, layout: str) -> np.ndarray:
    """A flat list of numbers, ``stride`` per point, as float64 of shape (n, stride)."""
    if not isinstance(value, list) or not value:
        raise _err(src, f"{where} must be a non-empty flat list [{layout}, ...]")
    if not _all_numbers(value):
        raise _err(src, f"{where} must be a flat list of numbers [{layout}, ...]")
    if len(value) % stride:
        raise _err(src, f"{where} must hold {stride} numbers per point [{layout}, ...], got {len(value)} numbers")
    return _finite(_floats(value, where, src).reshape(-1, stride), where, src)


def _is_number_type(t: type) -> bool:
    """A JSON (or numpy) number type; booleans are not numbers here although bool is an int in Python."""
    return issubclass(t, int | float | np.integer | np.floating) and not issubclass(t, bool | np.bool_)


def _all_numbers(values: list) -> bool:
    return all(map(_is_number_type, set(map(type, values))))


def _floats(values: list, where: str, src: str) -> np.ndarray:
    """A flat list of numbers as float64; integers too large for a float are refused, not a crash."""
    try:
        return np.array(values, dtype=np.float64)
    except OverflowError:
        big = next(v for v in values if abs(v) > _FLOAT32_MAX)
        raise _err(src, f"{where}: number {_show(big)} is too large") from None


def _show(value) -> str:
    """``repr(value)``, shortened: a JSON integer can have thousands of digits."""
    text = repr(value)
    return text if len(text) <= 24 else f"{text[:20]}...({len(text)} characters)"


def _finite(arr: np.ndarray, where: str, src: str) -> np.ndarray:
    """Every value finite and within float32 range (the kernels compute in float32)."""
    bad = ~np.isfinite(arr)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        raise _err(src, f"{where}: NaN or infinite value in point {row}")
    big = np.abs(arr) > _FLOAT32_MAX
    if big.any():
        row, col = (int(i) for i in np.argwhere(big)[0])
        raise _err(src, f"{where}: value {arr[row, col]:g} in point {row} is beyond float32 range (+-3.4e38)")
    return arr


def _increasing(xs: np.ndarray, where: str, src: str) -> None:
    """x positions must be non-decreasing (equal neighbours make a step)."""
    down = np.flatnonzero(np.diff(xs) < 0)
    if down.size:
        i = int(down[0]) + 1
        raise _err(src, f"{where}: x positions must be non-decreasing, point {i} has x={xs[i]:g} after {xs[i - 1]:g}")


def _within(values: np.ndarray, lo: float, hi: float, what: str, where: str, src: str) -> None:
    if values.size and (values.min() < lo or values.max() > hi):
        raise _err(src, f"{where}: {what} must lie in [{lo:g}, {hi:g}], got [{values.min():g}, {values.max():g}]")


def _number(value, where: str, src: str) -> float:
    """A finite number within float32 range."""
    if not _is_number_type(type(value)):
        raise _err(src, f"{where} must be a finite number, got {_show(value)}")
    try:
        number = float(value)
    except OverflowError:
        raise _err(src, f"{where}: number {_show(value)} is too large") from None
    if not np.isfinite(number):
        raise _err(src, f"{where} must be a finite number, got {_show(value)}")
    if abs(number) > _FLOAT32_MAX:
        raise _err(src, f"{where}: {number:g} is beyond float32 range (+-3.4e38)")
    return number


def _range(value, where: str, src: str) -> tuple[float, float]:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise _err(src, f"{where} must be [lo, hi], got {_show(value)}")
    lo, hi = (_number(v, where, src) for v in value)
    if not hi > lo:
        raise _err(src, f"{where} [{lo:g}, {hi:g}] is degenerate: need lo < hi")
    if problem := float32_range_problem(lo, hi):  # the kernels classify in float32: x = (v - lo) * scale
        raise _err(src, f"{where} [{lo:g}, {hi:g}] {problem}")
    return lo, hi


def check_value_range(value_range) -> tuple[float, float] | None:
    """A caller's ``value_range`` override as ``(lo, hi)`` floats (None stays None).

    Raises:
        ValueError: not two finite numbers with lo < hi that float32 resolves. Not a `TFFormatError`: the
            argument is wrong, not a file.
    """
    if value_range is None:
        return None
    try:
        return _range(value_range, "value_range override", "")
    except TFFormatError as e:
        raise ValueError(str(e)) from None


def _to_unit(xs: np.ndarray, vr: tuple[float, float], where: str, src: str) -> np.ndarray:
    """Data values mapped to x by the value range; x must stay within float32 range too."""
    lo, width = vr[0], vr[1] - vr[0]
    with np.errstate(over="ignore"):
        x = (xs - lo) / width
    big = ~(np.abs(x) <= _FLOAT32_MAX)
    if big.any():
        i = int(np.flatnonzero(big)[0])
        raise _err(src, f"{where}: point {i} ({xs[i]:g}) lies too far outside value_range [{vr[0]:g}, {vr[1]:g}]")
    return x


def _key(d: dict, key: str, where: str, src: str):
    if key not in d:
        raise _err(src, f"missing key {key!r} in {where}")
    return d[key]


def _build(src: str, **kwargs) -> TransferFunction:
    """Construct the TF, turning any remaining ValueError of `warpvh.tf` into a TFFormatError."""
    try:
        return TransferFunction(**kwargs)
    except (TypeError, ValueError) as e:
        raise _err(src, str(e)) from None


# ----------------------------------------------------------------------------------------------------------------
# our format


def _check_version(version, src: str) -> None:
    """Versions 1.._VERSION; an integral float (``1.0``, as some JSON writers put it) counts as that integer."""
    if isinstance(version, float) and version.is_integer():
        version = int(version)
    if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version <= _VERSION:
        raise _err(src, f"unsupported version {_show(version)} (this warpvh reads version {_VERSION})")


def tf_from_dict(
    d: dict, *, value_range: Sequence[float] | None = None, source: str = _DICT_SOURCE
) -> TransferFunction:
    """The inverse of `TransferFunction.to_dict`.

    Keys: ``"opacity"`` (required) ``{"type": "piecewise", "points": [[x, a], ...]}`` or ``{"type": "gaussians",
    "gaussians": [[a, mu, sigma], ...]}``; ``"color"`` ``{"points": [[x, r, g, b], ...]}`` (default white);
    ``"gradient_modulation"`` ``{"k": k}`` or ``{"points": [[x, k], ...]}``; ``"opacity_2d"`` (nested list of
    shape (nx, ng)) or ``"widgets_2d"`` ``[[a, mx, mg, sx, sg], ...]`` (2D Gaussian widgets over x and g / g_max,
    `warpvh.tf.Widgets2D`; mx and sx in data units with ``"units": "data"``); ``"unit_distance"``;
    ``"value_range"`` ``[lo, hi]``; ``"name"``. ``"format"`` and ``"version"`` are checked when present.

    With ``"units": "data"`` every x (and Gaussian mu and sigma) is a data value; it is mapped to [0, 1] by the
    value range: ``value_range`` if given, else the dict's, else inferred from the smallest and largest x of all
    point lists (Gaussians count as mu +- 3 sigma).

    Args:
        d: the parsed JSON object.
        value_range: data values ``(lo, hi)`` that x = 0 and 1 stand for; overrides the dict's.
        source: label for error messages (the file name when reading a file).

    Raises:
        TFFormatError: wrong structure, missing keys, NaN, decreasing x, values out of range, lo >= hi.
        ValueError: a bad ``value_range`` argument (see `check_value_range`).
    """
    src = source
    override = check_value_range(value_range)
    if not isinstance(d, dict):
        raise _err(src, f"a transfer function must be a JSON object, got {type(d).__name__}")
    fmt = d.get("format", _FORMAT)
    if fmt != _FORMAT:
        raise _err(src, f"unknown format {_show(fmt)}, expected {_FORMAT!r}")
    _check_version(d.get("version", _VERSION), src)
    name = d.get("name", "tf")
    if not isinstance(name, str):
        raise _err(src, f"name must be a string, got {_show(name)}")
    units = d.get("units", "normalized")
    if units not in ("normalized", "data"):
        raise _err(src, f"units must be 'normalized' or 'data', got {_show(units)}")

    # opacity
    op = _key(d, "opacity", "the transfer function", src)
    if not isinstance(op, dict):
        raise _err(src, f"opacity must be an object with a 'type', got {type(op).__name__}")
    kind = _key(op, "type", "opacity", src)
    if kind == "piecewise":
        opacity = _table(_key(op, "points", "opacity", src), 2, "opacity.points", src, "[x, a]")
        _increasing(opacity[:, 0], "opacity.points", src)
        _within(opacity[:, 1], 0.0, 1.0, "opacity", "opacity.points", src)
    elif kind == "gaussians":
        opacity = _table(_key(op, "gaussians", "opacity", src), 3, "opacity.gaussians", src, "[a, mu, sigma]")
        _within(opacity[:, 0], 0.0, 1.0, "amplitudes", "opacity.gaussians", src)
        if opacity[:, 2].min() <= 0:
            raise _err(src, f"opacity.gaussians: sigma must be > 0, got {opacity[:, 2].min():g}")
    else:
        raise _err(src, f"opacity.type must be 'piecewise' or 'gaussians', got {_show(kind)}")

    # colour
    color = None
    if d.get("color") is not None:
        c = d["color"]
        if not isinstance(c, dict):
            raise _err(src, f"color must be an object with 'points', got {type(c).__name__}")
        color = _table(_key(c, "points", "color", src), 4, "color.points", src, "[x, r, g, b]")
        _increasing(color[:, 0], "color.points", src)
        _within(color[:, 1:], 0.0, 1.0, "colour components", "color.points", src)

    # gradient modulation
    k_const, k_points = None, None
    if d.get("gradient_modulation") is not None:
        gm = d["gradient_modulation"]
        if not isinstance(gm, dict) or ("k" in gm) == ("points" in gm):
            raise _err(src, "gradient_modulation must be {'k': number} or {'points': [[x, k], ...]}")
        if "k" in gm:
            k_const = _number(gm["k"], "gradient_modulation.k", src)
            _within(np.array([k_const]), 0.0, GRADIENT_EXPONENT_MAX, "k", "gradient_modulation", src)
        else:
            k_points = _table(gm["points"], 2, "gradient_modulation.points", src, "[x, k]")
            _increasing(k_points[:, 0], "gradient_modulation.points", src)
            _within(k_points[:, 1], 0.0, GRADIENT_EXPONENT_MAX, "exponents", "gradient_modulation.points", src)

    opacity_2d = None
    if d.get("opacity_2d") is not None:
        opacity_2d = _table(d["opacity_2d"], None, "opacity_2d", src, "[a, ...]")
        if min(opacity_2d.shape) < 2:
            raise _err(src, f"opacity_2d must be a nested list of shape (>=2, >=2), got {list(opacity_2d.shape)}")
        _within(opacity_2d, 0.0, 1.0, "values", "opacity_2d", src)
    widgets = None
    if d.get("widgets_2d") is not None:
        if opacity_2d is not None:
            raise _err(src, "opacity_2d and widgets_2d cannot both be given (one 2D term)")
        widgets = _table(d["widgets_2d"], 5, "widgets_2d", src, "[a, mx, mg, sx, sg]")
        _within(widgets[:, 0], 0.0, 1.0, "amplitudes", "widgets_2d", src)
        _within(widgets[:, 2], 0.0, 1.0, "gradient centres mg", "widgets_2d", src)
        if widgets[:, 3:].min() <= 0:
            raise _err(src, f"widgets_2d: widths sx, sg must be > 0, got {widgets[:, 3:].min():g}")

    unit_distance = None
    if d.get("unit_distance") is not None:
        unit_distance = _number(d["unit_distance"], "unit_distance", src)
        if unit_distance <= 0:
            raise _err(src, f"unit_distance must be > 0, got {unit_distance:g}")

    if override is not None:
        vr = override
    elif d.get("value_range") is not None:
        vr = _range(d["value_range"], "value_range", src)
    else:
        vr = None

    if units == "data":
        if vr is None:
            xs = [color[:, 0]] if color is not None else []
            if k_points is not None:
                xs.append(k_points[:, 0])
            if kind == "piecewise":
                xs.append(opacity[:, 0])
            else:
                xs += [opacity[:, 1] - _INFER_SIGMAS * opacity[:, 2], opacity[:, 1] + _INFER_SIGMAS * opacity[:, 2]]
            if widgets is not None:
                xs += [widgets[:, 1] - _INFER_SIGMAS * widgets[:, 3], widgets[:, 1] + _INFER_SIGMAS * widgets[:, 3]]
            allx = np.concatenate(xs)
            vr = _range([float(allx.min()), float(allx.max())], "value_range inferred from the points", src)
        width = vr[1] - vr[0]
        if kind == "piecewise":
            opacity[:, 0] = _to_unit(opacity[:, 0], vr, "opacity.points", src)
        else:
            opacity[:, 1] = _to_unit(opacity[:, 1], vr, "opacity.gaussians", src)
            opacity[:, 2] /= width
        if color is not None:
            color[:, 0] = _to_unit(color[:, 0], vr, "color.points", src)
        if k_points is not None:
            k_points[:, 0] = _to_unit(k_points[:, 0], vr, "gradient_modulation.points", src)
        if widgets is not None:
            widgets[:, 1] = _to_unit(widgets[:, 1], vr, "widgets_2d", src)
            widgets[:, 3] /= width

    try:
        if kind == "piecewise":
            op_obj = PiecewiseLinear(opacity[:, 0], opacity[:, 1])
        else:
            op_obj = GaussianMixture(opacity[:, 0], opacity[:, 1], opacity[:, 2])
        col_obj = ColorMap(color[:, 0], color[:, 1:]) if color is not None else WHITE
        if k_points is not None:
            k = PiecewiseLinear(k_points[:, 0], k_points[:, 1], name="gradient_modulation", hi=GRADIENT_EXPONENT_MAX)
        else:
            k = k_const
        if widgets is not None:
            opacity_2d = Widgets2D(*widgets.T)
    except ValueError as e:
        raise _err(src, str(e)) from None
    return _build(
        src,
        opacity=op_obj,
        color=col_obj,
        gradient_exponent=k,
        opacity_2d=opacity_2d,
        unit_distance=unit_distance,
        value_range=vr,
        name=name,
    )


# ----------------------------------------------------------------------------------------------------------------
# ParaView presets


def _vtk_segment(s: np.ndarray, y1, y2, midpoint, sharpness) -> np.ndarray:
    """vtkPiecewiseFunction between two nodes at normalised positions ``s`` in [0, 1] (sharpness < 0.99).

    The node values, midpoint and sharpness are numbers or arrays broadcasting with ``s`` (one per sample).
    """
    m = np.clip(midpoint, _MIDPOINT_EPS, 1.0 - _MIDPOINT_EPS)
    s = np.where(s < m, 0.5 * s / m, 0.5 + 0.5 * (s - m) / (1.0 - m))
    linear = (1.0 - s) * y1 + s * y2
    p = 1.0 + 10.0 * sharpness
    s = np.where(s < 0.5, 0.5 * np.power(2.0 * s, p), np.where(s > 0.5, 1.0 - 0.5 * np.power(2.0 * (1.0 - s), p), s))
    ss, sss = s * s, s * s * s
    h1, h2, h3, h4 = 2 * sss - 3 * ss + 1, -2 * sss + 3 * ss, sss - 2 * ss + s, sss - ss
    t = (1.0 - sharpness) * (y2 - y1)
    curved = np.clip(h1 * y1 + h2 * y2 + (h3 + h4) * t, np.minimum(y1, y2), np.maximum(y1, y2))
    return np.where(np.asarray(sharpness) < 0.01, linear, curved)


def _segment_samples(pts: np.ndarray, src: str) -> tuple[np.ndarray, np.ndarray]:
    """Per segment between nodes: how many points replace it, and whether it is a step at its midpoint.

    Linear segments (midpoint 0.5, sharpness 0; flat or zero-width ones) need their end only, a step (sharpness
    > 0.99) three points, others ``PARAVIEW_SEGMENT_SAMPLES``; adding over ``PARAVIEW_MAX_EXTRA_POINTS`` is refused.
    """
    x1, y1, mid, sharp = pts[:-1].T
    x2, y2 = pts[1:, 0], pts[1:, 1]
    linear = ((np.abs(mid - 0.5) < 1e-9) & (sharp < 0.01)) | (x2 <= x1) | (y1 == y2)
    step = ~linear & (sharp > 0.99)
    counts = np.where(linear, 1, np.where(step, 3, PARAVIEW_SEGMENT_SAMPLES))
    extra = int(counts.sum()) - counts.size
    if extra > PARAVIEW_MAX_EXTRA_POINTS:
        curved = int((~linear & ~step).sum())
        raise _err(
            src,
            f"Points: {curved} non-linear segments (midpoint or sharpness set) would add {extra} points, more "
            f"than {PARAVIEW_MAX_EXTRA_POINTS}",
        )
    return counts, step


def _paraview_opacity(pts: np.ndarray, src: str = _DICT_SOURCE) -> tuple[np.ndarray, np.ndarray]:
    """ParaView opacity nodes ``(x, y, midpoint, sharpness)`` as piecewise-linear points (see `_segment_samples`).

    All segments at once: sample j of n in segment i lies at s = (j + 1) / n; every segment ends on its node.
    """
    counts, step = _segment_samples(pts, src)
    seg = np.repeat(np.arange(counts.size), counts)
    j = np.arange(seg.size) - np.repeat(np.cumsum(counts) - counts, counts)
    n = counts[seg]
    s = (j + 1) / n
    x1, y1, mid, sharp = pts[:-1][seg].T
    x2, y2 = pts[1:, 0][seg], pts[1:, 1][seg]
    xs = x1 + s * (x2 - x1)
    ys = _vtk_segment(s, y1, y2, mid, sharp)
    st = step[seg]
    xm = x1 + np.clip(mid, _MIDPOINT_EPS, 1.0 - _MIDPOINT_EPS) * (x2 - x1)
    xs = np.where(st & (j < 2), xm, xs)
    ys = np.where(st, np.where(j < 1, y1, y2), ys)
    end = j == n - 1
    xs, ys = np.where(end, x2, xs), np.where(end, y2, ys)
    return np.concatenate([pts[:1, 0], xs]), np.concatenate([pts[:1, 1], ys])


def tf_from_paraview(
    preset: dict,
    *,
    paraview_units: str = "auto",
    value_range: Sequence[float] | None = None,
    source: str = _DICT_SOURCE,
) -> TransferFunction:
    """A TF from one ParaView preset dict.

    Without ``"Points"`` the opacity is a ramp from 0 to 1 over the range of the ``"RGBPoints"``. Opacity
    midpoint and sharpness follow vtkPiecewiseFunction (midpoint 0.5 and sharpness 0 are linear; other
    segments are resampled into ``PARAVIEW_SEGMENT_SAMPLES`` linear pieces, adding at most
    ``PARAVIEW_MAX_EXTRA_POINTS`` points).

    Args:
        preset: dict with ``"RGBPoints"`` and optionally ``"Points"``, ``"Name"``.
        paraview_units: ``"normalized"`` (x already in [0, 1]), ``"data"`` (x are data values) or ``"auto"``
            (normalized if every x lies in [0, 1], else data).
        value_range: data values ``(lo, hi)`` that x = 0 and 1 stand for. With data units it defaults to the
            smallest and largest x of the points; with normalized units it is just stored in the TF.
        source: label for error messages.

    Raises:
        TFFormatError: a malformed preset, or one whose non-linear segments would add over
            ``PARAVIEW_MAX_EXTRA_POINTS`` points.
        ValueError: a bad ``value_range`` argument (see `check_value_range`).
    """
    src = source
    if paraview_units not in ("auto", "normalized", "data"):
        raise ValueError(f"paraview_units must be 'auto', 'normalized' or 'data', got {paraview_units!r}")
    if not isinstance(preset, dict):
        raise _err(src, f"a ParaView preset must be a JSON object, got {type(preset).__name__}")
    name = preset.get("Name", "paraview")
    if not isinstance(name, str):
        raise _err(src, f"Name must be a string, got {_show(name)}")
    if "RGBPoints" not in preset:
        raise _err(src, f"missing key 'RGBPoints' in ParaView preset {name!r}")
    vr = check_value_range(value_range)
    rgb = _flat(preset["RGBPoints"], 4, "RGBPoints", src, "x, r, g, b")
    _increasing(rgb[:, 0], "RGBPoints", src)
    _within(rgb[:, 1:], 0.0, 1.0, "colour components", "RGBPoints", src)
    if preset.get("Points") is not None:
        op = _flat(preset["Points"], 4, "Points", src, "x, opacity, midpoint, sharpness")
        _increasing(op[:, 0], "Points", src)
        _within(op[:, 1], 0.0, 1.0, "opacity", "Points", src)
        _within(op[:, 2:], 0.0, 1.0, "midpoint and sharpness", "Points", src)
    else:
        lo_x, hi_x = rgb[0, 0], rgb[-1, 0]
        op = np.array([[lo_x, 0.0, 0.5, 0.0], [hi_x, 1.0, 0.5, 0.0]]) if hi_x > lo_x else np.array([[lo_x, 1, 0.5, 0]])

    allx = np.concatenate([rgb[:, 0], op[:, 0]])
    units = paraview_units
    if units == "auto":
        units = "normalized" if allx.min() >= 0.0 and allx.max() <= 1.0 else "data"
    if units == "normalized":
        if allx.min() < 0.0 or allx.max() > 1.0:
            raise _err(
                src,
                f"points span [{allx.min():g}, {allx.max():g}], outside [0, 1]; read them with paraview_units='data'",
            )
    else:
        if vr is None:
            vr = _range([float(allx.min()), float(allx.max())], "value_range inferred from the points", src)
        rgb[:, 0] = _to_unit(rgb[:, 0], vr, "RGBPoints", src)
        op[:, 0] = _to_unit(op[:, 0], vr, "Points", src)
    xs, ys = _paraview_opacity(op, src)
    try:
        opacity = PiecewiseLinear(xs, np.clip(ys, 0.0, 1.0))
        color = ColorMap(rgb[:, 0], rgb[:, 1:])
    except ValueError as e:
        raise _err(src, str(e)) from None
    return _build(src, opacity=opacity, color=color, value_range=vr, name=name)


def _pick_preset(presets: list, name: str | None, src: str) -> dict:
    if not presets:
        raise _err(src, "empty list of ParaView presets")
    if not all(isinstance(p, dict) for p in presets):
        raise _err(src, "a list of ParaView presets must hold JSON objects only")
    if name is None:
        return presets[0]
    for p in presets:
        if p.get("Name") == name:
            return p
    known = ", ".join(repr(p.get("Name")) for p in presets)
    raise _err(src, f"no preset named {name!r}; the file holds {known}")


def _opacity_points(tf: TransferFunction) -> tuple[np.ndarray, np.ndarray]:
    """The opacity as piecewise-linear points over x, spanning exactly [0, 1]."""
    op = tf.opacity
    if isinstance(op, PiecewiseLinear):
        xs, ys = op.xs, op.ys
    else:
        peaks = op.mu[:, None] + op.sigma[:, None] * np.linspace(-4.0, 4.0, PARAVIEW_PEAK_SAMPLES)[None, :]
        xs = np.unique(np.clip(np.concatenate([np.linspace(0.0, 1.0, PARAVIEW_GAUSSIAN_SAMPLES), peaks.ravel()]), 0, 1))
        ys = op(xs)
    return _span_unit(xs, ys)


def _span_unit(xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The points of a function over x (``ys`` (n,) or (n, c)) cropped to exactly [0, 1], the x the kernels evaluate:
    the points inside and, where none lies on an end, one there with the function's value (constant beyond the
    ends, linear between). A preset holds no value range: one whose points reached beyond [0, 1] had been read back
    in data units over their span (x = -1..2 became 0..1: opacity off by 0.3, another value range)."""
    ys2 = ys.reshape(len(xs), -1)

    def at(x: float) -> np.ndarray:
        return np.array([np.interp(x, xs, ys2[:, c]) for c in range(ys2.shape[1])])

    inside = (xs >= 0.0) & (xs <= 1.0)
    inside[: max(int(np.searchsorted(xs, 0.0, side="right")) - 1, 0)] = False  # a step at 0: its last value
    cx, cy = xs[inside], ys2[inside]
    if cx.size == 0 or cx[0] > 0.0:
        cx, cy = np.concatenate([[0.0], cx]), np.concatenate([at(0.0)[None], cy])
    if cx[-1] < 1.0:
        cx, cy = np.concatenate([cx, [1.0]]), np.concatenate([cy, at(1.0)[None]])
    return cx, cy.reshape((len(cx), *ys.shape[1:]))


def paraview_preset(tf: TransferFunction) -> dict:
    """The TF as one ParaView preset dict (``RGBPoints`` and linear ``Points``).

    Points are in data units when ``tf.value_range`` is set, else in [0, 1]; both lists span exactly x in
    [0, 1] (points beyond are cropped: a preset's range is its points' span when read in data units). A Gaussian
    mixture is sampled into about ``PARAVIEW_GAUSSIAN_SAMPLES`` points. ParaView has no place for gradient
    modulation, a 2D opacity or a unit distance: they are dropped with a warning.
    """
    dropped = [
        what
        for what, present in (
            ("gradient modulation", tf.gradient_exponent is not None),
            ("opacity_2d", tf.opacity_2d is not None and tf.widgets is None),
            ("widgets_2d", tf.widgets is not None),
            ("unit_distance", tf.unit_distance is not None),
        )
        if present
    ]
    if dropped:
        warnings.warn(f"ParaView presets cannot hold {', '.join(dropped)}: the preset has the rest only and renders "
                      "differently (the warpvh-tf JSON keeps everything)", stacklevel=3)  # fmt: skip
    lo, width = (tf.value_range[0], tf.value_range[1] - tf.value_range[0]) if tf.value_range else (0.0, 1.0)
    cx, crgb = _span_unit(tf.color.xs, tf.color.rgb)
    ox, oy = _opacity_points(tf)
    rgb_points = [float(v) for x, c in zip(cx, crgb, strict=True) for v in (lo + x * width, *c)]
    points = [float(v) for x, y in zip(ox, oy, strict=True) for v in (lo + x * width, y, 0.5, 0.0)]
    return {"Name": tf.name, "ColorSpace": "RGB", "RGBPoints": rgb_points, "Points": points}


def write_paraview(tf: TransferFunction, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
    """Write the TF as a ParaView preset file (a list holding one preset, see `paraview_preset`).

    Raises:
        FileExistsError: ``path`` exists and ``overwrite`` is False.
    """
    text = json.dumps([paraview_preset(tf)], indent=2) + "\n"
    return _atomic_write(Path(path), text, overwrite)


# ----------------------------------------------------------------------------------------------------------------
# files


def read_tf(
    path: str | os.PathLike,
    *,
    paraview_units: str = "auto",
    value_range: Sequence[float] | None = None,
    name: str | None = None,
) -> TransferFunction:
    """Read a transfer function from our JSON (``"format": "warpvh-tf"``) or a ParaView preset file.

    The format is told by the content: a JSON list, or an object with ``"RGBPoints"``, is ParaView's (see
    `tf_from_paraview`; without ``"Points"`` the opacity is a ramp 0 -> 1 over the RGBPoints range); an object
    with ``"format": "warpvh-tf"`` (or an ``"opacity"`` key) is ours (see `tf_from_dict`).

    Args:
        path: the file.
        paraview_units: ``"auto"``, ``"normalized"`` or ``"data"`` (ParaView files only, see `tf_from_paraview`).
        value_range: data values ``(lo, hi)`` that x = 0 and 1 stand for; for data-unit points the default is
            their min/max; otherwise it overrides the file's.
        name: which preset of a ParaView list (default the first); a single ParaView preset must have this name.

    Raises:
        FileNotFoundError: no such file.
        TFFormatError: empty file, invalid JSON (with line and column), unknown structure, bad values.
        ValueError: a bad ``value_range`` argument (see `check_value_range`).
        TypeError: ``name`` or ``paraview_units`` for a warpvh-tf file.
    """
    check_value_range(value_range)
    path = Path(path)
    src = str(path)
    if not path.exists():
        raise FileNotFoundError(f"transfer function file not found: {path}")
    if path.is_dir():
        raise _err(src, "is a directory, not a transfer function file")
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise _err(src, f"not UTF-8 text (byte {e.start})") from None
    if not text.strip():
        raise _err(src, "empty file")
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise _err(src, f"invalid JSON at line {e.lineno}, column {e.colno}: {e.msg}") from None
    except ValueError:  # an integer of more than sys.get_int_max_str_digits() digits
        raise _err(src, "invalid JSON: a number has too many digits") from None
    if isinstance(d, list):
        preset = _pick_preset(d, name, src)
        return tf_from_paraview(preset, paraview_units=paraview_units, value_range=value_range, source=src)
    if not isinstance(d, dict):
        raise _err(src, f"expected a JSON object or list, got {type(d).__name__}")
    if "RGBPoints" in d and "format" not in d:
        if name is not None and d.get("Name") != name:
            raise _err(src, f"no preset named {name!r}; the file holds {d.get('Name')!r}")
        return tf_from_paraview(d, paraview_units=paraview_units, value_range=value_range, source=src)
    if d.get("format") == _FORMAT or ("format" not in d and "opacity" in d):
        other = [k for k, given in (("name", name is not None), ("paraview_units", paraview_units != "auto")) if given]
        if other:  # had been ignored without a word
            raise TypeError(
                f"{', '.join(other)}: only for ParaView preset files, not for the warpvh-tf file {path.name}"
            )
        return tf_from_dict(d, value_range=value_range, source=src)
    if "format" in d:
        raise _err(src, f"unknown format {d['format']!r}, expected {_FORMAT!r}")
    raise _err(
        src,
        f'neither a warpvh-tf file ("format": "{_FORMAT}") nor a ParaView preset (a list, or an object '
        "with 'RGBPoints')",
    )


def write_tf(tf: TransferFunction, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
    """Write our JSON (``tf.to_dict()``) atomically: a temporary file in the same folder, then a rename.

    Raises:
        FileExistsError: ``path`` exists and ``overwrite`` is False.
        FileNotFoundError: the folder does not exist.
    """
    if not isinstance(tf, TransferFunction):
        raise TypeError(f"tf must be a TransferFunction, got {type(tf).__name__}")
    text = json.dumps(tf.to_dict(), indent=2) + "\n"
    return _atomic_write(Path(path), text, overwrite)


def _atomic_write(path: Path, text: str, overwrite: bool) -> Path:
    """Write ``text`` to ``path`` via a temporary file in the same folder; never leave the temporary behind."""
    if not overwrite and path.exists():
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    folder = path.parent
    if not folder.is_dir():
        raise FileNotFoundError(f"folder does not exist: {folder}")
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        if overwrite:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)  # fails if a file appeared meanwhile: no silent overwrite
            except FileExistsError:
                raise FileExistsError(f"{path} exists; pass overwrite=True to replace it") from None
            except OSError:  # file system without hard links
                if path.exists():
                    raise FileExistsError(f"{path} exists; pass overwrite=True to replace it") from None
                os.replace(tmp, path)
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)
    return path


# ----------------------------------------------------------------------------------------------------------------
# range checks


def check_tf_range(tf: TransferFunction, volume, *, strict: bool = False) -> str | None:
    """Warn when a TF with its own value range cannot show anything in this volume.

    Two cases give a message: the TF's value range does not overlap the data range at all, or the TF's opacity
    is zero over the whole data range (e.g. a 12-bit CT bone preset on 8-bit data). TFs without a value range
    use the volume's and always fit.

    Args:
        tf: the transfer function.
        volume: a `Volume` (its ``data_range`` is used) or a ``(lo, hi)`` pair of data values.
        strict: raise instead of returning the message.

    Returns:
        The message, or None when the ranges fit.

    Raises:
        TFFormatError: with ``strict=True``, when there is a message.
    """
    if tf.value_range is None:
        return None
    data_range = getattr(volume, "data_range", volume)
    try:
        d_lo, d_hi = (float(v) for v in data_range)
    except (TypeError, ValueError):
        raise TypeError(f"volume must be a Volume or a (lo, hi) pair, got {volume!r}") from None
    lo, hi = tf.value_range
    msg = None
    if hi < d_lo or lo > d_hi:
        msg = f"TF value range [{lo:g}, {hi:g}] lies outside the data range [{d_lo:g}, {d_hi:g}]"
    else:
        x_lo = np.clip((d_lo - lo) / (hi - lo), 0.0, 1.0)
        x_hi = np.clip((d_hi - lo) / (hi - lo), 0.0, 1.0)
        if float(tf.opacity.interval_max(np.array([x_lo]), np.array([x_hi]))[0]) <= 0.0:
            msg = f"TF opacity is zero over the whole data range [{d_lo:g}, {d_hi:g}] (TF value range [{lo:g}, {hi:g}])"
    if msg is not None and strict:
        raise TFFormatError(f"{tf.name}: {msg}")
    return msg


# ----------------------------------------------------------------------------------------------------------------
# presets

_CT_RANGE = (0.0, 4095.0)
_IVORY = (1.0, 0.96, 0.86)
_TAN = (0.86, 0.66, 0.48)
_RED = (0.78, 0.16, 0.12)


def _data_units(opacity: dict, color: list, value_range: tuple[float, float], name: str, **extra) -> TransferFunction:
    return tf_from_dict(
        {"format": _FORMAT, "units": "data", "name": name, "opacity": opacity, "color": {"points": color}, **extra},
        value_range=value_range,
        source=f"preset {name!r}",
    )


def _ramp() -> TransferFunction:
    """Linear opacity 0 -> 1 over x, grey-scale colour (dark grey -> white); value_range None."""
    return TransferFunction(
        PiecewiseLinear([0.0, 1.0], [0.0, 1.0]),
        ColorMap([0.0, 1.0], [[0.2, 0.2, 0.2], [1.0, 1.0, 1.0]]),
        name="ramp",
    )


def _gaussians_4() -> TransferFunction:
    """Four Gaussians (a 0.5, sigma 0.03) at x = 1/8, 3/8, 5/8, 7/8, rainbow colour; value_range None."""
    mu = (np.arange(4) + 0.5) / 4
    rainbow = [[0.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [1.0, 0.0, 0.0]]
    return TransferFunction(
        GaussianMixture(np.full(4, 0.5), mu, np.full(4, 0.03)),
        ColorMap(np.linspace(0.0, 1.0, 5), rainbow),
        name="gaussians-4",
    )


def _ct_bone() -> TransferFunction:
    """12-bit CT bone: opacity ramp 0 at 1600 -> 0.9 at 2400 -> 1 at 4095, ivory; value_range (0, 4095)."""
    return _data_units(
        {"type": "piecewise", "points": [[0, 0], [1600, 0], [2400, 0.9], [4095, 1.0]]},
        [[0, 0.9, 0.8, 0.65], [1600, 0.9, 0.8, 0.65], [2400, *_IVORY], [4095, *_IVORY]],
        _CT_RANGE,
        "ct-bone",
    )


def _ct_skin_muscle_bone() -> TransferFunction:
    """12-bit CT: skin (1070, tan, a 0.08), muscle (1100, red, a 0.15), bone (2300 and 3000, ivory, a 0.9).

    Skin and muscle are narrow (sigma 12) so the brain (~1030) and fat (~930) stay nearly clear; bone is two
    wide Gaussians (sigma 250 and 300) so dense bone stays opaque. value_range (0, 4095).
    """
    return _data_units(
        {
            "type": "gaussians",
            "gaussians": [[0.08, 1070, 12], [0.15, 1100, 12], [0.9, 2300, 250], [0.9, 3000, 300]],
        },
        [[0, *_TAN], [1070, *_TAN], [1100, *_RED], [1450, *_RED], [1800, *_IVORY], [4095, *_IVORY]],
        _CT_RANGE,
        "ct-skin-muscle-bone",
    )


def _ct_surfaces() -> TransferFunction:
    """12-bit CT, a 2D TF: two widgets over (value, g / g_max) on a flat 1D opacity, the skin surface (values
    between air and soft tissue, 600 +- 200, at high gradient, g / g_max 0.65 +- 0.15, a 0.3, tan) and the bone
    surface (1700 +- 250 at g / g_max 0.95 +- 0.2, a 0.8, ivory): boundaries, not interiors. value_range (0, 4095)."""
    return _data_units(
        {"type": "piecewise", "points": [[0, 1], [4095, 1]]},
        [[0, *_TAN], [900, *_TAN], [1400, *_IVORY], [4095, *_IVORY]],
        _CT_RANGE,
        "ct-surfaces",
        widgets_2d=[[0.3, 600, 0.65, 200, 0.15], [0.8, 1700, 0.95, 250, 0.2]],
    )


def _tooth() -> TransferFunction:
    """8-bit "tooth" CT: dentine (~162, a 0.12) and enamel (~236, a 0.6); background ~80 clear; (0, 255)."""
    return _data_units(
        {"type": "gaussians", "gaussians": [[0.12, 162, 8], [0.6, 236, 8]]},
        [[0, 0.9, 0.75, 0.55], [162, 0.95, 0.8, 0.6], [236, 1.0, 1.0, 0.97], [255, 1.0, 1.0, 0.97]],
        (0.0, 255.0),
        "tooth",
    )


def _engine() -> TransferFunction:
    """8-bit "engine" CT: the lighter metal (~142, blue-grey, a 0.05) and the denser one (192-255, orange, a 0.6).

    value_range (0, 255).
    """
    return _data_units(
        {"type": "gaussians", "gaussians": [[0.05, 142, 8], [0.6, 225, 25]]},
        [[0, 0.55, 0.65, 0.8], [142, 0.55, 0.65, 0.8], [200, 1.0, 0.6, 0.2], [255, 1.0, 0.6, 0.2]],
        (0.0, 255.0),
        "engine",
    )


#: Built-in presets: name -> factory returning a new TransferFunction (value ranges in the module docstring).
PRESETS: dict[str, Callable[[], TransferFunction]] = {
    "ramp": _ramp,
    "gaussians-4": _gaussians_4,
    "ct-bone": _ct_bone,
    "ct-skin-muscle-bone": _ct_skin_muscle_bone,
    "ct-surfaces": _ct_surfaces,
    "tooth": _tooth,
    "engine": _engine,
}


def get_tf(spec: str | os.PathLike | TransferFunction, *, volume=None, **read_kwargs) -> TransferFunction:
    """A TF from a preset name (see `PRESETS`), a file path (see `read_tf`) or a TransferFunction (as is).

    A string is a preset name when it is one; otherwise it is a path if it names an existing file or looks like
    one (has a folder or an extension).

    Args:
        spec: preset name, path, or TransferFunction.
        volume: if given, `check_tf_range` is run against it and its message issued as a `UserWarning`.
        **read_kwargs: passed to `read_tf` for paths (``paraview_units``, ``value_range``, ``name``); a preset or a
            TransferFunction takes ``value_range`` only (the others are for files).

    Raises:
        TFFormatError: unknown preset name (the message lists the known ones), or a malformed file.
        FileNotFoundError: a path that does not exist.
        ValueError: a bad ``value_range`` for a path (see `check_value_range`).
    """
    preset = isinstance(spec, str) and spec in PRESETS
    if preset or isinstance(spec, TransferFunction):
        tf = PRESETS[spec]() if preset else spec
        other = sorted(k for k, v in read_kwargs.items() if v is not None and k != "value_range")
        if other:
            raise TypeError(f"{', '.join(other)}: only for TF files, not for {tf.name!r}")
        if (vr := check_value_range(read_kwargs.get("value_range"))) is not None:
            tf = dataclasses.replace(tf, value_range=vr, _digest=[])
    elif isinstance(spec, str | os.PathLike):
        p = Path(spec)
        if not (p.exists() or p.suffix or len(p.parts) > 1):
            known = ", ".join(PRESETS)
            raise TFFormatError(f"unknown transfer function preset {str(spec)!r}; known presets: {known} (or a path)")
        tf = read_tf(p, **read_kwargs)
    else:
        raise TypeError(f"spec must be a preset name, a path or a TransferFunction, got {type(spec).__name__}")
    if volume is not None:
        msg = check_tf_range(tf, volume)
        if msg is not None:
            warnings.warn(f"{tf.name}: {msg}", stacklevel=2)
    return tf
