"""Atomic output files: write beside the target, flush, fsync, os.replace."""

from __future__ import annotations

import contextlib
import os
import signal
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

from ccmma_cli.errors import OutputError

TEMP_PREFIX = ".ccmma-tmp-"


def check_folder(folder: Path, path: Path) -> None:
    """The folder an output goes into must exist and be writable (checked before any work)."""
    if not folder.is_dir():
        raise OutputError(f"the output folder {folder} does not exist", path=path,
                          fix="create it first or choose another output path")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"the output folder {folder} is not writable", path=path,
                          fix="choose a folder you can write to")


def check_writable(path: str | os.PathLike, force: bool) -> Path:
    """Refuse before any work is done: an existing output without --force, a missing or
    unwritable folder."""
    path = Path(path)
    if path.exists() and not force:
        raise OutputError("the output exists already", path=path,
                          fix="pass --force to overwrite it, or choose another name")
    check_folder(path.parent if str(path.parent) else Path("."), path)
    return path


def _new_temp(final: Path) -> Path:
    """A temporary file beside `final`, with the permissions a plain open() would give it
    (mkstemp makes it 0600; an output should follow the user's umask like any other file)."""
    fd, tmp = tempfile.mkstemp(prefix=TEMP_PREFIX, suffix=final.suffix, dir=final.parent or ".")
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    return Path(tmp)


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, force: bool = False) -> Iterator[Path]:
    """Yield a temporary path in the target folder; on success it replaces `path` atomically.

    On any exception (or KeyboardInterrupt) the temporary file is removed and `path` is left as
    it was. Temporary names start with TEMP_PREFIX so that a leftover from a killed process is
    recognisable and never mistaken for an output. The one-file case of `atomic_outputs`."""
    with atomic_outputs([path], force) as (tmp,):
        yield tmp


@contextlib.contextmanager
def sigint_deferred() -> Iterator[None]:
    """Hold Ctrl-C back for the few microseconds of a multi-file commit: a pending SIGINT is
    delivered when the block ends, so it can stop the program before or after the commit but never
    in the middle of it."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def atomic_outputs(paths: list, force: bool = False) -> Iterator[list[Path]]:
    """Several outputs that belong together: yield one temporary path per output; when the block
    succeeds, fsync them all, then rename them into place in the order given, with Ctrl-C held
    back. Put the file that readers treat as the record (the YAML) last: after a SIGKILL between
    two renames (POSIX cannot rename two files as one step) the record is still the previous one,
    or absent, never newer than the data beside it. On failure nothing is renamed."""
    finals = [check_writable(p, force) for p in paths]
    temps = []
    try:
        for final in finals:
            temps.append(_new_temp(final))
        yield temps
        for tmp in temps:
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
        for final in finals:
            if final.exists() and not force:
                raise OutputError("the output appeared while it was being written", path=final,
                                  fix="pass --force to overwrite it")
        with sigint_deferred():
            for tmp, final in zip(temps, finals, strict=True):
                os.replace(tmp, final)
        with contextlib.suppress(OSError):
            dfd = os.open(finals[0].parent or ".", os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
    finally:
        for tmp in temps:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
