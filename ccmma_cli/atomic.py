"""Outputs: the one guard every writing command passes, and atomic writes.

The guard (`guard`) refuses, before any work is done and again just before the commit: an output
that is the same file as any input (any spelling, symlink or hard link: compared by device and
inode), an existing output without --force, and with --force an existing file that is not a
previous output of the same kind (a `Kind` knows how to recognise its own files). An output
given as an existing folder means "write the default name inside it" (`in_folder`).

Writes go to a temporary file beside the target (its name carries the writer's PID), are flushed,
fsynced and renamed into place with os.replace. A temporary file whose process is gone (a
SIGKILL, a power cut) is removed by the next run that writes into the same folder. Every OSError
while writing (ENOSPC, EROFS, EISDIR, EACCES, ...) becomes one OutputError naming the output.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import shutil
import signal
import tempfile
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from ccmma_cli.errors import OutputError

TEMP_PREFIX = ".ccmma-tmp-"
# .ccmma-tmp-<pid>-<random>[.suffix]: the PID tells a later run whether the writer is still alive
_TEMP_NAME = re.compile(r"^\.ccmma-tmp-(\d+)-")


@dataclass(frozen=True)
class Kind:
    """What an output is: a name for messages and a test that recognises a previous output of
    this kind, the only thing --force may replace."""

    name: str                               # "ccmma session file"
    matches: Callable[[Path], bool]


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True          # another user's process (or not ours to judge): leave its files
    return True


def remove_stale_temps(folder: Path, is_ours: Callable[[Path], bool] | None = None) -> list[Path]:
    """Remove the temporary files (and report folders in the making) that a writer left in
    `folder` when it was killed: names `.ccmma-tmp-<pid>-...` whose process no longer exists.
    A folder is removed only when `is_ours` says it holds nothing but what ccmma writes there.
    Returns what was removed; failures are ignored (the leftover stays, nothing else happens)."""
    removed = []
    try:
        entries = list(Path(folder).iterdir())
    except OSError:
        return removed
    for entry in entries:
        m = _TEMP_NAME.match(entry.name)
        if m is None or _pid_alive(int(m.group(1))):
            continue
        try:
            if entry.is_symlink() or entry.is_file():
                entry.unlink()
            elif entry.is_dir() and is_ours is not None and is_ours(entry):
                shutil.rmtree(entry)
            else:
                continue
            removed.append(entry)
        except OSError:
            continue
    return removed


def check_folder(folder: Path, path: Path) -> None:
    """The folder an output goes into must exist and be writable (checked before any work)."""
    if not folder.is_dir():
        raise OutputError(f"the output folder {folder} does not exist", path=path,
                          fix="create it first or choose another output path")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"the output folder {folder} is not writable", path=path,
                          fix="choose a folder you can write to")


def folder_of(path: Path) -> Path:
    return path.parent if str(path.parent) else Path(".")


def in_folder(path: str | os.PathLike, default_name: str) -> Path:
    """`-o FOLDER` (an existing folder, or a path written with a trailing slash) means
    FOLDER/default_name; any other path is the output itself."""
    text = os.fspath(path)
    p = Path(text)
    if p.is_dir() or text.endswith(("/", os.sep)):
        return p / default_name
    return p


def same_file(a: Path, b: Path) -> bool:
    """True when a and b are one file (device and inode, through links and any spelling)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def refuse_inputs(path: Path, inputs: Sequence) -> None:
    """An output may never be one of the inputs, whatever --force says."""
    for inp in inputs:
        if inp is not None and same_file(path, Path(inp)):
            raise OutputError(f"the output is the input {inp}: ccmma never writes over an input, even with "
                              "--force", path=path, fix="choose another output name")


def guard(targets: Sequence[tuple[str | os.PathLike, Kind]], inputs: Sequence = (), force: bool = False) -> list[Path]:
    """Check every output before it is written (see the module docstring); returns the paths."""
    paths = []
    for target, kind in targets:
        path = Path(target)
        refuse_inputs(path, inputs)
        if path.is_dir():
            raise OutputError("the output is an existing folder", path=path,
                              fix="give a file name (or the folder alone, where the command takes one)")
        if path.exists() or path.is_symlink():
            if not force:
                raise OutputError("the output exists already", path=path,
                                  fix="pass --force to overwrite it, or choose another name")
            if not kind.matches(path):
                raise OutputError(f"the output exists and is not a {kind.name}: --force replaces only a previous "
                                  f"output of the same kind", path=path,
                                  fix="choose another output name, or move that file away yourself")
        check_folder(folder_of(path), path)
        paths.append(path)
    for i, a in enumerate(paths):
        for b in paths[i + 1:]:
            if a.resolve() == b.resolve():
                raise OutputError(f"two outputs of one command are the same file ({b})", path=a,
                                  fix="choose another output name")
    return paths


