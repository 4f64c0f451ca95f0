"""A slow, independent NumPy implementation of the march (float64 by default), for tests and benchmarks.

It follows the conventions of `warpvh` (see the package docstring) without sharing any code with the kernels:
rays from `View.rays`, box clipping, midpoint samples of equal segments (the last one shorter), trilinear
sampling, the TF's own NumPy evaluation, exact opacity correction, front-to-back compositing. All rays are
marched together, one sample index at a time.
"""

from __future__ import annotations

import numpy as np

from warpvh.camera import View
from warpvh.engine import AMBIENT, DIFFUSE, EARLY_TERMINATION, SHININESS, SPECULAR, shade_gradient
from warpvh.tf import TransferFunction
from warpvh.volume import Volume


def gradient(volume: Volume, dtype=np.float64) -> np.ndarray:
    """World-space gradient [z, y, x, (gx, gy, gz)]: central differences, one-sided at the border."""
    v = volume.data.astype(dtype)
    gz, gy, gx = np.gradient(v, *(np.asarray(volume.spacing[::-1], dtype=dtype)), edge_order=1)
    return np.stack([gx, gy, gz], axis=-1)


def _trilinear(vol: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Trilinear lookup of vol[z, y, x(, c)] at continuous indices f (..., 3) in (x, y, z) order, clamped.

    Nested lerps ``a + (b - a) t``, as the kernels: exact on a plateau (a weighted sum of the 8 corners is not, so a
    TF step at a plateau's value had flipped at random, VH L1 0.02-0.08)."""
    n = np.array(vol.shape[2::-1])
    g = np.clip(f, 0, n - 1)
    c = np.minimum(g.astype(np.int64), n - 2)
    w = g - c
    x, y, z = c[..., 0], c[..., 1], c[..., 2]

    def at(dx, dy, dz):
        return vol[z + dz, y + dy, x + dx].astype(np.float64)

    def lerp(a, b, t):
        return a + (b - a) * (t[..., None] if a.ndim > t.ndim else t)

    wx, wy, wz = w[..., 0], w[..., 1], w[..., 2]
    y0 = lerp(lerp(at(0, 0, 0), at(1, 0, 0), wx), lerp(at(0, 1, 0), at(1, 1, 0), wx), wy)
    y1 = lerp(lerp(at(0, 0, 1), at(1, 0, 1), wx), lerp(at(0, 1, 1), at(1, 1, 1), wx), wy)
    return lerp(y0, y1, wz)


def _box(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (lo - o) / d, (hi - o) / d
    parallel = d == 0
    inside = (o >= lo) & (o <= hi)
    tn = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(ta, tb))
    tf = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(ta, tb))
    return np.maximum(tn.max(axis=1), 0.0), tf.min(axis=1)


def view_rays(view: View, kind: str, width: int, height: int, lo: np.ndarray, hi: np.ndarray):
    """Origins, directions, box interval [t0, t1] and Jacobian factor (sin(phi); 1 for camera and cylindrical
    rays) of every ray of ``view`` (float64): camera rays (`View.rays`), or for ``kind`` "spherical" /
    "cylindrical" the radial rays of a `radial_frame` from radius R inward, t in [0, R], as the march kernel's."""
    if kind == "camera":
        o, d = view.rays(width, height)
        t0, t1 = _box(o, d, lo, hi)
        return o, d, t0, t1, np.ones(len(o))
    py, px = np.divmod(np.arange(width * height), width)
    theta = ((px + 0.5) / width * 2.0 * np.pi)[:, None]
    radial = np.cos(theta) * view.right + np.sin(theta) * view.forward
    if kind == "spherical":
        phi = ((py + 0.5) / height * np.pi)[:, None]
        jac = np.sin(phi[:, 0])
        radial = radial * np.sin(phi) + np.cos(phi) * view.up
        o = np.broadcast_to(view.eye, radial.shape)
    else:
        jac = np.ones(len(radial))
        o = view.eye + ((1.0 - (py + 0.5) / height * 2.0) * view.half_height)[:, None] * view.up
    o, d = o + view.half_width * radial, -radial
    t0, t1 = _box(o, d, lo, hi)
    return o, d, t0, np.minimum(t1, view.half_width), jac


def march(
    volume: Volume,
    tf: TransferFunction,
    view: View,
    width: int,
    height: int,
    *,
    step: float = 0.5,
    bins: int = 256,
    gradient_bins: int = 0,
    gradient_max: float = 1.0,
    mode: str = "post",
    early_termination: float = EARLY_TERMINATION,
    render: bool = False,
    shading: bool = False,
    depth_opacity: float = 0.5,
    dtype=np.float64,
    rays: str = "camera",
) -> dict:
    """March every ray of ``view``; returns vh, vh2d, transmittance, state (and rgba, depth when rendering: depth is
    the first sample's midpoint where the accumulated opacity reaches ``depth_opacity``, 0 where none does).

    ``rays="spherical"`` or ``"cylindrical"``: ``view`` is a `radial_frame` and its rays run inward (`view_rays`); the
    histograms weight each sample by the Jacobian ``sin(phi) r^2 / R^2`` (``r / R``), r = R - t (paper eq. 7)."""
    vol = volume.with_value_range(tf.value_range) if tf.value_range is not None else volume
    data = volume.data.astype(dtype)
    (lo_v, hi_v), scale = vol.value_range, vol.value_scale
    spacing = np.asarray(volume.spacing, dtype=dtype)
    unit = tf.unit_distance if tf.unit_distance is not None else spacing.min()
    ds = step * spacing.min()
    need_g = gradient_bins > 0 or tf.uses_gradient or (render and shading)
    grad = gradient(volume, dtype) if need_g else None
    gmag = np.linalg.norm(grad, axis=-1) if need_g else None
    box_lo, box_hi = volume.box
    o, d, t0, t1, jac = view_rays(view, rays, width, height, box_lo, box_hi)
    length = t1 - t0
    hit = length > 0
    n = np.where(hit, np.ceil(np.where(hit, length, 0) / ds), 0).astype(np.int64)
    nr = o.shape[0]
    T = np.ones(nr, dtype)
    active = hit.copy()
    terminated = np.zeros(nr, bool)
    vh = np.zeros(bins, np.float64)
    vh2d = np.zeros((bins, max(gradient_bins, 1)), np.float64)
    rgb = np.zeros((nr, 3), dtype)
    depth = np.zeros(nr, dtype)
    origin = np.asarray(volume.origin)
    nmax = int(n.max()) if nr else 0

    def to_x(v):
        return np.clip((v - lo_v) * scale, 0.0, 1.0)

    def to_bin(d, width, nb):
        """min(floor(d / width * nb), nb - 1) as floor(d * nb / width) (one rounding: a value on an edge keeps its
        bin; ``(v - lo) * scale * nb`` had put integer values on an edge in the bin below), clamped; 0 for width 0."""
        if not width > 0:
            return np.zeros(np.shape(d), np.int64)
        return np.minimum(np.clip(d * nb / width, 0, nb).astype(np.int64), nb - 1)

    def value_bin(v):
        return to_bin(v - lo_v, hi_v - lo_v, bins)

    def gradient_bin(g):
        return to_bin(g, gradient_max, gradient_bins)

    for k in range(nmax):
        r = np.nonzero(active & (k < n))[0]
        if r.size == 0:
            break
        ta = t0[r] + k * ds
        seg = np.minimum(ds, t1[r] - ta)
        tm = ta + 0.5 * seg
        f = (o[r] + tm[:, None] * d[r] - origin) / spacing
        if mode == "nearest":
            g = np.clip(f, 0, np.array(data.shape[::-1]) - 1)
            idx = (g + 0.5).astype(np.int64)
            val = data[idx[:, 2], idx[:, 1], idx[:, 0]]
            gm = gmag[idx[:, 2], idx[:, 1], idx[:, 0]] if need_g else None
        else:
            val = _trilinear(data, f)
            gm = _trilinear(gmag, f) if need_g else None
        x = to_x(val)
        gn = np.clip(gm / gradient_max, 0, 1) if need_g else None
        a = np.clip(tf.opacity_at(x, gn), 0.0, 1.0 - 2.0**-24)
        lt = seg / unit * np.log1p(-a)
        alpha = -np.expm1(lt)
        vis = T[r] * alpha
        hv = vis  # the histograms' weight: with the Jacobian's for radial rays (rgba and T are the ray's own)
        if rays != "camera":
            rr = 1.0 - tm / view.half_width
            hv = vis * (jac[r] * rr**2 if rays == "spherical" else rr)
        if mode == "fractional":
            nvox = np.array(data.shape[::-1])
            g = np.clip(f, 0, nvox - 1)
            c = np.minimum(g.astype(np.int64), nvox - 2)
            w = g - c
            for corner in range(8):
                oc = np.array([corner & 1, (corner >> 1) & 1, (corner >> 2) & 1])
                idx = c + oc
                wc = np.prod(np.where(oc == 1, w, 1 - w), axis=-1) * hv
                xb = value_bin(data[idx[:, 2], idx[:, 1], idx[:, 0]])
                np.add.at(vh, xb, wc)
                if gradient_bins:
                    gb = gradient_bin(gmag[idx[:, 2], idx[:, 1], idx[:, 0]])
                    np.add.at(vh2d, (xb, gb), wc)
        else:
            xb = value_bin(val)
            np.add.at(vh, xb, hv)
            if gradient_bins:
                np.add.at(vh2d, (xb, gradient_bin(gm)), hv)
        if render:
            c = tf.color(x)
            if shading:
                gv = _trilinear(grad, f)
                gl = np.linalg.norm(gv, axis=1)
                fade = np.minimum(gl / shade_gradient(volume), 1.0)  # shading fades in with the gradient's length
                ndl = np.abs((gv * d[r]).sum(axis=1)) / np.where(gl > 0, gl, 1.0)
                lit = 1.0 + fade * (AMBIENT + DIFFUSE * ndl - 1.0)
                c = c * lit[:, None] + (fade * SPECULAR * ndl**SHININESS)[:, None]
            rgb[r] += c * vis[:, None]
            after = T[r] * np.exp(lt)
            first = (depth[r] == 0) & (1 - after >= depth_opacity)
            depth[r[first]] = tm[first]
        T[r] = T[r] * np.exp(lt)
        stop = T[r] < early_termination
        terminated[r[stop]] = True
        active[r[stop]] = False

    state = np.where(hit, np.where(terminated, 2, 1), 0).astype(np.uint8)
    out = {"vh": vh, "transmittance": T, "state": state, "ds": ds, "unit": unit}
    if gradient_bins:
        out["vh2d"] = vh2d
    if render:
        out["rgba"] = np.concatenate([rgb, (1 - T)[:, None]], axis=1).reshape(height, width, 4)
        out["depth"] = depth
    return out
