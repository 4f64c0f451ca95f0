"""The ray-march kernel family: render, 1D/2D visibility histograms, per-ray transmittance.

`march_kernel(flags)` builds one kernel per `MarchFlags` (cached), so a scene compiles only what it uses: no
gradient fetch without a 2D histogram, shading or gradient-modulated TF, no image without a render, no bins
without a histogram, no brick test without empty-space skipping.

Ray r of a launch is global ray ``r + ray_offset``; view ``ray // (width * height)``, pixel ``ray % (...)``.
Each ray is split into segments of length ds over its chord of length L through the box (the last one, and
with jitter the first one, shorter), sampled at segment midpoints, each segment's opacity corrected for its own
length: a homogeneous slab gives exactly ``1 - (1 - a)^(L / unit)``. Radial rays (``rays`` flag) start on the
bounding sphere or cylinder of a `radial_frame` and end at its centre or axis.
"""

from dataclasses import dataclass
from typing import Any

import warp as wp

from . import variant_cache
from .numerics import GAUSS_CUTOFF, accumulate, log_transparency, segment_opacity, step_log_transparency, value_bin
from .prep import BRICK
from .sampling import cell_axis, lerp_at, nearest, texture_value, trilinear, trilinear_fixed

OPACITY_TABLE, OPACITY_GAUSSIANS, OPACITY_PIECEWISE, OPACITY_STEP_TABLE = 0, 1, 2, 3
#: Opacity kinds read from ``opacity_table``: the opacity per unit distance, or the (alpha, transparency) of one
#: full step (no log or exp per sample; a TF without gradient modulation or 2D part only).
TABULATED = (OPACITY_TABLE, OPACITY_STEP_TABLE)
MOD_NONE, MOD_GLOBAL, MOD_TABLE = 0, 1, 2
HIST_POST, HIST_FRACTIONAL, HIST_NEAREST = 0, 1, 2
RAYS_CAMERA, RAYS_SPHERICAL, RAYS_CYLINDRICAL = 0, 1, 2
RAY_MISSED, RAY_EXITED, RAY_TERMINATED = 0, 1, 2
#: Direction components smaller than this are treated as parallel to the slab.
PARALLEL_EPS = wp.constant(1e-12)
#: Accumulated opacity at which the depth channel records a surface.
DEPTH_OPACITY = wp.constant(0.5)
#: A skip over an empty brick lands this many steps (a fraction of one) short of the brick's exit as the ray parameter
#: gives it (the adjoint's pass 2, marching back, as far past an entry), so that the samples that close to it are
#: tested on their own positions: float32 rounds the exit (world units) and a sample's position (voxel units) apart,
#: and a sample on the exit face had been skipped untested though it lay a few ulps inside the next brick (the
#: round-to-nearest jump, floor(s + 0.5), passed it even exactly).
SKIP_MARGIN = wp.constant(1e-3)


@dataclass(frozen=True)
class MarchFlags:
    """Compile-time switches of the march kernel."""

    vol_dtype: type = wp.float32
    texture: bool = False  # sample value (and gradient magnitude) through wp.Texture3D
    opacity: int = OPACITY_TABLE
    modulation: int = MOD_NONE
    tf_2d: bool = False
    hist_1d: bool = True
    hist_2d: bool = False
    hist_mode: int = HIST_POST
    render: bool = False
    color_analytic: bool = False  # render: the colour from its points (piecewise linear), not its table
    shading: bool = False
    skip: bool = False
    rays: int = RAYS_CAMERA  # camera rays, or radial rays towards a centre (spherical) or an axis (cylindrical)
    deterministic: bool = False  # fixed-point int64 bins: bit-identical run to run on any device
    fast_math: bool = False  # CUDA fast-math (approximate exp/log/div); its error is in benchmarks/RESULTS.md
    hist_f64: bool = False  # float64 bins (CPU: one row per core, so bins grow large; float32 would drop adds)
    dims: tuple[int, int, int] | None = None  # the volume's shape (nz, ny, nx) as constants (array sampling)

    @property
    def needs_gmag(self) -> bool:
        return self.hist_2d or self.modulation != MOD_NONE or self.tf_2d

    @property
    def needs_gmag_value(self) -> bool:
        """Whether a sample needs its gradient magnitude: for the TF, or for the 2D bins (fractional bins take the
        corners' own)."""
        return self.modulation != MOD_NONE or self.tf_2d or (self.hist_2d and self.hist_mode != HIST_FRACTIONAL)

    @property
    def pair(self) -> bool:
        """Value and gradient magnitude come from one (value, |gradient|) float32 vec2 array or 2-channel
        texture: one fetch per corner instead of two (the 2D histogram's main cost). Only where a sample needs its
        magnitude: the fractional 2D VH had sampled the pairs for values alone (8 bytes a corner, not 1 to 4, and
        37 more SASS instructions in its sample loop)."""
        return self.hist_mode != HIST_NEAREST and self.needs_gmag_value

    @property
    def reads_array(self) -> bool:
        """Whether the kernel reads the volume's own array (``vol_array``): to sample it, or for nearest
        classification or fractional bins (a texture or the pairs sample the others)."""
        return (not self.texture and not self.pair) or self.hist_mode != HIST_POST

    @property
    def needs_grad(self) -> bool:
        return self.render and self.shading


