"""The run folder: atomic writes and the exclusive lock.

A run holds an exclusive lock on its folder (``.lock``, an ``flock`` holding the owner's pid)
from start to end: a second run into the same folder is refused at once
(:class:`RunFolderBusy`); the lock goes with the process, however it ends.  Every file is
written to a temporary name of this process (``checkpoint.<pid>.tmp.npz``) and renamed over the
old one (``os.replace``), so a reader or a kill never sees half a file.
"""

from __future__ import annotations

import contextlib
import os
import pathlib

try:
    import fcntl
except ImportError:  # not POSIX: run folders are not locked
    fcntl = None


from ..engine import distributed


def temporary_name(path) -> pathlib.Path:
    """This process's temporary file for ``path``: ``<stem>.<pid>.tmp<suffix>`` beside it, so
    two processes never write the same temporary file."""
    path = pathlib.Path(path)
    return path.with_name(f"{path.stem}.{os.getpid()}.tmp{path.suffix}")


def write_atomic(path, content) -> None:
    """Write ``content`` (bytes, or a function of the open binary file) to ``path`` through
    :func:`temporary_name` and ``os.replace``: readers see the old file or the new one."""
    path = pathlib.Path(path)
    if not distributed.current().is_main:  # a multi-process run: process 0 writes the run folder
        return
    tmp = temporary_name(path)
    try:
        with open(tmp, "wb") as fh:
            if isinstance(content, bytes):
                fh.write(content)
            else:
                content(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


# -- the run folder ----------------------------------------------------------------------

LOCK_NAME = ".lock"


class RunFolderBusy(OSError):
    """Another process holds the run folder's lock (the message names its pid)."""


@contextlib.contextmanager
def lock_run_folder(out):
    """Hold the exclusive lock of run folder ``out`` (``out/.lock``, which then holds this
    pid) for the ``with`` block; :class:`RunFolderBusy` at once if another process holds it.

    The lock is an ``flock`` on the open file, so the kernel lets it go when the holder ends,
    however it ends (a killed run's folder can be resumed at once).  The file stays.
    """
    out = pathlib.Path(out)
    if fcntl is None:
        yield
        return
    fd = os.open(out / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            raise RunFolderBusy(
                f"run folder {out} is in use by another snakejax train (pid {holder}); "
                f"wait for it to end or choose another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        try:
            yield
        finally:
            os.ftruncate(fd, 0)
    finally:
        os.close(fd)  # releases the lock


def check_run_folder(out, flag: str | None = None) -> pathlib.Path:
    """``out`` must be a run folder: an existing folder holding ``config.json``.  Errors name
    ``flag`` and the value as typed where one is given (the CLI's ``--resume``)."""
    path = pathlib.Path(out)
    what = f"{flag} {out}" if flag else str(out)
    if not path.exists():
        raise FileNotFoundError(f"{what}: run folder does not exist")
    if not path.is_dir():
        raise NotADirectoryError(f"{what}: is not a run folder (it is a file)")
    if not (path / "config.json").is_file():
        raise FileNotFoundError(f"{what}: is not a run folder (it holds no config.json)")
    return path
