"""Plots of visibility histograms (matplotlib, an optional extra: ``pip install 'warpvh[plot]'``).

- `plot_vh`: the 1D visibility histogram over the opacity TF and the plain data histogram (paper, fig. 1).
- `plot_vh2d`: the 2D (value x gradient magnitude) visibility histogram as a heat map over the 2D data
  histogram (paper, fig. 4).

Both return a matplotlib ``Figure`` (no pyplot state, Agg canvas) that `save_figure` writes atomically.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

#: Colours: the paper draws the VH in purple and the opacity TF in red over a grey data histogram.
VH_COLOR = "#6a3d9a"
TF_COLOR = "#d62728"
DATA_COLOR = "#9e9e9e"
#: Figure formats `save_figure` writes.
FIGURE_EXTENSIONS = (".png", ".pdf", ".svg")
#: Log plots show this many decades below the largest value.
LOG_DECADES = 5
#: Linear 1D plots clip data-histogram bins taller than this many times the rest (and label them).
CLIP_FACTOR = 2.5


def _matplotlib():
    """Import matplotlib lazily; a missing install names the extra."""
    try:
        import matplotlib
        from matplotlib.figure import Figure
    except ImportError:
        from warpvh.io import MissingExtraError

        raise MissingExtraError("plotting needs matplotlib: pip install 'warpvh[plot]'") from None
    return matplotlib, Figure


def require() -> None:
    """Raise `MissingExtraError` now if plotting would fail later (check before long computations)."""
    _matplotlib()


def _fraction(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    s = a.sum()
    return a / s if s > 0 else np.zeros_like(a)


def _tf_x(h, v: np.ndarray) -> np.ndarray:
    """TF coordinate x of data values v (the histogram's value range)."""
    vlo, vhi = h.settings.get("value_range", (h.value_edges[0], h.value_edges[-1]))
    return (v - vlo) / (vhi - vlo) if vhi > vlo else np.zeros_like(v)


def _tf_curves(tf, h, n: int = 1024):
    """Values (data units), opacity and colour of ``tf`` over the histogram's value range; for a TF with a 2D term
    the opacity is its largest value over the gradient magnitude."""
    v = np.linspace(h.value_edges[0], h.value_edges[-1], n)
    x = _tf_x(h, v)
    return v, np.clip(tf.opacity_max_over_gradient(x), 0.0, 1.0), np.clip(tf.color(x), 0.0, 1.0)


def _opacity_label(tf) -> str:
    return "opacity TF" + (" (max over |gradient|)" if tf.opacity_2d is not None else "")


def _subtitle(h) -> str:
    s = h.settings
    cam = s.get("camera", {})
    view = cam.get("view") or f"azimuth {cam.get('azimuth', 0):g}°, elevation {cam.get('elevation', 0):g}°"
    rays = s.get("rays", ["?", "?"])
    return f"{view} · {rays[0]}×{rays[1]} rays · step {s.get('step', '?')} · mode {s.get('mode', '?')}"


def plot_vh(h, tf=None, *, log: bool = False, title: str | None = None, value_label: str = "data value"):
    """The 1D visibility histogram over the opacity TF and the data histogram (paper, fig. 1).

    Args:
        h: a `VisibilityHistogram` (or anything with ``vh``, ``data_hist``, ``value_edges``, ``settings``,
            ``rays_hit``, ``exit_transmittance``, ``dropped_visibility``).
        tf: the `TransferFunction` used: its opacity is drawn on a second axis and its colours in a strip
            under the plot. None draws the histograms only.
        log: logarithmic histogram axis.
        title: figure title (default "Visibility histogram").
        value_label: x-axis label (data units).

    Returns:
        A matplotlib ``Figure``.
    """
    _, Figure = _matplotlib()
    edges = np.asarray(h.value_edges, dtype=np.float64)
    vh, data = _fraction(h.vh), _fraction(h.data_hist)
    fig = Figure(figsize=(8.0, 4.8), layout="constrained")
    if tf is not None:
        ax, strip = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [14, 1]})
    else:
        ax, strip = fig.subplots(1, 1), None
    handles = []
    handles.append(ax.stairs(data, edges, fill=True, color=DATA_COLOR, alpha=0.45, label="data histogram (voxels)"))
    handles.append(ax.stairs(vh, edges, fill=True, color=VH_COLOR, alpha=0.55, label="visibility histogram"))
    ax.stairs(vh, edges, color=VH_COLOR, linewidth=1.2)
    ax.set_ylabel("fraction of total")
    if log:
        top = max(vh.max(), data.max(), 1e-300)
        ax.set_yscale("log")
        ax.set_ylim(top * 10.0**-LOG_DECADES, top * 2.0)
    else:
        # a dominant background bin (air) would flatten everything else: clip it and label it
        ref = max(vh.max(), np.sort(data)[-3] if data.size >= 3 else data.max(), 1e-12)
        top = max(ref, data.max()) * 1.1 if data.max() <= CLIP_FACTOR * ref else ref * 1.25
        ax.set_ylim(0.0, top)
        for k, i in enumerate(np.flatnonzero(data > top)):  # one row each: neighbouring bins' labels had overlapped
            ax.annotate(f"↑ {data[i]:.0%}", (0.5 * (edges[i] + edges[i + 1]), top), xytext=(3, -12 - 10 * k),
                        textcoords="offset points", fontsize="x-small", color="#555555")  # fmt: skip
    ax.set_xlim(edges[0], edges[-1])
    ax.grid(True, which="major", alpha=0.25)
    if tf is not None:
        v, opacity, rgb = _tf_curves(tf, h)
        twin = ax.twinx()
        (line,) = twin.plot(v, opacity, color=TF_COLOR, linewidth=1.6, label=_opacity_label(tf))
        handles.append(line)
        twin.set_ylim(0.0, 1.05)
        twin.set_ylabel("opacity (per unit distance)", color=TF_COLOR)
        twin.tick_params(axis="y", colors=TF_COLOR)
        strip.imshow(rgb[None, :, :], aspect="auto", extent=(v[0], v[-1], 0, 1), interpolation="bilinear")
        strip.set_yticks([])
        strip.set_ylabel("colour", rotation=0, ha="right", va="center", fontsize="small")
        strip.set_xlabel(value_label)
    else:
        ax.set_xlabel(value_label)
    hit = max(int(h.rays_hit), 1)
    note = (f"{h.rays_hit} rays hit the volume\n"
            f"absorbed (VH sum): {float(np.sum(h.vh)) / hit:.1%}\n"
            f"left the volume: {h.exit_transmittance / hit:.1%}")  # fmt: skip
    if h.dropped_visibility > 0:
        note += f"\nearly termination: ≤ {h.dropped_visibility / hit:.2%}"
    ax.text(0.99, 0.97, note, transform=ax.transAxes, ha="right", va="top", fontsize="small",
            bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.8, "edgecolor": "#cccccc"})  # fmt: skip
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize="small", frameon=False)
    fig.suptitle(title or "Visibility histogram", fontweight="bold")
    ax.set_title(_subtitle(h), fontsize="small", color="#555555")
    return fig


