"""Which person of the photo, and how much of them shows: ``--person`` (an index into the people
left to right, or a box), the warning that names the people found and the one taken, and the
warning that much of the person seems hidden behind something (a cart, a table, another person),
which the fit and the texture would otherwise take for the body. The people themselves are found
by :func:`diffav.photo.detect.detect_person`."""

from __future__ import annotations

import math

import numpy as np

from diffav.errors import InputError
from diffav.photo.inputs import KEYPOINT_NAMES, Photo, _box_text


def parse_person(text: str | None):
    """``--person``: None, an index (``"1"``) into the people left to right, or a box
    ``"x0,y0,x1,y1"`` in the original photo's pixels (a tuple of 4 floats).

    Raises:
        InputError: anything else (one line)."""
    if text is None:
        return None
    t = str(text).strip()
    hint = "an index into the people left to right (0, 1, ...) or a box x0,y0,x1,y1 in pixels"
    if "," not in t:
        try:
            k = int(t)
        except ValueError:
            raise InputError(f"--person must be {hint}, got {text!r}") from None
        if k < 0:
            raise InputError(f"--person must be {hint}, got {text!r}")
        return k
    try:
        box = tuple(float(v) for v in t.split(","))
    except ValueError:
        raise InputError(f"--person must be {hint}, got {text!r}") from None
    if len(box) != 4 or not all(math.isfinite(v) for v in box) or box[2] <= box[0] or box[3] <= box[1]:
        raise InputError(f"--person box must be x0,y0,x1,y1 with x1 > x0 and y1 > y0 (pixels), got {text!r}")
    return box


def person_in_working_pixels(person, photo: Photo):
    """:func:`parse_person`'s result with a box scaled to the photo's working size."""
    if person is None or isinstance(person, int):
        return person
    return tuple(v * photo.scale for v in person)


def people_warnings(people: np.ndarray, taken: int, photo: Photo) -> list[str]:
    """One line when the photo holds several people: how many, which one the job takes and its
    box, the others' boxes (x0, y0, x1, y1, the original photo's pixels), how to choose."""
    if len(people) < 2 or taken < 0:
        return []
    boxes = [_box_text(np.asarray(b, np.float64) / photo.scale) for b in people]
    others = ", ".join(f"{k}: {b}" for k, b in enumerate(boxes) if k != taken)
    return [(f"{photo.path}: {len(people)} people in the photo; taking person {taken} (0 to {len(people) - 1}, left to right) "
             f"at box {boxes[taken]} (x0, y0, x1, y1 pixels); the others: {others}; choose with --person INDEX or --person x0,y0,x1,y1")]


# The limb joints of KEYPOINT_NAMES (shoulders, elbows, wrists, hips, knees, ankles) and the
# bones between them whose pixels should be the person's when nothing hides them.
LIMB_JOINTS = tuple(range(5, 17))
LIMB_BONES = ((5, 7), (7, 9), (6, 8), (8, 10), (5, 6), (11, 12), (5, 11), (6, 12), (11, 13), (13, 15), (12, 14), (14, 16))
# Hidden: at least HIDDEN_JOINTS limb joints inside the frame, with visibility below
# HIDDEN_VISIBILITY, off the person's mask; or less than SKELETON_COVERAGE of the skeleton
# (inside the frame) on the mask. A joint the body hides itself (the far arm of a side view) lies
# on the body's own mask, so it does not count; one behind a cart or a table lies on the cart,
# off the mask. Measured: tests/data/ryota.png, no joint below 0.9, 100 % coverage; the same with
# a box over its legs, the knees and ankles at 0.07-0.31 and 81 %; seven synthetic photos (yaw
# 0-90 degrees), none counted, 100 % (the 90-degree one has 5 joints below 0.5, all on its mask).
HIDDEN_JOINTS = 2
HIDDEN_VISIBILITY = 0.5
SKELETON_COVERAGE = 0.85


def hidden_fraction(mask: np.ndarray, keypoints: np.ndarray) -> tuple[list[int], float]:
    """How hidden the person seems: the limb joints inside the frame with low visibility, off the
    mask (indices into :data:`KEYPOINT_NAMES`), and the fraction of the skeleton (its limb
    bones, sampled inside the frame) that lies on the mask; the mask grown by 2 % of the
    person's height for the keypoints' own error (coverage 1.0 when no bone is inside the frame).

    Args:
        mask: (H, W) bool person mask. keypoints: (23, 3) x, y (pixels), visibility."""
    import cv2

    h, w = mask.shape
    xy = keypoints[:, :2]
    inside = (xy[:, 0] >= 0) & (xy[:, 1] >= 0) & (xy[:, 0] <= w - 1) & (xy[:, 1] <= h - 1)
    ys = np.nonzero(mask.any(1))[0]
    height = (ys.max() - ys.min() + 1) if len(ys) else h
    r = max(2, round(0.02 * height))
    grown = cv2.dilate(mask.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0
    q = np.round(xy).astype(int)
    low = [j for j in LIMB_JOINTS if inside[j] and keypoints[j, 2] < HIDDEN_VISIBILITY and not grown[q[j, 1], q[j, 0]]]
    on = total = 0
    for a, b in LIMB_BONES:
        p = xy[a] + (xy[b] - xy[a]) * np.linspace(0.0, 1.0, 21)[:, None]
        q = np.round(p).astype(int)
        ok = (q[:, 0] >= 0) & (q[:, 1] >= 0) & (q[:, 0] < w) & (q[:, 1] < h)
        total += int(ok.sum())
        on += int(grown[q[ok, 1], q[ok, 0]].sum())
    return low, (on / total if total else 1.0)


def hidden_warnings(mask: np.ndarray, keypoints: np.ndarray, photo: Photo) -> list[str]:
    """One line when much of the person seems hidden behind something (see
    :func:`hidden_fraction`): what hides it may be fitted and painted as the body."""
    low, coverage = hidden_fraction(mask, keypoints)
    if len(low) < HIDDEN_JOINTS and coverage >= SKELETON_COVERAGE:
        return []
    parts = []
    if low:
        parts.append(f"{', '.join(KEYPOINT_NAMES[j] for j in low)} barely visible and off its mask")
    if coverage < SKELETON_COVERAGE:
        parts.append(f"{100 * (1 - coverage):.0f}% of the skeleton off the person's mask")
    return [(f"{photo.path}: much of the person seems hidden behind something ({'; '.join(parts)}); what hides it may be "
             f"taken for the body and painted onto it (a clearer view, or --mask and --keypoints, avoid it)")]
