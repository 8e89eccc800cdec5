"""``diffav avatar`` refuses a bad ``--out`` or photo at once: one line naming the file, exit 2,
before torch, Mitsuba and the body load (a cold start's ~30 s) and before the stage bar is drawn,
with nothing written."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PHOTO = ROOT / "tests" / "data" / "ryota.png"
HEAVY = ("torch", "mitsuba", "drjit", "anny", "warp", "mediapipe")

# Runs the command in a fresh interpreter and prints, as JSON, its exit code, how long main()
# took and which heavy packages it imported.
_PROBE = """
import json, sys, time
from diffav.cli.avatar_cmd import main
t0 = time.perf_counter()
rc = main(sys.argv[1:])
dt = time.perf_counter() - t0
print(json.dumps({"rc": rc, "s": dt, "heavy": [m for m in HEAVY if m in sys.modules]}))
""".replace("HEAVY", repr(HEAVY))


def _refuse(*args: str) -> tuple[dict, list[str]]:
    env = {**os.environ, "DIFFAV_LOG": "WARNING"}
    out = subprocess.run([sys.executable, "-c", _PROBE, *args], check=False, capture_output=True, text=True, timeout=120, env=env, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    return result, [line for line in out.stderr.splitlines() if line.strip()]


def _assert_refused(result: dict, lines: list[str], name: str) -> None:
    assert result["rc"] == 2, (result, lines)
    assert len(lines) == 1, lines  # one line: no traceback, no stage bar before it
    assert lines[0].startswith("diffav: error: ") and name in lines[0], lines
    assert "stage" not in lines[0] and "\r" not in lines[0], lines
    assert result["heavy"] == [], f"imported {result['heavy']} before refusing"
    # The target is 3 s wall; in-process it is about 0.1 s here, so this bound leaves a loaded
    # CI machine a margin of more than 10x and still catches a load of torch (1-30 s).
    assert result["s"] < 3.0, result


def test_out_that_is_a_file_is_refused_before_torch(tmp_path):
    out = tmp_path / "taken"
    out.write_text("not a folder")
    result, lines = _refuse(str(PHOTO), "--out", str(out))
    _assert_refused(result, lines, str(out))
    assert out.read_text() == "not a folder"


def test_out_under_a_file_is_refused_before_torch(tmp_path):
    (tmp_path / "taken").write_text("x")
    out = tmp_path / "taken" / "avatar"
    result, lines = _refuse(str(PHOTO), "--out", str(out))
    _assert_refused(result, lines, str(out))


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_out_in_an_unwritable_folder_is_refused_before_torch(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        result, lines = _refuse(str(PHOTO), "--out", str(locked / "avatar"))
    finally:
        locked.chmod(0o700)
    _assert_refused(result, lines, str(locked / "avatar"))
    assert not (locked / "avatar").exists()


def test_missing_photo_is_refused_before_the_bar_and_torch(tmp_path):
    out = tmp_path / "out"
    result, lines = _refuse(str(tmp_path / "nope.jpg"), "--out", str(out))
    _assert_refused(result, lines, "nope.jpg")
    assert "not found" in lines[0]
    assert not out.exists()


def test_photo_that_is_not_an_image_is_refused_before_the_bar_and_torch(tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"this is not a PNG")
    out = tmp_path / "out"
    result, lines = _refuse(str(bad), "--out", str(out))
    _assert_refused(result, lines, str(bad))
    assert not out.exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads a file without read permission")
def test_unreadable_photo_is_refused_before_the_bar_and_torch(tmp_path):
    from PIL import Image

    photo = tmp_path / "locked.png"
    Image.fromarray(np.zeros((80, 80, 3), np.uint8)).save(photo)
    photo.chmod(0)
    try:
        result, lines = _refuse(str(photo), "--out", str(tmp_path / "out"))
    finally:
        photo.chmod(0o600)
    _assert_refused(result, lines, str(photo))
    assert "cannot be read" in lines[0]


def test_check_readable_names_the_file(tmp_path, monkeypatch):
    # The permission case as root too: open() refusing is what check_readable reports.
    import builtins

    from diffav.errors import InputError
    from diffav.photo.inputs import check_readable

    path = tmp_path / "p.png"
    path.write_bytes(b"x")
    check_readable(path, "photo")
    real_open = builtins.open

    def deny(file, *a, **k):
        if str(file) == str(path):
            raise PermissionError(13, "Permission denied", str(file))
        return real_open(file, *a, **k)

    monkeypatch.setattr(builtins, "open", deny)
    with pytest.raises(InputError, match=r"p\.png: photo cannot be read \(Permission denied\)"):
        check_readable(path, "photo")


def test_batch_with_a_bad_out_or_a_missing_photo_is_refused_before_torch(tmp_path):
    taken = tmp_path / "taken"
    taken.write_text("x")
    result, lines = _refuse(str(PHOTO), str(PHOTO.with_name("other.png")), "--out", str(taken))
    _assert_refused(result, lines, str(taken))
    out = tmp_path / "out"
    result, lines = _refuse(str(PHOTO), str(tmp_path / "gone.png"), "--out", str(out))
    _assert_refused(result, lines, "gone.png")
    assert not out.exists()


def test_bad_out_or_photo_refused_before_an_options_check_imports_torch(tmp_path):
    # --completion's baselines import torch to check the name: the files come first.
    taken = tmp_path / "taken"
    taken.write_text("x")
    result, lines = _refuse(str(PHOTO), "--completion", "mirror", "--out", str(taken))
    _assert_refused(result, lines, str(taken))
    result, lines = _refuse(str(tmp_path / "gone.jpg"), "--completion", "mirror", "--out", str(tmp_path / "o"))
    _assert_refused(result, lines, "gone.jpg")
