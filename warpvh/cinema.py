"""Image sweeps over a view set, written as a Cinema database (Spec D) that existing Cinema viewers open.

The database is a folder holding ``data.csv`` (a header ``phi,theta,FILE``, then one row per view: azimuth and
elevation in degrees, as in `warpvh.viewsets`, and the image path relative to the folder) and the images
``image/NNNNNN.png`` (or ``.exr``). Views are rendered in batches (one launch marches many views). The whole
folder is built next to its destination under a hidden temporary name and renamed into place at the end (an
old database is renamed aside first and deleted only once the new one is in place), so an interrupted sweep
never leaves a half-written database, nor none where there was one.
"""

from __future__ import annotations

import csv
import io
import os
import shutil
import tempfile
from pathlib import Path

from warpvh._checks import is_int
from warpvh.engine import Image, Marcher, MarchSettings, _check_inputs, _check_size, resolve_settings
from warpvh.independent import MAX_LAUNCH_RAYS
from warpvh.rendering import RENDER_JITTER, check_background
from warpvh.tf import TransferFunction
from warpvh.viewsets import ViewSet
from warpvh.volume import Volume

#: Rays rendered by one launch (whole views, at least one per launch).
RAYS_PER_LAUNCH = 1 << 22
CINEMA_COLUMNS = ("phi", "theta", "FILE")
IMAGE_FORMATS = ("png", "exr")


def render_sweep(
    volume: Volume,
    tf: TransferFunction,
    views: ViewSet,
    directory: str | os.PathLike,
    *,
    size: int | tuple[int, int] = 256,
    shading: bool = True,
    background=(0.0, 0.0, 0.0, 0.0),
    image_format: str = "png",
    settings: MarchSettings | None = None,
    overwrite: bool = False,
    device=None,
    rays_per_launch: int = RAYS_PER_LAUNCH,
) -> Path:
    """Render every view of ``views`` into the Cinema database ``directory``.

    Args:
        volume, tf: what to render.
        views: a `ViewSet` (`warpvh.viewsets.sphere`, ``cylinder``).
        directory: the database folder to create (conventionally ``NAME.cdb``).
        size: image size, an int (square) or (width, height).
        shading, background, settings, device: as for `warpvh.render`.
        image_format: "png" (8-bit sRGB) or "exr" (float RGBA, depth, transmittance).
        overwrite: replace an existing ``directory``.
        rays_per_launch: rays per launch (whole views).

    Returns:
        The path of ``data.csv``.

    Raises:
        FileExistsError: ``directory`` exists and ``overwrite`` is False.
        FileNotFoundError: its parent folder does not exist.
    """
    from warpvh.image_io import write_image

    settings = resolve_settings(settings, {}, jitter=RENDER_JITTER)
    _check_inputs(volume, tf, [])
    if not isinstance(views, ViewSet):
        raise TypeError(f"views must be a warpvh.viewsets.ViewSet, got {type(views).__name__}")
    if image_format not in IMAGE_FORMATS:
        raise ValueError(f"image_format must be one of {IMAGE_FORMATS}, got {image_format!r}")
    width, height = _check_size(size, "size")
    if not (is_int(rays_per_launch) and rays_per_launch >= 1):
        raise ValueError(f"rays_per_launch must be a positive integer, got {rays_per_launch!r}")
    bg = check_background(background)
    target = Path(directory)
    if target.exists() and not overwrite:
        raise FileExistsError(f"{target}: already exists; pass overwrite=True to replace it")
    if not target.parent.is_dir():
        raise FileNotFoundError(f"{target.parent}: no such directory")

    angles = views.angles()
    placed = views.views(volume, width, height)
    per_launch = max(1, min(int(rays_per_launch), MAX_LAUNCH_RAYS) // (width * height))  # int32 ray index
    stage = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp"))
    try:
        (stage / "image").mkdir()
        rows = []
        for start in range(0, len(placed), per_launch):
            chunk = placed[start : start + per_launch]
            m = Marcher(volume, tf, chunk, width, height, settings=settings, render=True, shading=shading,
                        background=bg, device=device)  # fmt: skip
            m.launch()
            out = m.result()  # sync point, once per launch
            for j in range(len(chunk)):
                i = start + j
                t = out.transmittance[j]
                meta = {**out.settings, "view": i, "azimuth": float(angles[i, 0]), "elevation": float(angles[i, 1]),
                        "volume": volume.digest, "tf": tf.digest}  # fmt: skip
                img = Image(rgba=out.rgba[j], depth=out.depth[j], transmittance=t, settings=meta)
                name = f"image/{i:06d}.{image_format}"
                write_image(img, stage / name)
                rows.append((f"{angles[i, 0]:.6f}", f"{angles[i, 1]:.6f}", name))
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(CINEMA_COLUMNS)
        w.writerows(rows)
        (stage / "data.csv").write_text(buf.getvalue())
        os.chmod(stage, 0o755)  # mkdtemp makes 0700 folders
        # the old database is renamed aside (not deleted) before the new one is renamed into place, and put back
        # if that fails or is interrupted: either the old database or the new one is at ``target``. Residual
        # window: between the two renames (microseconds) ``target`` is missing, and a kill that cannot be caught
        # (SIGKILL, a power cut) there leaves the old database under its hidden ``.NAME.*.old`` name.
        old = _set_aside(target) if os.path.lexists(target) else None
        try:
            os.replace(stage, target)
        except BaseException:
            if old is not None:
                os.replace(old, target)
            raise
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    if old is not None:
        _remove(old)
    return target / "data.csv"


def _set_aside(target: Path) -> Path:
    """Rename ``target`` to a hidden name next to it (``.NAME.XXXXXXXX.old``) and return that name."""
    import secrets

    while True:
        old = target.with_name(f".{target.name}.{secrets.token_hex(4)}.old")
        if not os.path.lexists(old):
            os.rename(target, old)
            return old


def _remove(old: Path) -> None:
    """Delete a replaced database; one that cannot be (fully) deleted is named in a warning, not an error: the new
    database is in place."""
    import warnings

    try:
        if old.is_dir() and not old.is_symlink():
            shutil.rmtree(old)
        else:
            old.unlink()
    except OSError as e:
        warnings.warn(f"the replaced database is left as {old} (delete it by hand): {e}", stacklevel=3)
