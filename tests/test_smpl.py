"""SMPL backend on a tiny synthetic SMPL-format model written by the tests themselves."""

from __future__ import annotations

import math
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("smplx")

from diffav.body.base import COCO17_NAMES, PART_NAMES  # noqa: E402
from diffav.body.smpl import (  # noqa: E402
    COCO_BODY_JOINTS,
    HEAD_JOINT,
    JOINT_TO_PART,
    SMPLBody,
    match_uv_faces,
)
from diffav.errors import InputError, MissingDependencyError  # noqa: E402

SMPL_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]
J = 24


def tiny_smpl_arrays(n_vertices: int = 48, num_betas: int = 10, seed: int = 0) -> dict:
    """An SMPL-format model: vertex v belongs to joint v % 24 and sits near it."""
    rng = np.random.default_rng(seed)
    joints = np.zeros((J, 3))
    for i in range(1, J):
        joints[i] = joints[SMPL_PARENTS[i]] + rng.normal(scale=0.15, size=3)
    owner = np.arange(n_vertices) % J
    v_template = joints[owner] + rng.normal(scale=0.03, size=(n_vertices, 3))
    weights = rng.uniform(0.0, 1.0, size=(n_vertices, J)) * 0.3 / J
    weights[np.arange(n_vertices), owner] += 0.7
    weights /= weights.sum(axis=1, keepdims=True)
    J_regressor = np.zeros((J, n_vertices))
    J_regressor[owner, np.arange(n_vertices)] = 1.0
    J_regressor /= J_regressor.sum(axis=1, keepdims=True)
    idx = np.arange(n_vertices)
    f = np.stack([idx, (idx + 1) % n_vertices, (idx + 2) % n_vertices], axis=1)
    kintree = np.stack([np.array(SMPL_PARENTS, dtype=np.int64), np.arange(J)])
    kintree[0, 0] = 4294967295  # as in the official files
    return {
        "v_template": v_template,
        "shapedirs": rng.normal(scale=0.01, size=(n_vertices, 3, num_betas)),
        "posedirs": rng.normal(scale=0.01, size=(n_vertices, 3, 9 * (J - 1))),
        "J_regressor": J_regressor,
        "weights": weights,
        "kintree_table": kintree,
        "f": f.astype(np.uint32),
    }


def write_uv_obj(path: Path, arrays: dict, n_faces: int | None = None, rotate: bool = False):
    """One vt per face corner (every edge a seam): corner c of model face i gets
    (u, v) = ((3 i + c) / 3F, f[i, c] / V). With ``rotate`` the OBJ lists the faces shuffled and
    each starting at another corner (same orientation)."""
    v, f = arrays["v_template"], arrays["f"].astype(np.int64)
    if n_faces is not None:
        f = f[:n_faces]
    F = len(f)
    order = np.random.default_rng(1).permutation(F) if rotate else np.arange(F)
    vt_lines, f_lines = [], []
    for k, i in enumerate(order):
        r = k % 3 if rotate else 0
        corners = [(c + r) % 3 for c in range(3)]
        for c in corners:
            vt_lines.append(f"vt {(3 * i + c) / (3 * F):.8f} {f[i, c] / len(v):.8f}")
        corner_refs = (f"{f[i, c] + 1}/{3 * k + j + 1}" for j, c in enumerate(corners))
        f_lines.append("f " + " ".join(corner_refs))
    v_lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v]
    path.write_text("# tiny uv\n" + "\n".join(v_lines + vt_lines + f_lines) + "\n")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("smpl")
    arrays = tiny_smpl_arrays()
    np.savez(d / "tiny.npz", **arrays)
    write_uv_obj(d / "tiny_uv.obj", arrays)
    return d, arrays


@pytest.fixture(scope="module")
def body(files):
    d, _ = files
    return SMPLBody(d / "tiny.npz", uv_obj=d / "tiny_uv.obj")


@pytest.fixture(scope="module")
def body64(files):
    d, _ = files
    return SMPLBody(d / "tiny.npz", uv_obj=d / "tiny_uv.obj", dtype=torch.float64)


def random_pose(B, scale=0.4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(B, J, 3, generator=g, dtype=torch.float64) * scale


def rot_y(angle):
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=torch.float64)


# ----------------------------------------------------------------------------------- loading


