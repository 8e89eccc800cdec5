"""Person mask and 2D keypoints of a photo by MediaPipe Pose (BlazePose with its segmentation
head). mediapipe 0.10.14 ships the pose and segmentation models inside its wheel and runs
offline; newer wheels ship no models. It is the optional extra ``photo``
(``pip install 'diffav[photo]'``): it pins protobuf below 5, which the ``train`` extra's
tensorboard does not accept, so keep the two in separate environments.

MediaPipe finds one person (the most prominent). Keypoints come out in the body's 23-keypoint
layout (:data:`diffav.photo.inputs.KEYPOINT_NAMES`): COCO-17 from its 33 landmarks, its heels,
and its foot-index landmarks for the big toes (no small toes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diffav.errors import require

# MediaPipe landmark index of each of KEYPOINT_NAMES (-1: MediaPipe has none).
MEDIAPIPE_TO_KEYPOINTS = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28, 31, 32, -1, -1, 29, 30)


@dataclass
class Detection:
    """What MediaPipe found (working size).

    Attributes:
        keypoints: (23, 3) float32 x, y (pixels), visibility in [0, 1]; all zero when no person.
        mask: (H, W) bool person mask (segmentation probability > 0.5); all False when none.
        probability: (H, W) float32 segmentation probability.
    """

    keypoints: np.ndarray
    mask: np.ndarray
    probability: np.ndarray

    @property
    def found(self) -> bool:
        return bool((self.keypoints[:, 2] > 0.1).sum() >= 4)


def mediapipe_available() -> bool:
    try:
        import mediapipe  # noqa: F401
    except ImportError:
        return False
    return True


def detect_person(srgb8: np.ndarray, need: str = "a person mask and keypoints") -> Detection:
    """Run MediaPipe Pose on an (H, W, 3) uint8 sRGB photo.

    Raises:
        MissingDependencyError: mediapipe is not installed; the message names the extra.
    """
    mp = require("mediapipe", "photo", f"finding {need} in a photo (or give --mask and --keypoints)", "mediapipe==0.10.14")
    img = np.ascontiguousarray(srgb8[..., :3], np.uint8)
    h, w = img.shape[:2]
    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1, enable_segmentation=True,
                                min_detection_confidence=0.3) as pose:
        res = pose.process(img)
    kp = np.zeros((len(MEDIAPIPE_TO_KEYPOINTS), 3), np.float32)
    prob = np.zeros((h, w), np.float32)
    if res.pose_landmarks is not None:
        lm = res.pose_landmarks.landmark
        for k, j in enumerate(MEDIAPIPE_TO_KEYPOINTS):
            if j < 0:
                continue
            p = lm[j]
            inside = 0.0 <= p.x <= 1.0 and 0.0 <= p.y <= 1.0
            # Landmarks are normalised to the image; OpenCV pixel centres are at integers.
            kp[k] = (p.x * w - 0.5, p.y * h - 0.5, float(np.clip(p.visibility, 0.0, 1.0)) if inside else 0.0)
        if res.segmentation_mask is not None:
            prob = np.asarray(res.segmentation_mask, np.float32)
    return Detection(kp, prob > 0.5, prob)
