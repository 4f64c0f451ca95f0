"""warpvh: visibility histograms and visibility-driven transfer functions in NVIDIA Warp kernels.

Conventions (followed everywhere):

- Arrays are C-order and indexed ``[z, y, x]``; spacing, origin, positions and dims are given as (x, y, z).
- Voxel ``[k, j, i]`` sits at ``origin + (i, j, k) * spacing``; the sampled box is the hull of the centres;
  sampling is trilinear (or nearest / pre-interpolated, see ``mode``).
- Values map to x in [0, 1] by the value range (the TF's if it has one, else the volume's; default data
  min/max); ``bin(x) = min(floor(x * nbins), nbins - 1)``.
- Opacity is per unit distance (default: the smallest voxel spacing) and corrected for a segment of length
  ``ds`` as ``1 - (1 - a)^(ds / unit)``, computed as ``-expm1(ds / unit * log1p(-a))``.
- Front to back: ``VH[bin(x)] += T * alpha; T *= 1 - alpha``. The 2D VH is indexed
  ``[value_bin, gradient_bin]`` with gradient magnitude in data units per world unit, binned over
  ``[0, g_max]`` (default a robust maximum, reported).
- A TF is evaluated analytically or from a ``table_size`` table; ``tf_eval="auto"`` (default) takes the table
  only where its measured error is below 1e-4 of the peak opacity, and results report which and its error (a
  render's colour, from a 1024-entry table, alike; 2D widgets always come from a table, whose error is reported). A
  TF without gradient modulation or 2D part is tabulated as the opacity and transparency of one full step
  where that table is as accurate (no log or exp per sample; ``table_form``).
- Per view, ``vh.sum() + exit_transmittance + dropped_visibility == rays_hit`` (early ray termination drops at
  most the final transmittance of the rays it stops).
- Results report TF features narrower than the change of x over one step where the data reach them
  (``settings["undersampled"]``, with a warning): samples hit or miss them at random.
- A ray takes at most ``max_steps`` (2^20) samples; a longer one is marched with longer steps, and results say
  where that can happen (``settings["steps_capped"]``).
- Sample positions are float32, relative to the volume centre: spacings so anisotropic that they would be off by
  1/16 of a voxel or more are refused by `Volume`, from 2^-12 of a voxel warned about (``Volume.position_error``).
- Named views give the viewing direction (ParaView's convention: "+z" looks along +z).
- ``device=None`` picks CUDA when present, else the CPU.
"""

__version__ = "0.1.0"

import importlib

# Names are imported on first use, so that `warpvh --help` does not load Warp.
_EXPORTS = {
    "AXIS_VIEWS": "warpvh.camera",
    "Camera": "warpvh.camera",
    "View": "warpvh.camera",
    "Image": "warpvh.engine",
    "MarchSettings": "warpvh.engine",
    "VisibilityHistogram": "warpvh.engine",
    "visibility_histogram": "warpvh.histogram",
    "render": "warpvh.rendering",
    "ColorMap": "warpvh.tf",
    "GaussianMixture": "warpvh.tf",
    "PiecewiseLinear": "warpvh.tf",
    "TransferFunction": "warpvh.tf",
    "gaussians": "warpvh.tf",
    "piecewise": "warpvh.tf",
    "Volume": "warpvh.volume",
    "omni_histogram": "warpvh.independent",
    "radial_histogram": "warpvh.independent",
    "hybrid_histogram": "warpvh.independent",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'warpvh' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
