"""Poses on Anny's skeleton: MPFB2 pose files (Blender Euler XYZ per bone) turned into Anny
axis-angle poses, pose JSON files, Anny's shipped poses, and a procedural walk in place."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from diffav.body.posing import PoseBuilder
from diffav.errors import InputError
from diffav.io.jsonfile import read_json

# Frames of a reposing film (and of the procedural walk).
REPOSE_FRAMES = 16


def anny_mpfb_dir() -> Path | None:
    """The MPFB2 data folder inside the installed ``anny`` package (poses, walk cycles, rigs), or
    None without anny."""
    import importlib.util

    try:
        spec = importlib.util.find_spec("anny")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin:
        return None
    return Path(spec.origin).parent / "data" / "mpfb2"


def shipped_poses() -> dict[str, Path]:
    """Anny's shipped MPFB2 poses by name (``t-pose``, ...), from its ``default_fk`` rig."""
    data = anny_mpfb_dir()
    if data is None:
        return {}
    return {p.stem: p for p in sorted((data / "poses" / "default_fk").glob("*.json"))}


def blender_euler_xyz(e) -> np.ndarray:
    """(3, 3) rotation of a Blender ``rotation_euler`` in mode 'XYZ' (what MPFB2 poses and walk
    cycles store): X first, then Y, then Z, each about the fixed (parent) axes, so R = Rz Ry Rx.
    That is roma's extrinsic ``"xyz"``; roma's ``"XYZ"`` is intrinsic and gives Rx Ry Rz instead."""
    x, y, z = (float(a) for a in e)
    cx, sx, cy, sy, cz, sz = math.cos(x), math.sin(x), math.cos(y), math.sin(y), math.cos(z), math.sin(z)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def mpfb_pose(body, bone_rotations: dict, shape=None, bones: torch.Tensor | None = None) -> np.ndarray:
    """(J, 3) Anny pose from an MPFB2 pose's ``bone_rotations`` (Blender Euler XYZ in each bone's
    own rest frame, radians; see :func:`blender_euler_xyz`): each becomes B R B^T in Anny's
    world-aligned "local-ref" axes, B the bone's rest orientation for ``shape``.

    ``bones``: (J, 3, 3) float64 those rest orientations when the caller has them already (a
    walk cycle converts a pose per frame; Anny's rest model is most of the cost of one)."""
    import roma

    if bones is None:
        phen = torch.as_tensor(shape if shape is not None else body.default_shape(1)[0], dtype=body.dtype).reshape(1, -1)
        with torch.no_grad():
            bones = body.rest_model(phen)["rest_bone_poses"][0, :, :3, :3].double()
    index = {n: i for i, n in enumerate(body.bone_names)}
    pose = np.zeros((body.num_joints, 3), np.float32)
    for name, euler in bone_rotations.items():
        if name not in index:
            continue
        B = bones[index[name]]
        R = B @ torch.from_numpy(blender_euler_xyz(euler)) @ B.T
        pose[index[name]] = roma.rotmat_to_rotvec(R).float().numpy()
    return pose


def load_pose_frames(path: str | Path, body, shape=None) -> np.ndarray:
    """(N, J, 3) poses from a JSON with ``pose`` (one pose, e.g. a ``fit.json``), ``frames`` (a
    list of them), both Anny axis-angle per bone, or an MPFB2 pose (``bone_rotations``); or the
    name of one of Anny's shipped poses (:func:`shipped_poses`). ``body`` None only checks the file."""
    poses = shipped_poses()
    path = poses.get(str(path), Path(path))

    d = read_json(path, "pose", f" (or give a shipped pose: {', '.join(poses) or 'none found'}, or 'walk')")
    if isinstance(d, dict) and isinstance(d.get("bone_rotations"), dict):
        if body is None:
            return np.zeros((1, 0, 3), np.float32)
        try:
            return mpfb_pose(body, d["bone_rotations"], shape)[None]
        except (TypeError, ValueError, RuntimeError) as exc:
            raise InputError(f"{path}: bad MPFB2 bone rotations ({exc})") from None
    frames = d.get("frames") if isinstance(d, dict) else None
    if frames is None and isinstance(d, dict) and "pose" in d:
        frames = [d["pose"]]
    if frames is None:
        raise InputError(f"{path}: a pose JSON needs 'pose' (J x 3 axis-angle, as in fit.json), 'frames' (a list of them) or "
                         "'bone_rotations' (MPFB2)")
    try:
        a = np.asarray(frames, np.float32)
    except (TypeError, ValueError):
        raise InputError(f"{path}: poses must be lists of (x, y, z) axis-angle rows") from None
    j = body.num_joints if body is not None else (a.shape[1] if a.ndim == 3 else 0)
    if a.ndim != 3 or a.shape[1:] != (j, 3) or not len(a) or not np.isfinite(a).all():
        raise InputError(f"{path}: poses must be (N, {j or 'J'}, 3) finite axis-angle values, got shape {a.shape}")
    return a


def walk_cycle(body, base_pose: np.ndarray, frames: int = REPOSE_FRAMES) -> np.ndarray:
    """(N, J, 3) a procedural walk in place from ``base_pose`` (its global orientation kept):
    hips swing, knees bend on the forward swing, arms swing against the legs."""
    out = []
    for i in range(frames):
        ph = 2 * math.pi * i / frames
        pb = PoseBuilder(body.bone_names, {})
        pb.pose = base_pose.astype(np.float64).copy()
        for side, s in (("L", 1.0), ("R", -1.0)):
            swing = s * math.sin(ph)
            pb.rotate(f"upperleg01.{side}", (1, 0, 0), -0.45 * swing)
            pb.rotate(f"lowerleg01.{side}", (1, 0, 0), 0.6 * max(0.0, math.sin(ph * s + 0.6 * s)) + 0.05)
            pb.rotate(f"upperarm01.{side}", (1, 0, 0), 0.4 * swing)
        out.append(pb.pose.astype(np.float32))
    return np.stack(out)
