"""Atomic output files: write beside the target, flush, fsync, os.replace."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from ccmma_cli.errors import OutputError

TEMP_PREFIX = ".ccmma-tmp-"


def check_writable(path: str | os.PathLike, force: bool) -> Path:
    """Refuse before any work is done: an existing output without --force, a missing or
    unwritable folder."""
    path = Path(path)
    if path.exists() and not force:
        raise OutputError("the output exists already", path=path,
                          fix="pass --force to overwrite it, or choose another name")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise OutputError(f"the output folder {folder} does not exist", path=path,
                          fix="create it first or choose another output path")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"the output folder {folder} is not writable", path=path,
                          fix="choose a folder you can write to")
    return path


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, force: bool = False) -> Iterator[Path]:
    """Yield a temporary path in the target folder; on success it replaces `path` atomically.

    On any exception (or KeyboardInterrupt) the temporary file is removed and `path` is left as
    it was. Temporary names start with TEMP_PREFIX so that a leftover from a killed process is
    recognisable and never mistaken for an output."""
    path = check_writable(path, force)
    fd, tmp = tempfile.mkstemp(prefix=TEMP_PREFIX, suffix=path.suffix, dir=path.parent or ".")
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as fh:
            fh.flush()
            os.fsync(fh.fileno())
        if path.exists() and not force:
            raise OutputError("the output appeared while it was being written", path=path,
                              fix="pass --force to overwrite it")
        os.replace(tmp_path, path)
        with contextlib.suppress(OSError):
            dfd = os.open(path.parent or ".", os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