def test_load_and_buffers(body, files):
    _, a = files
    V, F = a["v_template"].shape[0], a["f"].shape[0]
    assert body.num_vertices == V and body.num_joints == 24 and body.shape_dim == 10
    assert body.faces.shape == (F, 3) and body.faces.dtype == torch.int64
    assert body.uv_faces.shape == (F, 3) and body.uv_faces.dtype == torch.int64
    assert body.uv.shape == (3 * F, 2) and body.uv.dtype == torch.float32
    assert body.part_labels.shape == (V,) and body.part_labels.dtype == torch.int64
    assert torch.equal(body.faces, torch.as_tensor(a["f"].astype(np.int64)))
    assert body.joint_names == COCO17_NAMES
    assert torch.equal(body.default_shape(3), torch.zeros(3, 10))
    # Non-persistent buffers: a checkpoint holds none of the model's data.
    assert body.state_dict() == {}
    # Part labels follow the dominant skinning joint.
    expected = torch.as_tensor(JOINT_TO_PART)[torch.arange(V) % 24]
    assert torch.equal(body.part_labels, expected)
    names = [PART_NAMES[int(i)] for i in body.part_labels[:24]]
    assert names[16] == "upper_arm_l" and names[19] == "lower_arm_r" and names[22] == "hand_l"
    assert names[1] == "upper_leg_l" and names[5] == "lower_leg_r" and names[10] == "foot_l"
    assert names[12] == names[15] == "head" and names[0] == names[13] == "torso"
    assert body.face_part_labels().shape == (F,)


def test_uv_from_obj(body, files):
    _, a = files
    F, V = a["f"].shape[0], a["v_template"].shape[0]
    f = a["f"].astype(np.int64)
    assert torch.equal(body.uv_faces, torch.arange(3 * F).view(F, 3))
    uv = body.uv.double().numpy()
    # The written vt of face i corner c is (u, v) = ((3 i + c) / 3F, f[i, c] / V).
    np.testing.assert_allclose(uv[:, 1], (f.reshape(-1) / V), atol=1e-6)
    np.testing.assert_allclose(uv[:, 0], np.arange(3 * F) / (3 * F), atol=1e-6)


def test_uv_obj_with_reordered_faces(files, tmp_path):
    d, a = files
    write_uv_obj(tmp_path / "rot.obj", a, rotate=True)
    ref = SMPLBody(d / "tiny.npz", uv_obj=d / "tiny_uv.obj")
    rot = SMPLBody(d / "tiny.npz", uv_obj=tmp_path / "rot.obj")
    # Same texture coordinate at each (face, corner) although the OBJ lists them differently.
    assert torch.allclose(rot.uv[rot.uv_faces], ref.uv[ref.uv_faces], atol=1e-6)


def test_placeholder_uv(files):
    d, a = files
    b = SMPLBody(d / "tiny.npz")
    assert torch.equal(b.uv_faces, b.faces)
    assert b.uv.shape == (a["v_template"].shape[0], 2)
    assert float(b.uv.min()) >= 0.0 and float(b.uv.max()) <= 1.0
    top = int(np.argmax(a["v_template"][:, 1]))
    assert float(b.uv[top, 1]) == pytest.approx(1.0)


# ----------------------------------------------------------------------------------- forward


def test_rest_pose_is_template(body64, files):
    _, a = files
    out = body64()
    tpl = torch.as_tensor(a["v_template"])
    assert out.vertices.shape == (1, tpl.shape[0], 3) and out.joints.shape == (1, 17, 3)
    assert torch.allclose(out.vertices[0], tpl, atol=1e-12)
    assert torch.allclose(out.rest_vertices[0], tpl, atol=1e-12)
    j = torch.as_tensor(a["J_regressor"]) @ tpl
    assert torch.allclose(out.coco17[0, 5:], j[list(COCO_BODY_JOINTS)], atol=1e-12)
    # No SMPL topology (V != 6890): nose, eyes and ears are the head joint.
    assert torch.allclose(out.coco17[0, :5], j[HEAD_JOINT].expand(5, 3), atol=1e-12)


def test_offsets_zero_pose(body64, files):
    _, a = files
    D = torch.randn(2, a["v_template"].shape[0], 3, dtype=torch.float64) * 0.05
    out = body64(offsets=D)
    tpl = torch.as_tensor(a["v_template"])
    assert torch.allclose(out.vertices, tpl + D, atol=1e-12)
    assert torch.allclose(out.rest_vertices, tpl + D, atol=1e-12)
    assert torch.allclose(out.joints, body64(pose=torch.zeros(2, 24, 3)).joints, atol=1e-12)


def test_joints_do_not_depend_on_offsets(body64, files):
    _, a = files
    pose, shape = random_pose(2), torch.randn(2, 10, dtype=torch.float64)
    D = torch.randn(2, a["v_template"].shape[0], 3, dtype=torch.float64) * 0.05
    with_d = body64(pose, shape, D)
    without = body64(pose, shape)
    assert torch.allclose(with_d.joints, without.joints, atol=1e-12)
    assert not torch.allclose(with_d.vertices, without.vertices, atol=1e-3)