def _new_temp(final: Path) -> Path:
    """A temporary file beside `final`, named with this process's PID, with the permissions a plain
    open() would give it (mkstemp makes it 0600; an output should follow the user's umask)."""
    fd, tmp = tempfile.mkstemp(prefix=f"{TEMP_PREFIX}{os.getpid()}-", suffix=final.suffix, dir=folder_of(final))
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    return Path(tmp)


def write_failure(exc: OSError, path: Path) -> OutputError:
    """One paragraph for an OSError while writing `path`."""
    reason = exc.strerror or str(exc) or exc.__class__.__name__
    fixes = {errno.ENOSPC: "free some space on that disk or write elsewhere",
             errno.EDQUOT: "free some of your quota or write elsewhere",
             errno.EROFS: "that file system is read-only: write elsewhere",
             errno.EACCES: "choose a folder you can write to",
             errno.EPERM: "choose a folder you can write to",
             errno.EISDIR: "give a file name, not a folder"}
    return OutputError(f"cannot write it ({reason}); nothing was written", path=path,
                       fix=fixes.get(exc.errno, "check the disk and the folder, then run again"))


@contextlib.contextmanager
def sigint_deferred() -> Iterator[None]:
    """Hold Ctrl-C back for the few microseconds of a multi-file commit: a SIGINT that arrives in
    the block is delivered when it ends, so it can stop the program before or after the commit but
    never in the middle of it. The Python handler is swapped for one that only records the signal
    (a signal mask would not do: the kernel may hand the signal to one of numba's or OpenBLAS's
    worker threads, whose masks are their own, and Python then raises in the main thread anyway)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: pending.append(frame))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if pending:
        if callable(previous):                    # Python's default raises KeyboardInterrupt here
            previous(signal.SIGINT, pending[0])
        elif previous == signal.SIG_DFL:
            os.kill(os.getpid(), signal.SIGINT)   # the operating system's default: end the process


@contextlib.contextmanager
def atomic_outputs(targets: Sequence[tuple[str | os.PathLike, Kind]], force: bool = False,
                   inputs: Sequence = ()) -> Iterator[list[Path]]:
    """Several outputs that belong together: yield one temporary path per output; when the block
    succeeds, fsync them all, check the guard again, then rename them into place in the order
    given, with Ctrl-C held back. Put the file that readers treat as the record (the YAML) last:
    after a SIGKILL between two renames (POSIX cannot rename two files as one step) the record is
    still the previous one, or absent, never newer than the data beside it. On failure nothing is
    renamed and no temporary file is left; an OSError becomes an OutputError."""
    finals = guard(targets, inputs, force)
    for folder in {folder_of(p).resolve() for p in finals}:
        remove_stale_temps(folder)
    temps: list[Path] = []
    current = finals[0]
    try:
        for final in finals:
            current = final
            temps.append(_new_temp(final))
        yield temps
        for tmp, final in zip(temps, finals, strict=True):
            current = final
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
        guard(targets, inputs, force)           # nothing appeared or changed kind meanwhile
        with sigint_deferred():
            for tmp, final in zip(temps, finals, strict=True):
                current = final
                os.replace(tmp, final)
        with contextlib.suppress(OSError):
            dfd = os.open(folder_of(finals[0]), os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
    except OSError as exc:
        raise write_failure(exc, current) from exc
    finally:
        for tmp in temps:
            with contextlib.suppress(OSError):
                tmp.unlink()


@contextlib.contextmanager
def hdf5_file(tmp: Path, **kwargs) -> Iterator:
    """An h5py.File built in memory and written to `tmp` in one plain write when the block ends.
    libhdf5 crashes the whole process (a segfault as it closes the file) when the disk fills under
    it; a plain write fails with an OSError, which atomic_outputs turns into one paragraph."""
    import io

    import h5py
    buffer = io.BytesIO()
    with h5py.File(buffer, "w", **kwargs) as f:
        yield f
    with open(tmp, "wb") as fh:
        fh.write(buffer.getbuffer())


@contextlib.contextmanager
def atomic_output(target: str | os.PathLike, kind: Kind, force: bool = False, inputs: Sequence = ()) -> Iterator[Path]:
    """The one-file case of `atomic_outputs`."""
    with atomic_outputs([(target, kind)], force, inputs) as (tmp,):
        yield tmp
