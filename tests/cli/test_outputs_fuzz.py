"""Output safety of the commands with several outputs, under failures injected at each step.

Whatever fails (a writer on its n-th call, the rename of the n-th output, Ctrl-C, a read-only folder, a full
disk), a command ends with one error line and a non-zero exit code, and the outputs are either all the new ones
or the old ones untouched: never a mix, never a temporary left behind.
"""

from __future__ import annotations

import errno
import os
import signal

import pytest
from cli_util import RAYS, listing, one_line_error
from warpvh.cli.demo import FILES
from warpvh.cli.optimize import PLOT_FILES

DISK_FULL = OSError(errno.ENOSPC, "No space left on device")


def snapshot(path) -> dict[str, bytes]:
    """Every file under ``path`` (hidden ones included) and its bytes."""
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def plant(paths) -> None:
    """Old versions of ``paths``: each holds its own name."""
    for p in paths:
        p.write_bytes(b"old " + p.name.encode())


def fail_rename(monkeypatch, finals, n: int | set[int], exc) -> None:
    """The ``n``-th rename onto one of ``finals`` raises ``exc``; with ``exc="sigint"`` a SIGINT arrives (as if
    Ctrl-C was pressed) just before it and the rename goes ahead."""
    real, finals, calls, n = os.replace, {os.path.abspath(p) for p in finals}, [0], {n} if isinstance(n, int) else n

    def replace(src, dst, **kw):
        if os.path.abspath(dst) in finals:
            calls[0] += 1
            if calls[0] in n:
                if exc == "sigint":
                    signal.raise_signal(signal.SIGINT)
                else:
                    raise exc
        return real(src, dst, **kw)

    monkeypatch.setattr(os, "replace", replace)


def fail_call(monkeypatch, module, name: str, n: int, exc) -> None:
    """``module.name`` raises ``exc`` on its ``n``-th call (the calls before it work)."""
    real, calls = getattr(module, name), [0]

    def wrapper(*args, **kwargs):
        calls[0] += 1
        if calls[0] == n:
            raise exc
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapper)


def assert_failed(r, words: str | None = None) -> None:
    """One error line holding ``words`` (or click's "Aborted!" for Ctrl-C), exit 1, no traceback."""
    assert r.exit_code == 1, r.output
    assert "Traceback" not in r.output
    if words is None:
        assert r.stderr.strip().splitlines()[-1] == "Aborted!", r.stderr
    else:
        assert words in one_line_error(r)


def histogram_args(data_dir, *extra):
    return ["histogram", data_dir / "head.npy", "-t", data_dir / "tf.json", "--rays", RAYS, "--bins", "16",
            "--gradient-bins", "4", *extra]  # fmt: skip


def optimize_args(data_dir, *extra):
    return ["optimize", data_dir / "head.npy", "-t", data_dir / "tf.json", "--rays", "8x8", "--max-iter", 1,
            "--importance", "0.3,0.7", *extra]  # fmt: skip


FAILURES = {"disk full": DISK_FULL, "KeyboardInterrupt": KeyboardInterrupt(), "SIGINT": "sigint"}


# --- the commit of several outputs: all or nothing --------------------------------------------------------


@pytest.mark.parametrize("failure", FAILURES)
def test_demo_overwrite_keeps_the_old_set_when_a_rename_fails(run, tmp_path, monkeypatch, failure):
    """`demo --overwrite` replaced its files one by one: a failure after the first renames left a mix."""
    out = tmp_path / "demo"
    out.mkdir()
    plant([out / name for name in list(FILES.values())[::2]])  # half of them there before
    before = snapshot(out)
    fail_rename(monkeypatch, [out / name for name in FILES.values()], 4, FAILURES[failure])
    r = run("demo", "-o", out, "--size", "16", "--overwrite")
    assert_failed(r, "No space left on device" if failure == "disk full" else None)
    assert snapshot(out) == before


def test_histogram_overwrite_keeps_the_old_set_when_a_rename_fails(run, data_dir, tmp_path, monkeypatch):
    outs = [tmp_path / "h.npz", tmp_path / "p.png", tmp_path / "p2.png"]
    plant(outs)
    fail_rename(monkeypatch, outs, 3, OSError(errno.EROFS, "Read-only file system"))
    r = run(*histogram_args(data_dir, "-o", outs[0], "--plot", outs[1], "--plot-2d", outs[2], "--overwrite"))
    assert_failed(r, "Read-only file system")
    assert snapshot(tmp_path) == {p.name: b"old " + p.name.encode() for p in outs}


