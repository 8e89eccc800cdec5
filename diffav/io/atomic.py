"""Write to a temporary file beside the target, then rename: readers never see half a file."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

from diffav.errors import InputError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def check_writable_dir(path: str | Path) -> Path:
    """Check, without creating anything, that ``path`` is a folder files can be written in (or
    could be created as one). Lets a job reject a bad ``--out`` before any expensive work.

    Raises:
        InputError: ``path`` or one of its parents is a file, or the nearest existing folder
            cannot be written.
    """
    path = Path(path)
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        where = "is a file" if probe == path else f"is under {probe}, which is a file"
        raise InputError(f"{path}: output folder cannot be written ({where})")
    try:
        with tempfile.NamedTemporaryFile(dir=probe, prefix=".probe-", delete=True):
            pass
    except OSError as exc:
        raise InputError(f"{path}: output folder cannot be written ({exc.strerror or exc})") from None
    return path


def ensure_writable_dir(path: str | Path) -> Path:
    """Create ``path`` if needed and check that files can be written in it."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".probe-", delete=True):
            pass
    except OSError as exc:
        raise InputError(f"{path}: output folder cannot be written ({exc.strerror or exc})") from None
    return path


@contextlib.contextmanager
def atomic_path(target: str | Path):
    """Yield a temporary path in the target's folder; on success rename it onto ``target``.

    The temporary name keeps the target's suffix, so writers that pick a format from the
    extension (OpenEXR, PIL, imageio) still work. The file gets the usual permissions
    (0666 less the umask), not mkstemp's private 0600.
    """
    target = Path(target)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.stem}.", suffix=f".tmp{target.suffix}")
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def remove_temporaries(folder: str | Path, stem: str = "") -> int:
    """Delete the temporaries a process killed mid-write leaves in ``folder``: the files of
    :func:`atomic_path` (``.<stem>.<random>.tmp<suffix>``) and the folders of
    :func:`diffav.io.mesh.write_obj` (``.<stem>.obj.<random>/``), those of targets named
    ``stem...`` or all of them. Call it only where no other process is writing into ``folder``.
    Returns how many went."""
    import re
    import shutil

    # Exactly atomic_path's names: "." + target stem + "." + mkstemp's 8 random characters +
    # ".tmp" + the target's suffix; and write_obj's: "." + stem + ".obj." + mkdtemp's 8 random
    # characters. A user's own dotfile or dotfolder in the folder is never matched.
    own = re.compile(r"\.(.+)\.[a-z0-9_]{8}\.tmp(\.[^.]+)?")
    own_dir = re.compile(r"\.(.+)\.obj\.[a-z0-9_]{8}")
    n = 0
    folder = Path(folder)
    if folder.is_dir():
        for p in folder.glob(f".{stem}*"):
            if p.is_file() and own.fullmatch(p.name):
                p.unlink(missing_ok=True)
                n += 1
            elif p.is_dir() and not p.is_symlink() and own_dir.fullmatch(p.name):
                shutil.rmtree(p, ignore_errors=True)
                n += 1
    return n


def write_bytes(target: str | Path, data: bytes) -> Path:
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)
    return Path(target)


def json_safe(x):
    """``x`` with numpy scalars and arrays as Python numbers and lists, paths as strings, and
    inf / nan (PSNR of identical images, metrics over an empty mask) as null."""
    import math

    import numpy as np

    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, Path):
        return str(x)
    return x


def write_json(target: str | Path, obj) -> Path:
    return write_bytes(target, (json.dumps(obj, indent=2) + "\n").encode())
