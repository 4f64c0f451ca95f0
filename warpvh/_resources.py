"""Device resources of a volume and a TF, made once per device and only when a scene needs them."""

from __future__ import annotations

import threading
from collections import OrderedDict
from functools import cache

import numpy as np
import warp as wp

from warpvh.kernels.prep import BRICK, brick_range_kernel, gradient_kernel, sum_replicas_kernel, value_gradient_kernel
from warpvh.kernels.tally import add_rows_i64_kernel

#: Percentile of the voxel gradient magnitudes used as the default top of the gradient bins.
GRADIENT_PERCENTILE = 99.5
#: Rows per thread of the column sums on CUDA (a serial loop over 1024 replicas is latency-bound).
ROW_CHUNK = 32

_WP_DTYPES = {
    np.dtype(np.uint8): wp.uint8,
    np.dtype(np.uint16): wp.uint16,
    np.dtype(np.int16): wp.int16,
    np.dtype(np.float32): wp.float32,
}
#: Texture reads of integer data come back normalised (CUDA: texel / (2^n - 1), rounded to float32; int16 as
#: max(v / 32767, -1), so -32768 reads as -32767, as on the CPU): data units = sample * scale.
TEXTURE_SCALE = {
    np.dtype(np.uint8): 255.0,
    np.dtype(np.uint16): 65535.0,
    np.dtype(np.int16): 32767.0,
    np.dtype(np.float32): 1.0,
}
#: Margin of a texture sample's classification value, relative to the largest |value| of the value range (8 float32
#: roundings). A plateau's sample is rounded by its normalisation (half an ulp), its filtering (the CPU's three nested
#: a (1 - t) + b t, by up to ~4 ulps; CUDA's 8-bit weights sum to 1 exactly) and the multiply-add's float32 scale and
#: offset (half an ulp each): a few ulps of the value, which (v - lo) / (hi - lo) turns into an error of x that a range
#: far from 0 makes large against x (uint16 1020 over (1000, 1400): ~51 times x's own rounding), past `value_bin`'s
#: relative margin: 36 % of a plateau's samples on an edge had gone one bin low. Every x is raised by the margin, so
#: that plateaus on an edge keep their bin; for integer data it is below 1/32 of a data unit (2^-21 * 65535), so that
#: integers off an edge keep theirs where a bin is wider than that.
TEXTURE_MARGIN = 2.0**-21


def resolve_device(device) -> wp.context.Device:
    """``None``/"auto" -> the first CUDA device if present, else CPU; otherwise Warp's device lookup."""
    wp.init()
    if not (device is None or isinstance(device, str | wp.Device)):
        raise TypeError(f"device must be a name such as 'cpu' or 'cuda:0' (or None), got {type(device).__name__}")
    if device is None or device == "auto":
        return wp.get_device("cuda:0" if wp.is_cuda_available() else "cpu")
    try:
        return wp.get_device(device)
    except (RuntimeError, ValueError) as e:
        raise ValueError(f"device {device!r} is not available ({e})") from None


def wp_dtype(volume) -> type:
    return _WP_DTYPES[volume.data.dtype]