def test_a_failed_roll_back_names_what_it_could_not_restore(run, data_dir, tmp_path, monkeypatch):
    outs = [tmp_path / "h.npz", tmp_path / "p.png", tmp_path / "p2.png"]
    plant(outs)
    fail_rename(monkeypatch, outs, {3, 4}, OSError(errno.EIO, "Input/output error"))  # 4: putting p.png back
    r = run(*histogram_args(data_dir, "-o", outs[0], "--plot", outs[1], "--plot-2d", outs[2], "--overwrite"))
    assert_failed(r, "Input/output error; and could not restore")
    kept = [name for name in listing(tmp_path) if name.startswith(".p.png.") and name.endswith(".old")]
    assert len(kept) == 1 and f"{outs[1]} (its old version is kept as {kept[0]})" in one_line_error(r)
    assert (tmp_path / kept[0]).read_bytes() == b"old p.png"
    assert sorted(listing(tmp_path)) == sorted(["h.npz", "p.png", "p2.png", kept[0]])
    assert outs[0].read_bytes() == b"old h.npz" and outs[2].read_bytes() == b"old p2.png"


def test_optimize_overwrite_keeps_the_old_set_when_a_rename_fails(run, data_dir, tmp_path, monkeypatch):
    outs = [tmp_path / "o.json", tmp_path / "o.paraview.json", tmp_path / "log.csv"]
    plant(outs[:2])
    fail_rename(monkeypatch, outs, 3, KeyboardInterrupt())
    assert_failed(run(*optimize_args(data_dir, "-o", outs[0], "--log", outs[2], "--overwrite")))
    assert snapshot(tmp_path) == {p.name: b"old " + p.name.encode() for p in outs[:2]}


@pytest.mark.parametrize(
    ("module", "name", "n", "named"),
    [("warpvh.histogram_io", "write_histogram", 1, "h.json"), ("warpvh.plot", "save_figure", 1, "p.svg"),
     ("warpvh.plot", "save_figure", 2, "p2.png"), ("warpvh.plot", "plot_vh2d", 1, None)],
)  # fmt: skip
def test_histogram_writer_failures_keep_the_old_set(run, data_dir, tmp_path, monkeypatch, module, name, n, named):
    """... and the error names the output being written (not a temporary file), where it knows it."""
    outs = [tmp_path / "h.json", tmp_path / "p.svg", tmp_path / "p2.png"]
    plant(outs)
    fail_call(monkeypatch, pytest.importorskip(module), name, n, DISK_FULL)
    r = run(*histogram_args(data_dir, "-o", outs[0], "--plot", outs[1], "--plot-2d", outs[2], "--overwrite"))
    assert_failed(r, "No space left on device")
    expected = "Error: [Errno 28]" if named is None else f"Error: {tmp_path / named}: cannot write ([Errno 28]"
    assert one_line_error(r).startswith(expected)
    assert snapshot(tmp_path) == {p.name: b"old " + p.name.encode() for p in outs}


def test_errors_name_outputs_not_their_temporary_files(run, data_dir, tmp_path, monkeypatch):
    """A writer's own message named the hidden temporary files (``..render.exr.k2j4_d0s.tmp.exr.x1y2z3w4.tmp.exr:
    write failed (... image file "/.../..render.exr.k2j4_d0s.tmp.exr.x1y2z3w4.tmp.exr" ...)``, as OpenImageIO's
    did on a full disk)."""
    import warpvh.image_io

    def full(path, *args, **kwargs):
        raise OSError(f"{os.path.basename(path)}: write failed (cannot write {path}: disk full)")

    monkeypatch.setattr(warpvh.image_io, "_write_oiio", full)
    out = tmp_path / "x.exr"
    r = run("render", data_dir / "head.npy", "-t", data_dir / "tf.json", "--size", "8x8", "-o", out)
    assert r.exit_code == 1
    assert one_line_error(r) == f"Error: {out}: write failed (cannot write {out}: disk full)"
    assert listing(tmp_path) == []


