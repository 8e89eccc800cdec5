"""Anny's shipped MPFB2 walk cycle (diffav.anim.walkcycle): reading it, its IK checked by
Anny's own forward kinematics, its gait, its loop, and the ``--repose walk`` hook."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from diffav.errors import InputError

CYCLE = "crappy_experimental_female"
FORWARD = np.array([0.0, -1.0, 0.0])  # Anny's internal front (diffav's +Z)


def anny_bone_heads(body, poses: np.ndarray, shape=None) -> np.ndarray:
    """(N, J, 3) bone heads from Anny's forward kinematics, the deltas built as AnnyBody.forward
    builds them (root delta zeroed), in Anny's internal axes."""
    phen = torch.as_tensor(shape if shape is not None else body.default_shape(1)[0], dtype=body.dtype).reshape(1, -1)
    p = torch.as_tensor(poses, dtype=body.dtype)
    with torch.no_grad():
        return body.bone_heads(p, phen.expand(len(p), -1)).double().numpy()


@pytest.fixture(scope="module")
def walk(body):
    from diffav.anim.walkcycle import walk_cycle_frames

    wf = walk_cycle_frames(body, 16)
    return wf, anny_bone_heads(body, wf.poses)


def test_shipped_cycle_is_found_and_read():
    from diffav.anim.walkcycle import read_walk_cycle, shipped_walk_cycles

    assert CYCLE in shipped_walk_cycles()
    wc = read_walk_cycle(CYCLE)
    assert wc.period == 40 and wc.rig == "default_no_toes"
    assert 0.7 < wc.leg_length < 0.8 and 0.4 < wc.arm_length < 0.5
    f, v = wc.keys[("root", "location")]
    assert f[0] == 0 and f[-1] == 40 and v[-1, 1] - v[0, 1] > 0.7  # the recorded walker travels


# Blender's 'XYZ' Euler mode (MPFB2 sets rotation_mode 'XYZ' and writes ``rotation_euler``):
# X first, then Y, then Z, each about the fixed axes, R = Rz Ry Rx. Worked by hand, following the
# basis vectors (Rx(90) takes y to z and z to -y; Ry(90) takes z to x and x to -z; Rz(90) takes
# x to y and y to -x):
# - (90, 90, 0): x -> x -> -z; y -> z -> x; z -> -y -> -y. Columns (0,0,-1), (1,0,0), (0,-1,0).
#   This is the matrix Blender shows for (90, 90, 0) XYZ (devtalk.blender.org/t/28177). The
#   intrinsic reading (roma's "XYZ", Rx Ry Rz) would give columns (0,1,0), (0,0,1), (1,0,0).
# - (90, 0, 90): x -> x -> y; y -> z -> z; z -> -y -> x. Columns (0,1,0), (0,0,1), (1,0,0).
EULER_BY_HAND = [
    ((90, 90, 0), [[0, 1, 0], [0, 0, -1], [-1, 0, 0]]),
    ((90, 0, 90), [[0, 0, 1], [1, 0, 0], [0, 1, 0]]),
]


@pytest.mark.parametrize("degrees, expected", EULER_BY_HAND)
def test_blender_euler_xyz_matches_rotations_worked_by_hand(degrees, expected):
    from diffav.anim.pose import blender_euler_xyz

    np.testing.assert_allclose(blender_euler_xyz(np.radians(degrees)), expected, atol=1e-12)


def test_mpfb_pose_uses_blenders_euler_order(body):
    """An MPFB2 pose's Euler angles, through mpfb_pose, become B R B^T with R worked by hand."""
    import roma

    from diffav.anim.pose import mpfb_pose

    ix = body.bone_names.index("head")
    with torch.no_grad():
        B = body.rest_model(body.default_shape(1)[:1].to(body.dtype))["rest_bone_poses"][0, ix, :3, :3].double().numpy()
    (degrees, expected), _ = EULER_BY_HAND
    pose = mpfb_pose(body, {"head": list(np.radians(degrees)), "no-such-bone": [1.0, 0.0, 0.0]})
    got = roma.rotvec_to_rotmat(torch.as_tensor(pose[ix], dtype=torch.float64)).numpy()
    # the pose is float32 axis-angle (rounding about 1e-7); the two orders differ by 1 in some entries
    np.testing.assert_allclose(got, B @ np.asarray(expected, float) @ B.T, atol=1e-5)
    assert np.count_nonzero(np.abs(pose).sum(1)) == 1  # unknown bones are skipped


