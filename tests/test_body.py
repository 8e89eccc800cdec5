import math

import numpy as np
import pytest
import torch

from diffav.body import COCO17_NAMES, PART_NAMES

# Float comparisons: make test runs these again under torch's scalar kernels (ATEN_CPU_CAPABILITY=default).
pytestmark = pytest.mark.float_sensitive


def test_topology_and_buffers(body):
    assert body.faces.shape == (27420, 3) and body.faces.dtype == torch.int64
    assert body.uv.shape == (21334, 2) and body.uv_faces.shape == body.faces.shape
    assert body.part_labels.shape == (body.num_vertices,)
    assert set(body.part_labels.unique().tolist()) == set(range(1, len(PART_NAMES)))
    assert body.joint_names[:17] == COCO17_NAMES
    assert 0 <= float(body.uv.min()) and float(body.uv.max()) <= 1
    # Buffers are not persistent: checkpoints of models holding a body stay small.
    assert body.state_dict() == {}


def test_rest_body_is_upright_facing_plus_z_in_metres(body):
    out = body()
    v = out.vertices[0]
    height = float(v[:, 1].max() - v[:, 1].min())
    assert 1.5 < height < 1.8
    j = dict(zip(body.joint_names, out.joints[0]))
    assert j["nose"][1] > j["left_hip"][1] > j["left_ankle"][1]  # Y up
    assert j["nose"][2] > 0.05  # nose in front of the body centre: facing +Z
    assert j["left_shoulder"][0] > 0 > j["right_shoulder"][0]  # the person's left is +X


def test_parts_sit_where_they_should(body):
    out = body()
    v = out.vertices[0]
    mean_y = {n: float(v[body.part_labels == i, 1].mean()) for i, n in enumerate(PART_NAMES) if i}
    assert mean_y["head"] > mean_y["torso"] > mean_y["upper_leg_l"] > mean_y["lower_leg_l"] > mean_y["foot_l"]
    left = v[body.part_labels == PART_NAMES.index("hand_l"), 0].mean()
    assert left > 0.3


def test_offsets_are_added_in_rest_pose(body):
    D = torch.zeros(1, body.num_vertices, 3)
    D[..., 2] = 0.01
    base, moved = body(), body(offsets=D)
    torch.testing.assert_close(moved.rest_vertices - base.rest_vertices, D, atol=1e-6, rtol=0)
    # Skinning weights sum to one, so a uniform offset survives skinning in the zero pose, up to
    # the few-degree bone rotations Anny's zero pose has relative to its template.
    torch.testing.assert_close(moved.vertices - base.vertices, D, atol=1e-3, rtol=0)
    assert float((moved.vertices - base.vertices - D).norm(dim=-1).mean()) < 3e-4
    # Clothing offsets never move the skeleton's keypoints.
    torch.testing.assert_close(moved.joints, base.joints)


def test_global_orientation_and_translation(body):
    pose = body.rest_pose()
    pose[0, 0, 1] = math.pi / 2  # 90 degrees about +Y
    t = torch.tensor([[0.1, 0.2, 0.3]])
    base, turned = body(), body(pose=pose, transl=t)
    R = torch.tensor([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])
    torch.testing.assert_close(turned.vertices[0], base.vertices[0] @ R.T + t, atol=1e-5, rtol=0)


def test_batched_equals_single(body):
    g = torch.Generator().manual_seed(0)
    shape = torch.rand(2, 6, generator=g)
    pose = 0.2 * torch.randn(2, body.num_joints, 3, generator=g)
    both = body(pose, shape)
    for i in range(2):
        one = body(pose[i : i + 1], shape[i : i + 1])
        torch.testing.assert_close(both.vertices[i], one.vertices[0], atol=1e-5, rtol=0)
        torch.testing.assert_close(both.joints[i], one.joints[0], atol=1e-5, rtol=0)


def test_shape_changes_height(body):
    tall = torch.full((1, 6), 0.5)
    tall[0, 4] = 1.0
    short = tall.clone()
    short[0, 4] = 0.0
    h = [float(np.ptp(body(shape=s).vertices[0, :, 1].numpy())) for s in (short, tall)]
    assert h[1] > h[0] + 0.1


def test_gradcheck_pose_shape_offsets(body64):
    """float64 finite differences through a few pose, shape and offset parameters."""
    b = body64
    sel = torch.tensor([0, 500, 5000, 12000])
    bone = b.bone_names.index("lowerarm01.L")

    def f(angle, shape, d):
        pose = torch.zeros(1, b.num_joints, 3, dtype=torch.float64)
        pose = pose.index_put((torch.tensor([0]), torch.tensor([bone])), angle[None])
        offsets = torch.zeros(1, b.num_vertices, 3, dtype=torch.float64)
        offsets = offsets.index_put((torch.zeros_like(sel), sel), d.expand(len(sel), 3))
        out = b(pose=pose, shape=shape, offsets=offsets)
        return out.vertices[0, sel].sum(0), out.joints[0, 9]

    angle = torch.tensor([0.1, 0.2, -0.1], dtype=torch.float64, requires_grad=True)
    shape = torch.full((1, 6), 0.45, dtype=torch.float64, requires_grad=True)
    d = torch.tensor([0.01, -0.02, 0.005], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(f, (angle, shape, d), eps=1e-6, atol=1e-5, rtol=1e-3)


def test_bad_shapes_raise(body):
    with pytest.raises(ValueError, match="shape"):
        body(shape=torch.zeros(1, 3))
    with pytest.raises(ValueError, match="pose"):
        body(pose=torch.zeros(1, 5, 3))
    with pytest.raises(ValueError, match="offsets"):
        body(offsets=torch.zeros(1, 10, 3))
    with pytest.raises(ValueError, match="batch"):
        body(pose=torch.zeros(2, body.num_joints, 3), shape=torch.full((3, 6), 0.5))


def test_facing_yaw_reads_the_turn_about_the_vertical_only():
    """facing_yaw: a turn about +Y by a is yaw a (wrapped to (-pi, pi]); a tilt about X or Z on
    top leaves the yaw where the front points, and the rest pose faces +Z (yaw 0)."""
    import roma

    from diffav.body.posing import facing_yaw

    assert facing_yaw(np.zeros(3, np.float32)) == 0.0
    for a in (-2.5, -0.3, 0.7, 3.0):
        assert facing_yaw([0.0, a, 0.0]) == pytest.approx(a, abs=1e-12)
        tilt = roma.rotvec_to_rotmat(torch.tensor([0.4, 0.0, 0.0], dtype=torch.float64))  # nod about X first
        root = roma.rotmat_to_rotvec(roma.rotvec_to_rotmat(torch.tensor([0.0, a, 0.0], dtype=torch.float64)) @ tilt)
        assert facing_yaw(root.numpy()) == pytest.approx(a, abs=1e-9)
    assert facing_yaw([0.0, 4.0, 0.0]) == pytest.approx(4.0 - 2 * math.pi, abs=1e-12)
