"""MediaPipe's 3D world landmarks (33 x 3, metres, hip-centred) in the Detection record, in the
photo job's evidence and in its fit.json (diffav.photo.detect, diffav.photo.pipeline)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PHOTO = ROOT / "tests" / "data" / "ryota.png"

pytest.importorskip("mediapipe")


@pytest.fixture(scope="module")
def ryota():
    from diffav.photo.detect import detect_person
    from diffav.photo.inputs import load_photo

    photo = load_photo(str(PHOTO), 384)
    return photo, detect_person(photo.srgb8)


def _idx(name: str) -> int:
    from diffav.photo.detect import MEDIAPIPE_LANDMARK_NAMES

    return MEDIAPIPE_LANDMARK_NAMES.index(name)


def test_landmark_names_are_mediapipes_order():
    from diffav.photo.detect import (
        MEDIAPIPE_LANDMARK_NAMES,
        MEDIAPIPE_TO_KEYPOINTS,
        _pose_solution,
    )
    from diffav.photo.inputs import KEYPOINT_NAMES

    pose = _pose_solution("the test")
    assert MEDIAPIPE_LANDMARK_NAMES == tuple(lm.name.lower() for lm in sorted(pose.PoseLandmark, key=int))
    # the 2D keypoints' map agrees with the names where both name a joint
    for name, j in zip(KEYPOINT_NAMES, MEDIAPIPE_TO_KEYPOINTS):
        if j >= 0 and name in MEDIAPIPE_LANDMARK_NAMES:
            assert MEDIAPIPE_LANDMARK_NAMES[j] == name


def test_detection_carries_world_landmarks_of_a_standing_person(ryota):
    _, det = ryota
    w, vis = det.world_landmarks, det.world_visibility
    assert w is not None and w.shape == (33, 3) and w.dtype == np.float32 and np.isfinite(w).all()
    assert vis is not None and vis.shape == (33,) and vis.dtype == np.float32
    assert ((vis >= 0) & (vis <= 1)).all() and vis[[_idx("left_hip"), _idx("right_hip")]].min() > 0.5
    hips = (w[_idx("left_hip")] + w[_idx("right_hip")]) / 2
    assert np.abs(hips).max() < 0.05  # hip-centred (MediaPipe puts the origin there; a few cm of slack)
    # Bounds of a standing adult (1.5-2 m: nose-to-ankle 1.1-1.9 m), in metres and y down; they
    # fail for pixels, for normalised image coordinates (about 0.5 tall) or for a flipped axis.
    ankles = (w[_idx("left_ankle")] + w[_idx("right_ankle")]) / 2
    span = ankles[1] - w[_idx("nose")][1]
    assert 1.1 < span < 1.9, span
    shoulders = w[_idx("left_shoulder")] - w[_idx("right_shoulder")]
    # facing the camera, the person's left is the image's right (+x)
    assert 0.2 < shoulders[0] < 0.55, shoulders


def test_no_person_no_world_landmarks():
    from diffav.photo.detect import detect_person

    det = detect_person(np.full((256, 256, 3), 127, np.uint8))
    assert not det.found and det.world_landmarks is None and det.world_visibility is None


def test_evidence_and_fit_json_hold_the_world_landmarks(ryota, tmp_path):
    from diffav.io.atomic import json_safe, write_json
    from diffav.photo.detect import MEDIAPIPE_LANDMARK_NAMES
    from diffav.photo.pipeline import PhotoAvatarConfig, fit_record, gather_evidence
    from diffav.render.camera import Camera, intrinsics

    photo, det = ryota
    ev = gather_evidence(photo, PhotoAvatarConfig(photo=str(PHOTO)))
    np.testing.assert_array_equal(ev.world_landmarks, det.world_landmarks)
    np.testing.assert_array_equal(ev.world_visibility, det.world_visibility)

    # fit_record only reads these fields of the body and the fit
    cam = Camera(intrinsics(photo.width, photo.height, 40.0), np.eye(3), [0, 0, 3.0], photo.width, photo.height)
    fit = SimpleNamespace(camera=cam, joints=np.zeros((23, 3)) + [0, 0, 0.5], pose=np.zeros((1, 3)), shape=np.zeros(6), metrics={})
    body = SimpleNamespace(bone_names=["root"])
    focal = {"source": "test"}
    path = write_json(tmp_path / "fit.json", json_safe(fit_record(body, photo, fit, ev, focal)))
    rec = json.loads(Path(path).read_text())["world_landmarks"]
    assert rec["names"] == list(MEDIAPIPE_LANDMARK_NAMES) and "metres" in rec["frame"]
    np.testing.assert_allclose(rec["xyz"], det.world_landmarks, atol=5e-5 + 1e-6)  # rounded to 0.1 mm
    np.testing.assert_allclose(rec["visibility"], det.world_visibility, atol=5e-4 + 1e-6)

    # keypoints from the user: MediaPipe's landmarks may be another person's, so none are kept
    kp_file = tmp_path / "kp.json"
    kp = det.keypoints[:17].copy()
    kp[:, :2] /= photo.scale
    kp_file.write_text(json.dumps({"keypoints": kp.tolist()}))
    user = gather_evidence(photo, PhotoAvatarConfig(photo=str(PHOTO), keypoints=str(kp_file)))
    assert user.world_landmarks is None and user.world_visibility is None
    assert json.loads(json.dumps(json_safe(fit_record(body, photo, fit, user, focal))))["world_landmarks"] is None
