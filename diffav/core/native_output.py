"""Keep native libraries' chatter (MediaPipe's TFLite and absl lines, warp's banner) out of the
terminal without losing diffav's own output.

Native code writes to file descriptors 1 and 2 directly, past ``sys.stdout``/``sys.stderr``, so
the only way to hold it back is to point those descriptors elsewhere for a while. Doing that
from two threads at once (the avatar job loads Anny on one thread while MediaPipe detects on
another) corrupts them when each saves and restores on its own: the second saves the first's
sink and, restoring last, leaves the process writing into it for good. So there is one capture
for the whole process, reference-counted: the first :func:`quiet_native_output` to enter points
fds 1 and 2 at temporary files, the last to leave restores them and writes back every captured
line that no holder of the capture asked to drop. A kept line comes out late, never lost.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator

_lock = threading.Lock()
_state: dict | None = None  # the capture in force: saved fds, capture files, depth, drop rules


def _flush() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, ValueError, OSError):  # closed or replaced streams
            pass


# diffav's own lines (its log format, its one-line errors) are kept whatever the drop rules.
OWN_PREFIX = "diffav: "


def _replay(fd: int, data: bytes, rules: list) -> None:
    kept = []
    for line in data.splitlines(keepends=True):
        text = line.decode("utf-8", "replace")
        if text.startswith(OWN_PREFIX) or not any(fd in streams and (drop is None or drop(text)) for streams, drop in rules):
            kept.append(line)
    out = b"".join(kept)
    try:
        while out:
            out = out[os.write(fd, out):]
    except OSError:  # the terminal or pipe went away meanwhile: nothing left to tell
        pass


@contextlib.contextmanager
def quiet_native_output(drop: Callable[[str], bool] | None = None, streams: tuple[int, ...] = (1, 2)) -> Iterator[None]:
    """Capture what anything in the process writes to fds 1 and 2 while inside; on the last
    exit, write it back minus the lines dropped.

    Args:
        drop: which captured lines (text, with their newline) to drop; None drops every line.
            A line is dropped when any holder of the capture (nested or on another thread)
            drops it: output cannot be told apart by who wrote it. Lines that start with
            :data:`OWN_PREFIX` (diffav's log lines) are always kept.
        streams: the fds (1 stdout, 2 stderr) this holder's ``drop`` applies to.

    ``DIFFAV_VERBOSE=1`` turns the capture off (everything passes through, as it is written).
    """
    global _state
    if os.environ.get("DIFFAV_VERBOSE"):
        yield
        return
    with _lock:
        if _state is None:
            _flush()
            try:
                # Both open first: with one closed, dup() would hand out its number for the
                # other's copy, and the redirect would then overwrite that copy.
                os.fstat(1), os.fstat(2)
                saved = {fd: os.dup(fd) for fd in (1, 2)}
            except OSError:  # fd 1 or 2 closed (a daemon): nothing to keep quiet
                saved = None
            if saved is not None:
                files = {fd: tempfile.TemporaryFile(prefix="diffav-native-") for fd in (1, 2)}  # noqa: SIM115 (closed on the last exit)
                for fd, f in files.items():
                    os.dup2(f.fileno(), fd)
                _state = {"saved": saved, "files": files, "depth": 0, "rules": []}
        capturing = _state is not None
        if capturing:
            _state["depth"] += 1
            _state["rules"].append((tuple(streams), drop))
    if not capturing:
        yield
        return
    try:
        yield
    finally:
        with _lock:
            _state["depth"] -= 1
            if _state["depth"] == 0:
                state, _state = _state, None
                _flush()
                for fd, f in state["files"].items():
                    os.dup2(state["saved"][fd], fd)
                    os.close(state["saved"][fd])
                for fd, f in state["files"].items():
                    f.seek(0)
                    _replay(fd, f.read(), state["rules"])
                    f.close()
