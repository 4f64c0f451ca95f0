"""Outputs: checks made before any work, and staged writes committed all or nothing.

A command checks every output path first (`check_output`, `check_folder`, `check_not_inputs`, `check_distinct`),
then writes each output to a temporary file next to it (`staged_outputs`) and renames them all into place only when
the whole command has succeeded (`_commit`).
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
import threading
from pathlib import Path

import click


class OutputError(click.FileError):
    """An I/O problem (exit 1) whose message is printed as it is."""

    def __init__(self, message: str):
        super().__init__("", hint=message)

    def format_message(self) -> str:
        return self.message


def one_line(exc: BaseException | str) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 300 else text[:297] + "..."


def check_output(path: Path, overwrite: bool, extensions: tuple[str, ...] | None = None, option: str = "--output"):
    """Refuse an output we cannot or may not write, before any work is done."""
    if path.is_dir():
        raise OutputError(f"{path}: is a directory")
    if extensions is not None:
        ext = "".join(path.suffixes[-1:]).lower()
        if ext not in extensions:
            raise click.BadParameter(f"{path.name}: unknown output format {ext or '(no extension)'!r}; use one of "
                                     f"{', '.join(extensions)}", param_hint=f"'{option}'")  # fmt: skip
    if path.exists() and not overwrite:
        raise OutputError(f"{path}: already exists; pass --overwrite to replace it")
    check_folder(path.parent)


def check_folder(folder: Path) -> None:
    """Refuse an output folder that is missing, not a folder or not writable."""
    if not folder.exists():
        raise OutputError(f"{folder}: output directory does not exist")
    if not folder.is_dir():
        raise OutputError(f"{folder}: not a directory")
    try:  # a real probe: os.access says yes to root even on read-only mounts
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".warpvh-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputError(f"{folder}: output directory is not writable ({e.strerror or e})") from None


def same_file(a: Path, b: Path) -> bool:
    """The same file (links followed; hard links too where both exist)."""
    try:
        return a.samefile(b)
    except OSError:
        return a.resolve() == b.resolve()


def input_files(volume: Path, opts: dict, *more: Path | None) -> list[Path]:
    """The files a command reads: VOLUME (and a raw volume's JSON sidecar), the -t file and ``more``."""
    from warpvh.io import _bare_stem, _ext

    files = [volume]
    if _ext(volume) in (".raw", ".raw.gz"):
        files.append(volume.with_name(_bare_stem(volume) + ".json"))
    from warpvh.tf_io import PRESETS

    spec = opts.get("tf_spec")
    if spec is not None and spec not in PRESETS and Path(spec).is_file():  # a preset name wins over a file
        files.append(Path(spec))
    return files + [p for p in more if p is not None]


def check_not_inputs(outputs: list[tuple[Path, str]], inputs: list[Path]) -> None:
    """Refuse an output that is one of the inputs (``(path, option)`` pairs): even with --overwrite, replacing
    what the command reads is a slip, not a request (the input is gone once the run succeeds)."""
    for out, option in outputs:
        if not out.exists():
            continue
        for inp in inputs:
            if inp.exists() and same_file(out, inp):
                raise click.BadParameter(f"{out} is also an input ({inp}); write it elsewhere",
                                         param_hint=option)  # fmt: skip


def check_distinct(paths: list[Path], message: str) -> None:
    """Refuse two outputs that are one file (``message``: a usage error naming the options)."""
    for i, a in enumerate(paths):
        for b in paths[:i]:
            if a.resolve() == b.resolve() or (a.exists() and b.exists() and same_file(a, b)):
                raise click.UsageError(message)


@contextlib.contextmanager
def _sigint_held():
    """Hold Ctrl-C back for the block: yields a list that records each SIGINT that came; if one did, the block's
    end raises KeyboardInterrupt (so the command still stops, with click's "Aborted!"). Only where Python's own
    handler is installed (the main thread of a plain run): an ignored SIGINT stays ignored, another handler
    is left alone."""
    import signal

    got: list[int] = []
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGINT) is not signal.default_int_handler
    ):
        yield got
        return
    signal.signal(signal.SIGINT, lambda signum, frame: got.append(signum))
    try:
        yield got
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        if got:
            raise KeyboardInterrupt


def _keep_old(final: Path) -> Path:
    """A hidden second name (a hard link; a copy where the filesystem has none) of the file at ``final``."""
    import secrets
    import shutil

    while True:
        backup = final.with_name(f".{final.name}.{secrets.token_hex(4)}.old")
        try:
            os.link(final, backup, follow_symlinks=False)
            return backup
        except FileExistsError:
            continue
        except (OSError, NotImplementedError):  # FAT, some network filesystems
            break
    shutil.copy2(final, backup, follow_symlinks=False)
    return backup


class _Interrupted(Exception):
    """Ctrl-C came while the outputs were being renamed into place (delivered again after the roll-back)."""