def test_poses_are_finite_and_keep_the_global_orientation(body, walk):
    from diffav.anim.walkcycle import walk_cycle_frames

    wf, _ = walk
    assert wf.poses.shape == (16, body.num_joints, 3) and wf.poses.dtype == np.float32
    assert np.isfinite(wf.poses).all()
    assert np.abs(wf.poses[:, 1:]).max() > 0.3  # it moves
    finger = body.bone_names.index("finger2-1.L")  # a bone the cycle does not drive
    base = np.zeros((body.num_joints, 3), np.float32)
    base[0] = [0.0, 1.2, 0.0]  # turned 69 degrees about +Y
    base[finger] = [0.3, 0.0, 0.0]
    turned = walk_cycle_frames(body, 4, base_pose=base).poses
    plain = walk_cycle_frames(body, 4).poses
    np.testing.assert_allclose(turned[:, 0], np.repeat(base[None, 0], 4, 0), atol=1e-6)
    np.testing.assert_allclose(turned[:, finger], np.repeat(base[None, finger], 4, 0), atol=1e-6)
    others = [j for j in range(1, body.num_joints) if j != finger]
    np.testing.assert_allclose(turned[:, others], plain[:, others], atol=1e-5)


def test_ankles_and_wrists_reach_their_targets_in_annys_own_kinematics(body, walk):
    wf, heads = walk
    ix = {n: i for i, n in enumerate(body.bone_names)}
    for s, side in (("L", "left"), ("R", "right")):
        ankle = np.linalg.norm(heads[:, ix[f"foot.{s}"]] - wf.targets[f"{side}_foot"], axis=1)
        wrist = np.linalg.norm(heads[:, ix[f"wrist.{s}"]] - wf.targets[f"{side}_hand"], axis=1)
        assert ankle.max() < 0.02, f"{side} ankle off its target by {ankle.max():.4f} m"
        assert wrist.max() < 0.02, f"{side} wrist off its target by {wrist.max():.4f} m"
        # The foot targets are not trivially the rest ankle: they sweep a stride.
        sweep = wf.targets[f"{side}_foot"] @ FORWARD
        assert sweep.max() - sweep.min() > 0.3
    assert wf.pelvis_drop.max() < 0.04  # the targets were moved by little, if at all


def test_another_shape_reaches_its_targets(body):
    from diffav.anim.walkcycle import walk_cycle_frames

    shape = np.array([0.0, 0.3, 0.5, 0.8, 0.9, 0.2], np.float32)  # a tall, heavy man
    wf = walk_cycle_frames(body, 6, shape=shape)
    heads = anny_bone_heads(body, wf.poses, shape)
    ix = {n: i for i, n in enumerate(body.bone_names)}
    assert wf.leg_scale > 1.1  # longer legs than the recorded ones: a longer stride
    for s, side in (("L", "left"), ("R", "right")):
        assert np.linalg.norm(heads[:, ix[f"foot.{s}"]] - wf.targets[f"{side}_foot"], axis=1).max() < 0.02


def test_feet_alternate(body, walk):
    _, heads = walk
    ix = {n: i for i, n in enumerate(body.bone_names)}
    lead = (heads[:, ix["foot.L"]] - heads[:, ix["foot.R"]]) @ FORWARD  # > 0: left ahead
    assert lead.max() > 0.15 and lead.min() < -0.15, lead.round(3)
    # Each foot swings forward in the air: higher when ahead-moving than when planted.
    for s in "LR":
        z = heads[:, ix[f"foot.{s}"], 2]
        assert z.max() - z.min() > 0.05


def test_cycle_is_periodic(body, walk):
    from diffav.anim.walkcycle import walk_cycle_frames

    wf = walk_cycle_frames(body, 9, endpoint=True)
    heads = anny_bone_heads(body, wf.poses)
    assert np.abs(heads[0] - heads[-1]).max() < 0.005
    # Looped, the step from the last frame back to the first is like any other (a walk that does
    # not stay in place jumps a stride there, 0.78 m).
    _, heads = walk
    steps = np.linalg.norm(np.diff(heads, axis=0, append=heads[:1]), axis=2).max(1)
    assert steps[-1] < 1.2 * steps[:-1].max(), steps.round(3)


