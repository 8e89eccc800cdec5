"""Person mask and 2D keypoints of a photo by MediaPipe Pose (BlazePose with its segmentation
head). mediapipe 0.10.14 ships the pose and segmentation models inside its wheel and runs
offline; newer wheels ship no models. It is the optional extra ``photo``
(``pip install 'diffav[photo]'``): it pins protobuf below 5, which the ``train`` extra's
tensorboard does not accept, so keep the two in separate environments.

MediaPipe Pose finds one person (the most prominent) and segments the region around them; its
selfie segmentation, run over the whole photo, finds every person, so the detection lists them
left to right, says which one Pose took, and detects another one on request in a crop around
it (:func:`detect_person`). Keypoints come out in the body's 23-keypoint layout
(:data:`diffav.photo.inputs.KEYPOINT_NAMES`): COCO-17 from its 33 landmarks, its heels, and its
foot-index landmarks for the big toes (no small toes); its 3D world landmarks come with them.
"""

from __future__ import annotations

import importlib
import re
import sys
import warnings
from dataclasses import dataclass, field

import numpy as np

from diffav.core.native_output import quiet_native_output
from diffav.errors import InputError, require
from diffav.photo.inputs import keypoint_box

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


# A component of the whole-photo person mask counts as a person from this fraction of the
# largest one's area (as diffav.photo.inputs.OTHER_PERSON_FRACTION) and this fraction of the
# photo's (about 30 x 60 pixels of a 1024 x 768 photo).
PERSON_FRACTION = 0.15
MIN_PERSON_AREA = 0.002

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
    # Any category: protobuf 4.25 raises it as a UserWarning, other releases as a DeprecationWarning.
    warnings.filterwarnings("ignore", message=r"SymbolDatabase\.GetPrototype\(\) is deprecated", category=Warning,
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
        people: (N, 4) float32 boxes x0, y0, x1, y1 (pixels, inclusive) of every person found
            in the photo, left to right (empty when not searched). person: the index in
            ``people`` of the person these keypoints and this mask are of (-1: none).
    """

    keypoints: np.ndarray
    mask: np.ndarray
    probability: np.ndarray
    world_landmarks: np.ndarray | None = None
    world_visibility: np.ndarray | None = None
    people: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    person: int = -1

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


def _pose_once(mp_pose, img: np.ndarray, mask: bool):
    """One MediaPipe Pose run on (H, W, 3) uint8: (23, 3) keypoints, (H, W) probability, (33, 3)
    world landmarks or None, (33,) their visibility or None."""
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
    return kp, prob, world, world_vis


def segment_people(srgb8: np.ndarray) -> np.ndarray:
    """(H, W) float32 probability of "a person" over the whole photo, every person in it:
    MediaPipe's selfie segmentation (general model, shipped in the same wheel). Pose segments
    only the region around the one person it tracks, so it cannot tell how many there are."""
    _pose_solution("finding the people in a photo")
    seg = require("mediapipe.python.solutions.selfie_segmentation", "photo", "finding the people in a photo", "mediapipe==0.10.14")
    img = np.ascontiguousarray(srgb8[..., :3], np.uint8)
    _ignore_protobuf_deprecation()
    with quiet_native_output(_mediapipe_noise, streams=(2,)), seg.SelfieSegmentation(model_selection=0) as model:
        res = model.process(img)
    if res.segmentation_mask is None:
        return np.zeros(img.shape[:2], np.float32)
    return np.asarray(res.segmentation_mask, np.float32)


def people_in(probability: np.ndarray, min_fraction: float = PERSON_FRACTION, min_area: float = MIN_PERSON_AREA):
    """The people of a whole-photo person probability: (N, 4) float32 boxes x0, y0, x1, y1
    (pixels, inclusive), left to right by their centres, and the (H, W) int32 map of which
    person each pixel belongs to (-1: none). A person is a connected component of
    ``probability > 0.5`` of at least ``min_fraction`` of the largest one's area and
    ``min_area`` of the photo's (smaller ones: a hand, a bag, noise)."""
    import cv2

    n, comp, stats, _ = cv2.connectedComponentsWithStats((probability > 0.5).astype(np.uint8), connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    owner = np.full(probability.shape, -1, np.int32)
    if n <= 1:
        return np.zeros((0, 4), np.float32), owner
    keep = [i + 1 for i in range(n - 1) if areas[i] >= min_fraction * areas.max() and areas[i] >= min_area * probability.size]
    boxes = np.array([[stats[i, 0], stats[i, 1], stats[i, 0] + stats[i, 2] - 1, stats[i, 1] + stats[i, 3] - 1] for i in keep],
                     np.float32).reshape(-1, 4)
    order = np.argsort((boxes[:, 0] + boxes[:, 2]) / 2, kind="stable")
    for rank, k in enumerate(order):
        owner[comp == keep[k]] = rank
    return boxes[order], owner


def box_iou(a, b) -> float:
    """IoU of two x0, y0, x1, y1 boxes (pixels, inclusive)."""
    iw = min(a[2], b[2]) - max(a[0], b[0]) + 1
    ih = min(a[3], b[3]) - max(a[1], b[1]) + 1
    if iw <= 0 or ih <= 0:
        return 0.0
    inter = iw * ih
    return float(inter / ((a[2] - a[0] + 1) * (a[3] - a[1] + 1) + (b[2] - b[0] + 1) * (b[3] - b[1] + 1) - inter))


def _whose(owner: np.ndarray, keypoints: np.ndarray, prob: np.ndarray) -> int:
    """Which person of ``owner`` a Pose result is (most confident keypoints on them, then most
    of its mask); -1 when it lands on none."""
    n = int(owner.max()) + 1
    if n <= 0:
        return -1
    h, w = owner.shape
    sel = keypoints[:, 2] > 0.3
    xy = np.round(keypoints[sel, :2]).astype(int)
    xy = xy[(xy[:, 0] >= 0) & (xy[:, 1] >= 0) & (xy[:, 0] < w) & (xy[:, 1] < h)]
    hits = np.bincount(owner[xy[:, 1], xy[:, 0]] + 1, minlength=n + 1)[1:]
    overlap = np.bincount(owner[prob > 0.5] + 1, minlength=n + 1)[1:]
    score = hits * float(owner.size) + overlap
    return int(np.argmax(score)) if score.max() > 0 else -1


def _crop_for(box, owner: np.ndarray, k: int, img: np.ndarray):
    """The photo around person ``k`` (its box grown by a fifth of its height each side), the
    other people's pixels in it painted over with the crop's background median, so that Pose
    takes this one; and the crop's x0, y0."""
    h, w = img.shape[:2]
    pad = 0.2 * (box[3] - box[1] + 1)
    x0, y0 = max(0, int(box[0] - pad)), max(0, int(box[1] - pad))
    x1, y1 = min(w, int(box[2] + pad) + 1), min(h, int(box[3] + pad) + 1)
    crop = img[y0:y1, x0:x1].copy()
    own = owner[y0:y1, x0:x1]
    others = (own >= 0) & (own != k)
    if others.any():
        import cv2

        others = cv2.dilate(others.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
        others &= own != k
        background = own < 0
        fill = np.median(crop[background & ~others], axis=0) if (background & ~others).any() else np.full(3, 127.0)
        crop[others] = np.round(fill).astype(np.uint8)
    return crop, x0, y0


def detect_person(srgb8: np.ndarray, need: str = "a person mask and keypoints", mask: bool = True, person=None,
                  where: str = "the photo", people: bool = True) -> Detection:
    """Run MediaPipe Pose on an (H, W, 3) uint8 sRGB photo, for the person chosen.

    Pose tracks one person, the most prominent. With ``people``, MediaPipe's selfie segmentation
    also finds every person in the photo (:func:`people_in`; about 0.15 s more), the detection
    lists them (:attr:`Detection.people`) and says which one Pose took; a ``person`` other than
    that one is detected again in a crop around it (its keypoints, mask and world landmarks
    then are that person's, in the whole photo's pixels).

    Args:
        mask: run the segmentation head too; without it the detection's mask is all False and
            its probability zero (the keypoints are the same bits either way, checked on
            tests/data/ryota.png; the head is about a fifth of the detection's time).
        person: None (Pose's own choice), an index into the people left to right, or a box
            (x0, y0, x1, y1 pixels of ``srgb8``): the person whose box overlaps it most.
        where: names the photo in error messages.

    Raises:
        MissingDependencyError: mediapipe is not installed; the message names the extra.
        InputError: ``person`` names no person found.
    """
    mp_pose = _pose_solution(f"finding {need} in a photo (or give --mask and --keypoints)")
    img = np.ascontiguousarray(srgb8[..., :3], np.uint8)
    kp, prob, world, world_vis = _pose_once(mp_pose, img, mask)
    det = Detection(kp, prob > 0.5, prob, world, world_vis)
    if not people and person is None:
        return det
    boxes, owner = people_in(segment_people(img))
    taken = _whose(owner, kp, prob) if det.found else -1
    if taken < 0 and det.found:  # Pose found someone the whole-photo segmentation missed

        own = keypoint_box(kp, 0.3)
        if own is not None:
            boxes = np.concatenate([boxes, own[None].astype(np.float32)])
            order = np.argsort((boxes[:, 0] + boxes[:, 2]) / 2, kind="stable")
            rank = np.empty_like(order)
            rank[order] = np.arange(len(order))
            owner = np.where(owner >= 0, rank[np.maximum(owner, 0)], -1).astype(np.int32)
            boxes, taken = boxes[order], int(rank[len(boxes) - 1])
    det.people, det.person = boxes, taken
    if person is None:
        return det
    listed = "; ".join(f"{k}: [{', '.join(f'{v:.0f}' for v in b)}]" for k, b in enumerate(boxes)) or "none"
    if isinstance(person, (int, np.integer)):
        if not 0 <= int(person) < len(boxes):
            raise InputError(f"{where}: --person {int(person)}: the photo has {len(boxes)} "
                             f"{'person' if len(boxes) == 1 else 'people'} (0 to {len(boxes) - 1}, left to right: {listed})")
        chosen = int(person)
    else:
        ious = [box_iou(person, b) for b in boxes]
        if not ious or max(ious) <= 0.0:
            raise InputError(f"{where}: --person {', '.join(f'{v:.0f}' for v in person)}: no person found in that box "
                             f"(people found, left to right: {listed})")
        chosen = int(np.argmax(ious))
    if chosen == taken:
        return det
    crop, x0, y0 = _crop_for(boxes[chosen], owner, chosen, img)
    ckp, cprob, world, world_vis = _pose_once(mp_pose, crop, mask)
    if (ckp[:, 2] > 0.1).sum() < 4:
        raise InputError(f"{where}: --person: no body found in person {chosen}'s box "
                         f"[{', '.join(f'{v:.0f}' for v in boxes[chosen])}]")
    ckp[:, 0] += x0
    ckp[:, 1] += y0
    prob = np.zeros(img.shape[:2], np.float32)
    prob[y0:y0 + cprob.shape[0], x0:x0 + cprob.shape[1]] = cprob
    return Detection(ckp, prob > 0.5, prob, world, world_vis, boxes, chosen)
