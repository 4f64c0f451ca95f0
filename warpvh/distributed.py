"""Many viewpoints over many devices: every GPU of a node (threads), or a dask cluster (dynamic balancing).

Histograms add up, so a view set is cut into parts whose `Partial` sums are added. With deterministic bins
(``MarchSettings(deterministic=True)``, int64 fixed point) the sum is exact, so the result has the same bits
as a single-process run whatever the split, the order of completion or the number of workers.

- ``device="cuda:all"`` (or a list such as ``["cuda:0", "cuda:1"]``) in `warpvh.independent.omni_histogram`:
  `multi_device` splits the views into one contiguous block per device and runs one host thread per device
  (Warp launches release the GIL), each with its own partial sums, added on the host.
- `dask_histogram`: the optional ``dask`` extra (``pip install 'warpvh[dask]'``). One single-threaded worker
  per GPU, each advertising the resource ``GPU=1``; the view set is cut into tasks of ``views_per_task``
  views that the scheduler hands to whichever worker is free; each task needs ``GPU=1``. The volume is
  loaded once per worker (a `Volume` is broadcast with ``scatter``; a file path is read once by each worker
  and cached there while the file is unchanged; it must hold the client's volume), so its device copy and
  gradients are made once per worker. Results are summed as they complete; a failed task cancels the others.
  ``scheduler=ADDRESS`` uses a running cluster (e.g. dask-jobqueue's ``SLURMCluster``, see the README);
  without it a ``LocalCluster`` of ``n_workers`` is started and closed. A cluster none of whose workers
  advertises ``GPU=1`` is refused (its tasks would wait forever).

Which GPU a dask worker uses: ``device`` if given, else, when the worker sees several CUDA devices and its
name is an integer (``LocalCluster`` names workers 0, 1, ...), ``cuda:<name mod count>``; else the default
device (``cuda:0``: under SLURM or dask-cuda each worker sees only its own GPU).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import threading
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import warp as wp

from warpvh._checks import is_int, quiet_thread
from warpvh._resources import resolve_device, volume_resources
from warpvh.camera import View
from warpvh.engine import MarchSettings, VisibilityHistogram, run_threads
from warpvh.independent import Partial, _common, finish, march_views, sum_partials
from warpvh.tf import TransferFunction
from warpvh.viewsets import ViewSet
from warpvh.volume import Volume

log = logging.getLogger("warpvh")

ALL_CUDA = "cuda:all"
#: Default views per dask task: small enough to balance, large enough to amortise a task (~ms).
VIEWS_PER_TASK = 32
#: Resource name that workers advertise and tasks request.
GPU_RESOURCE = "GPU"


def is_multi_device(device) -> bool:
    """True for "cuda:all" or a list/tuple of devices."""
    return device == ALL_CUDA or isinstance(device, list | tuple)


def resolve_devices(devices) -> list:
    """ "cuda:all" -> every CUDA device; a list of names -> those Warp devices (validated)."""
    wp.init()
    if devices == ALL_CUDA:
        found = wp.get_cuda_devices()
        if not found:
            raise ValueError("device 'cuda:all' needs CUDA devices, and none is available")
        return list(found)
    if not devices:
        raise ValueError("devices must name at least one device")
    return [resolve_device(d) for d in devices]


def split(n: int, parts: int) -> list[range]:
    """``parts`` contiguous, deterministic blocks of range(n) whose sizes differ by at most one."""
    return [range(n * i // parts, n * (i + 1) // parts) for i in range(parts)]


def multi_device(
    volume: Volume,
    tf: TransferFunction,
    views: Sequence[View],
    width: int,
    height: int,
    *,
    devices,
    settings: MarchSettings,
    bins: int,
    gradient_bins: int,
    mode: str,
    gradient_range,
    rays: str = "camera",
    rays_per_launch: int,
) -> tuple[Partial, list]:
    """Core: march ``views`` over several devices, one host thread each; returns the summed `Partial`.

    The gradient bins' top is fixed once (on the first device) so that every device bins alike; each device
    is warmed up (kernels loaded, volume uploaded) from this thread before the threads start.
    """
    devs = resolve_devices(devices)
    if gradient_bins and gradient_range is None:
        gradient_range = (0.0, volume_resources(volume, devs[0]).gradient_max)
    kw = dict(settings=settings, bins=bins, gradient_bins=gradient_bins, mode=mode, gradient_range=gradient_range,
              rays=rays, rays_per_launch=rays_per_launch)  # fmt: skip
    blocks = split(len(views), len(devs))
    for d in {str(d): d for d in devs}.values():  # warm-up: compile/load and upload outside the threads
        march_views(volume, tf, list(views[:1]), 1, 1, device=d, **kw)
    parts: list[Partial | None] = [None] * len(devs)
    stop = threading.Event()  # a failed device, or Ctrl-C, stops the others at their next launch

    def run(i: int) -> None:
        quiet_thread()  # the warm-up has raised the warnings of these marches
        if len(blocks[i]):
            sub = [views[j] for j in blocks[i]]
            parts[i] = march_views(volume, tf, sub, width, height, device=devs[i], stop=stop, **kw)

    run_threads(run, len(devs), names=[f"warpvh-{d}" for d in devs], stop=stop)
    return sum_partials([p for p in parts if p is not None]), devs


# --- dask ------------------------------------------------------------------------------------------------------


def _require_dask():
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ImportError("the dask backend needs dask.distributed: pip install 'warpvh[dask]'") from None


@lru_cache(maxsize=4)
def _read_file(path: str, mtime_ns: int, size: int) -> Volume:
    from warpvh.io import read_volume

    return read_volume(path)


def _read_cached(path: str) -> Volume:
    """The volume file at ``path``, read once per process while the file stays the same (by its modification
    time and size: a file rewritten between two runs is read again)."""
    st = os.stat(path)
    return _read_file(path, st.st_mtime_ns, st.st_size)


#: Volumes rebuilt on this worker from broadcast payloads, by digest (their device copies live on them).
_WORKER_VOLUMES: dict[str, Volume] = {}
_WORKER_LOCK = threading.Lock()


@dataclass(frozen=True)
class VolumePayload:
    """What a worker needs to rebuild a `Volume` (which holds device arrays, and those do not pickle)."""

    digest: str
    data: np.ndarray
    spacing: tuple
    origin: tuple
    value_range: tuple
    name: str

    @classmethod
    def of(cls, v: Volume) -> VolumePayload:
        return cls(v.digest, v.data, v.spacing, v.origin, v.value_range, v.name)


def _worker_volume(ref, digest: str, value_range: tuple) -> Volume:
    """The task's volume, built once per worker process (so its device copy and gradients are made once), with
    the client's value range (the digest does not cover it: volumes of one digest share their device copies).

    Raises:
        ValueError: the worker read a volume file that differs from the client's volume.
    """
    if isinstance(ref, str):
        vol = _read_cached(ref)
        if vol.digest != digest:
            raise ValueError(f"{ref}: this worker read another volume than the client's (digest {vol.digest[:12]} "
                             f"vs {digest[:12]}); every worker must see the same file")  # fmt: skip
    else:
        with _WORKER_LOCK:
            if ref.digest not in _WORKER_VOLUMES:
                _WORKER_VOLUMES.clear()  # one volume per worker at a time
                _WORKER_VOLUMES[ref.digest] = Volume(ref.data, spacing=ref.spacing, origin=ref.origin,
                                                     value_range=ref.value_range, name=ref.name)  # fmt: skip
            vol = _WORKER_VOLUMES[ref.digest]
    value_range = tuple(float(v) for v in value_range)
    return vol if tuple(vol.value_range) == value_range else vol.with_value_range(value_range)


def _worker_device(device):
    if device is not None:
        return device
    try:
        from distributed import get_worker

        name = get_worker().name
    except (ImportError, ValueError):
        return None
    wp.init()
    n = len(wp.get_cuda_devices())
    if n > 1 and isinstance(name, int | np.integer):
        return f"cuda:{int(name) % n}"
    return None


def _task(volume, tf, viewset: dict, indices: list[int], width: int, height: int, kw: dict, device,
          check: tuple) -> tuple[Partial, str | None]:  # fmt: skip
    """One dask task: march the views of ``viewset`` at ``indices`` on this worker's device.

    ``check`` is the client volume's (digest, value range). Returns the sums and the worker's address.
    """
    wp.config.quiet = True
    vol = _worker_volume(volume, *check)
    vs = ViewSet.from_dict(viewset)
    views = vs.views(vol, width, height, indices)
    part = march_views(vol, tf, views, width, height, device=_worker_device(device), **kw)
    part.settings.pop("device", None)
    return part, _worker_address()


def _worker_address() -> str | None:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return None


def _workers_info(client) -> dict:
    """The scheduler's description of every worker (address -> info)."""
    try:
        info = client.scheduler_info(n_workers=-1)
    except TypeError:  # versions without n_workers list every worker
        info = client.scheduler_info()
    return info.get("workers", {})


