"""Several people in the photo: they are found and named (which one was taken, its box), the user
chooses with ``--person`` (an index left to right, or a box) and the chosen person's keypoints
and mask drive the job; a person much hidden behind something is warned about
(diffav.photo.detect, diffav.photo.people, the photo job's gather_evidence)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from diffav.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
RYOTA = ROOT / "tests" / "data" / "ryota.png"
# Where the two figures go on a 768 x 512 canvas: (x0, y0, height); the left one is the smaller,
# so "left to right" and "the most prominent" differ.
PLACES = ((70, 110, 360), (430, 30, 450))

mp = pytest.importorskip("mediapipe")


def _composite(fig: np.ndarray, places, size=(512, 768)) -> tuple[np.ndarray, list]:
    import cv2

    canvas = np.ones((*size, 3), np.float32) * np.array([0.55, 0.6, 0.5], np.float32)
    boxes = []
    for x0, y0, h in places:
        s = h / fig.shape[0]
        f = cv2.resize(fig, (round(fig.shape[1] * s), h), interpolation=cv2.INTER_AREA)
        a = f[..., 3:4]
        canvas[y0:y0 + h, x0:x0 + f.shape[1]] = canvas[y0:y0 + h, x0:x0 + f.shape[1]] * (1 - a) + f[..., :3] * a
        boxes.append((x0, y0, x0 + f.shape[1] - 1, y0 + h - 1))
    return np.round(canvas * 255).astype(np.uint8), boxes


@pytest.fixture(scope="module")
def figure() -> np.ndarray:
    """ryota.png's person as an RGBA cut-out (its own MediaPipe mask as alpha), cropped to it."""
    from PIL import Image

    from diffav.photo.detect import detect_person

    src = np.asarray(Image.open(RYOTA).convert("RGB"))
    alpha = detect_person(src, people=False).probability
    ys, xs = np.nonzero(alpha > 0.5)
    rgba = np.concatenate([src.astype(np.float32) / 255, alpha[..., None]], 2)
    return rgba[ys.min():ys.max() + 1, xs.min():xs.max() + 1]


@pytest.fixture(scope="module")
def two(figure, tmp_path_factory):
    from PIL import Image

    img, boxes = _composite(figure, PLACES)
    path = tmp_path_factory.mktemp("people") / "two.png"
    Image.fromarray(img).save(path)
    return path, img, boxes


def _iou(a, b) -> float:
    from diffav.photo.detect import box_iou

    return box_iou(a, b)


def _kp_in(kp: np.ndarray, box, margin: float = 8.0) -> bool:
    sel = kp[:, 2] > 0.3
    x, y = kp[sel, 0], kp[sel, 1]
    return bool(sel.sum() >= 8 and (x >= box[0] - margin).all() and (x <= box[2] + margin).all()
                and (y >= box[1] - margin).all() and (y <= box[3] + margin).all())


def _mask_in(mask: np.ndarray, box, margin: int = 4) -> float:
    ys, xs = np.nonzero(mask)
    inside = (xs >= box[0] - margin) & (xs <= box[2] + margin) & (ys >= box[1] - margin) & (ys <= box[3] + margin)
    return float(inside.mean()) if len(xs) else 0.0


def test_people_in_sorts_left_to_right_and_drops_small_blobs():
    from diffav.photo.detect import people_in

    p = np.zeros((200, 300), np.float32)
    p[20:180, 200:260] = 1.0  # right, tall
    p[60:180, 30:80] = 0.9  # left, shorter
    p[5:9, 120:124] = 1.0  # a speck
    boxes, owner = people_in(p)
    assert boxes.tolist() == [[30, 60, 79, 179], [200, 20, 259, 179]]
    assert owner[100, 50] == 0 and owner[100, 230] == 1 and owner[7, 121] == -1 and owner[0, 0] == -1


def test_two_people_are_found_and_the_taken_one_is_named(two):
    from diffav.photo.detect import detect_person

    _, img, truth = two
    det = detect_person(img)
    assert det.found and len(det.people) == 2
    for got, want in zip(det.people, truth):  # left to right, each the figure placed there
        assert _iou(got, want) > 0.8, (det.people, truth)
    assert det.person in (0, 1) and _kp_in(det.keypoints, truth[det.person])
    assert det.world_landmarks is not None


@pytest.mark.parametrize("k", [0, 1])
def test_the_chosen_persons_keypoints_mask_and_landmarks(two, k):
    from diffav.photo.detect import detect_person

    _, img, truth = two
    by_index = detect_person(img, person=k)
    assert by_index.person == k and _kp_in(by_index.keypoints, truth[k])
    assert _mask_in(by_index.mask, truth[k]) > 0.97 and by_index.mask.sum() > 0.3 * (truth[k][2] - truth[k][0]) * (truth[k][3] - truth[k][1])
    assert by_index.world_landmarks is not None and by_index.world_landmarks.shape == (33, 3)
    x0, y0, x1, y1 = truth[k]
    by_box = detect_person(img, person=(x0 + 10, y0 + 5, x1 - 10, y1 - 40))  # a rough box will do
    assert by_box.person == k
    np.testing.assert_array_equal(by_box.keypoints, by_index.keypoints)


def test_a_person_that_is_not_there_is_one_line(two):
    from diffav.photo.detect import detect_person

    path, img, _ = two
    with pytest.raises(InputError, match=r"two\.png: --person 2: the photo has 2 people \(0 to 1, left to right: 0: \["):
        detect_person(img, person=2, where=str(path))
    with pytest.raises(InputError, match=r"two\.png: --person 700, 10, 760, 60: no person found in that box"):
        detect_person(img, person=(700, 10, 760, 60), where=str(path))