@pytest.mark.parametrize(
    ("module", "name", "n"),
    [("warpvh.tf_io", "write_tf", 1), ("warpvh.tf_io", "write_paraview", 1), ("warpvh.plot", "save_figure", 2),
     ("warpvh.image_io", "write_image", 2)],
)  # fmt: skip
def test_optimize_writer_failures_keep_the_old_set_and_no_new_plot_folder(
    run, data_dir, tmp_path, monkeypatch, module, name, n
):
    """... and the --plot folder made for the run is removed again (it was left behind, empty)."""
    pytest.importorskip("matplotlib")
    outs = [tmp_path / "o.json", tmp_path / "o.paraview.json", tmp_path / "log.json"]
    plant(outs)
    fail_call(monkeypatch, pytest.importorskip(module), name, n, KeyboardInterrupt())
    r = run(*optimize_args(data_dir, "-o", outs[0], "--log", outs[2], "--plot", tmp_path / "plots", "--overwrite"))
    assert_failed(r)
    assert snapshot(tmp_path) == {p.name: b"old " + p.name.encode() for p in outs}
    assert not (tmp_path / "plots").exists()


def test_optimize_plots_into_an_existing_folder_keep_the_old_ones(run, data_dir, tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    import warpvh.image_io

    plots = tmp_path / "plots"
    plots.mkdir()
    plant([plots / n for n in PLOT_FILES])
    (plots / "notes.txt").write_text("mine")
    before = snapshot(tmp_path)
    fail_call(monkeypatch, warpvh.image_io, "write_image", 2, DISK_FULL)
    r = run(*optimize_args(data_dir, "-o", tmp_path / "o.json", "--plot", plots, "--overwrite"))
    assert_failed(r, "No space left on device")
    assert snapshot(tmp_path) == before


def test_interrupted_computation_writes_nothing(run, data_dir, tmp_path, monkeypatch):
    import warpvh

    fail_call(monkeypatch, warpvh, "visibility_histogram", 1, KeyboardInterrupt())
    assert_failed(run(*histogram_args(data_dir, "-o", tmp_path / "h.npz", "--plot", tmp_path / "p.png")))
    assert listing(tmp_path) == []


def test_an_ignored_sigint_stays_ignored_during_the_commit(run, data_dir, tmp_path, monkeypatch):
    """Ctrl-C is held back during the renames only where Python's own handler is installed (not under nohup)."""
    outs = [tmp_path / "h.npz", tmp_path / "p.png"]
    plant(outs)
    fail_rename(monkeypatch, outs, 2, "sigint")
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        r = run(*histogram_args(data_dir, "-o", outs[0], "--plot", outs[1], "--overwrite"))
    finally:
        signal.signal(signal.SIGINT, previous)
    assert r.exit_code == 0, r.output
    assert all(not p.read_bytes().startswith(b"old") for p in outs) and listing(tmp_path) == ["h.npz", "p.png"]


# --- gen: a raw file and its JSON sidecar -------------------------------------------------------------------


def _gen_raw(run, path, *extra):
    return run("gen", "slab", "--size", "8", "--dtype", "uint8", "-o", path, *extra)


def test_gen_raw_sidecar_that_is_a_directory_leaves_no_raw(run, tmp_path):
    """The sidecar was checked only once the raw file had been written: a refused sidecar left the raw file."""
    raw = tmp_path / "s_8x8x8_uint8.raw"
    (tmp_path / "s_8x8x8_uint8.json").mkdir()
    r = _gen_raw(run, raw, "--overwrite")
    assert r.exit_code == 1 and "s_8x8x8_uint8.json: is a directory" in one_line_error(r)
    assert listing(tmp_path) == []


def test_gen_raw_existing_sidecar_is_refused_in_cli_words(run, tmp_path):
    raw, side = tmp_path / "s_8x8x8_uint8.raw", tmp_path / "s_8x8x8_uint8.json"
    side.write_text("{}")
    r = _gen_raw(run, raw)
    assert r.exit_code == 1
    msg = one_line_error(r)
    assert "s_8x8x8_uint8.json: already exists" in msg and "--overwrite" in msg and "overwrite=True" not in msg
    assert listing(tmp_path) == ["s_8x8x8_uint8.json"]


@pytest.mark.parametrize("failure", ["disk full", "SIGINT"])
def test_gen_raw_overwrite_keeps_the_old_pair(run, tmp_path, monkeypatch, failure):
    """The raw file and its sidecar were renamed one after the other: a failure on the sidecar left a new raw
    file next to the old sidecar."""
    pair = [tmp_path / "s_8x8x8_uint8.raw", tmp_path / "s_8x8x8_uint8.json"]
    plant(pair)
    before = snapshot(tmp_path)
    fail_rename(monkeypatch, pair, 2, FAILURES[failure])
    assert_failed(_gen_raw(run, pair[0], "--overwrite"), "No space left" if failure == "disk full" else None)
    assert snapshot(tmp_path) == before
    monkeypatch.undo()
    assert _gen_raw(run, pair[0], "--overwrite").exit_code == 0
    assert listing(tmp_path) == ["s_8x8x8_uint8.json", "s_8x8x8_uint8.raw"]
    assert run("info", pair[0]).exit_code == 0


# --- render --views: the Cinema database folder ------------------------------------------------------------


def _sweep(run, data_dir, db, *extra):
    return run("render", data_dir / "head.npy", "-t", data_dir / "tf.json", "--size", "8x6", "--views", "3", "-o",
               db, *extra)  # fmt: skip


@pytest.mark.parametrize("failure", ["image", "rename", "rename-interrupted"])
def test_cinema_overwrite_keeps_the_old_database(run, data_dir, tmp_path, monkeypatch, failure):
    """The old database was deleted before the new one was renamed into place: a failure (or Ctrl-C) between
    the two left neither."""
    import warpvh.image_io

    db = tmp_path / "head.cdb"
    assert _sweep(run, data_dir, db, "--views", "2").exit_code == 0
    (db / "notes.txt").write_text("old")
    before = snapshot(tmp_path)
    if failure == "image":
        fail_call(monkeypatch, warpvh.image_io, "write_image", 2, DISK_FULL)
    else:
        fail_rename(monkeypatch, [db], 1, DISK_FULL if failure == "rename" else KeyboardInterrupt())
    assert_failed(_sweep(run, data_dir, db, "--overwrite"), None if failure == "rename-interrupted" else "No space")
    assert snapshot(tmp_path) == before
    monkeypatch.undo()
    assert _sweep(run, data_dir, db, "--overwrite").exit_code == 0
    assert sorted(listing(tmp_path)) == ["head.cdb/data.csv"] + [f"head.cdb/image/{i:06d}.png" for i in range(3)]


def test_cinema_old_database_that_cannot_be_deleted_is_a_warning(run, data_dir, tmp_path, monkeypatch):
    import shutil

    import warpvh.cinema

    db = tmp_path / "head.cdb"
    assert _sweep(run, data_dir, db).exit_code == 0

    def stuck(path, *args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied", str(path))

    monkeypatch.setattr(warpvh.cinema.shutil, "rmtree", stuck)
    r = _sweep(run, data_dir, db, "--overwrite")
    monkeypatch.undo()
    assert r.exit_code == 0, r.output
    old = [p for p in os.listdir(tmp_path) if p.startswith(".head.cdb.") and p.endswith(".old")]
    assert len(old) == 1 and f"the replaced database is left as {tmp_path / old[0]}" in r.stderr
    shutil.rmtree(tmp_path / old[0])
    assert sorted(listing(tmp_path)) == ["head.cdb/data.csv"] + [f"head.cdb/image/{i:06d}.png" for i in range(3)]


# --- outputs that are inputs, folders, nowhere, twice ------------------------------------------------------


@pytest.fixture
def inputs(run, data_dir, tmp_path):
    """A volume, a raw volume with its sidecar, a TF file, a ParaView preset and a --target file."""
    from warpvh.tf_io import get_tf, write_paraview

    names = {"vol": "vol.npz", "raw": "r_8x8x8_uint8.raw", "side": "r_8x8x8_uint8.json", "tf": "tf.json",
             "pv": "pv.paraview.json", "target": "want.csv"}  # fmt: skip
    files = {k: tmp_path / v for k, v in names.items()}
    assert run("gen", "head_phantom", "--size", "8", "-o", files["vol"]).exit_code == 0
    assert run("gen", "head_phantom", "--size", "8", "--dtype", "uint8", "-o", files["raw"]).exit_code == 0
    files["tf"].write_bytes((data_dir / "tf.json").read_bytes())
    write_paraview(get_tf("gaussians-4"), files["pv"])  # what `optimize -o pv.json` writes next to pv.json
    files["target"].write_text("1\n2\n3\n4\n")
    (tmp_path / "sub").mkdir()
    return files


HIST = ["histogram", "-t", "{tf}", "--rays", "4x4", "--bins", "8", "--no-2d", "--overwrite"]
OPT = ["optimize", "--rays", "4x4", "--max-iter", "1", "--overwrite"]


@pytest.mark.parametrize(
    ("args", "option"),
    [
        ([*HIST, "{vol}", "-o", "{vol}"], "'-o' / '--output'"),
        ([*HIST, "{vol}", "-o", "{d}/sub/../tf.json"], "'-o' / '--output'"),
        ([*HIST, "{raw}", "--tf-range", "0,255", "-o", "{side}"], "'-o' / '--output'"),
        ([*OPT, "{vol}", "-t", "{tf}", "-o", "{tf}"], "'-o' / '--output'"),
        ([*OPT, "{vol}", "-t", "{tf}", "-o", "{d}/o.json", "--log", "{tf}"], "'--log'"),
        ([*OPT, "{vol}", "-t", "{tf}", "-o", "{d}/o.json", "--target", "{target}", "--log", "{target}"], "'--log'"),
        ([*OPT, "{raw}", "-t", "gaussians-4", "--tf-range", "0,255", "-o", "{side}"], "'-o' / '--output'"),
        ([*OPT, "{vol}", "-t", "{pv}", "--gaussians", "2", "-o", "{d}/pv.json"], "'-o' / '--output'"),
    ],
)
def test_outputs_that_are_inputs_are_refused_even_with_overwrite(run, inputs, tmp_path, args, option):
    """-o (or --log, or -o's ParaView preset) naming the input volume, its raw sidecar, the TF file or the --target
    file replaced it."""
    before = snapshot(tmp_path)
    subs = {"{d}": str(tmp_path), **{f"{{{k}}}": str(v) for k, v in inputs.items()}}
    argv = list(args)
    for key, value in subs.items():
        argv = [a.replace(key, value) for a in argv]
    r = run(*argv)
    assert r.exit_code == 2, r.output
    msg = one_line_error(r)
    assert option in msg and "is also an input" in msg, msg
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize(
    "args",
    [
        ["gen", "slab", "--size", "8", "-o", "{p}/x.npy"],
        ["gen", "slab", "--size", "8", "--dtype", "uint8", "-o", "{p}/x_8x8x8_uint8.raw"],
        ["render", "{head}", "-t", "ramp", "--size", "8x8", "-o", "{p}/x.png"],
        ["render", "{head}", "-t", "ramp", "--size", "8x8", "--views", "2", "-o", "{p}/x.cdb"],
        ["histogram", "{head}", "-t", "ramp", "--rays", "4x4", "-o", "{p}/x.npz"],
        ["histogram", "{head}", "-t", "ramp", "--rays", "4x4", "-o", "{d}/h.npz", "--plot", "{p}/x.png"],
        ["optimize", "{head}", "-t", "gaussians-4", "-o", "{p}/x.json"],
        ["optimize", "{head}", "-t", "gaussians-4", "-o", "{d}/o.json", "--log", "{p}/x.csv"],
        ["optimize", "{head}", "-t", "gaussians-4", "-o", "{d}/o.json", "--plot", "{p}/plots"],
        ["merge", "{d}/x.npz", "-o", "{p}/x.npz"],
        ["demo", "-o", "{p}/demo"],
    ],
)
@pytest.mark.parametrize(("where", "words"), [("nowhere", "does not exist"), ("ro", "not writable"),
                                              ("afile", "not a directory")])  # fmt: skip
def test_unwritable_outputs_are_refused_before_any_work(run, data_dir, tmp_path, monkeypatch, args, where, words):
    """A missing folder, a read-only one or a file as folder is a one-line error before the volume is read (--plot
    DIR had its missing parents made; read-only folders failed after the work, or only in mid-write)."""
    import tempfile

    import warpvh.io

    (tmp_path / "afile").write_text("")
    ro = tmp_path / "ro"
    ro.mkdir()
    for name in ("mkstemp", "mkdtemp"):  # a read-only folder, also for root (whom chmod does not stop)
        real = getattr(tempfile, name)

        def refuse(*a, _real=real, dir=None, **kw):
            if dir is not None and os.path.abspath(dir).startswith(str(ro)):
                raise PermissionError(errno.EROFS, "Read-only file system", dir)
            return _real(*a, dir=dir, **kw)

        monkeypatch.setattr(tempfile, name, refuse)
    fail_call(monkeypatch, warpvh.io, "read_volume", 1, AssertionError("read before the outputs were checked"))
    sub = {"{p}": str(tmp_path / where), "{head}": str(data_dir / "head.npy"), "{d}": str(tmp_path)}
    argv = list(args)
    for key, value in sub.items():
        argv = [a.replace(key, value) for a in argv]
    r = run(*argv)
    assert r.exit_code == 1, r.output
    assert words in one_line_error(r)
    assert sorted(os.listdir(tmp_path)) == ["afile", "ro"] and os.listdir(ro) == []


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="chmod does not stop root")
def test_read_only_folder_for_real(run, data_dir, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    plant([ro / "h.npz"])
    ro.chmod(0o555)
    try:
        r = run(*histogram_args(data_dir, "-o", ro / "h.npz", "--overwrite"))
        assert r.exit_code == 1 and "not writable" in one_line_error(r)
        assert snapshot(ro) == {"h.npz": b"old h.npz"}
    finally:
        ro.chmod(0o755)


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["histogram", "{head}", "-t", "ramp", "-o", "{d}/h.npz", "--plot", "{d}/p.png", "--plot-2d",
          "{d}/sub/../p.png"], "must be different"),
        (["histogram", "{head}", "-t", "ramp", "-o", "{d}/h.npz", "--plot", "{d}/link.png", "--plot-2d",
          "{d}/p.png"], "must be different"),
        (["optimize", "{head}", "-t", "gaussians-4", "-o", "{d}/o.json", "--log", "{d}/o.json"], "must be different"),
        (["optimize", "{head}", "-t", "gaussians-4", "-o", "{d}/o.json", "--log", "{d}/o.paraview.json"],
         "must be different"),
    ],
)  # fmt: skip
def test_two_outputs_that_are_one_file_are_refused(run, data_dir, tmp_path, args, words):
    (tmp_path / "sub").mkdir()
    (tmp_path / "p.png").write_bytes(b"old")
    (tmp_path / "link.png").symlink_to(tmp_path / "p.png")
    before = snapshot(tmp_path)
    argv = [a.replace("{d}", str(tmp_path)).replace("{head}", str(data_dir / "head.npy")) for a in args]
    r = run(*argv, "--overwrite")
    assert r.exit_code == 2 and words in one_line_error(r)
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize(
    "args",
    [
        ["gen", "slab", "-o", "{d}/adir.npy"],
        ["render", "{head}", "-t", "ramp", "-o", "{d}/adir.png"],
        ["render", "{head}", "-t", "ramp", "--views", "2", "-o", "{d}/afile.cdb"],
        ["histogram", "{head}", "-t", "ramp", "-o", "{d}/adir.npz"],
        ["histogram", "{head}", "-t", "ramp", "-o", "{d}/h.npz", "--plot", "{d}/adir.png"],
        ["histogram", "{head}", "-t", "ramp", "-o", "{d}/h.npz", "--plot", "{d}"],
        ["optimize", "{head}", "-t", "gaussians-4", "-o", "{d}/adir.json"],
        ["optimize", "{head}", "-t", "gaussians-4", "-o", "{d}/o.json", "--log", "{d}/adir.csv"],
        ["merge", "{d}/x.npz", "-o", "{d}/adir.npz"],
        ["demo", "-o", "{d}/afile"],
    ],
)
def test_outputs_that_are_folders_or_files_are_refused(run, data_dir, tmp_path, args):
    """-o naming a folder (or, for folder outputs, a file) is refused even with --overwrite."""
    for ext in (".npy", ".png", ".npz", ".json", ".csv"):
        (tmp_path / f"adir{ext}").mkdir()
    for name in ("afile", "afile.cdb"):
        (tmp_path / name).write_text("mine")
    before = snapshot(tmp_path)
    argv = [a.replace("{d}", str(tmp_path)).replace("{head}", str(data_dir / "head.npy")) for a in args]
    r = run(*argv, "--overwrite")
    assert r.exit_code in (1, 2), r.output
    msg = one_line_error(r)
    assert "directory" in msg or "is a file" in msg or ".cdb" in msg, msg
    assert snapshot(tmp_path) == before and len(os.listdir(tmp_path)) == 7