def test_global_rotation_about_y(body64, files):
    _, a = files
    tpl = torch.as_tensor(a["v_template"])
    pose = torch.zeros(1, 24, 3, dtype=torch.float64)
    pose[0, 0, 1] = math.pi / 2
    D = torch.randn(1, tpl.shape[0], 3, dtype=torch.float64) * 0.05
    transl = torch.tensor([[0.5, -0.25, 2.0]], dtype=torch.float64)
    out = body64(pose, offsets=D, transl=transl)
    R = rot_y(math.pi / 2)
    z_axis = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    assert torch.allclose(R @ z_axis, torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))  # +Z->+X
    root = torch.as_tensor(a["J_regressor"][0]) @ tpl
    # SMPL rotates about the root (pelvis) joint; offsets rotate with the body.
    expected = (tpl + D[0] - root) @ R.T + root + transl
    assert torch.allclose(out.vertices[0], expected, atol=1e-6)
    rest = body64(transl=transl).joints
    assert torch.allclose(out.joints[0], (rest[0] - transl - root) @ R.T + root + transl, atol=1e-6)


def test_matches_smplx_reference(body, files):
    """Without offsets the result is smplx's own SMPL layer on the same arrays."""
    import smplx
    from smplx.utils import Struct

    _, a = files
    ids = {"nose": 0, "reye": 1, "leye": 2, "rear": 3, "lear": 4}
    ref = smplx.SMPL(
        model_path="unused", data_struct=Struct(**a), num_betas=10, batch_size=2, vertex_ids=ids,
        use_hands=False, use_feet_keypoints=False,
    )  # fmt: skip
    pose = random_pose(2).float()
    shape = torch.randn(2, 10)
    transl = torch.randn(2, 3)
    out = body(pose, shape, transl=transl)
    r = ref(
        betas=shape, global_orient=pose[:, 0], body_pose=pose[:, 1:].reshape(2, -1), transl=transl
    )
    assert torch.allclose(out.vertices, r.vertices, atol=1e-5)
    assert torch.allclose(out.coco17[:, 5:], r.joints[:, list(COCO_BODY_JOINTS)], atol=1e-5)


def test_batched_equals_separate(body64, files):
    _, a = files
    pose, shape = random_pose(2, seed=3), torch.randn(2, 10, dtype=torch.float64)
    D = torch.randn(2, a["v_template"].shape[0], 3, dtype=torch.float64) * 0.05
    transl = torch.randn(2, 3, dtype=torch.float64)
    both = body64(pose, shape, D, transl)
    for i in range(2):
        one = body64(pose[i : i + 1], shape[i : i + 1], D[i : i + 1], transl[i : i + 1])
        for name in ("vertices", "rest_vertices", "joints"):
            assert torch.allclose(getattr(both, name)[i : i + 1], getattr(one, name), atol=1e-12)
    # (B, 72) poses are accepted too.
    flat = body64(pose.reshape(2, 72), shape)
    assert torch.allclose(flat.vertices, body64(pose, shape).vertices)


def test_gradcheck(body64, files):
    _, a = files
    V = a["v_template"].shape[0]
    pose = (random_pose(1, seed=5) + 0.1).requires_grad_()
    shape = torch.randn(1, 10, dtype=torch.float64, requires_grad=True)
    D = (torch.randn(1, V, 3, dtype=torch.float64) * 0.05).requires_grad_()

    def f(p, s, d):
        out = body64(p, s, d)
        return out.vertices, out.joints

    assert torch.autograd.gradcheck(f, (pose, shape, D), eps=1e-6, atol=1e-5)
    # And every input actually receives a non-zero gradient.
    out = body64(pose, shape, D)
    (out.vertices.square().sum() + out.joints.sum()).backward()
    for t in (pose, shape, D):
        assert t.grad is not None and float(t.grad.abs().sum()) > 0


def test_smpl_topology_face_keypoints(tmp_path):
    """With SMPL's 6890 vertices, nose/eyes/ears are smplx's vertices, posed without offsets."""
    a = tiny_smpl_arrays(n_vertices=6890, num_betas=2)
    a["posedirs"] = np.zeros((6890, 3, 207), dtype=np.float32)
    np.savez(tmp_path / "full.npz", **a)
    b = SMPLBody(tmp_path / "full.npz", dtype=torch.float64)
    assert b.shape_dim == 2
    pose = random_pose(1, seed=7)
    D = torch.randn(1, 6890, 3, dtype=torch.float64) * 0.05
    out, plain = b(pose, offsets=D), b(pose)
    ids = [332, 2800, 6260, 583, 4071]  # nose, left eye, right eye, left ear, right ear
    assert torch.allclose(out.coco17[0, :5], plain.vertices[0, ids], atol=1e-12)
    assert torch.allclose(out.joints, plain.joints, atol=1e-12)