def test_parse_person():
    from diffav.photo.people import parse_person

    assert parse_person(None) is None and parse_person("0") == 0 and parse_person(" 2 ") == 2
    assert parse_person("10,20.5,30,40") == (10.0, 20.5, 30.0, 40.0)
    for bad in ("-1", "one", "1,2,3", "1,2,3,x", "30,20,10,40", "1,2,3,nan"):
        with pytest.raises(InputError, match="--person"):
            parse_person(bad)


def test_the_job_says_how_many_and_takes_the_chosen_one(two):
    from diffav.photo.inputs import load_photo
    from diffav.photo.pipeline import PhotoAvatarConfig, gather_evidence

    path, _, truth = two
    photo = load_photo(path)
    for k in (0, 1):
        ev = gather_evidence(photo, PhotoAvatarConfig(photo=str(path), person=str(k)))
        said = [w for w in ev.warnings if "people in the photo" in w]
        assert len(said) == 1, ev.warnings
        box = "[" + ", ".join(str(v) for v in truth[k]) + "]"
        assert f"2 people in the photo; taking person {k} (0 to 1, left to right) at box [" in said[0]
        got = [float(v) for v in said[0].split(f"taking person {k} (0 to 1, left to right) at box [")[1].split("]")[0].split(",")]
        assert _iou(got, truth[k]) > 0.8, (said[0], box)
        assert "--person INDEX" in said[0]
        assert _kp_in(ev.keypoints, truth[k]) and _mask_in(ev.mask, truth[k]) > 0.97
    with pytest.raises(InputError, match="--person must be"):
        PhotoAvatarConfig(photo=str(path), person="left").validate()


def test_person_with_the_users_keypoints_is_refused(two, tmp_path):
    import json

    from diffav.photo.inputs import load_photo
    from diffav.photo.pipeline import PhotoAvatarConfig, gather_evidence

    path, _, _ = two
    kp = tmp_path / "kp.json"
    kp.write_text(json.dumps({"keypoints": [[100.0 + i, 200.0 + i, 1.0] for i in range(17)]}))
    with pytest.raises(InputError, match=r"kp\.json: --person picks among the people MediaPipe finds"):
        gather_evidence(load_photo(path), PhotoAvatarConfig(photo=str(path), keypoints=str(kp), person="0"))


def test_one_person_no_people_warning_and_a_hidden_one_is_warned(tmp_path):
    from PIL import Image

    from diffav.photo.inputs import load_photo
    from diffav.photo.pipeline import PhotoAvatarConfig, gather_evidence

    clean = gather_evidence(load_photo(RYOTA), PhotoAvatarConfig(photo=str(RYOTA)))
    assert not [w for w in clean.warnings if "people in the photo" in w or "hidden" in w], clean.warnings
    img = np.asarray(Image.open(RYOTA).convert("RGB")).copy()
    img[330:470, 150:380] = (200, 60, 40)  # a cart in front of the legs
    path = tmp_path / "cart.png"
    Image.fromarray(img).save(path)
    ev = gather_evidence(load_photo(path), PhotoAvatarConfig(photo=str(path)))
    hidden = [w for w in ev.warnings if "hidden behind something" in w]
    assert len(hidden) == 1 and hidden[0].startswith(str(path)), ev.warnings
    assert "knee" in hidden[0] or "ankle" in hidden[0] or "skeleton" in hidden[0]


def test_hidden_fraction_counts_the_skeleton_off_the_mask():
    from diffav.photo.people import hidden_fraction

    kp = np.zeros((23, 3), np.float32)
    # a stick figure: shoulders at y 40, hips at 100, knees 140, ankles 180; x 40 / 60
    for j, (x, y) in {5: (60, 40), 6: (40, 40), 7: (65, 70), 8: (35, 70), 9: (65, 100), 10: (35, 100), 11: (57, 100),
                      12: (43, 100), 13: (57, 140), 14: (43, 140), 15: (57, 180), 16: (43, 180)}.items():
        kp[j] = (x, y, 1.0)
    mask = np.zeros((200, 100), bool)
    mask[30:190, 25:75] = True
    low, coverage = hidden_fraction(mask, kp)
    assert low == [] and coverage == 1.0
    mask[125:] = False  # the legs below the knee-line hidden
    kp[[15, 16], 2] = 0.1
    low, coverage = hidden_fraction(mask, kp)
    assert low == [15, 16] and 0.6 < coverage < 0.95


def test_a_person_the_whole_photo_segmentation_misses_is_still_listed(two, monkeypatch):
    # Pose's person is always one of the people: when the selfie model sees nobody there, its
    # keypoints' box joins the list (in its left-to-right place).
    from diffav.photo import detect

    _, img, truth = two
    real = detect.segment_people

    def without_the_taller(srgb8):
        p = real(srgb8).copy()
        x0, y0, x1, y1 = truth[1]
        p[y0:y1 + 1, x0:x1 + 1] = 0.0
        return p

    monkeypatch.setattr(detect, "segment_people", without_the_taller)
    det = detect.detect_person(img)
    assert len(det.people) == 2 and det.person == 1, (det.people, det.person)
    assert _iou(det.people[0], truth[0]) > 0.8 and _iou(det.people[1], truth[1]) > 0.6
    assert _kp_in(det.keypoints, truth[1])