class VolumeResources:
    """Lazily built device copies of one volume on one device (cached on the `Volume`)."""

    def __init__(self, volume, device):
        self.volume = volume
        self.device = device
        self._cache: dict = {}

    def _get(self, key, make):  # where two threads miss at once, both use the first value stored
        if key not in self._cache:
            self._cache.setdefault(key, make())
        return self._cache[key]

    @property
    def array(self) -> wp.array:
        return self._get("array", lambda: wp.array(self.volume.data, dtype=wp_dtype(self.volume), device=self.device))

    @property
    def texture(self) -> wp.Texture3D:
        return self._get("texture", lambda: _texture(self.volume.data, self.device))

    def texture_mapping(self, value_range: tuple[float, float], pair: bool = False) -> tuple[float, float]:
        """(a, b) of the classification value x = sample * a + b (clamped to [0, 1] by the kernel) of a `texture`
        sample, or with ``pair`` of a `value_gradient_texture` value (in data units): the sample's units
        (`TEXTURE_SCALE`) and the value range's (v - lo) / (hi - lo) folded into one multiply-add, made in float64
        (a plateau's float32 sample, times 65535, less lo, had rounded thrice), b raised by `texture_margin`. A
        zero-width range maps every sample to 0."""
        lo, hi = (float(v) for v in value_range)
        if not hi > lo:
            return 0.0, 0.0
        scale = 1.0 if pair else TEXTURE_SCALE[self.volume.data.dtype]
        return scale / (hi - lo), self.texture_margin(value_range) - lo / (hi - lo)

    @staticmethod
    def texture_margin(value_range: tuple[float, float]) -> float:
        """The rise of a texture sample's x: `TEXTURE_MARGIN` of max(|lo|, |hi|), in x (0 for a zero-width range)."""
        lo, hi = (float(v) for v in value_range)
        return TEXTURE_MARGIN * max(abs(lo), abs(hi)) / (hi - lo) if hi > lo else 0.0

    def _gradient_field(self, key: str) -> wp.array:
        """``"gradient"`` (vec3) or ``"gradient_magnitude"`` (float), each made by its own launch of
        `gradient_kernel` when first asked for: a 2D histogram or a gradient-modulated TF reads only the lengths (the
        vectors had been made with them, 12 bytes a voxel unread), a shaded render only the vectors."""

        def make():
            shape, dev = self.volume.shape, self.device
            vector = key == "gradient"
            out = wp.empty(shape, dtype=wp.vec3 if vector else float, device=dev)
            grad, gmag = (out, dummy(dev, float, 3)) if vector else (dummy(dev, wp.vec3, 3), out)
            inv = wp.vec3(*(self.gradient_scale / s for s in self.volume.spacing))
            wp.launch(gradient_kernel, dim=shape, inputs=[self.array, inv, int(vector), int(not vector)],
                      outputs=[grad, gmag], device=dev)  # fmt: skip
            return out

        return self._get(key, make)

    @property
    def gradient_scale(self) -> float:
        """The power of two the device's gradients are stored times: a change over the data's range within the
        smallest voxel spacing is ~1 there, so that float32 holds gradients in any units (1e-24 g/cm^3 over
        1e20 cm would underflow). Kernels bin magnitudes by ``gradient_max * gradient_scale``."""
        lo, hi = self.volume.data_range
        per_voxel = ((hi - lo) if hi > lo else 1.0) / min(self.volume.spacing)
        return float(np.ldexp(1.0, -round(float(np.log2(per_voxel)))))

    @property
    def gradient(self) -> wp.array:
        """World-space gradient vectors times `gradient_scale` (data units per world unit), shape [z, y, x]."""
        return self._gradient_field("gradient")

    @property
    def gradient_magnitude(self) -> wp.array:
        """Their lengths (times `gradient_scale`)."""
        return self._gradient_field("gradient_magnitude")

    @property
    def value_gradient(self) -> wp.array:
        """(value in data units, gradient magnitude) as a vec2 array3d: one load per corner gives both."""

        return self._get("value_gmag", self._value_gradient_pairs)

    def _value_gradient_pairs(self) -> wp.array:
        out = wp.empty(self.volume.shape, dtype=wp.vec2, device=self.device)
        wp.launch(value_gradient_kernel, dim=out.shape, inputs=[self.array, self.gradient_magnitude],
                  outputs=[out], device=self.device)  # fmt: skip
        return out

    @property
    def value_gradient_texture(self) -> wp.Texture3D:
        """The same as a two-channel float texture, copied on the device from `value_gradient`'s pairs (as float
        channels: the CPU texture's copy does not take vec2), which are not kept unless an array-sampled scene has
        made them (8 bytes a voxel that texture sampling never reads)."""

        def make():
            pairs = self._cache["value_gmag"] if "value_gmag" in self._cache else self._value_gradient_pairs()
            channels = wp.array(ptr=pairs.ptr, shape=(*pairs.shape, 2), dtype=float, device=self.device)
            return _texture(channels, self.device)

        return self._get("value_gmag_texture", make)

    @property
    def gradient_max(self) -> float:
        """Default top of the gradient-magnitude bins: a robust maximum, > 0: the `GRADIENT_PERCENTILE` percentile
        of the voxels' gradient magnitudes (linear between order statistics, as ``np.percentile``), else their
        maximum, else 1. The order statistics are the same numbers on every device (sorted on the GPU)."""

        def make():
            n = self.volume.data.size
            rank = GRADIENT_PERCENTILE / 100.0 * (n - 1)
            k = min(int(rank), n - 1)
            ks = [k, min(k + 1, n - 1), n - 1]
            if self.device.is_cuda:  # a radix sort on the device: no host copy of the magnitudes
                keys = wp.empty(2 * n, dtype=float, device=self.device)
                wp.copy(keys, self.gradient_magnitude.flatten(), count=n)
                wp.utils.radix_sort_pairs(keys, wp.empty(2 * n, dtype=wp.int32, device=self.device), n)
                lo, hi, top = (float(v) for v in keys.numpy()[ks])  # sync point, once per volume
            else:
                mags = self.gradient_magnitude.numpy().ravel()  # a view of the CPU array
                lo, hi, top = (float(v) for v in np.partition(mags, ks)[ks])
            g = (lo + (hi - lo) * (rank - k)) / self.gradient_scale
            return g if g > 0 else max(top / self.gradient_scale, 1.0)

        return self._get("gmax", make)

    @property
    def brick_ranges(self) -> np.ndarray:
        """(min, max) data value per brick, shape (nbz, nby, nbx, 2), host copy."""

        def make():
            nb = tuple(max(1, -(-(n - 1) // BRICK)) for n in self.volume.shape)
            out = wp.empty((*nb, 2), dtype=float, device=self.device)
            wp.launch(brick_range_kernel, dim=nb, inputs=[self.array, BRICK], outputs=[out], device=self.device)
            return out.numpy()  # sync point, once per volume

        return self._get("brick_ranges", make)


def _texture(data: np.ndarray | wp.array, device) -> wp.Texture3D:
    return wp.Texture3D(
        data if isinstance(data, wp.array) else np.ascontiguousarray(data),
        filter_mode=wp.TextureFilterMode.LINEAR,
        address_mode=wp.TextureAddressMode.CLAMP,
        normalized_coords=False,
        device=device,
    )


def volume_resources(volume, device) -> VolumeResources:
    key = str(device)
    if key not in volume._device_cache:  # two threads missing at once both use the first one stored
        volume._device_cache.setdefault(key, VolumeResources(volume, device))
    return volume._device_cache[key]


#: Guards the `cached` stores: host threads (`distributed.multi_device`, one per device) share them.
_CACHE_LOCK = threading.Lock()


def cached(store: OrderedDict, key, make, size: int):
    """``store[key]``, made by ``make()`` on a miss (outside the lock: it may launch kernels; where two threads miss
    at once, the first value stored is kept); beyond ``size`` entries the oldest goes. Thread-safe: unlocked, one
    thread's eviction had removed the key another was about to return (a KeyError, e.g. in the view tables of a
    multi-device omni histogram once the store was full)."""
    with _CACHE_LOCK:
        if key in store:
            return store[key]
    value = make()
    with _CACHE_LOCK:
        value = store.setdefault(key, value)
        while len(store) > size:
            store.popitem(last=False)
    return value


_STAGING = threading.local()
#: Arrays up to this size are read back through pinned staging buffers; larger ones (images) directly: the copy
#: out of a staging buffer into fresh host memory cost more than the pinned transfer saved (H200: a 1024^2
#: shaded render's readback took ~0.8 ms longer staged).
STAGING_MAX_BYTES = 2 << 20


def read_back(*arrays: wp.array | None) -> list[np.ndarray | None]:
    """Host copies of arrays of one device, with one synchronisation (sync point); None stays None.

    On CUDA, with more than one array, the small ones (`STAGING_MAX_BYTES`) are queued at once into pinned staging
    buffers (reused per thread, by argument position, dtype and shape), then the large ones are copied directly,
    and one wait covers them all: a ``.numpy()`` per array waits once each. On the CPU: the arrays' own memory
    (``.numpy()`` views)."""
    live = [a for a in arrays if a is not None]
    if len(live) < 2 or not live[0].device.is_cuda:
        return [None if a is None else a.numpy() for a in arrays]
    dev = live[0].device
    if not hasattr(_STAGING, "buffers"):
        _STAGING.buffers = OrderedDict()
    staged = {}
    for i, a in enumerate(arrays):
        if a is not None and a.capacity <= STAGING_MAX_BYTES:
            key = (i, a.dtype, a.shape, str(dev))
            make = lambda a=a: wp.empty(a.shape, dtype=a.dtype, device="cpu", pinned=True)  # noqa: E731
            staged[i] = cached(_STAGING.buffers, key, make, 16)
            wp.copy(staged[i], a)
    direct = {i: a.numpy() for i, a in enumerate(arrays) if a is not None and i not in staged}  # each waits
    wp.synchronize_stream(wp.get_stream(dev))
    return [staged[i].numpy().copy() if i in staged else direct.get(i) for i in range(len(arrays))]


_DUMMIES: dict = {}


def dummy(device, dtype, ndim: int = 1) -> wp.array:
    """A tiny placeholder for a kernel argument that the compiled variant never reads."""
    key = (str(device), dtype, ndim)
    if key not in _DUMMIES:
        _DUMMIES[key] = wp.zeros((2,) * ndim, dtype=dtype, device=device)
    return _DUMMIES[key]


def dummy_texture(device) -> wp.Texture3D:
    key = (str(device), "texture")
    if key not in _DUMMIES:
        _DUMMIES[key] = _texture(np.zeros((2, 2, 2), np.float32), device)
    return _DUMMIES[key]


@cache
def _row_sum_kernel(dtype) -> wp.Kernel:
    """`sum_replicas_kernel` for rows of ``dtype``, resolved once: a launch of the generic kernel resolves its
    overload on every call (~80 us, as much as the launch itself)."""
    types = {"reps": wp.array2d(dtype=dtype), "scale": wp.float64, "chunk": int, "out": wp.array(dtype=wp.float64)}
    return wp.overload(sum_replicas_kernel, types)


def add_rows(reps: wp.array, out: wp.array, scale: float = 1.0) -> None:
    """``out += scale * (column sums of reps)`` on the device: int64 rows into an int64 ``out`` exactly; float rows
    in float64, on CUDA by chunks of `ROW_CHUNK` rows that meet by atomic adds (their order is not fixed: use
    int64 rows where bits must repeat), on the CPU in row order."""
    dev = reps.device
    if reps.dtype == wp.int64:
        kernel, inputs, chunk = add_rows_i64_kernel, [reps], ROW_CHUNK if dev.is_cuda else reps.shape[0]
    else:
        chunk = ROW_CHUNK if dev.is_cuda else max(reps.shape[0], 1)
        kernel, inputs = _row_sum_kernel(reps.dtype), [reps, wp.float64(scale)]
    wp.launch(kernel, dim=(reps.shape[1], -(-reps.shape[0] // chunk)), inputs=[*inputs, chunk], outputs=[out],
              device=dev)  # fmt: skip
