"""The inputs of ``diffav avatar``: the photo, and the optional person mask, 2D keypoints and
garment labels, read and checked. Every problem is one :class:`~diffav.errors.InputError` line
naming the file; problems the job can work around (several people, a person cut off by the
frame) are warnings.

Keypoints are held in the body's 23-keypoint layout (:data:`KEYPOINT_NAMES`: COCO-17, then the
big toe, small toe and heel of each foot), in pixels of the photo (OpenCV: the centre of the
top-left pixel is (0, 0)), with a confidence in [0, 1] (0: not seen).

Keypoint JSON layouts read by :func:`load_keypoints`:

- OpenPose: ``{"people": [{"pose_keypoints_2d": [x, y, c, ...]}]}`` with 25 (BODY_25) or 18
  (COCO-18) points;
- COCO-17: ``{"annotations": [{"keypoints": [...]}]}``, ``{"keypoints": [...]}`` or a bare list,
  either 51 numbers or 17 rows of (x, y[, c]); COCO visibility flags (0, 1, 2) count as
  confidence 0 (unlabelled) or 1.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from diffav.core.keypoint_names import COCO17_NAMES
from diffav.core.labels import GARMENT_LABELS
from diffav.errors import InputError
from diffav.io.images import read_image, read_label_map, to_uint8
from diffav.io.jsonfile import read_json

log = logging.getLogger(__name__)

KEYPOINT_NAMES: tuple[str, ...] = COCO17_NAMES + (
    "left_big_toe", "right_big_toe", "left_small_toe", "right_small_toe", "left_heel", "right_heel",
)
# OpenPose BODY_25 index of each of KEYPOINT_NAMES.
BODY25_TO_KEYPOINTS = (0, 16, 15, 18, 17, 5, 2, 6, 3, 7, 4, 12, 9, 13, 10, 14, 11, 19, 22, 20, 23, 21, 24)
# OpenPose COCO-18 (nose, neck, r-sho, r-elb, r-wri, l-sho, l-elb, l-wri, r-hip, r-knee, r-ank,
# l-hip, l-knee, l-ank, r-eye, l-eye, r-ear, l-ear) index of each COCO-17 keypoint.
COCO18_TO_COCO17 = (0, 15, 14, 17, 16, 5, 2, 6, 3, 7, 4, 11, 8, 12, 9, 13, 10)

# A photo claiming more pixels than this is refused before decoding (a decompression bomb: a
# small file that would expand to gigabytes). PIL's own limit (89.5 megapixels, which only
# warns) would refuse 108-megapixel phone photos (12000 x 9000); JPEGs are decoded at reduced
# scale, so this bounds the worst case, a PNG decoded at full size: 3 bytes a pixel, 360 MB.
MAX_PHOTO_PIXELS = 120_000_000
# Below this many pixels on the short side there is too little of a person to fit and texture.
MIN_IMAGE_SIDE = 64
# A person shorter than this (pixels, mask or keypoint box) is too small to texture.
MIN_PERSON_HEIGHT = 96
# Mask pixels touching an image border beyond this fraction of the person's size: cut off.
CUT_OFF_FRACTION = 0.02
# A second mask component larger than this fraction of the largest one counts as a person.
OTHER_PERSON_FRACTION = 0.15


@dataclass
class Photo:
    """The photo, at the size the job works at.

    Attributes:
        srgb: (H, W, 3) float32 sRGB in [0, 1], as stored.
        alpha: (H, W) float32 alpha in [0, 1] when the file had a meaningful one (a cut-out), else None.
        path: the file. original_size: (width, height) of the file. scale: working / original size.
        focal_35mm: the EXIF 35 mm-equivalent focal length, millimetres, if the file has one.
    """

    srgb: np.ndarray
    alpha: np.ndarray | None
    path: str
    original_size: tuple[int, int]
    scale: float = 1.0
    focal_35mm: float | None = None

    @property
    def width(self) -> int:
        return int(self.srgb.shape[1])

    @property
    def height(self) -> int:
        return int(self.srgb.shape[0])

    @property
    def srgb8(self) -> np.ndarray:
        return to_uint8(self.srgb)


@dataclass
class PersonEvidence:
    """What the job knows of the person in the photo (working size).

    Attributes:
        mask: (H, W) bool person mask.
        keypoints: (23, 3) float32 (x, y, confidence) in :data:`KEYPOINT_NAMES` order.
        labels: (H, W) int32 garment labels per pixel, or None.
        sources: where each came from: {"mask": "user" | "alpha" | "mediapipe", ...}.
        warnings: one line per problem worked around.
        cut_off: image borders the person touches (``top``, ``bottom``, ``left``, ``right``).
        world_landmarks: (33, 3) float32 MediaPipe's 3D world landmarks of the same person as
            the keypoints (metres, hip-centred; :data:`diffav.photo.detect.WORLD_FRAME`), or None
            (keypoints from the user, or no MediaPipe). world_visibility: (33,) float32 or None.
    """

    mask: np.ndarray
    keypoints: np.ndarray
    labels: np.ndarray | None
    sources: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    cut_off: list = field(default_factory=list)
    world_landmarks: np.ndarray | None = None
    world_visibility: np.ndarray | None = None


# 35 mm-equivalent focal lengths (mm) of real lenses; an EXIF value outside is ignored.
EXIF_FOCAL_RANGE_MM = (5.0, 2000.0)


def _exif_focal_35mm(im, path: str | Path = "photo") -> float | None:
    """The EXIF FocalLengthIn35mmFilm (mm), None when absent or malformed; a value no lens has
    (0, negative, beyond :data:`EXIF_FOCAL_RANGE_MM`, not a number) is ignored with a warning."""
    try:
        exif = im.getexif()
        raw = exif.get_ifd(0x8769).get(0xA405)  # FocalLengthIn35mmFilm
        raw = exif.get(0xA405) if raw is None else raw
        if raw is None:
            return None
        value = float(raw)
    except Exception:  # malformed EXIF is common and never fatal
        return None
    lo, hi = EXIF_FOCAL_RANGE_MM
    if not (math.isfinite(value) and lo <= value <= hi):
        log.warning("%s: EXIF 35 mm-equivalent focal length %g mm is not a lens's (%g-%g mm); ignored, the default is used",
                    path, value, lo, hi)
        return None
    return value


def _largest_divisor(w: int, h: int, limit: int, candidates=None) -> int:
    """The largest k <= ``limit`` (from ``candidates`` when given) that divides both sides.

    Whole-pixel reductions only: a partial last block would shift the photo's far edge by up
    to a working pixel against the keypoints, which are scaled by one factor."""
    for k in candidates or range(int(limit), 1, -1):
        if 2 <= k <= limit and w % k == 0 and h % k == 0:
            return k
    return 1


def _too_many_pixels(path: Path, claimed: str) -> InputError:
    return InputError(
        f"{path}: refused as a possible decompression bomb: the file claims {claimed}; this job reads photos "
        f"of up to {MAX_PHOTO_PIXELS / 1e6:.0f} megapixels (scale it down first)"
    )


def check_readable(path: Path, what: str) -> None:
    """Raise :class:`InputError` (one line naming ``path``) when the file cannot be opened for
    reading (permissions, a dangling link); cheap: nothing is read."""
    try:
        with open(path, "rb"):
            pass
    except OSError as exc:
        raise InputError(f"{path}: {what} cannot be read ({exc.strerror or exc})") from None


def check_photo_file(path: str | Path) -> Path:
    """``path`` when it is a file this process can read; else one :class:`InputError` line
    (not found, a folder, cannot be read). Opens nothing but the file: a command checks its
    photos with it before any heavy import."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: photo not found")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a photo")
    check_readable(path, "photo")
    return path


