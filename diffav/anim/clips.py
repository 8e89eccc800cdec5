"""Animation clips for the avatar's glTF file: Anny's walk cycle and a pose file, as poses on
Anny's skeleton with their frame rate (:func:`diffav.avatar.export.glb_bytes` writes them as
glTF animations).

Each clip loops: its last key repeats its first, one frame after the one before, so a viewer
that loops the clip (three.js, Blender's NLA) plays no jump at the seam.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from diffav.anim.pose import REPOSE_FRAMES, load_pose_frames, shipped_poses, walk_cycle

# MPFB2's walk cycle is keyed in Blender frames; Blender's default scene rate is 24 fps. The
# clip takes a key per frame of the cycle (40 for the shipped one: 1.67 s a cycle).
WALK_FPS = 24.0
# A pose file's clip: the there-and-back film of ``--repose`` at the rate its GIF plays.
POSE_FPS = 8.0


@dataclass
class PoseClip:
    """A named, looping run of poses.

    Attributes:
        name: the clip's name (``walk``, a pose file's stem or a shipped pose's name).
        poses: (N, J, 3) float32 Anny axis-angle poses, key i at ``i / fps`` seconds.
        fps: keys per second.
    """

    name: str
    poses: np.ndarray
    fps: float


def _looped(poses: np.ndarray) -> np.ndarray:
    return np.concatenate([poses, poses[:1]]).astype(np.float32)


def walk_clip(body, base_pose: np.ndarray, shape=None) -> PoseClip:
    """Anny's shipped MPFB2 walk cycle in place (:mod:`diffav.anim.walkcycle`), a key per
    Blender frame, from ``base_pose`` (J, 3) (its global orientation and the bones the cycle
    does not drive kept); the procedural walk of :func:`diffav.anim.pose.walk_cycle` where anny
    ships no cycle."""
    from diffav.anim.walkcycle import read_walk_cycle, shipped_walk_cycles, walk_poses

    shipped = shipped_walk_cycles()
    if not shipped:
        return PoseClip("walk", _looped(walk_cycle(body, base_pose)), POSE_FPS)
    cycle = read_walk_cycle(next(iter(shipped.values())))
    frames = max(2, round(cycle.period))
    return PoseClip("walk", _looped(walk_poses(body, base_pose, frames, shape=shape, cycle=cycle)), WALK_FPS)


def pose_clip(body, source: str | Path, base_pose: np.ndarray, shape=None) -> PoseClip:
    """A pose file (or a shipped pose's name) as a clip, as ``--repose`` films it: one pose is
    reached from ``base_pose`` and left again over :data:`REPOSE_FRAMES` keys (eased, its global
    orientation the avatar's, so it does not turn away); a file of several frames plays them."""
    poses = load_pose_frames(source, body, shape)
    base = np.asarray(base_pose, np.float32)
    if len(poses) == 1:
        target = poses[0].copy()
        target[0] = base[0]
        w = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(REPOSE_FRAMES) / REPOSE_FRAMES)
        poses = np.stack([(1 - x) * base + x * target for x in w])
    name = str(source) if str(source) in shipped_poses() else Path(source).stem
    return PoseClip(name, _looped(poses), POSE_FPS)


def avatar_clips(body, base_pose: np.ndarray, shape=None, repose: str | Path | None = None) -> list[PoseClip]:
    """The clips an avatar file carries: the walk, and ``repose`` (a pose file or a shipped
    pose's name; ``"walk"`` or None adds nothing more)."""
    clips = [walk_clip(body, base_pose, shape)]
    if repose and str(repose) != "walk":
        clip = pose_clip(body, repose, base_pose, shape)
        if clip.name == "walk":
            clip.name = "walk_pose"
        clips.append(clip)
    return clips
