"""2D body joints per rendered view: detected by MediaPipe Pose (0.10.14 ships its model in the
wheel, so it runs offline), or read from a per-view JSON the user gives (``--keypoints``).

Joints are COCO-17 in COCO order (:data:`diffav.body.COCO17_NAMES`), in pixels of the view
(OpenCV convention), with a confidence in [0, 1]; an undetected joint has confidence 0.

Keypoint JSON (``--keypoints FILE``)::

    {"views": [{"name": "orbit_000", "keypoints": [[x, y, confidence], ... 17 rows]}, ...],
     "cameras": [ {K, R, t, width, height}, ... ]}   # optional

``cameras`` (OpenCV convention, diffav's camera JSON) are those the keypoints were found in;
without them the keypoints belong to the orbit views that ``diffav register`` renders (written to
``OUT/views/`` with their cameras, so they can be annotated by hand or by another detector).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from diffav.body.base import COCO17_NAMES
from diffav.errors import InputError, require
from diffav.io.images import linear_to_srgb8
from diffav.io.jsonfile import read_json
from diffav.render.camera import Camera

# MediaPipe's 33 pose landmarks -> COCO-17 (MediaPipe's left/right are the person's, as COCO's).
MEDIAPIPE_TO_COCO = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)
# COCO-17 with the person's left and right exchanged: detectors often swap them on back views.
COCO_FLIP = (0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15)


class MediaPipeDetector:
    """MediaPipe Pose (BlazePose, ``static_image_mode``), COCO-17 out.

    Raises:
        MissingDependencyError: mediapipe is not installed (``pip install 'diffav[register]'``).
    """

    def __init__(self, model_complexity: int = 1, min_confidence: float = 0.3):
        mp = require("mediapipe", "register", "keypoint detection for registration")
        self._pose = mp.solutions.pose.Pose(
            static_image_mode=True, model_complexity=model_complexity, min_detection_confidence=min_confidence
        )

    def __call__(self, image_srgb8: np.ndarray) -> np.ndarray:
        """(17, 3) COCO keypoints (x, y pixels; confidence) of the most prominent person in an
        (H, W, 3) uint8 sRGB image; all zeros when no person is found."""
        h, w = image_srgb8.shape[:2]
        res = self._pose.process(np.ascontiguousarray(image_srgb8[..., :3]))
        out = np.zeros((17, 3), np.float32)
        if res.pose_landmarks is None:
            return out
        lm = res.pose_landmarks.landmark
        for k, j in enumerate(MEDIAPIPE_TO_COCO):
            p = lm[j]
            # Landmarks are normalised to the image; pixel centres are at integers (OpenCV).
            out[k] = (p.x * w - 0.5, p.y * h - 0.5, float(np.clip(p.visibility, 0.0, 1.0)))
        return out

    def close(self) -> None:
        self._pose.close()


def detect_keypoints(images_linear: list[np.ndarray]) -> np.ndarray:
    """(N, 17, 3) COCO keypoints of each (H, W, 3) linear-RGB render, by MediaPipe."""
    det = MediaPipeDetector()
    try:
        return np.stack([det(linear_to_srgb8(img)) for img in images_linear])
    finally:
        det.close()


def load_keypoints(path: str | Path, view_names: list[str]):
    """Keypoints (and cameras, if given) from a keypoint JSON (see the module docstring).

    Args:
        view_names: names of the rendered orbit views, to match ``views[i].name`` against.

    Returns:
        (keypoints (N, 17, 3), cameras or None). Without cameras, N = len(view_names) and
        views missing from the file have zero confidence.
    """
    path = Path(path)
    data = read_json(path, "keypoint")
    views = data.get("views") if isinstance(data, dict) else None
    if not isinstance(views, list) or not views:
        raise InputError(f"{path}: needs a non-empty 'views' list of {{name, keypoints}}")
    kps = []
    for i, v in enumerate(views):
        try:
            k = np.asarray(v["keypoints"], np.float32)
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{path}: view {i} has no readable 'keypoints' ({len(COCO17_NAMES)} rows of x, y, confidence)") from None
        if k.shape == (17, 2):
            k = np.concatenate([k, np.ones((17, 1), np.float32)], 1)
        if k.shape != (17, 3) or not np.isfinite(k).all():
            raise InputError(f"{path}: view {i}: keypoints must be 17 rows of finite (x, y, confidence), got shape {k.shape}")
        kps.append(k)
    cams = data.get("cameras")
    if cams is not None:
        if not isinstance(cams, list) or len(cams) != len(views):
            raise InputError(f"{path}: 'cameras' must list one camera per view ({len(views)})")
        return np.stack(kps), [Camera.from_dict(c, f"{path} (camera {i})") for i, c in enumerate(cams)]
    out = np.zeros((len(view_names), 17, 3), np.float32)
    index = {n: i for i, n in enumerate(view_names)}
    for i, v in enumerate(views):
        name = v.get("name", view_names[i] if i < len(view_names) else None)
        if name not in index:
            raise InputError(f"{path}: view {i} names {name!r}, not one of the rendered views ({', '.join(view_names)})")
        out[index[name]] = kps[i]
    return out, None


def keypoints_json(keypoints: np.ndarray, cameras) -> dict:
    """The keypoint JSON of (N, 17, 3) keypoints found in ``cameras``."""
    return {
        "joints": list(COCO17_NAMES),
        "views": [{"name": c.name, "keypoints": np.round(k, 3).tolist()} for c, k in zip(cameras, keypoints)],
        "cameras": [c.to_dict() for c in cameras],
    }
