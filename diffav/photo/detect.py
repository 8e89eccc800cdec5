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

import importlib
import re
import sys
import warnings
from dataclasses import dataclass

import numpy as np

from diffav.core.native_output import quiet_native_output
from diffav.errors import require

# MediaPipe landmark index of each of KEYPOINT_NAMES (-1: MediaPipe has none).
MEDIAPIPE_TO_KEYPOINTS = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28, 31, 32, -1, -1, 29, 30)

# MediaPipe Pose's 33 landmarks in its order (``mp.solutions.pose.PoseLandmark``, lower case):
# the rows of :attr:`Detection.world_landmarks`. Written out so that reading a fit.json needs no
# mediapipe; tests/test_detect_world.py checks it against the installed package.
MEDIAPIPE_LANDMARK_NAMES: tuple[str, ...] = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye", "right_eye_outer",
    "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder", "right_shoulder", "left_elbow",
    "right_elbow", "left_wrist", "right_wrist", "left_pinky", "right_pinky", "left_index", "right_index",
    "left_thumb", "right_thumb", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_heel", "right_heel", "left_foot_index", "right_foot_index",
)

# How MediaPipe's world landmarks are laid out (its documentation, and checked on
# tests/data/ryota.png: the nose 0.65 m above the hips, the left shoulder at +x for a person
# facing the camera).
WORLD_FRAME = ("MediaPipe Pose world landmarks: metres, origin midway between the hips; x to the image's right, "
               "y down, z away from the camera (smaller z: nearer); scale and depth are the model's estimate")


# What MediaPipe 0.10.14 writes to stderr from native code on every detection: TFLite's delegate
# notice, absl's "before InitializeLog" notice, and absl info/warning lines (``W0000 00:00:...
# inference_feedback_manager.cc:114] Feedback manager requires ...``). Its errors (E, F) stay.
_MEDIAPIPE_NOISE = re.compile(
    r"INFO: (Created|Initialized) TensorFlow Lite"
    r"|WARNING: All log messages before absl::InitializeLog\(\) is called are written to STDERR"
    r"|[IW]\d{4} [\d:.]+ +\d+ [\w./-]+:\d+\] "
)


def _mediapipe_noise(line: str) -> bool:
    return _MEDIAPIPE_NOISE.match(line) is not None


def _ignore_protobuf_deprecation() -> None:
    """protobuf 4 warns on every detection that MediaPipe calls its deprecated
    ``SymbolDatabase.GetPrototype()``: that one warning, and only it, is ignored (re-added on
    each call: ``warnings.catch_warnings`` blocks, pytest's among them, reset the filters)."""
    warnings.filterwarnings("ignore", message=r"SymbolDatabase\.GetPrototype\(\) is deprecated", category=UserWarning,
                            module=r"google\.protobuf\.symbol_database")


@dataclass
class Detection:
    """What MediaPipe found (working size).

    Attributes:
        keypoints: (23, 3) float32 x, y (pixels), visibility in [0, 1]; all zero when no person.
        mask: (H, W) bool person mask (segmentation probability > 0.5); all False when none.
        probability: (H, W) float32 segmentation probability.
        world_landmarks: (33, 3) float32 MediaPipe's 3D landmarks (:data:`MEDIAPIPE_LANDMARK_NAMES`
            order; metres, hip-centred, axes in :data:`WORLD_FRAME`), or None when no person.
        world_visibility: (33,) float32 their visibility in [0, 1], or None with them.
    """

    keypoints: np.ndarray
    mask: np.ndarray
    probability: np.ndarray
    world_landmarks: np.ndarray | None = None
    world_visibility: np.ndarray | None = None

    @property
    def found(self) -> bool:
        return bool((self.keypoints[:, 2] > 0.1).sum() >= 4)


def mediapipe_available() -> bool:
    try:
        _pose_solution("MediaPipe Pose")
    except ImportError:
        return False
    return True