def test_knees_bend_forward_and_elbows_back(body, walk):
    _, heads = walk
    ix = {n: i for i, n in enumerate(body.bone_names)}

    def off_line(a, mid, b):
        u = (heads[:, b] - heads[:, a]) / np.linalg.norm(heads[:, b] - heads[:, a], axis=1, keepdims=True)
        v = heads[:, mid] - heads[:, a]
        return (v - (v * u).sum(1, keepdims=True) * u) @ FORWARD

    for s in "LR":
        knee = off_line(ix[f"upperleg01.{s}"], ix[f"lowerleg01.{s}"], ix[f"foot.{s}"])
        elbow = off_line(ix[f"upperarm01.{s}"], ix[f"lowerarm01.{s}"], ix[f"wrist.{s}"])
        assert knee.min() > 0.02, knee.round(3)
        assert elbow.max() < 0.0, elbow.round(3)


def test_bad_walk_cycle_files(tmp_path):
    import re

    from diffav.anim.walkcycle import read_walk_cycle, shipped_walk_cycles

    bad = tmp_path / "walk.json"
    bad.write_text('{"animation_data": {"root": ')
    with pytest.raises(InputError, match="walk.json") as err:
        read_walk_cycle(bad)
    assert str(bad) in str(err.value)
    bad.write_text(json.dumps({"animation_data": {"root": {"0": {"location": {"values": [0, 0]}}}}}))
    with pytest.raises(InputError, match="IK helper bones"):
        read_walk_cycle(bad)
    with pytest.raises(InputError, match="not found"):
        read_walk_cycle(tmp_path / "nope.json")
    d = json.loads(shipped_walk_cycles()[CYCLE].read_text())
    d["animation_data"]["left_foot_ik"]["5"]["location"]["values"] = [0.0, "x", 0.0]
    bad.write_text(json.dumps(d))
    with pytest.raises(InputError, match=re.escape(f"{bad}: bad walk cycle keys")):
        read_walk_cycle(bad)


def _repose_walk(body, monkeypatch, tmp_path):
    """The poses ``animations`` films for ``--repose walk`` (rendering stubbed out)."""
    import diffav.render.outputs
    from diffav.photo import animate

    seen = {}

    def avatar_vertices(body, avatar, poses, shapes=None):
        seen["poses"] = poses
        return []

    monkeypatch.setattr(animate, "avatar_vertices", avatar_vertices)
    monkeypatch.setattr(animate, "film_frames", lambda *a, **k: [])
    monkeypatch.setattr(diffav.render.outputs, "write_animation", lambda path, frames, fps=12: path)
    pose = np.zeros((body.num_joints, 3), np.float32)
    pose[0] = [0.0, -0.7, 0.0]
    avatar = SimpleNamespace(pose=pose, shape=np.full(6, 0.5, np.float32))
    cfg = SimpleNamespace(animation="gif", views=0, repose="walk", reshape=None, turntable_res=64, spp=1)
    animate.animations(tmp_path, body, avatar, cfg)
    return seen["poses"], pose


def test_repose_walk_plays_the_shipped_cycle(body, monkeypatch, tmp_path):
    from diffav.anim.walkcycle import walk_poses
    from diffav.photo.animate import REPOSE_FRAMES

    poses, pose = _repose_walk(body, monkeypatch, tmp_path)
    assert poses.shape == (REPOSE_FRAMES, body.num_joints, 3)
    np.testing.assert_allclose(poses[:, 0], np.repeat(pose[:1], REPOSE_FRAMES, 0), atol=1e-6)
    np.testing.assert_allclose(poses, walk_poses(body, pose, REPOSE_FRAMES, shape=np.full(6, 0.5, np.float32)), atol=1e-6)


def test_repose_walk_falls_back_to_the_procedural_walk(body, monkeypatch, tmp_path):
    import diffav.anim.walkcycle
    from diffav.anim.pose import walk_cycle

    monkeypatch.setattr(diffav.anim.walkcycle, "shipped_walk_cycles", dict)
    poses, pose = _repose_walk(body, monkeypatch, tmp_path)
    np.testing.assert_allclose(poses, walk_cycle(body, pose), atol=1e-6)
