"""Writing an avatar: a rigged, skinned binary glTF (one file, PBR base colour texture, Anny's
skeleton, animation clips) and OBJ + MTL + PNG.

Both are atomic. The GLB is written to a temporary file and renamed. The OBJ's three files are
written into a temporary folder beside the target and then moved in, the OBJ last: a reader that
finds ``avatar.obj`` also finds the material and texture it names, and a killed export leaves no
half-written file under a final name.

The GLB holds the seam-split mesh (:func:`~diffav.avatar.assemble.avatar_render_mesh`): glTF
stores one uv per vertex, and doing the split here fixes the vertex count a viewer will see. Its
mesh is the clothed rest mesh (the clothing displacement baked in, so that it deforms with the
skeleton), bound to Anny's 104 joints (:mod:`~diffav.avatar.skin`); the joints' transforms put it
in the fitted pose, or in Anny's rest pose with ``rest_pose=True``. A reader that ignores skins
(trimesh, for one) sees the rest mesh. The OBJ keeps the body's own topology, posed, with texture
coordinates indexed separately, as OBJ allows.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from diffav.avatar.assemble import Avatar
from diffav.avatar.gltf import (
    ARRAY_BUFFER,
    CLAMP_TO_EDGE,
    ELEMENT_ARRAY_BUFFER,
    LINEAR,
    LINEAR_MIPMAP_LINEAR,
    GLBBuilder,
)
from diffav.avatar.skin import (
    anny_skeleton,
    four_weights,
    joint_worlds,
    local_transforms,
    vertex_normals,
)
from diffav.body import default_body
from diffav.core.mesh import split_uv_seams
from diffav.errors import InputError
from diffav.io.atomic import write_bytes
from diffav.io.mesh import write_obj


@dataclass
class Clip:
    """An animation clip on the avatar's skeleton. Any object with ``name``, ``poses`` and
    ``fps`` serves (:class:`diffav.anim.clips.PoseClip` does); ``times`` is optional.

    Attributes:
        name: the glTF animation's name (``walk``, a pose file's stem, ...).
        poses: (N, J, 3) Anny axis-angle poses, one per key (pose[:, 0] the global orientation).
        fps: the rate the keys were sampled at (in the animation's extras).
        times: (N,) seconds, strictly increasing; None: key i at ``i / fps``.
    """

    name: str
    poses: np.ndarray
    fps: float
    times: np.ndarray | None = None


def _check_clip(clip, joints: int) -> tuple[np.ndarray, np.ndarray]:
    """(poses (N, J, 3) float32, times (N,) float32 seconds) of a clip, checked."""
    poses = np.asarray(clip.poses, np.float32)
    fps = float(clip.fps)
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"clip {clip.name!r}: fps must be positive, got {clip.fps}")
    times = getattr(clip, "times", None)
    times = np.arange(len(poses)) / fps if times is None else np.asarray(times)
    times = times.astype(np.float32)
    if poses.ndim != 3 or poses.shape[1:] != (joints, 3) or not len(poses) or not np.isfinite(poses).all():
        raise InputError(f"clip {clip.name!r}: poses must be (N, {joints}, 3) finite axis-angle, got {poses.shape}")
    if times.shape != (len(poses),) or not np.isfinite(times).all() or times[0] < 0 or (np.diff(times) <= 0).any():
        raise InputError(f"clip {clip.name!r}: times must be {len(poses)} increasing seconds >= 0")
    return poses, times


def _png(image: np.ndarray) -> bytes:
    import cv2

    ok, data = cv2.imencode(".png", np.ascontiguousarray(image[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise OSError("could not encode the texture as PNG")
    return data.tobytes()


def _add_mesh(g, avatar: Avatar, body, name: str) -> int:
    """The skinned, textured mesh primitive of ``avatar`` (bind pose: the clothed rest mesh)."""
    m = body._anny
    split = split_uv_seams(avatar.faces, avatar.uv_faces)
    vi = split.vertex_index
    rest = np.asarray(avatar.rest_vertices, np.float32)
    normals = vertex_normals(rest, avatar.faces)[vi]  # from the body's topology: smooth across seams
    uv = np.asarray(avatar.uv, np.float32)[split.uv_index]
    uv = np.stack([uv[:, 0], 1.0 - uv[:, 1]], 1).astype(np.float32)  # glTF's v runs down the image
    joints, weights = four_weights(m.vertex_bone_indices.cpu().numpy(), m.vertex_bone_weights.cpu().numpy())
    faces = split.faces.astype(np.uint16 if len(vi) < 65535 else np.uint32).reshape(-1)
    attributes = {
        "POSITION": g.accessor(rest[vi], ARRAY_BUFFER, bounds=True),
        "NORMAL": g.accessor(normals, ARRAY_BUFFER),
        "TEXCOORD_0": g.accessor(uv, ARRAY_BUFFER),
        "JOINTS_0": g.accessor(joints[vi], ARRAY_BUFFER),
        "WEIGHTS_0": g.accessor(weights[vi], ARRAY_BUFFER),
    }
    image = g.add("images", {"bufferView": g.view(_png(avatar.texture8)), "mimeType": "image/png", "name": f"{name}_texture"})
    sampler = g.add("samplers", {"magFilter": LINEAR, "minFilter": LINEAR_MIPMAP_LINEAR, "wrapS": CLAMP_TO_EDGE, "wrapT": CLAMP_TO_EDGE})
    texture = g.add("textures", {"source": image, "sampler": sampler})
    # Non-metallic and fully rough: the texture is all there is (its shading is baked in).
    material = g.add("materials", {"name": f"{name}_material", "doubleSided": True, "pbrMetallicRoughness": {
        "baseColorTexture": {"index": texture}, "metallicFactor": 0.0, "roughnessFactor": 1.0}})
    primitive = {"attributes": attributes, "indices": g.accessor(faces, ELEMENT_ARRAY_BUFFER), "material": material, "mode": 4}
    return g.add("meshes", {"name": name, "primitives": [primitive]})


def _add_animation(g, name: str, fps: float, times: np.ndarray, t: np.ndarray, q: np.ndarray, parents: np.ndarray,
                   joint_nodes: list[int], scene_t: np.ndarray) -> int:
    """One glTF animation from the joints' local translations t (N, J, 3) and rotations q
    (N, J, 4) at ``times`` (N,): a LINEAR rotation channel per joint, and a translation channel
    for the root (constant for Anny, but a clip that names the root's place leaves nothing to
    an earlier clip) and for any joint whose translation leaves the scene's ``scene_t`` (J, 3)
    (Anny's bone deltas are rotations, so none does)."""
    n, J = len(times), len(joint_nodes)
    key_input = g.accessor(times, bounds=True)
    rotations = np.ascontiguousarray(q.transpose(1, 0, 2), np.float32)  # (J, N, 4): one view for all joints
    view = g.view(rotations.tobytes())
    samplers, channels = [], []
    for j in range(J):
        acc = g.accessor(rotations[j], view=view, offset=j * n * 16)
        samplers.append({"input": key_input, "output": acc, "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": joint_nodes[j], "path": "rotation"}})
    moved = np.abs(t - scene_t[None]).max(axis=(0, 2)) > 1e-6
    for j in np.flatnonzero(moved | (parents < 0)):
        acc = g.accessor(np.ascontiguousarray(t[:, j], np.float32))
        samplers.append({"input": key_input, "output": acc, "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": joint_nodes[j], "path": "translation"}})
    return g.add("animations", {"name": name, "samplers": samplers, "channels": channels,
                                "extras": {"fps": float(fps), "frames": int(n)}})