class _LazyPackage:
    """The ``__getattr__`` of a package imported without running its ``__init__``: a submodule
    imports on first use; any other name runs the real ``__init__`` first (once: ``complete``),
    so the package then holds what a plain ``import`` gives it."""

    def __init__(self, module, before=None):
        self.module, self.before, self.done = module, before, False

    def complete(self) -> None:
        if not self.done:
            self.done = True
            if self.before is not None:
                self.before.complete()  # the order of a plain import: mediapipe's __init__ imports the solutions
            self.module.__spec__.loader.exec_module(self.module)

    def __call__(self, name: str):
        m = self.module
        if not name.startswith("__") and importlib.util.find_spec(f"{m.__name__}.{name}") is not None:
            return importlib.import_module(f"{m.__name__}.{name}")
        if self.done:
            raise AttributeError(f"module {m.__name__!r} has no attribute {name!r}")
        self.complete()
        return getattr(m, name)


def _bare_package(name: str, before: _LazyPackage | None = None) -> _LazyPackage:
    """Put package ``name`` into sys.modules (``__path__``, ``__spec__``) without running its
    ``__init__``; see :class:`_LazyPackage`."""
    spec = importlib.util.find_spec(name)
    if spec is None:
        raise ImportError(f"No module named {name!r}")
    module = importlib.util.module_from_spec(spec)
    module.__getattr__ = lazy = _LazyPackage(module, before)
    sys.modules[name] = module
    parent, _, child = name.rpartition(".")
    if parent:
        setattr(sys.modules[parent], child, module)
    return lazy


def _pose_solution(feature: str):
    """``mediapipe.python.solutions.pose``.

    ``import mediapipe`` runs the package's ``__init__``, which imports every solution, the tasks
    API and, through the drawing utilities, matplotlib's pyplot: about 2 s of a 2.5 s import on
    a loaded 2-core machine, and none of it is needed for Pose. So when mediapipe is not imported
    yet, its top package and its solutions package go into sys.modules without their
    ``__init__`` and only the pose solution is imported (0.5 s). The two ``__init__`` still run,
    in their usual order, the first time anything asks those packages for a name that is not a
    submodule: a later ``import mediapipe as mp; mp.solutions.hands`` works as usual.

    Raises:
        MissingDependencyError: mediapipe does not import; the message names the extra.
    """
    pip = ("photo", feature, "mediapipe==0.10.14")
    if "mediapipe" not in sys.modules:
        try:
            top = _bare_package("mediapipe")
            importlib.import_module("mediapipe.python")
            _bare_package("mediapipe.python.solutions")
            top.before = sys.modules["mediapipe.python.solutions"].__getattr__
        except ImportError:
            for name in ("mediapipe.python.solutions", "mediapipe.python", "mediapipe"):
                sys.modules.pop(name, None)
            require("mediapipe", *pip)  # raises, naming the extra
            raise
    return require("mediapipe.python.solutions.pose", *pip)


def detect_person(srgb8: np.ndarray, need: str = "a person mask and keypoints", mask: bool = True) -> Detection:
    """Run MediaPipe Pose on an (H, W, 3) uint8 sRGB photo.

    Args:
        mask: run the segmentation head too; without it the detection's mask is all False and
            its probability zero (the keypoints are the same bits either way, checked on
            tests/data/ryota.png; the head is about a fifth of the detection's time).

    Raises:
        MissingDependencyError: mediapipe is not installed; the message names the extra.
    """
    mp_pose = _pose_solution(f"finding {need} in a photo (or give --mask and --keypoints)")
    img = np.ascontiguousarray(srgb8[..., :3], np.uint8)
    h, w = img.shape[:2]
    _ignore_protobuf_deprecation()
    # MediaPipe's graph threads write their notices to fd 2 from its start to its close.
    with quiet_native_output(_mediapipe_noise, streams=(2,)), \
            mp_pose.Pose(static_image_mode=True, model_complexity=1, enable_segmentation=mask, min_detection_confidence=0.3) as pose:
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
    world = world_vis = None
    if res.pose_world_landmarks is not None:
        wl = res.pose_world_landmarks.landmark
        world = np.array([(p.x, p.y, p.z) for p in wl], np.float32).reshape(-1, 3)
        world_vis = np.clip(np.array([p.visibility for p in wl], np.float32), 0.0, 1.0)
    return Detection(kp, prob > 0.5, prob, world, world_vis)