@wp.struct
class ViewParams:
    """A camera, or for radial rays: eye = centre, (right, forward, up) = frame with up the polar/cylinder
    axis, half_width = radius R of the bounding sphere/cylinder, half_height = half length of the cylinder."""

    eye: wp.vec3
    forward: wp.vec3
    right: wp.vec3
    up: wp.vec3
    half_width: float
    half_height: float
    orthographic: int
    # camera rays start from the plane through the volume centre (the frame's origin), eye + near * forward (made in
    # float64): float32 positions of a far eye would round every ray's origin and samples by ulp(distance)
    near_point: wp.vec3
    near: float


@wp.struct
class MarchParams:
    # positions (here and in ViewParams) are world positions less the volume centre (engine.set_geometry)
    origin: wp.vec3  # position of voxel [0, 0, 0]
    inv_spacing: wp.vec3
    box_lo: wp.vec3
    box_hi: wp.vec3
    value_lo: float  # x = clamp((v - value_lo) * value_scale, 0, 1)
    value_scale: float
    tex_scale: float  # texture sample -> x: clamp(sample * tex_scale + tex_offset, 0, 1) (_resources.texture_mapping)
    gmag_scale: float  # gradient magnitude -> g / g_max
    ds: float  # step in world units
    inv_unit: float  # 1 / opacity unit distance
    ert: float  # early ray termination threshold on T (0 disables)
    jitter: int  # seed of the per-ray start offset (0: none)
    max_steps: int
    width: int
    height: int
    ray_offset: int  # first ray of this launch
    nbins: int
    gbins: int
    n_rep: int  # histogram replicas: ray r adds to 1D replica rep_base + r % n_rep, 2D rep_base + r % n_rep2
    n_rep2: int
    rep_base: int
    k_global: float
    ambient: float
    diffuse: float
    specular: float
    shininess: float
    inv_shade_gradient: float  # 1 / the gradient length (device units) over which shading fades in from none
    background: wp.vec4  # premultiplied RGBA composited behind each ray: rgba + T * background
    tex_offset: float  # last: inserted after tex_scale, it moved the other fields and the 2D VH's loop grew by one
    hist_scale: float  # deterministic bins: a power of two scaling each contribution before its fixed-point rounding


@wp.func
def slab(o: float, d: float, lo: float, hi: float, t: wp.vec2) -> wp.vec2:
    """Intersect the running interval t = (t_near, t_far) with one slab; empty stays t_near > t_far."""
    if wp.abs(d) < PARALLEL_EPS:
        if o < lo or o > hi:
            return wp.vec2(1.0, -1.0)
        return t
    inv = 1.0 / d
    ta = (lo - o) * inv
    tb = (hi - o) * inv
    return wp.vec2(wp.max(t[0], wp.min(ta, tb)), wp.min(t[1], wp.max(ta, tb)))


@wp.func
def box_interval(o: wp.vec3, d: wp.vec3, lo: wp.vec3, hi: wp.vec3, t_min: float) -> wp.vec2:
    """Parametric interval of the ray o + t d inside the box, clipped to t >= t_min."""
    t = wp.vec2(t_min, 3.4e38)
    t = slab(o[0], d[0], lo[0], hi[0], t)
    t = slab(o[1], d[1], lo[1], hi[1], t)
    t = slab(o[2], d[2], lo[2], hi[2], t)
    return t


