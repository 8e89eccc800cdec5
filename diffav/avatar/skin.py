"""Anny's rig as a glTF skin: joints, inverse bind matrices, 4 weights per vertex, and the joints'
local transforms for any pose.

Frames. glTF and the diffav world are both Y up with the front to +Z; Anny's own axes are Z up,
facing -Y, and ``C = ANNY_TO_WORLD`` takes them to the world. ``AnnyBody.forward`` skins in Anny's
axes and then turns the result by ``G C`` (``G`` the global orientation, pose[0]):

    v_posed = G C sum_i w_i T_i v_anny,    T_i = W_i P_i^-1

with ``P_i`` bone i's rest pose and ``W_i`` its posed pose (Anny's forward kinematics, both
(4, 4) rigid, Anny axes). In glTF a vertex moves by ``sum_i w_i J_i B_i`` with ``J_i`` the joint
node's world matrix and ``B_i`` its inverse bind matrix. So the bind mesh is the clothed rest mesh
in the world frame (``C v_anny``), ``B_i = (C P_i)^-1`` and ``J_i = G C W_i``: the joint's local
matrix is ``J_p^-1 J_i``, the root's ``J_0``. Anny's bone deltas are rotations, so a joint's
local translation is the same in every pose (Anny's ``K_c`` translation; measured within 2e-8 m
over poses); the root's could move with ``G``, but Anny's forward kinematics keeps the root at
the origin (``W_0`` has no translation), so it is 0 in every pose.

Weights. Anny gives a vertex up to 9 bones (2.5 on average); glTF's ``JOINTS_0``/``WEIGHTS_0``
hold 4, so the 4 largest are kept and renormalised (:func:`four_weights`), as Blender's and
three.js's own exporters do. Unused slots name joint 0 with weight 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

MAX_INFLUENCES = 4


@dataclass
class Skeleton:
    """Anny's bones for one body shape, in the glTF (diffav world) frame.

    Attributes:
        names: (J,) bone names (Anny's ``bone_labels``), the glTF joint order.
        parents: (J,) int64 parent bone, -1 for the root.
        order: (J,) int64 bones with every parent before its children.
        inverse_bind: (J, 4, 4) float64 ``(C P_i)^-1``, world metres -> bone rest frame.
        rest_poses: (1, J, 4, 4) Anny's rest bone poses ``P_i`` (Anny axes, the body's dtype),
            what its forward kinematics starts from.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    order: np.ndarray
    inverse_bind: np.ndarray
    rest_poses: torch.Tensor


def _parents_first(parents: np.ndarray) -> np.ndarray:
    order, seen = [], set()
    for i in range(len(parents)):
        chain = []
        while i >= 0 and i not in seen:
            chain.append(i)
            i = int(parents[i])
        for j in reversed(chain):
            seen.add(j)
            order.append(j)
    return np.asarray(order, np.int64)


