"""MediaPipe's native chatter (TFLite's delegate notice, absl's lines) and protobuf's deprecation
warning stay off stderr; diffav's own warnings and any other line still come out
(diffav.photo.detect, diffav.core.native_output)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# Every line of MediaPipe 0.10.14's stderr on one detection, before the change, contained one of these.
NOISE = ("TensorFlow Lite", "absl::InitializeLog", "inference_feedback_manager", "GetPrototype", "W0000 ")


def _run(code: str, **env) -> subprocess.CompletedProcess:
    env = {**{k: v for k, v in os.environ.items() if k != "DIFFAV_VERBOSE"}, **env}
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=180, env=env, check=False)


_DETECT = """
import logging, os, sys, threading, time, warnings
from diffav.cli.common import setup_logging
from diffav.core import native_output
from diffav.photo.detect import detect_person
from diffav.photo.inputs import load_photo

setup_logging()
photo = load_photo("tests/data/ryota.png", 256)
found = []
t = threading.Thread(target=lambda: found.append(detect_person(photo.srgb8).found))
t.start()
while t.is_alive() and native_output._state is None:  # write while MediaPipe's capture is on
    time.sleep(0.001)
logging.getLogger("diffav.photo.inputs").warning("own log line")
warnings.warn("own python warning", UserWarning)
os.write(2, b"a native line that is not MediaPipe's\\n")
t.join()
det = detect_person(photo.srgb8)  # a second detection, on the main thread
print("found", found, det.found)
"""


def test_detection_leaves_stderr_to_diffav():
    pytest.importorskip("mediapipe")
    r = _run(_DETECT, DIFFAV_LOG="WARNING")
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip().endswith("found [True] True"), r.stdout
    noisy = [line for line in r.stderr.splitlines() if any(n in line for n in NOISE)]
    assert not noisy, noisy
    assert "diffav: own log line" in r.stderr
    assert "UserWarning: own python warning" in r.stderr
    assert "a native line that is not MediaPipe's" in r.stderr


def test_verbose_lets_mediapipe_speak():
    # The noise is real (so the test above can fail): with the capture off it is there.
    pytest.importorskip("mediapipe")
    r = _run(_DETECT, DIFFAV_VERBOSE="1")
    assert r.returncode == 0, r.stderr[-3000:]
    assert any(n in r.stderr for n in ("TensorFlow Lite", "inference_feedback_manager")), r.stderr[-3000:]


_OVERLAP = """
import os, sys, threading
from diffav.core.native_output import quiet_native_output

a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()

def a():  # enters first, leaves first: a naive save/restore would leave fd 2 in b's sink
    with quiet_native_output(lambda line: line.startswith("noise-a"), streams=(2,)):
        a_in.set(); b_in.wait()
        os.write(2, b"noise-a 1\\n"); os.write(2, b"keep 1\\n")
    a_out.set()

def b():
    a_in.wait()
    with quiet_native_output():  # drops every line while it holds the capture...
        b_in.set(); a_out.wait()
        os.write(2, b"dropped by b\\n"); os.write(2, b"diffav: but not diffav's own\\n")
        os.write(1, b"stdout dropped by b\\n")

ts = [threading.Thread(target=f) for f in (a, b)]
[t.start() for t in ts]; [t.join() for t in ts]
with quiet_native_output(lambda line: "noise" in line, streams=(2,)):
    os.write(2, b"noise 2\\n"); os.write(1, b"noise on stdout stays\\n"); os.write(2, b"keep 2\\n")
os.write(2, b"after\\n"); os.write(1, b"stdout after\\n")
"""


def test_overlapping_captures_restore_the_terminal():
    r = _run(_OVERLAP)
    assert r.returncode == 0, r.stderr
    # b held the capture while "keep 1" was written, so it went too; its own prefix survived
    assert r.stderr.splitlines() == ["diffav: but not diffav's own", "keep 2", "after"], r.stderr
    assert r.stdout.splitlines() == ["noise on stdout stays", "stdout after"], r.stdout


def test_the_protobuf_warning_is_filtered_even_under_catch_warnings():
    # pytest (and any catch_warnings block) resets the filters: detection re-adds its one filter,
    # and only that one: another UserWarning still shows.
    import warnings

    import numpy as np

    pytest.importorskip("mediapipe")
    from diffav.photo.detect import detect_person

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        detect_person(np.full((128, 128, 3), 127, np.uint8), people=False)
        warnings.warn("still shown", UserWarning)
    texts = [str(w.message) for w in seen]
    assert not [t for t in texts if "GetPrototype" in t], texts
    assert "still shown" in texts


def test_a_closed_stderr_is_left_alone():
    # A daemon with fd 2 closed: no capture, no error, stdout still written.
    r = _run("import os; os.close(2)\nfrom diffav.core.native_output import quiet_native_output\n"
             "with quiet_native_output():\n    os.write(1, b'in\\n')\nos.write(1, b'out\\n')")
    assert r.returncode == 0 and r.stdout.splitlines() == ["in", "out"], (r.stdout, r.stderr)
