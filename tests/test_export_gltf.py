"""The rigged glTF avatar: the skin it writes deforms the mesh as Anny does (checked by skinning
the file's own data with a naive reference), the weights and rotations are what glTF demands,
clips loop, bad clips are refused before anything is written, and the Khronos glTF validator
reports no error and no warning."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from diffav.avatar.export import Clip, export_glb, glb_bytes
from diffav.avatar.gltf import accessor_array, read_glb
from diffav.avatar.skin import four_weights
from diffav.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
VALIDATOR = ROOT / "tools" / "node" / "validate_gltf.js"
R = 32  # UV resolution of the test maps: the export cost is in the skeleton, not the maps


def _pose(body) -> np.ndarray:
    """(J, 3) a pose that moves the root, a spine bone, an arm and a knee."""
    ix = {n: i for i, n in enumerate(body.bone_names)}
    pose = np.zeros((body.num_joints, 3), np.float32)
    pose[0] = (0.1, 0.5, 0.05)
    pose[ix["spine03"]] = (0.1, -0.2, 0.1)
    pose[ix["upperarm01.L"]] = (0.2, 0.4, -0.6)
    pose[ix["lowerleg01.R"]] = (0.8, 0.0, 0.0)
    return pose


@pytest.fixture(scope="module")
def avatar(body):
    from diffav.avatar import assemble_avatar
    from diffav.completion.model import Completion

    rng = np.random.default_rng(0)
    disp = torch.zeros(3, R, R)
    disp[2] = 0.01  # 1 cm along the normals: the clothing the skin must carry
    c = Completion(torch.from_numpy(rng.uniform(0, 1, (3, R, R)).astype(np.float32)),
                   torch.ones(R, R, dtype=torch.int64), torch.zeros(3, R, R), disp)
    return assemble_avatar(body, c, shape=np.array([0.3, 0.6, 0.5, 0.7, 0.4, 0.5], np.float32), pose=_pose(body), texture_size=64)


@pytest.fixture(scope="module")
def clip(body):
    """Three keys: the fitted pose, a bent elbow and neck, the fitted pose again."""
    ix = {n: i for i, n in enumerate(body.bone_names)}
    p0 = _pose(body)
    p1 = p0.copy()
    p1[ix["lowerarm01.L"]] = (0.0, 0.0, 1.2)
    p1[ix["neck01"]] = (0.3, 0.0, 0.0)
    return Clip("bend", np.stack([p0, p1, p0]), fps=4.0)


@pytest.fixture(scope="module")
def glb(avatar, body, clip):
    return glb_bytes(avatar, body=body, clips=[clip])


def _quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _node_worlds(gltf: dict, overrides: dict | None = None) -> dict[int, np.ndarray]:
    """World matrices of every node from its TRS (``overrides``: {(node, path): value})."""
    overrides = overrides or {}
    out = {}

    def visit(n, parent):
        nd = gltf["nodes"][n]
        local = np.eye(4)
        local[:3, :3] = _quat_to_rotmat(np.asarray(overrides.get((n, "rotation"), nd.get("rotation", [0, 0, 0, 1])), np.float64))
        local[:3, 3] = overrides.get((n, "translation"), nd.get("translation", [0, 0, 0]))
        out[n] = parent @ local
        for c in nd.get("children", []):
            visit(c, out[n])

    for n in gltf["scenes"][gltf["scene"]]["nodes"]:
        visit(n, np.eye(4))
    return out


def _skin_glb(data: bytes, key: tuple[int, int] | None = None) -> np.ndarray:
    """(V, 3) the file's mesh as a glTF viewer skins it (float64), in the scene's pose or at
    key ``(animation, key index)``: sum_i w_i J_i IBM_i v."""
    gltf, binary = read_glb(data)
    prim = gltf["meshes"][0]["primitives"][0]
    a = {k: accessor_array(gltf, binary, i) for k, i in prim["attributes"].items()}
    overrides = {}
    if key is not None:
        anim = gltf["animations"][key[0]]
        for ch in anim["channels"]:
            out = accessor_array(gltf, binary, anim["samplers"][ch["sampler"]]["output"])
            overrides[(ch["target"]["node"], ch["target"]["path"])] = out[key[1]].astype(np.float64)
    worlds = _node_worlds(gltf, overrides)
    skin = gltf["skins"][0]
    ibm = accessor_array(gltf, binary, skin["inverseBindMatrices"]).astype(np.float64)
    S = np.stack([worlds[j] for j in skin["joints"]]) @ ibm
    v = np.concatenate([a["POSITION"].astype(np.float64), np.ones((len(a["POSITION"]), 1))], 1)
    return np.einsum("vk,vkij,vj->vi", a["WEIGHTS_0"].astype(np.float64), S[a["JOINTS_0"].astype(np.int64)], v)[:, :3]


def _anny_four_weights(body, avatar, pose: np.ndarray) -> np.ndarray:
    """(V, 3) the avatar in ``pose`` by Anny's own bone transforms, with the 4-weight skin the
    file stores: the reference the file's skinning must reproduce (float64)."""
    import roma

    m = body._anny
    with torch.no_grad():
        rest = body.rest_model(torch.as_tensor(avatar.shape)[None].to(body.dtype))
        T, _ = m.get_bone_transforms(body._deltas(torch.as_tensor(pose)[None].to(body.dtype)), rest["rest_bone_poses"])
    T = T[0].double().numpy()
    C = body.anny_to_world.double().numpy()
    v_anny = avatar.rest_vertices.astype(np.float64) @ C  # world -> Anny axes
    j, w = four_weights(m.vertex_bone_indices.numpy(), m.vertex_bone_weights.numpy())
    vh = np.concatenate([v_anny, np.ones((len(v_anny), 1))], 1)
    skinned = np.einsum("vk,vkij,vj->vi", w.astype(np.float64), T[j.astype(np.int64)], vh)[:, :3]
    G = roma.rotvec_to_rotmat(torch.as_tensor(pose[0], dtype=torch.float64)).numpy()
    return skinned @ (G @ C).T