def _homogeneous(R: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = R
    return out


def _shape_tensor(body, shape) -> torch.Tensor:
    s = body.default_shape(1)[0] if shape is None else torch.as_tensor(np.asarray(shape))
    return s.to(body.dtype).reshape(1, -1)


@torch.no_grad()
def anny_skeleton(body, shape=None) -> Skeleton:
    """The :class:`Skeleton` of an :class:`~diffav.body.anny_body.AnnyBody` for ``shape`` (6,)
    phenotypes (the body's default when None)."""
    rest = body.rest_model(_shape_tensor(body, shape))["rest_bone_poses"]
    P = rest[0].double().cpu().numpy()
    C = _homogeneous(body.anny_to_world.double().cpu().numpy())
    parents = np.asarray([int(p) for p in body._anny.bone_parents], np.int64)
    inv = np.linalg.inv(C[None] @ P)
    inv[:, 3] = (0.0, 0.0, 0.0, 1.0)  # exactly affine, as glTF asks
    return Skeleton(tuple(body.bone_names), parents, _parents_first(parents), inv, rest)


@torch.no_grad()
def joint_worlds(body, skeleton: Skeleton, poses: np.ndarray) -> np.ndarray:
    """(N, J, 4, 4) float64 joint world matrices ``G C W_i`` (see the module docstring) of poses
    (N, J, 3) axis-angle (pose[:, 0] the global orientation, world axes) on the skeleton's shape."""
    import roma

    poses_t = torch.as_tensor(np.asarray(poses, np.float32)).to(body.dtype)
    if poses_t.ndim != 3 or poses_t.shape[1:] != (body.num_joints, 3):
        raise ValueError(f"poses must be (N, {body.num_joints}, 3), got {tuple(poses_t.shape)}")
    rest = skeleton.rest_poses
    _, W = body._anny.get_bone_transforms(body._deltas(poses_t), rest.expand(len(poses_t), -1, 4, 4))
    G = roma.rotvec_to_rotmat(poses_t[:, 0].double()).cpu().numpy()  # (N, 3, 3)
    GC = np.zeros((len(G), 4, 4))
    GC[:, :3, :3] = G @ body.anny_to_world.double().cpu().numpy()
    GC[:, 3, 3] = 1.0
    return GC[:, None] @ W.double().cpu().numpy()


def local_transforms(worlds: np.ndarray, parents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint-local (translation (N, J, 3), unit quaternion (N, J, 4) x y z w) of world matrices
    (N, J, 4, 4) (rigid). Each quaternion has w >= 0 at frame 0 and keeps the sign of its
    predecessor after that, so a LINEAR (slerp) key takes the short way round."""
    import roma

    parents = np.asarray(parents)
    par = np.where(parents < 0, 0, parents)
    local = np.linalg.inv(worlds[:, par]) @ worlds
    root = parents < 0
    local[:, root] = worlds[:, root]
    # Anny's float32 rotations are orthonormal to ~1e-7; the quaternion of such a matrix is unit
    # to the same order, and normalising it is all the clean-up it needs.
    q = roma.rotmat_to_unitquat(torch.from_numpy(np.ascontiguousarray(local[..., :3, :3]))).numpy()
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q[0] *= np.where(q[0, :, 3:] < 0, -1.0, 1.0)
    for i in range(1, len(q)):
        q[i] *= np.where((q[i] * q[i - 1]).sum(-1, keepdims=True) < 0, -1.0, 1.0)
    return local[..., :3, 3].copy(), q


def four_weights(indices: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The :data:`MAX_INFLUENCES` largest bone weights of each vertex, renormalised.

    Args:
        indices: (V, K) bone per slot. weights: (V, K) its weight (K >= 1).

    Returns:
        (joints (V, 4) uint8 (uint16 past 256 bones), weights (V, 4) float32): weights sorted
        largest first, each row summing to 1 in float32 as closely as float32 allows (the largest
        takes the rounding), unused slots joint 0 weight 0.

    Raises:
        ValueError: a vertex whose weights are all zero (it would follow no bone).
    """
    idx = np.asarray(indices, np.int64)
    w = np.asarray(weights, np.float64)
    if idx.shape != w.shape or idx.ndim != 2:
        raise ValueError(f"indices and weights must both be (V, K), got {idx.shape} and {w.shape}")
    k = min(MAX_INFLUENCES, w.shape[1])
    top = np.argsort(-w, axis=1, kind="stable")[:, :k]
    tw = np.take_along_axis(w, top, 1)
    tj = np.take_along_axis(idx, top, 1)
    tw = np.where(tw > 0, tw, 0.0)
    total = tw.sum(1, keepdims=True)
    if (total <= 0).any():
        raise ValueError(f"{int((total <= 0).sum())} vertices have no bone weight")
    tw = tw / total
    tj = np.where(tw > 0, tj, 0)
    out_w = np.zeros((len(w), MAX_INFLUENCES), np.float32)
    out_j = np.zeros((len(w), MAX_INFLUENCES), np.uint8 if idx.max(initial=0) < 256 else np.uint16)
    out_w[:, :k] = tw
    out_j[:, :k] = tj
    # The largest weight absorbs the float32 rounding of the row sum.
    out_w[:, 0] = np.float32(1.0) - out_w[:, 1:].sum(1, dtype=np.float32)
    return out_j, out_w


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) float32 unit area-weighted vertex normals of a triangle mesh (V, 3), (F, 3). A
    vertex on no face of area takes +Y (glTF wants unit normals everywhere)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length: twice the area
    n = np.zeros_like(v)
    for c in range(3):
        for j in range(3):
            n[:, c] += np.bincount(f[:, j], fn[:, c], minlength=len(v))
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(length > 1e-20, n / np.maximum(length, 1e-300), (0.0, 1.0, 0.0))
    return n.astype(np.float32)