def plot_vh2d(h, tf=None, *, log: bool = True, title: str | None = None, value_label: str = "data value"):
    """The 2D visibility histogram as a heat map over the 2D data histogram (paper, fig. 4).

    Args:
        h: a `VisibilityHistogram` with ``vh2d``, ``data_hist2d`` and ``gradient_edges``.
        tf: the `TransferFunction`; its opacity is drawn as a curve along the top for orientation, or for a TF
            that depends on the gradient magnitude as iso-opacity lines over (value, gradient).
        log: logarithmic colour scales (default: 2D histograms span many decades).
        title: figure title (default "2D visibility histogram").
        value_label: x-axis label (data units).

    Returns:
        A matplotlib ``Figure``.
    """
    matplotlib, Figure = _matplotlib()
    from matplotlib.colors import LogNorm, Normalize

    if h.vh2d is None or h.gradient_edges is None:
        raise ValueError("h has no 2D histogram (computed with gradient_bins=None)")
    ve, ge = np.asarray(h.value_edges, np.float64), np.asarray(h.gradient_edges, np.float64)
    vh2d, data2d = _fraction(h.vh2d).T, _fraction(h.data_hist2d).T  # rows: gradient bins
    extent = (ve[0], ve[-1], ge[0], ge[-1])
    fig = Figure(figsize=(8.0, 5.6), layout="constrained")
    ax = fig.subplots(1, 1)

    def norm(a):
        top = a.max()
        if top <= 0:
            return Normalize(0.0, 1.0)
        return LogNorm(top * 10.0**-LOG_DECADES, top) if log else Normalize(0.0, top)

    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import ListedColormap

    greys = ListedColormap(matplotlib.colormaps["Greys"](np.linspace(0.12, 0.6, 256)))
    ax.imshow(np.ma.masked_less_equal(data2d, 0.0), origin="lower", extent=extent, aspect="auto", cmap=greys,
              norm=norm(data2d), interpolation="nearest")  # fmt: skip
    # heat map whose faint end fades into the grey data histogram instead of painting it black
    heat, vnorm = matplotlib.colormaps["inferno"], norm(vh2d)
    level = np.clip(np.ma.filled(vnorm(np.ma.masked_less_equal(vh2d, 0.0)), 0.0), 0.0, 1.0)
    rgba = heat(0.15 + 0.85 * level)
    # cells below the colour bar (a Gaussian's float32 tail, 1e-10 of the total) stay clear: painted at its floor,
    # they had drawn solid rectangles over the data histogram
    rgba[..., 3] = np.where(vh2d >= vnorm.vmin, 0.35 + 0.65 * level, 0.0) * (vh2d > 0)
    ax.imshow(rgba, origin="lower", extent=extent, aspect="auto", interpolation="nearest")
    im = ScalarMappable(norm=vnorm, cmap=ListedColormap(heat(np.linspace(0.15, 1.0, 256))))
    cb = fig.colorbar(im, ax=ax, pad=0.02)
    cb.set_label("visibility (fraction of total)")
    gmax = h.settings.get("gradient_max")
    if tf is not None and tf.uses_gradient and gmax:  # iso-opacity lines of A(x, g / g_max) over the histogram
        v = np.linspace(ve[0], ve[-1], 257)
        g = np.linspace(ge[0], ge[-1], 129)
        vv, gg = np.meshgrid(v, g, indexing="xy")
        a = tf.opacity_at(_tf_x(h, vv), np.clip(gg / gmax, 0.0, 1.0))
        if a.max() > 0:
            cs = ax.contour(vv, gg, a, levels=np.array([0.1, 0.3, 0.5, 0.7, 0.9]) * a.max(), colors=TF_COLOR,
                            linewidths=0.9, alpha=0.9)  # fmt: skip
            ax.clabel(cs, fontsize="x-small", fmt="%.2g")
            ax.plot([], [], color=TF_COLOR, label="opacity TF A(value, |gradient|), iso-lines")
            ax.legend(loc="upper right", fontsize="small", framealpha=0.85)
    elif tf is not None:
        v, opacity, _ = _tf_curves(tf, h)
        ax.plot(v, ge[0] + opacity * (ge[-1] - ge[0]), color=TF_COLOR, linewidth=1.2, alpha=0.9,
                label="opacity TF (0 to 1 over the height)")  # fmt: skip
        ax.legend(loc="upper right", fontsize="small", framealpha=0.85)
    ax.set_xlabel(value_label)
    ax.set_ylabel("gradient magnitude (data units per world unit)")
    ax.set_xlim(ve[0], ve[-1])
    ax.set_ylim(ge[0], ge[-1])
    fig.suptitle(title or "2D visibility histogram", fontweight="bold")
    ax.set_title(_subtitle(h) + " · grey: data histogram", fontsize="small", color="#555555")
    return fig


def save_figure(fig, path: str | os.PathLike, *, overwrite: bool = False, dpi: int = 150) -> Path:
    """Write ``fig`` atomically (temporary file, then rename); the format comes from the ending.

    Raises:
        ValueError: unknown ending (see `FIGURE_EXTENSIONS`).
        FileExistsError: ``path`` exists and ``overwrite`` is False.
        FileNotFoundError: the destination folder does not exist.
    """
    from warpvh.io import _atomic_write, _output_path

    path, ext = _output_path(path, FIGURE_EXTENSIONS, overwrite, "plots")
    _atomic_write(path, lambda fh: fig.savefig(fh, format=ext[1:], dpi=dpi, metadata=_fig_meta(ext)))
    return path


def _fig_meta(ext: str) -> dict:
    from warpvh import __version__

    return {"Software": f"warpvh {__version__}"} if ext == ".png" else {"Creator": f"warpvh {__version__}"}
