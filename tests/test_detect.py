"""MediaPipe front end: the light import of the pose solution, and the segmentation head only
when a mask is wanted (diffav.photo.detect)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def test_pose_imports_without_mediapipe_init_and_mediapipe_still_works():
    """Detection imports the pose solution alone (no matplotlib, no tasks API); a plain
    ``import mediapipe`` afterwards still gets the whole package."""
    code = """
import sys
from diffav.photo.detect import mediapipe_available
assert mediapipe_available()
assert "mediapipe.python.solutions.pose" in sys.modules
light = sorted(m for m in ("matplotlib", "mediapipe.tasks", "mediapipe.python.solutions.drawing_utils") if m in sys.modules)
assert not light, light
import mediapipe as mp
assert mp.__version__ == "0.10.14", mp.__version__
assert mp.solutions.pose.Pose and mp.solutions.hands.Hands and mp.solutions.drawing_utils.draw_landmarks
assert mp.tasks.vision and mp.ImageFormat.SRGB is not None
assert mp.solutions is sys.modules["mediapipe.python.solutions"] and mp.CalculatorGraph
print("ok")
"""
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stderr[-2000:]


def test_keypoints_do_not_depend_on_the_segmentation_head():
    from diffav.photo.detect import detect_person
    from diffav.photo.inputs import load_photo

    photo = load_photo(str(ROOT / "tests" / "data" / "ryota.png"), 384)
    with_mask = detect_person(photo.srgb8)
    without = detect_person(photo.srgb8, "keypoints", mask=False)
    assert with_mask.found and with_mask.mask.sum() > 1000
    assert not without.mask.any() and not without.probability.any()
    np.testing.assert_array_equal(without.keypoints, with_mask.keypoints)


def test_evidence_lets_the_load_run_beside_mediapipe(tmp_path):
    """gather_evidence calls ``during`` once, on the calling thread, while MediaPipe detects (and
    once without MediaPipe); a bad user file fails before it; the evidence is the same."""
    import threading

    import pytest

    from diffav.errors import InputError
    from diffav.photo.inputs import load_photo
    from diffav.photo.pipeline import PhotoAvatarConfig, gather_evidence

    path = ROOT / "tests" / "data" / "ryota.png"
    photo = load_photo(str(path), 384)
    cfg = PhotoAvatarConfig(photo=str(path))
    calls = []

    def during():
        calls.append(threading.current_thread() is threading.main_thread())
        calls.append(any(t.name.startswith("diffav-mediapipe") for t in threading.enumerate()))

    ev = gather_evidence(photo, cfg, during)
    assert calls == [True, True]
    plain = gather_evidence(photo, cfg)
    np.testing.assert_array_equal(ev.keypoints, plain.keypoints)
    np.testing.assert_array_equal(ev.mask, plain.mask)
    assert ev.sources == plain.sources == {"keypoints": "mediapipe", "mask": "mediapipe"}

    calls.clear()
    with pytest.raises(InputError, match="not_there"):
        gather_evidence(photo, PhotoAvatarConfig(photo=str(path), labels=str(tmp_path / "not_there.png")), during)
    assert calls == []
