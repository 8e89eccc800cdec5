"""Process-safe writing of a cache folder: an exclusive lock per folder, and files that appear
whole or not at all. For caches that several processes may build on first use at once (Anny's,
:mod:`diffav.body.anny_body`). Standard library only: a test races two processes on it cheaply."""

from __future__ import annotations

import contextlib
import fcntl
import functools
import os
import tempfile
from pathlib import Path

from diffav.io.atomic import _umask


@contextlib.contextmanager
def folder_lock(folder: Path, name: str = ".diffav-build.lock"):
    """Hold an exclusive lock on ``folder`` (``fcntl.flock`` on ``folder/name``) while inside: a
    second process building or loading the same cache waits for the first, then finds what it
    built. The lock goes with its holder: a killed build never leaves it stuck. A folder
    that cannot take a lock file (a read-only, prebuilt cache) is used without one: nothing is
    written there then."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        lock = open(folder / name, "a")  # noqa: SIM115 (closed below)
    except OSError:
        yield
        return
    with lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def atomic_save(save):
    """``save(obj, path, ...)`` that writes into a temporary file beside ``path`` and renames it
    onto ``path`` once complete, so a reader (this process's next start, a process not taking
    :func:`folder_lock`) sees the whole entry or none, and a build killed midway leaves no
    truncated entry that would fail every later load. The temporary file ends in ``.part``, not
    in the entry's suffix, so a scan for entries does not count it; it is removed on failure."""

    @functools.wraps(save)
    def atomic(obj, path, *args, **kwargs):
        path = Path(path)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
        os.close(fd)
        try:
            save(obj, tmp, *args, **kwargs)
            os.chmod(tmp, 0o666 & ~_umask())  # a plain file's mode, not mkstemp's private 0600
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise

    return atomic