def _check_gpu_workers(client) -> None:
    """Refuse a cluster whose workers cannot run a task (each needs the resource GPU=1): it would wait forever."""
    workers = _workers_info(client)
    if not workers:
        log.warning("no dask worker is connected to the scheduler yet; the tasks wait for one")
    elif not any((w.get("resources") or {}).get(GPU_RESOURCE, 0) >= 1 for w in workers.values()):
        raise ValueError(f"none of the {len(workers)} dask workers advertises the resource {GPU_RESOURCE}=1 that "
                         f"every warpvh task needs (start them with --resources {GPU_RESOURCE}=1); the tasks "
                         "would wait forever")  # fmt: skip


def local_cluster(n_workers: int = 2, processes: bool = True, **kwargs):
    """A ``LocalCluster`` of ``n_workers`` single-threaded workers, each with the resource GPU=1."""
    _require_dask()
    from distributed import LocalCluster

    return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=processes,
                        resources={GPU_RESOURCE: 1}, dashboard_address=None, **kwargs)  # fmt: skip


def dask_histogram(
    volume: Volume | str,
    tf: TransferFunction,
    views: ViewSet,
    *,
    rays: int | tuple[int, int] = 128,
    bins: int = 256,
    gradient_bins: int | None = 64,
    mode: str = "post",
    gradient_range: tuple[float, float] | None = None,
    settings: MarchSettings | None = None,
    scheduler=None,
    n_workers: int = 2,
    views_per_task: int = VIEWS_PER_TASK,
    device=None,
    rays_per_launch: int | None = None,
    local_volume: Volume | None = None,
) -> VisibilityHistogram:
    """The omni-directional histogram of ``views`` computed by dask workers (see the module docstring).

    Args:
        volume: a `Volume` (broadcast to the workers once) or the path of a volume file that every worker can
            read (read once per worker).
        tf: the transfer function.
        views: a `ViewSet` (workers place the views themselves from its description).
        scheduler: None (start a ``LocalCluster`` of ``n_workers``), a scheduler address ("tcp://host:8786")
            or a ``distributed.Client``.
        views_per_task: views per task (the unit of load balancing).
        device: the device every worker uses; None picks one per worker (module docstring).
        settings: default ``MarchSettings(deterministic=True)``, which makes the result bit-identical to a
            single-process run (float bins would differ in the last bits from run to run).
        local_volume: the `Volume` for the data histograms when ``volume`` is a path (default: read it here).
        Others: as for `omni_histogram`.

    Returns:
        A `VisibilityHistogram` like `omni_histogram`'s (``settings["workers"]`` lists the workers that ran its
        tasks).

    Raises:
        ValueError: no worker of the cluster advertises ``GPU=1`` (the tasks would wait forever), or a worker read
            a volume file that differs from the client's.
        Exception: a task's own error (e.g. a device the worker does not have), noting the task; the run's other
            tasks are cancelled.
    """
    _require_dask()
    from distributed import Client, as_completed

    if settings is None:
        settings = MarchSettings(deterministic=True)
    if not isinstance(views, ViewSet):
        raise TypeError(f"views must be a warpvh.viewsets.ViewSet, got {type(views).__name__}")
    if not (isinstance(views_per_task, int) and views_per_task >= 1):
        raise ValueError(f"views_per_task must be a positive integer, got {views_per_task!r}")
    if scheduler is None and not (is_int(n_workers) and n_workers >= 1):
        raise ValueError(f"n_workers must be a positive integer, got {n_workers!r}")  # none would wait forever
    path = str(volume) if not isinstance(volume, Volume) else None
    here = volume if path is None else (local_volume if local_volume is not None else _read_cached(path))
    settings, width, height, bins, gradient_bins = _common(
        here, tf, rays, bins, gradient_bins, mode, gradient_range, settings, {}
    )
    kw = dict(
        settings=settings,
        bins=bins,
        gradient_bins=gradient_bins or 0,
        mode=mode,
        gradient_range=gradient_range,
        rays_per_launch=rays_per_launch or views_per_task * width * height,
    )

    own_cluster = None
    if scheduler is None:
        own_cluster = local_cluster(n_workers)
        client = Client(own_cluster)
    elif isinstance(scheduler, Client):
        client = scheduler
    else:
        try:
            client = Client(scheduler)
        except (ValueError, TypeError) as e:  # a malformed address (an unreachable one is an OSError)
            raise ValueError(f"scheduler {scheduler!r}: {e}") from None
    futures: list = []
    try:
        _check_gpu_workers(client)
        vol_ref = client.scatter(VolumePayload.of(volume), broadcast=True, hash=False) if path is None else path
        check = (here.digest, tuple(here.value_range))
        tasks = [list(b) for b in split(len(views), max(1, -(-len(views) // views_per_task)))]
        desc = views.to_dict()
        run = uuid.uuid4().hex[:12]
        futures = [
            client.submit(_task, vol_ref, tf, desc, idx, width, height, kw, device, check,
                          resources={GPU_RESOURCE: 1}, pure=False, key=f"warpvh-{run}-views-{idx[0]}-{idx[-1]}")
            for idx in tasks
        ]  # fmt: skip
        total: Partial | None = None
        gmax = None
        used: set[str] = set()
        for fut in as_completed(futures):
            try:
                part, worker = fut.result()
            except Exception as e:  # the worker's own exception, with the task it came from
                e.add_note(f"in dask task {fut.key} of {len(futures)}")
                raise
            g = part.settings.get("gradient_max")
            if gmax is not None and g != gmax:
                raise RuntimeError(f"workers binned gradients differently (g_max {gmax} vs {g}); pass gradient_range")
            gmax = g
            total = part if total is None else total + part
            if worker is not None:
                used.add(worker)
        workers = sorted(used) if used else sorted(_workers_info(client))
    except BaseException:
        if futures:  # nothing else of this run is wanted: free the cluster (a user's client stays open)
            try:
                client.cancel(futures)
            except Exception:  # a client that lost its scheduler: the error that got us here matters
                log.debug("could not cancel the remaining dask tasks", exc_info=True)
        raise
    finally:
        if own_cluster is not None:
            client.close()
            own_cluster.close()
        elif not isinstance(scheduler, Client):
            client.close()
    total = dataclasses.replace(total, settings={**total.settings, "device": "dask"})  # not the worker's dict
    extra = {"histogram": "omni", "views": views.to_dict(), "backend": "dask", "workers": workers,
             "tasks": len(tasks)}  # fmt: skip
    return finish(here, tf, total, bins, gradient_bins, mode, None, extra)
