"""The trilinear sampler against the float64 reference: every stored dtype, positions inside, on and just past the
faces of the box (where the cell and its fraction are clamped), a non-cubic shape."""

import numpy as np
import pytest
import warp as wp
from warpvh.kernels.sampling import trilinear

from warpvh import reference

SHAPE = (3, 5, 7)  # (nz, ny, nx): every axis a different length, one of the minimum-ish size


def _kernel(dtype, out_dtype):
    def sample(vol: wp.array3d(dtype=dtype), f: wp.array(dtype=wp.vec3), out: wp.array(dtype=out_dtype)):
        i = wp.tid()
        out[i] = out_dtype(trilinear(vol, f[i]))

    return wp.kernel(sample, module="unique", enable_backward=False)


KERNELS = {}


def positions(rng) -> np.ndarray:
    hi = np.array(SHAPE[::-1], float) - 1
    inside = rng.uniform(0, 1, (64, 3)) * hi
    # the faces and corners, a hair inside and outside them (rounding of ray-box positions), and a voxel beyond
    edges = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], float) * hi
    return np.concatenate([inside, edges, edges + 1e-4, edges - 1e-4, edges + 1.0, edges - 0.7]).astype(np.float32)


@pytest.mark.parametrize("name", ["float32", "uint8", "uint16", "int16", "vec2", "vec3"])
def test_trilinear_matches_float64_reference(device, name):
    rng = np.random.default_rng(7)
    comps = {"vec2": 2, "vec3": 3}.get(name, 0)
    if comps:
        data = rng.normal(size=(*SHAPE, comps)).astype(np.float32)
        dtype, out_dtype = (wp.vec2, wp.vec2) if comps == 2 else (wp.vec3, wp.vec3)
    else:
        np_dtype = np.dtype(name)
        lo, hi = (-1.0, 1.0) if name == "float32" else (np.iinfo(np_dtype).min, np.iinfo(np_dtype).max)
        data = rng.uniform(lo, hi, SHAPE).astype(np_dtype)
        dtype, out_dtype = wp.dtype_from_numpy(np_dtype), float
    key = (name, device)
    if key not in KERNELS:
        KERNELS[key] = _kernel(dtype, out_dtype)
    f = positions(rng)
    vol = wp.array(data, dtype=dtype, device=device)
    out = wp.empty(len(f), dtype=out_dtype, device=device)
    wp.launch(KERNELS[key], dim=len(f), inputs=[vol, wp.array(f, dtype=wp.vec3, device=device), out], device=device)
    got = out.numpy()
    want = reference._trilinear(data.astype(np.float64), f.astype(np.float64))
    scale = float(np.abs(data.astype(np.float64)).max())
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-6 * scale)