# ----------------------------------------------------------------------------------- errors


def _raises_naming(path, *args, match=None, **kwargs):
    with pytest.raises(InputError) as info:
        SMPLBody(*args, **kwargs)
    assert str(path) in str(info.value)
    if match:
        assert match in str(info.value)
    return str(info.value)


def test_missing_file(tmp_path):
    _raises_naming(tmp_path / "nope.npz", tmp_path / "nope.npz", match="not found")


def test_pkl_refused(tmp_path, files):
    _, a = files
    p = tmp_path / "SMPL_NEUTRAL.pkl"
    p.write_bytes(pickle.dumps(dict(a)))
    msg = _raises_naming(p, p, match="np.savez")
    assert ".npz" in msg
    # A folder whose model is only a .pkl gets the same advice.
    _raises_naming(p, tmp_path, match="np.savez")
    # A pickle disguised as .npz is not unpickled either.
    q = tmp_path / "disguised.npz"
    q.write_bytes(pickle.dumps(dict(a)))
    _raises_naming(q, q, match="np.savez")


def test_folder_with_npz(tmp_path, files):
    _, a = files
    np.savez(tmp_path / "SMPL_FEMALE.npz", **a)
    assert SMPLBody(tmp_path, gender="female").num_vertices == a["v_template"].shape[0]
    _raises_naming(tmp_path, tmp_path, gender="male", match="SMPL_MALE.npz")


def test_corrupt_npz(tmp_path):
    p = tmp_path / "corrupt.npz"
    p.write_bytes(np.random.default_rng(0).bytes(4096))
    _raises_naming(p, p)
    q = tmp_path / "truncated.npz"
    np.savez(q, **tiny_smpl_arrays())
    q.write_bytes(q.read_bytes()[:2000])
    _raises_naming(q, q)


def test_npz_missing_array(tmp_path, files):
    _, a = files
    p = tmp_path / "no_jreg.npz"
    np.savez(p, **{k: v for k, v in a.items() if k != "J_regressor"})
    _raises_naming(p, p, match="J_regressor")


def test_npz_bad_arrays(tmp_path, files):
    _, a = files
    p = tmp_path / "bad_shape.npz"
    np.savez(p, **{**a, "weights": a["weights"][:, :10]})
    _raises_naming(p, p, match="weights")
    q = tmp_path / "object.npz"
    obj = np.empty(1, dtype=object)
    obj[0] = {"x": 1}
    np.savez(q, **{**a, "J_regressor": obj})
    _raises_naming(q, q, match="J_regressor")
    r = tmp_path / "bad_faces.npz"
    np.savez(r, **{**a, "f": a["f"].astype(np.int64) + 1000})
    _raises_naming(r, r, match="f has vertex indices")


def test_uv_obj_mismatch(tmp_path, files):
    d, a = files
    short = tmp_path / "short.obj"
    write_uv_obj(short, a, n_faces=len(a["f"]) - 1)
    _raises_naming(short, d / "tiny.npz", uv_obj=short, match="faces")
    other = tmp_path / "other.obj"
    b = dict(a, f=a["f"][:, ::-1].copy())  # same count, flipped orientation
    write_uv_obj(other, b)
    _raises_naming(other, d / "tiny.npz", uv_obj=other, match="do not match")
    novt = tmp_path / "novt.obj"
    novt.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    _raises_naming(novt, d / "tiny.npz", uv_obj=novt)
    missing = tmp_path / "missing.obj"
    _raises_naming(missing, d / "tiny.npz", uv_obj=missing, match="not found")


def test_match_uv_faces_identity():
    f = np.array([[0, 1, 2], [2, 3, 0]])
    uf = np.array([[5, 6, 7], [8, 9, 10]])
    assert np.array_equal(match_uv_faces(Path("x.obj"), f, f, uf), uf)
    # Reordered and rotated OBJ faces map back onto the model's face order and corners.
    f_obj = np.array([[3, 0, 2], [1, 2, 0]])
    uf_obj = np.array([[9, 10, 8], [6, 7, 5]])
    assert np.array_equal(match_uv_faces(Path("x.obj"), f, f_obj, uf_obj), uf)


def test_missing_smplx(monkeypatch, files):
    d, _ = files
    monkeypatch.setitem(sys.modules, "smplx", None)
    with pytest.raises(MissingDependencyError, match="diffav\\[smpl\\]"):
        SMPLBody(d / "tiny.npz")