def _split(avatar):
    from diffav.core.mesh import split_uv_seams

    return split_uv_seams(avatar.faces, avatar.uv_faces)


# Float32 storage of positions (~1.7 m: 1.2e-7 m), inverse binds and quaternions (6e-8 relative)
# through a chain of up to ~12 joints moves a skinned vertex by well under 1e-5 m; a wrong frame,
# weight or joint moves it by centimetres.
SKIN_TOL = 2e-5


def test_scene_pose_skins_like_anny(glb, avatar, body):
    vi = _split(avatar).vertex_index
    skinned = _skin_glb(glb)
    ref = _anny_four_weights(body, avatar, avatar.pose)[vi]
    np.testing.assert_allclose(skinned, ref, atol=SKIN_TOL)
    # Against Anny's full skin (up to 9 bones a vertex) the 4-weight truncation is all that differs:
    # measured max 1.0 cm (a few vertices at the shoulders), mean 0.04 mm on this pose.
    err = np.linalg.norm(skinned - avatar.vertices[vi], axis=1)
    assert err.mean() < 2e-4 and err.max() < 0.03, (err.mean(), err.max())


def test_clip_keys_skin_like_anny(glb, avatar, body, clip):
    vi = _split(avatar).vertex_index
    key1 = _skin_glb(glb, (0, 1))
    np.testing.assert_allclose(key1, _anny_four_weights(body, avatar, clip.poses[1])[vi], atol=SKIN_TOL)
    assert np.linalg.norm(key1 - _skin_glb(glb), axis=1).max() > 0.05  # the elbow moved the hand
    np.testing.assert_allclose(_skin_glb(glb, (0, 2)), _skin_glb(glb), atol=SKIN_TOL)


def test_rest_pose_option(avatar, body):
    data = glb_bytes(avatar, body=body, rest_pose=True)
    vi = _split(avatar).vertex_index
    np.testing.assert_allclose(_skin_glb(data), _anny_four_weights(body, avatar, np.zeros_like(avatar.pose))[vi], atol=SKIN_TOL)
    assert read_glb(data)[0]["asset"]["extras"]["pose"] == "rest"