def glb_bytes(avatar: Avatar, name: str = "avatar", body=None, clips=(), rest_pose: bool = False) -> bytes:
    """The avatar as a rigged, skinned binary glTF 2.0.

    Args:
        avatar: an :class:`~diffav.avatar.assemble.Avatar` on Anny's topology.
        name: the mesh's and its node's name.
        body: the :class:`~diffav.body.anny_body.AnnyBody` the avatar is on (the shared default
            one when None).
        clips: :class:`Clip` s, each written as a named glTF animation.
        rest_pose: the scene's joints in Anny's rest pose (arms down at about 45 degrees, the
            global orientation none) instead of the avatar's fitted pose.

    The file: seam-split vertices (POSITION the clothed rest mesh, NORMAL, TEXCOORD_0,
    JOINTS_0 / WEIGHTS_0 the 4 largest of Anny's skinning weights, renormalised), the texture
    as baseColorTexture (sRGB PNG, as glTF wants it), non-metallic and fully rough; one node per
    bone (named as Anny's bones), a skin with their inverse bind matrices, and one animation per
    clip. See :mod:`~diffav.avatar.skin` for the frames.

    Raises:
        InputError: an avatar not on the body's topology, or a bad clip.
    """
    if body is None:
        body = default_body()
    if avatar.rest_vertices.shape != (body.num_vertices, 3):
        raise InputError(f"avatar has {avatar.rest_vertices.shape[0]} vertices; the body rig has {body.num_vertices}")
    J = body.num_joints
    clips = list(clips)
    checked = [_check_clip(c, J) for c in clips]  # every clip checked before any work
    names = [str(c.name) for c in clips]
    if len(set(names)) != len(names):
        raise InputError(f"clip names must differ, got {names}")
    g = GLBBuilder()
    mesh = _add_mesh(g, avatar, body, name)
    skeleton = anny_skeleton(body, avatar.shape)
    scene_pose = np.zeros((1, J, 3), np.float32) if rest_pose else np.asarray(avatar.pose, np.float32).reshape(1, J, 3)
    # One forward kinematics for the scene and every clip's keys.
    t, q = local_transforms(joint_worlds(body, skeleton, np.concatenate([scene_pose] + [p for p, _ in checked])), skeleton.parents)
    mesh_node = g.add("nodes", {"name": name, "mesh": mesh, "skin": 0})
    joint_nodes = [mesh_node + 1 + j for j in range(J)]
    children: dict[int, list[int]] = {}
    for j in skeleton.order:
        if skeleton.parents[j] >= 0:
            children.setdefault(int(skeleton.parents[j]), []).append(joint_nodes[j])
    for j in range(J):
        node = {"name": skeleton.names[j], "translation": [float(x) for x in t[0, j]], "rotation": [float(x) for x in q[0, j]]}
        if j in children:
            node["children"] = children[j]
        g.add("nodes", node)
    roots = [joint_nodes[j] for j in range(J) if skeleton.parents[j] < 0]
    g.add("skins", {"name": f"{name}_rig", "joints": joint_nodes, "skeleton": roots[0],
                    "inverseBindMatrices": g.accessor(skeleton.inverse_bind.astype(np.float32))})
    start = 1
    for clip_name, clip, (poses, times) in zip(names, clips, checked):
        keys = slice(start, start + len(poses))
        _add_animation(g, clip_name, float(clip.fps), times, t[keys], q[keys], skeleton.parents, joint_nodes, t[0])
        start += len(poses)
    g.gltf["scene"] = g.add("scenes", {"name": name, "nodes": [mesh_node, *roots]})
    g.gltf["asset"]["extras"] = {"pose": "rest" if rest_pose else "fitted", "body": "anny", "up": "+Y", "front": "+Z", "units": "metres"}
    return g.glb()


def export_glb(avatar: Avatar, path: str | Path, body=None, clips=(), rest_pose: bool = False) -> Path:
    """Write the avatar to ``path`` (.glb) atomically (see :func:`glb_bytes` for the arguments)."""
    return write_bytes(path, glb_bytes(avatar, Path(path).stem or "avatar", body, clips, rest_pose))


def export_obj(avatar: Avatar, path: str | Path) -> dict[str, Path]:
    """Write ``path`` (.obj) with its ``.mtl`` and ``.png`` beside it (same stem), atomically
    as a set (:func:`diffav.io.mesh.write_obj`). Returns the three paths by kind (png, mtl, obj)."""
    return write_obj(Path(path), avatar.vertices, avatar.faces, avatar.uv, avatar.uv_faces, avatar.texture8, comment="diffav avatar")