@wp.func
def pixel_offset(view: ViewParams, p: MarchParams, ray: int) -> wp.vec3:
    """Offset of global camera ray ``ray``'s pixel centre on the image plane (row 0 at the top)."""
    npix = p.width * p.height
    pix = ray - (ray // npix) * npix
    py = pix // p.width
    px = pix - py * p.width
    u = (float(px) + 0.5) / float(p.width) * 2.0 - 1.0
    v = 1.0 - (float(py) + 0.5) / float(p.height) * 2.0
    return view.right * (u * view.half_width) + view.up * (v * view.half_height)


@wp.func
def ray_start(view: ViewParams, p: MarchParams, ray: int):
    """Camera ray ``ray`` as the point q where it crosses the near plane, its unit direction d and the (negative)
    parameter t_eye of the eye (plane) on q + t d."""
    off = pixel_offset(view, p, ray)
    if view.orthographic != 0:
        return view.near_point + off, view.forward, -view.near
    d = view.forward + off  # its component along forward is 1: it meets the near plane at eye + near * d
    n = wp.length(d)
    return view.near_point + off * view.near, d / n, -view.near * n


@wp.func
def brick_of(f: wp.vec3, p: MarchParams, bricks: wp.array3d(dtype=wp.uint8)) -> wp.vec3i:
    return wp.vec3i(
        wp.clamp(int(f[0]) // BRICK, 0, bricks.shape[2] - 1),
        wp.clamp(int(f[1]) // BRICK, 0, bricks.shape[1] - 1),
        wp.clamp(int(f[2]) // BRICK, 0, bricks.shape[0] - 1),
    )


@wp.func
def brick_span(o: wp.vec3, d: wp.vec3, cb: wp.vec3i, p: MarchParams) -> wp.vec2:
    """Ray parameters (entry, exit) of brick cb."""
    bcorner = wp.vec3(float(cb[0]), float(cb[1]), float(cb[2])) * float(BRICK)
    blo = p.origin + wp.cw_div(bcorner, p.inv_spacing)
    bhi = blo + wp.cw_div(wp.vec3(float(BRICK)), p.inv_spacing)
    tb = wp.vec2(-3.4e38, 3.4e38)
    tb = slab(o[0], d[0], blo[0], bhi[0], tb)
    tb = slab(o[1], d[1], blo[1], bhi[1], tb)
    return slab(o[2], d[2], blo[2], bhi[2], tb)


@wp.func
def table_cell(n: int, x: float):
    """The cell (index i, fraction u) of x in a table of n entries sampled at x = i / (n - 1)."""
    u = wp.clamp(x, 0.0, 1.0) * float(n - 1)
    i = wp.min(int(u), n - 2)
    return i, u - float(i)


@wp.func
def table_lookup(table: Any, x: float):
    """Linear interpolation of a table (float or vec2) sampled at x = i / (n - 1)."""
    i, u = table_cell(table.shape[0], x)
    return lerp_at(table, i, u)


@wp.func
def bilerp_at(table: wp.array2d(dtype=float), i: int, fu: float, j: int, fv: float) -> float:
    """Bilinear blend of the cell [i, i + 1] x [j, j + 1] at fractions (fu, fv) (cells from `table_cell`)."""
    a = wp.lerp(table[i, j], table[i + 1, j], fu)
    b = wp.lerp(table[i, j + 1], table[i + 1, j + 1], fu)
    return wp.lerp(a, b, fv)


@wp.func
def table2d_lookup(table: wp.array2d(dtype=float), x: float, y: float) -> float:
    """Bilinear lookup, clipped to 1 after interpolating (2D widgets' tables hold their sum before the clip)."""
    i, fu = table_cell(table.shape[0], x)
    j, fv = table_cell(table.shape[1], y)
    return wp.min(bilerp_at(table, i, fu, j, fv), 1.0)


@wp.func
def color_lookup(table: wp.array(dtype=wp.vec3), x: float) -> wp.vec3:
    i, u = table_cell(table.shape[0], x)
    return wp.lerp(table[i], table[i + 1], u)


@wp.func
def gaussian_sum(g: wp.array(dtype=wp.vec3), x: float) -> float:
    """Sum of a exp(-(x - mu)^2 / (2 sigma^2)) over g = (a, mu, 1 / sigma), each cut at 6 sigma (not clipped)."""
    s = float(0.0)
    for i in range(g.shape[0]):
        z = (x - g[i][1]) * g[i][2]
        if wp.abs(z) <= GAUSS_CUTOFF:
            s += g[i][0] * wp.exp(-0.5 * z * z)
    return s


@wp.func
def gaussian_mixture(g: wp.array(dtype=wp.vec3), x: float) -> float:
    """The Gaussian mixture opacity: `gaussian_sum` clipped to 1."""
    return wp.min(gaussian_sum(g, x), 1.0)


@wp.func
def piecewise_linear(px: wp.array(dtype=float), py: Any, x: float):
    """The piecewise-linear function through (px[i], py[i]) (py float: an opacity; vec3: a colour), constant beyond
    the ends."""
    n = px.shape[0]
    if x < px[0]:  # at x = px[0] the loop takes a step there (px[1] == px[0]) as np.interp does: its later value
        return py[0]
    for i in range(1, n):
        if x < px[i]:
            w = (x - px[i - 1]) / (px[i] - px[i - 1])
            return wp.lerp(py[i - 1], py[i], w)
    return py[n - 1]


@wp.func
def modulation_factor(g: float, k: float) -> float:
    """(g / g_max) ** k with 0 ** 0 = 1; g already normalised and clamped to [0, 1]."""
    if k == 0.0:
        return 1.0
    if g <= 0.0:
        return 0.0
    return wp.exp(k * wp.log(g))


@wp.func
def flush(hist: Any, rep: int, b: int, v: float):
    if v > 0.0:
        accumulate(hist, rep, b, v)


@wp.func
def camera_ray(view: ViewParams, p: MarchParams, ray: int):
    """Origin, direction, parameter interval in the box and Jacobian factor (1) of camera ray ``ray``: the origin is
    where the ray enters the box (or the eye, inside it), so that t stays of the order of the box in float32."""
    q, d, t_eye = ray_start(view, p, ray)
    t = box_interval(q, d, p.box_lo, p.box_hi, t_eye)
    o = q + d * t[0]
    return o, d, wp.vec2(0.0, t[1] - t[0]), float(1.0)


@wp.func
def radial_ray(view: ViewParams, p: MarchParams, ray: int, spherical: int):
    """Origin, direction, parameter interval and Jacobian factor sin(phi) (1 for cylinders) of radial ray ``ray``:
    from the bounding sphere/cylinder of radius R (``view.half_width``) inward to the centre/axis, t in [0, R]
    (as the march kernel's radial rays)."""
    npix = p.width * p.height
    pix = ray - (ray // npix) * npix
    py = pix // p.width
    px = pix - py * p.width
    theta = (float(px) + 0.5) / float(p.width) * 2.0 * wp.pi
    radial = view.right * wp.cos(theta) + view.forward * wp.sin(theta)
    o = view.eye
    jac = float(1.0)
    if spherical != 0:
        phi = (float(py) + 0.5) / float(p.height) * wp.pi
        jac = wp.sin(phi)
        radial = radial * jac + view.up * wp.cos(phi)
    else:
        o = o + view.up * ((1.0 - (float(py) + 0.5) / float(p.height) * 2.0) * view.half_height)
    o = o + radial * view.half_width
    d = -radial
    t = box_interval(o, d, p.box_lo, p.box_hi, 0.0)
    return o, d, wp.vec2(t[0], wp.min(t[1], view.half_width)), jac


@wp.func
def radial_weight(jac: float, tm: float, radius: float, spherical: int) -> float:
    """Jacobian weight of a radial sample at ray parameter tm: sin(phi) r^2 / R^2 or r / R, r = R - tm."""
    rr = 1.0 - tm / radius
    if spherical != 0:
        return jac * rr * rr
    return rr


@variant_cache
def march_kernel(flags: MarchFlags):
    """The march kernel specialised for ``flags``. One thread marches one ray."""
    PAIR = flags.pair
    VOL_T = wp.Texture3D if flags.texture else wp.array3d(dtype=wp.vec2 if PAIR else flags.vol_dtype)
    TEX = flags.texture
    OPACITY = flags.opacity
    MOD = flags.modulation
    TF2D = flags.tf_2d
    H1 = flags.hist_1d
    H2 = flags.hist_2d
    MODE = flags.hist_mode
    RENDER = flags.render
    COLOR_ANALYTIC = flags.color_analytic
    SHADE = flags.shading
    SKIP = flags.skip
    STEP_TABLE = OPACITY == OPACITY_STEP_TABLE
    NEED_GMAG_VALUE = flags.needs_gmag_value
    HIST = H1 or H2
    RAYS = flags.rays
    SPHERICAL = int(RAYS == RAYS_SPHERICAL)
    HIST_T = wp.int64 if flags.deterministic else wp.float64 if flags.hist_f64 else float
    DIMS = flags.dims
    if DIMS is not None and TEX:
        raise ValueError("MarchFlags: dims needs array sampling")

    def sampler(dtype):  # trilinear, with the volume's shape compiled in where it is given
        return trilinear if DIMS is None else trilinear_fixed(dtype, DIMS)

    sample_vol = sampler(wp.vec2 if PAIR else flags.vol_dtype)
    sample_array = sampler(flags.vol_dtype)
    sample_gmag = sampler(wp.float32)
    sample_grad = sampler(wp.vec3)

    def march(
        views: wp.array(dtype=ViewParams),
        p: MarchParams,
        vol: VOL_T,
        vol_array: wp.array3d(dtype=flags.vol_dtype),
        gmag_array: wp.array3d(dtype=float),
        grad: wp.array3d(dtype=wp.vec3),
        bricks: wp.array3d(dtype=wp.uint8),
        opacity_table: wp.array(dtype=wp.vec2 if STEP_TABLE else float),
        gauss: wp.array(dtype=wp.vec3),
        pw_x: wp.array(dtype=float),
        pw_y: wp.array(dtype=float),
        k_table: wp.array(dtype=float),
        tf2d: wp.array2d(dtype=float),
        color_table: wp.array(dtype=wp.vec3),
        color_x: wp.array(dtype=float),
        out_hist: wp.array2d(dtype=HIST_T),
        out_hist2d: wp.array2d(dtype=HIST_T),
        out_rgba: wp.array(dtype=wp.vec4),
        out_depth: wp.array(dtype=float),
        out_transmittance: wp.array(dtype=float),
        out_state: wp.array(dtype=wp.uint8),
    ):
        tid = wp.tid()
        # rays in row order: measured faster on H200 than 8x8 tiles (1.3 vs 2.1 ms for a 512^2 view)
        ray = tid + p.ray_offset
        view = views[ray // (p.width * p.height)]
        if wp.static(RAYS == RAYS_CAMERA):
            o, d, t, jac = camera_ray(view, p, ray)
        else:
            o, d, t, jac = radial_ray(view, p, ray, SPHERICAL)
        length = t[1] - t[0]
        if not (length > 0.0):
            out_transmittance[ray] = 1.0
            out_state[ray] = wp.uint8(RAY_MISSED)
            if wp.static(RENDER):
                out_rgba[ray] = p.background
                out_depth[ray] = 0.0
            return

        # jitter: the first segment is shortened by a per-ray offset in [0, ds) (against wood-grain banding);
        # segments still tile the chord exactly
        off = float(0.0)
        if p.jitter != 0:  # seeded by the ray's index in its own view: the same however the views are split
            rng = wp.rand_init(p.jitter, ray % (p.width * p.height))
            off = wp.randf(rng) * p.ds
        steps = wp.ceil((length + off) / p.ds)  # in float: a tiny step over a long ray overflows an int
        n = p.max_steps
        ds = p.ds
        if steps > float(n):  # capped: stretch the steps to cover L
            ds = length / float(n)
            off = 0.0
        else:
            n = int(steps)
        # segments [full_lo, full_hi) have length p.ds (the step table's); the first with jitter, the last and all
        # of a stretched ray have their own
        full_lo = wp.where(off > 0.0, 1, 0)
        full_hi = wp.where(ds == p.ds, n - 1, -1)
        inv_ds = 1.0 / p.ds
        rep = p.rep_base + tid % p.n_rep
        rep2 = p.rep_base + tid % p.n_rep2
        T = float(1.0)
        state = int(RAY_EXITED)
        rgb = wp.vec3(0.0)
        depth = float(0.0)
        eye_to_entry = float(0.0)  # depth is measured from the eye (plane), t from the box entry
        if wp.static(RENDER and RAYS == RAYS_CAMERA):
            q, dq, t_eye = ray_start(view, p, ray)
            eye_to_entry = wp.dot(o - q, dq) - t_eye
        run_bin = int(-1)
        run_val = float(0.0)
        run_bin2 = int(-1)
        run_val2 = float(0.0)
        # voxel-index position along the ray: f(t) = (o + t d - origin) * inv_spacing
        f0 = wp.cw_mul(o - p.origin, p.inv_spacing)
        df = wp.cw_mul(d, p.inv_spacing)
        tm0 = t[0] + 0.5 * ds - off  # midpoint of segment 0 were it a full step
        i = int(0)
        while i < n:
            # segment i: [ta, ta + seg), sampled at its midpoint tm; only the partial ones need the clamps
            full = i >= full_lo and i < full_hi
            seg = ds
            tm = tm0 + float(i) * ds
            if not full:
                ta = t[0] + wp.max(float(i) * ds - off, 0.0)
                seg = wp.min(t[0] + float(i + 1) * ds - off, t[1]) - ta
                tm = ta + 0.5 * seg
            f = f0 + df * tm
            if wp.static(SKIP):
                cb = brick_of(f, p, bricks)
                if bricks[cb[2], cb[1], cb[0]] == wp.uint8(0):
                    # jump to the first sample beyond this brick (same sample positions as without skipping), less
                    # SKIP_MARGIN: the samples that close to its exit are tested on their own positions
                    tb = brick_span(o, d, cb, p)
                    i = wp.max(i + 1, int(wp.ceil((tb[1] - t[0] + off) / ds - 0.5 - SKIP_MARGIN)))
                    continue
            # classification value (and gradient magnitude)
            g = float(0.0)
            if wp.static(PAIR and TEX):  # one fetch of the (value, gradient magnitude) texture
                vg = wp.texture_sample(vol, wp.vec3(f[0] + 0.5, f[1] + 0.5, f[2] + 0.5), dtype=wp.vec2)
                val = vg[0]
                g = vg[1]
            elif wp.static(PAIR):
                vg = sample_vol(vol, f)
                val = vg[0]
                g = vg[1]
            elif wp.static(MODE == HIST_NEAREST):
                val = nearest(vol_array, f)
            elif wp.static(TEX):
                val = texture_value(vol, f)
            else:
                val = sample_array(vol_array, f)
            if wp.static(TEX and MODE != HIST_NEAREST):  # the sample's units and the value range in one FMA
                x = wp.clamp(val * p.tex_scale + p.tex_offset, 0.0, 1.0)
            else:
                x = wp.clamp((val - p.value_lo) * p.value_scale, 0.0, 1.0)
            if wp.static(NEED_GMAG_VALUE and not PAIR):
                if wp.static(MODE == HIST_NEAREST):
                    g = nearest(gmag_array, f)
                else:
                    g = sample_gmag(gmag_array, f)
            gn = wp.clamp(g * p.gmag_scale, 0.0, 1.0)
            i += 1
            if wp.static(STEP_TABLE):  # (alpha, transparency) of a full step, corrected for a partial one
                at = table_lookup(opacity_table, x)
                if at[0] <= 0.0:
                    continue
                if not full:
                    at = segment_opacity(step_log_transparency(at) * (seg * inv_ds))
            else:
                # opacity per unit distance
                if wp.static(OPACITY == OPACITY_GAUSSIANS):
                    a = gaussian_mixture(gauss, x)
                elif wp.static(OPACITY == OPACITY_PIECEWISE):
                    a = piecewise_linear(pw_x, pw_y, x)
                else:  # the table holds a mixture's sum before its clip to 1: clipped here, the kink stays exact
                    a = wp.min(table_lookup(opacity_table, x), 1.0)
                if wp.static(TF2D):
                    a = a * table2d_lookup(tf2d, x, gn)
                if wp.static(MOD == MOD_GLOBAL):
                    a = a * modulation_factor(gn, p.k_global)
                if wp.static(MOD == MOD_TABLE):
                    a = a * modulation_factor(gn, table_lookup(k_table, x))
                if a <= 0.0:
                    continue
                # segment opacity 1 - (1 - a)^(seg / unit), and its transparency, both without cancellation
                at = segment_opacity(log_transparency(a) * (seg * p.inv_unit))
            alpha = at[0]
            vis = T * alpha
            if wp.static(RAYS != RAYS_CAMERA):  # histogram weight r^2 sin(phi) / R^2 or r / R
                vis = vis * radial_weight(jac, tm, view.half_width, SPHERICAL)
            if wp.static(HIST):
                hv = vis  # the histograms' share
                if wp.static(flags.deterministic):  # exact in float32: a power of two (`engine.fixed_point_scale`)
                    hv = vis * p.hist_scale
                if wp.static(MODE == HIST_FRACTIONAL):
                    # split vis over the 8 voxels of the cell by their trilinear weights (pre-interpolation)
                    ci, ux = cell_axis(f[0], vol_array.shape[2])  # the cell and fractions `trilinear` takes
                    cj, uy = cell_axis(f[1], vol_array.shape[1])
                    ck, uz = cell_axis(f[2], vol_array.shape[0])
                    w = wp.vec3(ux, uy, uz)
                    for corner in range(8):
                        ox = corner & 1
                        oy = (corner >> 1) & 1
                        oz = (corner >> 2) & 1
                        wx = wp.where(ox == 1, w[0], 1.0 - w[0])
                        wy = wp.where(oy == 1, w[1], 1.0 - w[1])
                        wz = wp.where(oz == 1, w[2], 1.0 - w[2])
                        wc = wx * wy * wz * hv
                        if wc > 0.0:
                            vv = float(vol_array[ck + oz, cj + oy, ci + ox])
                            xb = value_bin(wp.clamp((vv - p.value_lo) * p.value_scale, 0.0, 1.0), p.nbins)
                            if wp.static(H1):
                                accumulate(out_hist, rep, xb, wc)
                            if wp.static(H2):
                                gv = wp.clamp(gmag_array[ck + oz, cj + oy, ci + ox] * p.gmag_scale, 0.0, 1.0)
                                accumulate(out_hist2d, rep2, xb * p.gbins + value_bin(gv, p.gbins), wc)
                else:
                    xb = value_bin(x, p.nbins)
                    if wp.static(H1):
                        # aggregate runs of samples in the same bin before touching memory
                        if xb != run_bin:
                            flush(out_hist, rep, run_bin, run_val)
                            run_bin = xb
                            run_val = float(0.0)
                        run_val += hv
                    if wp.static(H2):
                        b2 = xb * p.gbins + value_bin(gn, p.gbins)
                        if b2 != run_bin2:
                            flush(out_hist2d, rep2, run_bin2, run_val2)
                            run_bin2 = b2
                            run_val2 = float(0.0)
                        run_val2 += hv
            if wp.static(RENDER):
                if wp.static(COLOR_ANALYTIC):  # color_table holds the colour's points, color_x their x
                    c = piecewise_linear(color_x, color_table, x)
                else:
                    c = color_lookup(color_table, x)
                if wp.static(SHADE):
                    gv3 = sample_grad(grad, f)
                    gl = wp.length(gv3)
                    lit = float(1.0)
                    spec = float(0.0)
                    if gl > 0.0:  # faded in with the gradient's length: a vanishing gradient's normal is noise
                        fade = wp.min(gl * p.inv_shade_gradient, 1.0)
                        ndl = wp.abs(wp.dot(gv3, d)) / gl  # headlight: light and viewer along -d
                        lit = 1.0 + fade * (p.ambient + p.diffuse * ndl - 1.0)
                        spec = fade * p.specular * wp.pow(ndl, p.shininess)
                    c = c * lit + wp.vec3(spec)
                rgb = rgb + c * vis
                if depth == 0.0 and 1.0 - T * at[1] >= DEPTH_OPACITY:
                    depth = tm + eye_to_entry
            T = T * at[1]
            if T < p.ert:
                state = RAY_TERMINATED
                break

        if wp.static(H1):
            flush(out_hist, rep, run_bin, run_val)
        if wp.static(H2):
            flush(out_hist2d, rep2, run_bin2, run_val2)
        out_transmittance[ray] = T
        out_state[ray] = wp.uint8(state)
        if wp.static(RENDER):
            out_rgba[ray] = wp.vec4(rgb[0], rgb[1], rgb[2], 1.0 - T) + T * p.background
            out_depth[ray] = depth

    options = {"fast_math": True} if flags.fast_math else None
    # Launch form, measured on the H100 (kernel ms, same run): the lean launch (no grid-stride loop, one ray a
    # thread) is faster for the 1D VH and the bin-less march (0.742 vs 0.765, 0.620 vs 0.653), slower for the 2D
    # VH (1.008 vs 0.968) and the shaded render (1.786 vs 1.568: its registers grow from 64 to 121)
    grid_stride = RENDER or H2
    return wp.kernel(enable_backward=False, module="unique", module_options=options, grid_stride=grid_stride)(march)
