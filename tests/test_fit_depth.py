"""The body in depth (issue 23): the focal length when the photo gives none, and what keeps the
fit's scale and distance honest."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest


@pytest.mark.parametrize("value", [0, -35, 3.5, 65000])
def test_nonsense_exif_focal_is_ignored_with_a_warning(tmp_path, caplog, value):
    """An EXIF 35 mm-equivalent focal length no lens has (0, negative, below 5 mm, huge) is not
    used: the photo has no focal length (the default's then), and a warning names the file."""
    from PIL import Image

    from diffav.photo.inputs import load_photo

    ex = Image.Exif()
    ex.get_ifd(0x8769)[0xA405] = value
    path = tmp_path / "f.jpg"
    Image.fromarray(np.full((300, 400, 3), 90, np.uint8)).save(path, exif=ex)
    with caplog.at_level(logging.WARNING, logger="diffav.photo.inputs"):
        photo = load_photo(path)
    assert photo.focal_35mm is None
    warned = [r.getMessage() for r in caplog.records if "EXIF" in r.getMessage()]
    assert len(warned) == 1 and str(path) in warned[0] and "ignored" in warned[0]


def test_a_real_exif_focal_is_kept_without_a_warning(tmp_path, caplog):
    from PIL import Image

    from diffav.photo.inputs import load_photo

    ex = Image.Exif()
    ex.get_ifd(0x8769)[0xA405] = 26
    path = tmp_path / "f.jpg"
    Image.fromarray(np.full((300, 400, 3), 90, np.uint8)).save(path, exif=ex)
    with caplog.at_level(logging.WARNING, logger="diffav.photo.inputs"):
        assert load_photo(path).focal_35mm == 26
    assert not [r for r in caplog.records if "EXIF" in r.getMessage()]


def test_standing_height_is_the_rest_mesh_extent(body):
    """StandingHeight (a few blended vertices) equals the rest mesh's vertical extent across
    phenotypes, with gradients; float32 blends of metre-sized sums round at about 1e-6 m."""
    import torch

    from diffav.fit.skinning import StandingHeight

    height = StandingHeight(body)
    rng = np.random.default_rng(3)
    shape = torch.tensor(np.vstack([rng.uniform(0, 1, (6, 6)), np.zeros((1, 6)), np.ones((1, 6))]), dtype=body.dtype)
    with torch.no_grad():
        rest = body(shape=shape).rest_vertices
    extent = rest[..., 1].max(1).values - rest[..., 1].min(1).values
    torch.testing.assert_close(height(shape), extent, rtol=0, atol=2e-5)
    s = torch.full((1, 6), 0.5, dtype=body.dtype, requires_grad=True)
    height(s).sum().backward()
    assert s.grad[0, 4] > 0  # the height phenotype makes the body taller


def test_baked_focal_length_keeps_the_projection(body):
    """A focal length the fit changed (log_focal) and then made the given one (bake_focal)
    projects the body's joints where it did, and the camera keeps the body's image size when
    only log_focal moves (the depth moves with it)."""
    import torch

    from diffav.photo.fit import FitConfig, _Objective, project
    from diffav.photo.prior import FitState, PhotoSpace

    space = PhotoSpace(body)
    K = np.array([[300.0, 0, 127.5], [0, 300.0, 127.5], [0, 0, 1]])
    kp = np.zeros((len(body.joint_names), 3), np.float32)
    obj = _Objective(body, space, kp, K, 200.0, FitConfig(), focal_35mm=42.0)
    st = FitState.initial(body.shape_dim, 0.2, (0.01, -0.02), 3.0, dtype=body.dtype)
    st.log_focal.fill_(0.3)
    with torch.no_grad():
        joints = obj.joints(st)
        before = project(joints, obj.intrinsics(st), *space.camera_rt(st))
        st0 = st.detached()
        st0.log_focal.zero_()
        near = project(joints, obj.intrinsics(st0), *space.camera_rt(st0))
    K2 = obj.bake_focal(st)
    assert float(st.log_focal) == 0 and K2[0, 0] == pytest.approx(300 * math.exp(0.3)) and K2[0, 2] == 127.5
    with torch.no_grad():
        after = project(joints, obj.intrinsics(st), *space.camera_rt(st))
    torch.testing.assert_close(after, before, rtol=0, atol=1e-3)
    # a longer lens from farther: the same size in the image up to the body's depth relief (~1 %)
    spread = (before - before.mean(0)).norm(dim=-1).mean() / (near - near.mean(0)).norm(dim=-1).mean()
    assert abs(float(spread) - 1) < 0.02


def _framed_keypoints(body, seed: int, index: int, fov: float, res: int):
    """A generated subject's keypoints, projected by the synthetic photo's camera
    (:func:`diffav.photo.synthetic.synthetic_photo`'s framing) of horizontal field of view
    ``fov`` degrees. Returns (keypoints (K, 3), camera)."""
    from dataclasses import replace

    import torch

    from diffav.data.synth.config import get_preset
    from diffav.data.synth.generate import generate_subject
    from diffav.render.camera import orbit_camera
    from diffav.render.framing import FRONTAL_MARGIN, ORBIT_ELEVATION, framing

    subj = generate_subject(body, seed, index, get_preset("default"), uv_res=32, texture_res=32)
    v = subj.scan.vertices
    rig = replace(framing(v.min(0), v.max(0), fov=fov), margin=FRONTAL_MARGIN, elevation=ORBIT_ELEVATION)
    cam = orbit_camera(0.0, res, res, rig, "photo")
    with torch.no_grad():
        j = body(pose=torch.from_numpy(subj.pose)[None].to(body.dtype), shape=torch.from_numpy(subj.shape)[None].to(body.dtype)).joints[0]
    px, _ = cam.project(j.cpu().numpy().astype(np.float64))
    return np.concatenate([px, np.ones((len(px), 1))], 1).astype(np.float32), cam


@pytest.mark.xfail(strict=True, reason="one frontal photo does not pin the focal length: with exact keypoints the residual "
                   "is flat to < 0.05 px over 26-60 mm and the fit drifts to shorter focals (issue 23 report)")
def test_focal_without_exif_is_estimated_within_ten_percent(body):
    """Generated photos taken with 30, 40 and 55 degree fields of view, the keypoints exact, no
    EXIF: the focal length the keypoint fit estimates (fit_body(estimate_focal=True), from the
    default's 42 mm) is within 10 % of the truth."""
    from diffav.photo.fit import FitConfig, fit_body

    res = 96
    cfg = FitConfig(camera_iters=40, keypoint_iters=100, silhouette_iters=0)
    errors = []
    for fov in (30.0, 40.0, 55.0):
        kp, cam = _framed_keypoints(body, 31, 0, fov, res)
        f0 = 42.0 * math.hypot(res, res) / math.hypot(36, 24)
        K = np.array([[f0, 0, (res - 1) / 2], [0, f0, (res - 1) / 2], [0, 0, 1.0]])
        fit = fit_body(body, kp, K, res, res, None, [], cfg, estimate_focal=True)
        errors.append(fit.camera.K[0, 0] / cam.K[0, 0] - 1)
    assert max(abs(e) for e in errors) <= 0.10, errors


@pytest.mark.usefixtures("one_torch_thread")
def test_wrists_in_front_of_the_thighs_stay_inside_the_torso(body, backend):
    """A body with its hands in front of its thighs, the arms' keypoints not seen (confidence 0,
    as for hands in pockets): the fit to the mask and the other keypoints puts the wrists inside
    the trunk's silhouette (torso and thighs, the arms left out), not out at Anny's rest pose."""
    import cv2
    import torch

    from diffav.body.base import PART_NAMES
    from diffav.photo.fit import FitConfig, body_surface, fit_body
    from diffav.photo.prior import BALL, HINGE, FitState, PhotoSpace
    from diffav.render.camera import RigConfig, orbit_camera

    space = PhotoSpace(body)
    names = body.joint_names
    ball, hinge = [n for n, *_ in BALL], [n for n, *_ in HINGE]
    st = FitState.initial(body.shape_dim, 0.0, dtype=body.dtype)
    # arms down by the sides and a little forward, elbows barely bent: wrists in front of the thighs
    st.ball[ball.index("upperarm.L")] = torch.tensor([-0.1, 0.0, -0.85])
    st.ball[ball.index("upperarm.R")] = torch.tensor([-0.1, 0.0, 0.85])
    st.hinge[hinge.index("elbow.L")] = st.hinge[hinge.index("elbow.R")] = 0.1
    with torch.no_grad():
        out = body(pose=space.pose(st), shape=space.shape(st))
    v, j = out.vertices[0].numpy().astype(np.float64), out.joints[0].numpy().astype(np.float64)
    res = 128
    lo, hi = v.min(0), v.max(0)
    rig = RigConfig(target=tuple(((lo + hi) / 2).tolist()), subject_height=float(hi[1] - lo[1]), fov_x_deg=40.0, margin=0.2,
                    elevation=0.1)
    cam = orbit_camera(0.0, res, res, rig, "photo")
    mask = body_surface(v.astype(np.float32), body, cam).mask
    # the trunk's silhouette: its faces filled in the image, the arms (which cover it) left out
    trunk_parts = [PART_NAMES.index(p) for p in ("torso", "upper_leg_l", "upper_leg_r")]
    pv, _ = cam.project(v)
    trunk = np.zeros((res, res), np.uint8)
    for f in body.faces.numpy()[np.isin(body.face_part_labels().numpy(), trunk_parts)]:
        cv2.fillConvexPoly(trunk, np.round(pv[f] * 16).astype(np.int32), 1, lineType=cv2.LINE_8, shift=4)
    px, _ = cam.project(j)
    kp = np.concatenate([px, np.ones((len(px), 1))], 1).astype(np.float32)
    wrists = [names.index(n) for n in ("left_wrist", "right_wrist")]
    kp[wrists + [names.index(n) for n in ("left_elbow", "right_elbow")], 2] = 0.0
    assert all(trunk[round(px[k, 1]), round(px[k, 0])] for k in wrists)  # the truth's are inside
    fit = fit_body(body, kp, cam.K.copy(), res, res, mask, [], FitConfig(keypoint_iters=150, silhouette_iters=10, silhouette_res=96))
    fpx, _ = fit.camera.project(fit.joints.astype(np.float64))
    # inside, with a pixel's slack for the trunk's rasterised edge
    grown = cv2.dilate(trunk, np.ones((3, 3), np.uint8)).astype(bool)
    inside = [bool(grown[round(fpx[k, 1]), round(fpx[k, 0])]) if (fpx[k] >= 0).all() and (fpx[k] < res - 0.5).all() else False
              for k in wrists]
    assert all(inside), (fpx[wrists], px[wrists])


def test_world_landmarks_say_which_arm_is_forward(body):
    """Seen from the front, the left arm swung forward and the right one back: the keypoint fit
    with MediaPipe-style world landmarks (the true joints in the camera's axes, hip-centred,
    2 cm noise; 3 px noise on the 2D keypoints) puts the left wrist nearer the camera than its
    shoulder and the right one farther, each wrist's depth within 5 cm of the truth's. Without
    the term these 2D keypoints tell the order too here (perspective, 2.9 m away), less
    steadily: wrist-depth errors 0.01 / 0.03 m at these iterations, 0.08 / 0.08 m at the
    default 60 + 200 (with the term 0.01 / 0.02 and 0.00 / 0.02 m); not asserted."""
    import torch

    from diffav.photo.detect import MEDIAPIPE_TO_KEYPOINTS
    from diffav.photo.fit import FitConfig, fit_body
    from diffav.photo.prior import BALL, HINGE, FitState, PhotoSpace
    from diffav.render.camera import RigConfig, orbit_camera

    space = PhotoSpace(body)
    names = body.joint_names
    ball, hinge = [n for n, *_ in BALL], [n for n, *_ in HINGE]
    st = FitState.initial(body.shape_dim, 0.0, dtype=body.dtype)
    st.ball[ball.index("upperarm.L")] = torch.tensor([-0.7, 0.0, -0.5])  # -x: forward
    st.ball[ball.index("upperarm.R")] = torch.tensor([0.7, 0.0, 0.5])
    st.hinge[hinge.index("elbow.L")] = st.hinge[hinge.index("elbow.R")] = 0.05
    with torch.no_grad():
        out = body(pose=space.pose(st), shape=space.shape(st))
    v, j = out.vertices[0].numpy().astype(np.float64), out.joints[0].numpy().astype(np.float64)
    res = 128
    lo, hi = v.min(0), v.max(0)
    rig = RigConfig(target=tuple(((lo + hi) / 2).tolist()), subject_height=float(hi[1] - lo[1]), fov_x_deg=40.0, margin=0.2,
                    elevation=0.1)
    cam = orbit_camera(0.0, res, res, rig, "photo")
    px, _ = cam.project(j)
    kp = np.concatenate([px + np.random.default_rng(5).normal(0, 3.0, px.shape), np.ones((len(px), 1))], 1).astype(np.float32)
    jc = j @ cam.R.T + cam.t
    hips = jc[[names.index("left_hip"), names.index("right_hip")]].mean(0)
    world, vis = np.zeros((33, 3)), np.zeros(33)
    noise = np.random.default_rng(0).normal(0, 0.02, (len(names), 3))
    for k, m in enumerate(MEDIAPIPE_TO_KEYPOINTS):
        if m >= 0:
            world[m], vis[m] = jc[k] - hips + noise[k], 0.9

    def wrist_depths(joints, R, t):  # wrist minus shoulder, camera z (negative: nearer the camera)
        c = joints.astype(np.float64) @ R.T + t
        return np.array([c[names.index(f"{s}_wrist"), 2] - c[names.index(f"{s}_shoulder"), 2] for s in ("left", "right")])

    truth = wrist_depths(j, cam.R, cam.t)
    assert truth[0] < -0.3 and truth[1] > 0.1
    cfg = FitConfig(camera_iters=40, keypoint_iters=150, silhouette_iters=0)
    fits = {w: fit_body(body, kp, cam.K.copy(), res, res, None, [], FitConfig(**{**cfg.__dict__, "world_weight": w}), world_landmarks=world,
                        world_visibility=vis) for w in (1.0,)}
    depth = {w: wrist_depths(f.joints, f.camera.R, f.camera.t) for w, f in fits.items()}
    assert depth[1.0][0] < 0 < depth[1.0][1], depth
    err = {w: np.abs(d - truth) for w, d in depth.items()}
    assert err[1.0].max() < 0.05, err