def test_file_layout(glb, avatar, body, clip):
    gltf, binary = read_glb(glb)
    prim = gltf["meshes"][0]["primitives"][0]
    assert set(prim["attributes"]) == {"POSITION", "NORMAL", "TEXCOORD_0", "JOINTS_0", "WEIGHTS_0"}
    split = _split(avatar)
    pos = accessor_array(gltf, binary, prim["attributes"]["POSITION"])
    np.testing.assert_array_equal(pos, avatar.rest_vertices[split.vertex_index])  # the clothed rest mesh, as is
    uv = accessor_array(gltf, binary, prim["attributes"]["TEXCOORD_0"])
    np.testing.assert_allclose(uv[:, 1], 1 - avatar.uv[split.uv_index, 1], atol=1e-7)  # glTF's v runs down
    n = accessor_array(gltf, binary, prim["attributes"]["NORMAL"])
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-6)
    # Outward and counter-clockwise: the faces enclose a positive volume (a body's, ~0.06 m^3),
    # and nearly every vertex normal lies on the side of its faces' normals (measured 95.5 % of the
    # corners; the rest at creases, fingers, lips and eyelids, where a smooth normal leans past a face).
    f = accessor_array(gltf, binary, prim["indices"]).reshape(-1, 3).astype(np.int64)
    v = pos.astype(np.float64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    assert 0.03 < (v[f[:, 0]] * fn).sum() / 6 < 0.15
    assert ((n[f].astype(np.float64) * fn[:, None]).sum(-1) > 0).mean() > 0.9
    w = accessor_array(gltf, binary, prim["attributes"]["WEIGHTS_0"])
    assert np.all(np.abs(w.astype(np.float64).sum(1) - 1) <= 2.5e-7) and (w >= 0).all()
    names = [gltf["nodes"][j]["name"] for j in gltf["skins"][0]["joints"]]
    assert names == list(body.bone_names) and len(names) == 104
    (anim,) = gltf["animations"]
    assert anim["name"] == "bend" and anim["extras"] == {"fps": 4.0, "frames": 3}
    paths = [ch["target"]["path"] for ch in anim["channels"]]
    assert paths.count("rotation") == 104 and all(s["interpolation"] == "LINEAR" for s in anim["samplers"])
    times = accessor_array(gltf, binary, anim["samplers"][0]["input"])
    np.testing.assert_allclose(times, [0.0, 0.25, 0.5])
    img = gltf["images"][0]
    view = gltf["bufferViews"][img["bufferView"]]
    import cv2

    png = cv2.imdecode(np.frombuffer(binary[view["byteOffset"]:view["byteOffset"] + view["byteLength"]], np.uint8), cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(png[..., ::-1], avatar.texture8)


def test_four_weights_keeps_the_largest_and_sums_to_one():
    rng = np.random.default_rng(1)
    w = rng.uniform(0, 1, (500, 9)) * (rng.uniform(0, 1, (500, 9)) < 0.6)
    w[:, 0] += 1e-3  # no all-zero row
    idx = rng.integers(0, 104, (500, 9))
    j, w4 = four_weights(idx, w / w.sum(1, keepdims=True))
    assert j.dtype == np.uint8 and w4.dtype == np.float32
    assert np.all(np.abs(w4.astype(np.float64).sum(1) - 1) <= 2.5e-7)  # 2 float32 ulps of 1
    assert np.all(np.diff(w4, axis=1) <= 1e-7)  # largest first
    for r in range(20):
        order = np.argsort(-w[r])[:4]
        keep = w[r, order] > 0
        np.testing.assert_array_equal(j[r][:4][keep], idx[r, order][keep])
        np.testing.assert_allclose(w4[r][keep], w[r, order][keep] / w[r, order][keep].sum(), rtol=1e-6)
        assert (j[r][~keep] == 0).all() and (w4[r][~keep] == 0).all()
    with pytest.raises(ValueError, match="no bone weight"):
        four_weights(idx[:2], np.zeros((2, 9)))


@pytest.mark.parametrize("bad, message", [
    (Clip("x", np.zeros((3, 5, 3)), 24.0), "poses must be"),
    (Clip("x", np.zeros((2, 104, 3)), 24.0, times=np.array([0.0, 0.0])), "increasing"),
    (Clip("x", np.full((2, 104, 3), np.nan), 24.0), "finite"),
    (Clip("x", np.zeros((2, 104, 3)), 0.0), "fps"),
])
def test_bad_clip_writes_nothing(avatar, body, tmp_path, bad, message):
    with pytest.raises(InputError, match=message):
        export_glb(avatar, tmp_path / "avatar.glb", body=body, clips=[bad])
    assert list(tmp_path.iterdir()) == []


def test_walk_clip_loops(body, avatar):
    from diffav.anim.clips import WALK_FPS, avatar_clips

    walk, pose = avatar_clips(body, avatar.pose, avatar.shape, repose="t-pose")
    assert walk.name == "walk" and walk.fps == WALK_FPS and walk.poses.shape == (41, 104, 3)
    np.testing.assert_array_equal(walk.poses[-1], walk.poses[0])
    np.testing.assert_array_equal(walk.poses[:, 0], np.repeat(avatar.pose[None, 0], 41, 0))  # in place, facing as fitted
    assert pose.name == "t-pose" and len(pose.poses) == 17
    np.testing.assert_allclose(pose.poses[0], avatar.pose, atol=1e-7)


def _validate(paths: list[Path]) -> list[dict]:
    if shutil.which("node") is None:
        pytest.skip("node is not installed: the Khronos glTF validator (npm gltf-validator) cannot run")
    if not (ROOT / "tools" / "node" / "node_modules" / "gltf-validator").is_dir():
        pytest.fail("the glTF validator is not installed: run `make setup` (tools/ensure_node_tools.sh)")
    r = subprocess.run(["node", str(VALIDATOR), *map(str, paths)], check=False, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr + r.stdout
    return json.loads(r.stdout)


def test_khronos_validator_finds_no_issue(avatar, body, tmp_path):
    from diffav.anim.clips import avatar_clips

    clips = avatar_clips(body, avatar.pose, avatar.shape, repose="t-pose")
    paths = [export_glb(avatar, tmp_path / "fitted.glb", body=body, clips=clips),
             export_glb(avatar, tmp_path / "rest.glb", body=body, rest_pose=True)]
    for report in _validate(paths):
        bad = [m for m in report["messages"] if m["severity"] <= 1]
        assert report["numErrors"] == 0 and report["numWarnings"] == 0, (report["file"], bad[:10])
        assert report["info"]["animationCount"] == (2 if report["file"].endswith("fitted.glb") else 0)
        assert report["info"]["hasSkins"] is True


def test_validator_catches_a_broken_file(avatar, body, tmp_path):
    """The validator check can fail: weights that do not sum to 1 are reported."""
    data = bytearray(glb_bytes(avatar, body=body))
    gltf, binary = read_glb(bytes(data))
    acc = gltf["accessors"][gltf["meshes"][0]["primitives"][0]["attributes"]["WEIGHTS_0"]]
    start = len(data) - len(binary) + gltf["bufferViews"][acc["bufferView"]]["byteOffset"]
    data[start:start + 4] = np.float32(0.25).tobytes()  # vertex 0's largest weight
    (tmp_path / "broken.glb").write_bytes(bytes(data))
    (report,) = _validate([tmp_path / "broken.glb"])
    assert report["numErrors"] + report["numWarnings"] > 0
    assert any("WEIGHTS" in m["code"] for m in report["messages"]), report["messages"][:5]


def test_unknown_pose_is_one_error(body, avatar, tmp_path):
    from diffav.anim.clips import avatar_clips

    with pytest.raises(InputError, match="no-such-pose"):
        avatar_clips(body, avatar.pose, avatar.shape, repose="no-such-pose")
    frames = tmp_path / "wave.json"
    poses = np.zeros((3, body.num_joints, 3))
    poses[1, 5] = (0.3, 0.0, 0.0)
    frames.write_text(json.dumps({"frames": poses.tolist()}))
    _, wave = avatar_clips(body, avatar.pose, avatar.shape, repose=str(frames))
    assert wave.name == "wave" and len(wave.poses) == 4  # the three frames as given, then the first again
    np.testing.assert_array_equal(wave.poses[[0, 3]], poses[[0, 0]].astype(np.float32))