def load_photo(path: str | Path, max_side: int = 1024) -> Photo:
    """Read a JPEG/PNG (grey, RGB, RGBA or paletted; 8 or 16 bit) the right way up (its EXIF
    Orientation applied) and scale it to at most ``max_side`` pixels on its long side.

    A large photo is never held at full size in float: a JPEG is decoded at 1/2, 1/4 or 1/8
    scale straight from its DCT (PIL's ``draft``), and what is still more than twice the
    working size is box-averaged in 8 bit (PIL's ``reduce``) before the final area resize.
    A 48-megapixel phone JPEG so costs tens of megabytes instead of about 1.5 GB.

    Raises:
        InputError: missing file, not an image, more than :data:`MAX_PHOTO_PIXELS` (a
            decompression bomb), image too small.
    """
    import warnings

    from PIL import Image, ImageOps, UnidentifiedImageError

    path = check_photo_file(path)
    try:
        with warnings.catch_warnings():
            # PIL warns from 89.5 megapixels (and raises from twice that); this job applies its
            # own limit to the header's size just below, before anything is decoded.
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            im = Image.open(path)
        with im:
            w0, h0 = im.size
            if w0 * h0 > MAX_PHOTO_PIXELS:
                raise _too_many_pixels(path, f"{w0}x{h0} = {w0 * h0 / 1e6:.0f} megapixels")
            focal = _exif_focal_35mm(im, path)
            if max(w0, h0) > max_side:
                k = _largest_divisor(w0, h0, max(w0, h0) / max_side, (8, 4, 2))
                if k > 1:  # JPEG only: other formats ignore draft
                    im.draft(None, (w0 // k, h0 // k))
            im.load()
            stored = im.size
            im = ImageOps.exif_transpose(im)  # phones store portrait photos rotated
            # The original's size as seen, upright (Orientation 5-8 swap width and height).
            w, h = (h0, w0) if im.size != stored else (w0, h0)
            if im.mode in ("I;16", "I;16B", "I;16L", "I"):
                im, bands, norm = im.convert("F"), None, 65535.0
            else:
                has_alpha = "A" in im.mode or (im.mode == "P" and "transparency" in im.info)
                im = im.convert("RGBA" if has_alpha else "RGB")
                # Colour and alpha are averaged apart (PIL would premultiply RGBA), so colours
                # under a transparent background stay as stored.
                bands, norm = ([im.convert("RGB"), im.getchannel("A")] if has_alpha else [im]), 255.0
            k = _largest_divisor(im.width, im.height, max(im.width, im.height) / max_side / 2)
            parts = [im] if bands is None else bands
            if k > 1:
                parts = [b.reduce(k) for b in parts]
            arrs = [np.array(b, np.float32).reshape(b.height, b.width, -1) for b in parts]
            arr = arrs[0] if len(arrs) == 1 else np.concatenate(arrs, axis=2)
            del arrs, parts, bands, im  # the float copy is what is kept; drop the 8-bit ones
            arr /= norm
            if arr.shape[2] == 1:  # 16-bit grey
                arr = np.repeat(arr, 3, axis=2)
    except InputError:
        raise
    except Image.DecompressionBombError as exc:
        import re

        n = re.search(r"\((\d+) pixels\)", str(exc))
        raise _too_many_pixels(path, f"{int(n.group(1)) / 1e6:.0f} megapixels" if n else "too many pixels") from None
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        raise InputError(f"{path}: not an image this job reads (JPEG or PNG): {' '.join(str(exc).split())[:120]}") from None
    if min(h, w) < MIN_IMAGE_SIDE:
        raise InputError(f"{path}: image too small ({w}x{h}); the photo needs at least {MIN_IMAGE_SIDE} pixels on its short side")
    alpha = None
    if arr.shape[2] == 4:
        a = arr[..., 3]
        # Only a real cut-out counts: some person and some transparent background.
        if 0.01 < float(np.mean(a < 0.5)) < 0.99:
            alpha = a
        arr = arr[..., :3]
    scale = 1.0
    if max(h, w) > max_side:
        import cv2

        scale = max_side / max(h, w)
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        arr = cv2.resize(arr, size, interpolation=cv2.INTER_AREA)
        if alpha is not None:
            alpha = cv2.resize(alpha, size, interpolation=cv2.INTER_AREA)
        scale = size[0] / w
    return Photo(np.ascontiguousarray(arr, np.float32), alpha, str(path), (w, h), scale, focal)


def _resize_nearest(a: np.ndarray, photo: Photo) -> np.ndarray:
    import cv2

    if a.shape[:2] == (photo.height, photo.width):
        return a
    return cv2.resize(a, (photo.width, photo.height), interpolation=cv2.INTER_NEAREST)


def _check_size(a: np.ndarray, photo: Photo, path: Path, what: str) -> None:
    w, h = photo.original_size
    if a.shape[:2] != (h, w):
        raise InputError(f"{path}: the {what} is {a.shape[1]}x{a.shape[0]} but the photo is {w}x{h}; give one of the photo's size")


def load_mask(path: str | Path, photo: Photo) -> np.ndarray:
    """(H, W) bool person mask at the photo's working size: any image of the photo's size;
    white (> 50 %) is the person; an RGBA image's alpha is used when it has one."""
    path = Path(path)
    try:
        img = read_image(path)
    except InputError as exc:
        raise InputError(f"{exc} (the --mask)") from None
    _check_size(img, photo, path, "mask")
    m = img[..., 3] if img.shape[2] == 4 and float(img[..., 3].min()) < 0.5 else img[..., :3].mean(-1)
    return _resize_nearest((m > 0.5).astype(np.uint8), photo) > 0


def load_labels(path: str | Path, photo: Photo) -> np.ndarray:
    """(H, W) int32 garment labels (:data:`diffav.core.labels.GARMENT_LABELS`) at working size."""
    path = Path(path)
    labels = read_label_map(path)
    _check_size(labels, photo, path, "label image")
    if labels.min() < 0 or labels.max() >= len(GARMENT_LABELS):
        raise InputError(f"{path}: labels must be 0..{len(GARMENT_LABELS) - 1} ({', '.join(GARMENT_LABELS)}), got up to {int(labels.max())}")
    return _resize_nearest(labels.astype(np.uint8), photo).astype(np.int32)


# ------------------------------------------------------------------------------ keypoints


def _rows(values, path: Path, what: str) -> np.ndarray:
    try:
        a = np.asarray(values, np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{path}: {what} is not a list of numbers") from None
    if a.ndim == 1:
        for width in (3, 2):
            if a.size in (17 * width, 18 * width, 25 * width):
                return a.reshape(-1, width)
        raise InputError(f"{path}: {what} has {a.size} numbers; expected 17, 18 or 25 points of (x, y, confidence)")
    if a.ndim == 2 and a.shape[0] in (17, 18, 25) and a.shape[1] in (2, 3):
        return a
    raise InputError(f"{path}: {what} has shape {a.shape}; expected 17, 18 or 25 rows of (x, y, confidence)")


def to_keypoints(rows: np.ndarray) -> np.ndarray:
    """(N, 2|3) points in COCO-17 (N 17), OpenPose COCO-18 (18) or BODY_25 (25) order ->
    (23, 3) in :data:`KEYPOINT_NAMES` order, confidence 0 where the layout has no such point."""
    if rows.shape[1] == 2:
        rows = np.concatenate([rows, np.ones((len(rows), 1))], 1)
    rows = rows.copy()
    if rows[:, 2].max() > 1.0 + 1e-6:  # COCO visibility flags 0/1/2
        rows[:, 2] = (rows[:, 2] > 0).astype(np.float64)
    out = np.zeros((len(KEYPOINT_NAMES), 3), np.float32)
    if len(rows) == 25:
        out[:] = rows[list(BODY25_TO_KEYPOINTS)]
    elif len(rows) == 18:
        out[:17] = rows[list(COCO18_TO_COCO17)]
    else:
        out[:17] = rows
    # A point at (0, 0) with confidence is OpenPose's "not found".
    out[(out[:, 0] == 0) & (out[:, 1] == 0), 2] = 0.0
    out[:, 2] = np.clip(out[:, 2], 0.0, 1.0)
    return out


def keypoint_box(kp: np.ndarray, min_conf: float = 0.1) -> np.ndarray | None:
    """(4,) x0, y0, x1, y1 of the confident keypoints, or None."""
    sel = kp[:, 2] > min_conf
    if sel.sum() < 2:
        return None
    p = kp[sel, :2]
    return np.concatenate([p.min(0), p.max(0)])


def person_window(mask: np.ndarray, pad: int) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1): the mask's bounding box grown by ``pad`` pixels, inside the image (the
    whole image when the mask is empty)."""
    ys, xs = np.nonzero(mask)
    H, W = mask.shape
    if len(xs) == 0:
        return 0, 0, W, H
    return max(0, int(xs.min()) - pad), max(0, int(ys.min()) - pad), min(W, int(xs.max()) + 1 + pad), min(H, int(ys.max()) + 1 + pad)


def _box_text(b) -> str:
    return "[" + ", ".join(f"{v:.0f}" for v in b) + "]"


def load_keypoints(path: str | Path, photo: Photo) -> tuple[np.ndarray, list[str]]:
    """The person's (23, 3) keypoints at the photo's working size, and warnings (several people:
    the largest is taken).

    Raises:
        InputError: missing file, not JSON, no layout this reader knows, non-finite numbers.
    """
    path = Path(path)
    data = read_json(path, "keypoint")
    people: list[np.ndarray] = []
    if isinstance(data, dict) and isinstance(data.get("people"), list):
        for i, p in enumerate(data["people"]):
            if not isinstance(p, dict) or "pose_keypoints_2d" not in p:
                raise InputError(f"{path}: person {i} has no 'pose_keypoints_2d' (OpenPose layout)")
            people.append(_rows(p["pose_keypoints_2d"], path, f"person {i}'s pose_keypoints_2d"))
    elif isinstance(data, dict) and isinstance(data.get("annotations"), list):
        for i, a in enumerate(data["annotations"]):
            if not isinstance(a, dict) or "keypoints" not in a:
                raise InputError(f"{path}: annotation {i} has no 'keypoints' (COCO layout)")
            people.append(_rows(a["keypoints"], path, f"annotation {i}'s keypoints"))
    elif isinstance(data, dict) and "keypoints" in data:
        people.append(_rows(data["keypoints"], path, "'keypoints'"))
    elif isinstance(data, list):
        people.append(_rows(data, path, "the list"))
    else:
        raise InputError(f"{path}: corrupt keypoint JSON: no 'people' (OpenPose), 'annotations' or 'keypoints' (COCO-17)")
    if not people:
        raise InputError(f"{path}: no person found in the keypoint file (its list of people is empty)")
    kps = []
    for i, rows in enumerate(people):
        if not np.isfinite(rows).all():
            raise InputError(f"{path}: corrupt keypoint JSON: person {i} has NaN or infinite values")
        kp = to_keypoints(rows)
        kp[:, :2] *= photo.scale
        kps.append(kp)
    warnings = []
    if len(kps) > 1:
        boxes = [keypoint_box(k) for k in kps]
        sizes = [0.0 if b is None else float((b[2] - b[0]) * (b[3] - b[1])) for b in boxes]
        best = int(np.argmax(sizes))
        others = [_box_text(b / photo.scale) for i, b in enumerate(boxes) if i != best and b is not None]
        warnings.append(f"{path}: {len(kps)} people; taking the largest, ignoring the others at boxes {', '.join(others)} (x0, y0, x1, y1 pixels)")
        kps = [kps[best]]
    if (kps[0][:, 2] > 0).sum() < 4:
        raise InputError(f"{path}: no person found in the keypoint file (fewer than 4 keypoints with confidence)")
    return kps[0], warnings


# ------------------------------------------------------------------------------ checks


def largest_person(mask: np.ndarray, keypoints: np.ndarray | None, scale: float = 1.0) -> tuple[np.ndarray, list[str]]:
    """Keep the mask component that holds the person (the one under most confident keypoints,
    else the largest); other large components are other people, named in a warning with their
    boxes (x0, y0, x1, y1 in the original photo's pixels)."""
    import cv2

    n, comp, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask, []
    areas = stats[1:, cv2.CC_STAT_AREA]
    pick = int(np.argmax(areas)) + 1
    if keypoints is not None:
        sel = keypoints[:, 2] > 0.3
        xy = np.round(keypoints[sel, :2]).astype(int)
        inside = (xy[:, 0] >= 0) & (xy[:, 1] >= 0) & (xy[:, 0] < mask.shape[1]) & (xy[:, 1] < mask.shape[0])
        hits = np.bincount(comp[xy[inside, 1], xy[inside, 0]], minlength=n)[1:]
        if hits.max() > 0:
            pick = int(np.argmax(hits * 1e9 + areas)) + 1
    big = [i + 1 for i in range(n - 1) if i + 1 != pick and areas[i] > OTHER_PERSON_FRACTION * areas[pick - 1]]
    keep = comp == pick
    # Small components (a hand cut off by a pole, stray pixels) close to the person are kept.
    near = cv2.dilate(keep.astype(np.uint8), np.ones((15, 15), np.uint8)) > 0
    for i in range(1, n):
        if i != pick and i not in big and near[comp == i].any():
            keep |= comp == i
    warnings = []
    if big:
        boxes = []
        for i in big:
            x, y, w, h = stats[i, :4]
            boxes.append(_box_text(np.array([x, y, x + w - 1, y + h - 1]) / scale))
        warnings.append(f"several people in the mask: taking the largest, ignoring {len(big)} other(s) at boxes "
                        f"{', '.join(boxes)} (x0, y0, x1, y1 pixels)")
    return keep, warnings


def cut_off_sides(mask: np.ndarray) -> list[str]:
    """The image borders that the person's mask runs into (more than a sliver)."""
    ys, xs = np.nonzero(mask)
    if not len(ys):
        return []
    size = max(ys.max() - ys.min() + 1, xs.max() - xs.min() + 1)
    limit = max(2, CUT_OFF_FRACTION * size)
    edges = {"top": mask[0], "bottom": mask[-1], "left": mask[:, 0], "right": mask[:, -1]}
    return [side for side, e in edges.items() if e.sum() > limit]


def check_person(mask: np.ndarray, keypoints: np.ndarray, photo: Photo) -> list[str]:
    """Raise InputError when there is no usable person; return the cut-off borders."""
    area = int(mask.sum())
    if area < 0.002 * mask.size or (keypoints[:, 2] > 0.1).sum() < 4:
        raise InputError(f"{photo.path}: no person found (mask covers {area} pixels, {(keypoints[:, 2] > 0.1).sum()} keypoints seen)")
    ys = np.nonzero(mask.any(1))[0]
    height = (ys.max() - ys.min() + 1) / photo.scale
    if height < MIN_PERSON_HEIGHT:
        raise InputError(f"{photo.path}: image too small: the person is {height:.0f} pixels tall; needs at least {MIN_PERSON_HEIGHT}")
    return cut_off_sides(mask)


def default_focal_px(photo: Photo, focal_35mm: float = 50.0) -> float:
    """Focal length in working pixels from a 35 mm-equivalent focal length (by the diagonal:
    a full-frame 36 x 24 mm sensor's is 43.27 mm)."""
    diag = math.hypot(photo.width, photo.height)
    return float(focal_35mm) * diag / math.hypot(36.0, 24.0)
