"""A straightforward PyTorch visibility histogram: the GPU peer of `warpvh`'s march in `bench_engine.py`.

Deliberately plain (what one would write first with PyTorch): per chunk of rays, every sample point of every
ray is materialised, the value and gradient magnitude are fetched with one trilinear ``grid_sample``, the
Gaussian TF is evaluated, opacity is corrected exactly for the segment length, transmittance comes from
``torch.cumprod`` and visibility is summed into the 1D and 2D bins by ``torch.bincount`` (shared-memory bins
where they fit) or ``scatter_add_`` (global atomics, which serialise on hot bins), both float64: float32 bins stop
absorbing single samples once they hold a few 1e4. It follows warpvh's conventions (see the ``warpvh``
docstring): segments of length ``ds`` over the chord through the box of voxel centres (the last one shorter),
midpoint samples, ``1 - (1 - a)^(seg / unit)``, ``bin(x) = min(floor(x n), n - 1)``, gradients by central
differences in world units (one-sided at the border). No early ray termination and no empty-space skipping.
Only torch and numpy are imported (no warp), so it runs anywhere torch does.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

#: Opacities are clamped below 1 so that log1p(-a) stays finite (as in warpvh's kernels).
ALPHA_MAX = 1.0 - 2.0**-24
#: Gaussian terms are exactly zero beyond this many sigmas (as in warpvh.tf).
GAUSS_CUTOFF_SIGMAS = 6.0
#: Direction components smaller than this are treated as parallel to a slab (as in warpvh's kernels).
PARALLEL_EPS = 1e-12


class TorchVH:
    """Device copy of one volume (value and gradient magnitude) and one Gaussian-mixture TF.

    Args:
        data: (nz, ny, nx) array of any real dtype, indexed [z, y, x].
        spacing: voxel size (sx, sy, sz) in world units.
        origin: world position (x, y, z) of voxel [0, 0, 0].
        value_range: (lo, hi) data values mapped to x = 0 and 1.
        peaks: (n, 3) array of Gaussian peaks (a, mu, sigma) over x, summed and clipped to [0, 1].
        unit_distance: the world distance the opacity refers to.
        gradient_max: top of the gradient-magnitude bins (data units per world unit).
        device: torch device, e.g. "cuda".
    """

    def __init__(self, data, spacing, origin, value_range, peaks, unit_distance, gradient_max, device="cuda"):
        self.device = torch.device(device)
        vol = torch.as_tensor(np.ascontiguousarray(data, dtype=np.float32), device=self.device)
        sx, sy, sz = (float(s) for s in spacing)
        gz, gy, gx = torch.gradient(vol, spacing=(sz, sy, sx), edge_order=1)
        gmag = torch.sqrt(gx * gx + gy * gy + gz * gz)
        self.grid = torch.stack([vol, gmag])[None].contiguous()  # (1, 2, nz, ny, nx)
        nz, ny, nx = vol.shape
        self.shape_xyz = torch.tensor([nx, ny, nz], dtype=torch.float32, device=self.device)
        self.spacing = torch.tensor([sx, sy, sz], dtype=torch.float32, device=self.device)
        self.origin = torch.tensor([float(v) for v in origin], dtype=torch.float32, device=self.device)
        self.box_lo = self.origin
        self.box_hi = self.origin + (self.shape_xyz - 1.0) * self.spacing
        lo, hi = (float(v) for v in value_range)
        self.value_lo = lo
        self.value_scale = 1.0 / (hi - lo) if hi > lo else 0.0
        self.peaks = [tuple(float(v) for v in p) for p in np.asarray(peaks, dtype=np.float64).reshape(-1, 3)]
        self.unit = float(unit_distance)
        self.gradient_max = float(gradient_max)

    def _box(self, o: torch.Tensor, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Entry and exit parameters of rays o + t d in the box (t >= 0); t_exit <= t_entry for misses."""
        parallel = d.abs() < PARALLEL_EPS
        safe = torch.where(parallel, torch.ones_like(d), d)
        ta, tb = (self.box_lo - o) / safe, (self.box_hi - o) / safe
        inside = (o >= self.box_lo) & (o <= self.box_hi)
        big = torch.full_like(d, 3.4e38)
        tn = torch.where(parallel, torch.where(inside, -big, big), torch.minimum(ta, tb))
        tf = torch.where(parallel, torch.where(inside, big, -big), torch.maximum(ta, tb))
        return tn.amax(dim=1).clamp_min(0.0), tf.amin(dim=1)

    def opacity(self, x: torch.Tensor) -> torch.Tensor:
        a = torch.zeros_like(x)
        for amp, mu, sigma in self.peaks:
            z = (x - mu) / sigma
            a = a + torch.where(z.abs() <= GAUSS_CUTOFF_SIGMAS, amp * torch.exp(-0.5 * z * z), 0.0)
        return a.clamp(0.0, 1.0)

    def _tensor(self, v) -> torch.Tensor:
        """(n, 3) float32 on the device; tensors already there are used as they are."""
        if isinstance(v, torch.Tensor):
            return v.to(device=self.device, dtype=torch.float32)
        return torch.as_tensor(np.asarray(v, dtype=np.float32), device=self.device)

    @torch.no_grad()
    def histogram(
        self,
        origins,
        directions,
        step_world: float,
        bins: int = 256,
        gradient_bins: int = 64,
        chunk: int = 65536,
        scatter: str = "bincount",
    ) -> tuple[np.ndarray, np.ndarray]:
        """1D and 2D visibility histograms of the rays ``origins + t directions`` ((n, 3) each, world units);
        ``scatter`` is ``"bincount"`` or ``"scatter_add"``.

        Returns:
            vh: (bins,) float64 and vh2d: (bins, gradient_bins) float64 indexed [value_bin, gradient_bin].
        """
        if scatter not in ("bincount", "scatter_add"):
            raise ValueError(f"scatter must be 'bincount' or 'scatter_add', got {scatter!r}")
        dev = self.device
        o_all, d_all = (self._tensor(v) for v in (origins, directions))
        # float64 bins: a float32 bin stops absorbing the ~1e-3 contributions of single samples once it holds
        # a few 1e4 (its ulp exceeds them), which on 256^3 / 512^2 rays lost ~25% of the visibility
        vh = torch.zeros(bins, dtype=torch.float64, device=dev)
        vh2d = torch.zeros(bins * gradient_bins, dtype=torch.float64, device=dev)
        ds = float(step_world)
        for start in range(0, o_all.shape[0], chunk):
            o, d = o_all[start : start + chunk], d_all[start : start + chunk]
            t0, t1 = self._box(o, d)
            length = (t1 - t0).clamp_min(0.0)
            n = torch.ceil(length / ds)  # samples per ray (0 for misses)
            steps = int(n.max().item())  # sync point, once per chunk
            if steps == 0:
                continue
            k = torch.arange(steps, dtype=torch.float32, device=dev)
            ta = t0[:, None] + k[None, :] * ds  # (R, S) segment starts
            seg = torch.minimum(torch.full_like(ta, ds), t1[:, None] - ta).clamp_min(0.0)
            valid = k[None, :] < n[:, None]
            tm = ta + 0.5 * seg
            pos = o[:, None, :] + tm[..., None] * d[:, None, :]  # (R, S, 3) world
            f = (pos - self.origin) / self.spacing  # continuous voxel index (x, y, z)
            g = f / (self.shape_xyz - 1.0) * 2.0 - 1.0  # grid_sample's [-1, 1], align_corners=True
            s = F.grid_sample(self.grid, g[None, None], mode="bilinear", padding_mode="border", align_corners=True)
            val, gm = s[0, 0, 0], s[0, 1, 0]  # (R, S) each
            x = ((val - self.value_lo) * self.value_scale).clamp(0.0, 1.0)
            a = self.opacity(x).clamp(0.0, ALPHA_MAX)
            lt = torch.where(valid, seg / self.unit * torch.log1p(-a), 0.0)  # log of the segment transparency
            alpha = -torch.expm1(lt)
            trans = torch.cumprod(torch.exp(lt), dim=1)
            t_before = torch.cat([torch.ones_like(trans[:, :1]), trans[:, :-1]], dim=1)
            vis = (t_before * alpha).reshape(-1).double()
            xb = (x * bins).long().clamp(0, bins - 1)
            gb = ((gm / self.gradient_max).clamp(0.0, 1.0) * gradient_bins).long().clamp(0, gradient_bins - 1)
            b1, b2 = xb.reshape(-1), (xb * gradient_bins + gb).reshape(-1)
            if scatter == "bincount":
                vh += torch.bincount(b1, weights=vis, minlength=bins)
                vh2d += torch.bincount(b2, weights=vis, minlength=bins * gradient_bins)
            else:
                vh.scatter_add_(0, b1, vis)
                vh2d.scatter_add_(0, b2, vis)
        return vh.cpu().numpy(), vh2d.cpu().numpy().reshape(bins, gradient_bins)