def _commit(staged: list[tuple[Path, Path]]) -> None:
    """Rename each staged file over its destination: all of them, or (on a failure or Ctrl-C) none.

    POSIX renames one file at a time, so a set of outputs cannot change in one atomic step. What is done: every
    destination that exists is first given a hidden second name (``.NAME.XXXXXXXX.old``, a hard link, so the old
    file stays in place; if that fails, nothing has been replaced yet). Then the staged files are renamed over
    their destinations with Ctrl-C held back, and if a rename fails or Ctrl-C came, the destinations already
    replaced get their old file back (or are removed, where there was none) before the error is raised. Only
    then are the second names removed.

    The residual window is the few renames themselves (microseconds to milliseconds): another process listing
    the folder then can see a mix, and a kill that cannot be caught (SIGKILL, the OOM killer, a power cut) then
    leaves one; the old files are then still there under their hidden ``.old`` names, and the new ones may also
    be left as hidden ``.NAME.*.tmp.*`` files. Nothing is fsync'ed, so after a power cut even a completed commit
    may not have reached the disk. If putting an old file back fails (the disk went away), the error names it and
    keeps its ``.old`` copy.
    """
    backups: dict[Path, Path] = {}
    replaced: list[Path] = []
    with _sigint_held() as interrupted:
        try:
            for tmp, _ in staged:
                os.chmod(tmp, 0o644)  # mkstemp makes 0600 files
            for _, final in staged:
                if os.path.lexists(final):
                    backups[final] = _keep_old(final)
            if interrupted:
                raise _Interrupted
            for tmp, final in staged:
                os.replace(tmp, final)
                replaced.append(final)
            if interrupted:
                raise _Interrupted
        except BaseException as e:
            stuck = []
            for final in reversed(replaced):
                try:
                    if final in backups:
                        os.replace(backups[final], final)
                        del backups[final]
                    else:
                        os.unlink(final)
                except OSError:
                    old = backups.pop(final, None)
                    stuck.append(f"{final} (its old version is kept as {old.name})" if old else
                                 f"{final} (the new one stays)")  # fmt: skip
            if stuck:
                interrupted.clear()  # the message below matters more than click's "Aborted!"
                first = "interrupted" if isinstance(e, _Interrupted) else one_line(e)
                raise OutputError(f"{first}; and could not restore {', '.join(stuck)}") from None
            if not isinstance(e, _Interrupted):
                raise
        finally:
            for backup in backups.values():
                with contextlib.suppress(OSError):
                    os.unlink(backup)


class _Stage:
    """``stage(path)``: a temporary file to write ``path`` to (hidden, same folder and ending); with
    ``keep_name=True`` a file of the same name in a hidden folder next to it (for writers that derive more files
    from the name, like a raw volume's sidecar: stage those too). Stage each output just as it is written
    (``write(x, stage(path))``): an error without a file name, while the last one staged is still empty, is
    reported as one writing it.
    ``stage.mkdir(folder)``: make an output folder (its parent must exist), removed again if the command fails
    while it is still empty."""

    def __init__(self):
        self.staged: list[tuple[Path, Path]] = []
        self.folders: dict[Path, Path] = {}  # destination folder -> hidden staging folder in it
        self.made: list[Path] = []

    def __call__(self, path: Path, keep_name: bool = False) -> Path:
        path = Path(path)
        if keep_name:
            if path.parent not in self.folders:
                self.folders[path.parent] = Path(tempfile.mkdtemp(dir=path.parent, prefix=".warpvh-stage-"))
            tmp = self.folders[path.parent] / path.name
        else:
            fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp" + path.suffix)
            os.close(fd)
            tmp = Path(name)
        self.staged.append((tmp, path))
        return tmp

    def mkdir(self, folder: Path) -> None:
        if not folder.is_dir():
            folder.mkdir()
            self.made.append(folder)

    def _final(self, name) -> Path | None:
        """The output a temporary file (ours, or a writer's own temporary next to it) stands for."""
        if name is None or isinstance(name, int):
            return None
        p = Path(os.fsdecode(name))
        for tmp, final in self.staged:
            if p == tmp or (p.parent == tmp.parent and p.name.startswith(f".{tmp.name}.")):
                return final
        return None

    def explain(self, e: OSError, writing: bool) -> str:
        """A one-line message for ``e`` that names outputs, not their temporary files."""
        for name in (e.filename, e.filename2):
            final = self._final(name)
            if final is not None:
                return f"{final}: cannot write ({e.strerror or one_line(e)})"
        text = one_line(e)
        for tmp, final in self.staged:  # temporaries named in a writer's own message
            text = re.sub(rf"(?:[^\s'\"()]*/)?\.?{re.escape(tmp.name)}(?:\.[a-z0-9_]{{8}}\.tmp(?:\.\w+)?)?",
                          lambda m, final=final: str(final), text)  # fmt: skip
        final = self._being_written() if writing else None
        if final is not None and not any(f.name in text for _, f in self.staged):
            return f"{final}: cannot write ({text})"
        return text

    def _being_written(self) -> Path | None:
        """The output staged last, if nothing has been written to its temporary file yet."""
        if not self.staged:
            return None
        tmp, final = self.staged[-1]
        try:
            return final if tmp.stat().st_size == 0 else None
        except OSError:  # not made yet (a file staged by name)
            return final

    def clean_up(self, failed: bool) -> None:
        import shutil

        for tmp, _ in self.staged:
            if tmp.parent not in self.folders.values():
                with contextlib.suppress(OSError):
                    tmp.unlink(missing_ok=True)
        for folder in self.folders.values():
            shutil.rmtree(folder, ignore_errors=True)
        if failed:
            for folder in reversed(self.made):
                with contextlib.suppress(OSError):  # not empty (someone else's files): kept
                    folder.rmdir()


@contextlib.contextmanager
def staged_outputs():
    """Collect outputs as temporary files next to their destinations; rename them all only on success.

    Yields a `_Stage`: ``stage(path) -> temp_path``; write to the temporary path. If the block raises, every
    temporary file is removed and no destination is touched; the renames at the end are all or nothing (see
    `_commit` for what that can and cannot promise). OSErrors become one-line errors naming the output.
    """
    stage = _Stage()
    failed, writing = True, True
    try:
        yield stage
        writing = False
        _commit(stage.staged)
        failed = False
    except OSError as e:
        raise OutputError(stage.explain(e, writing)) from None
    finally:
        stage.clean_up(failed)
