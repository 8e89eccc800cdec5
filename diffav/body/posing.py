"""Posing Anny by rotations about world axes.

Poses are built from rotations about axes of the diffav world frame (Y up, facing +Z) in the rest
configuration. Anny poses its bones in the "local-ref" parameterisation: each bone's delta is a
rotation in world-aligned axes carried along by its parents, so a rest-frame axis (an elbow's hinge,
say) stays right whatever the parent bones do. Anny's own frame is Z up, facing -Y; ``_to_anny``
maps a world rotation vector into it. The synthetic subjects' poses (:mod:`diffav.data.synth.subject`)
and the procedural walk (:mod:`diffav.anim.pose`) both build on it.
"""

from __future__ import annotations

import math

import numpy as np

from diffav.body.anny_body import ANNY_TO_WORLD

_C = ANNY_TO_WORLD.numpy()


def _to_anny(rotvec_world) -> np.ndarray:
    """(3,) world-axis rotation vector -> Anny's axes (world = C @ anny)."""
    return _C.T @ np.asarray(rotvec_world, np.float64)


def facing_yaw(root_rotvec) -> float:
    """Yaw (radians, about +Y, 0 facing +Z) of a global orientation ``root_rotvec`` (3,) world
    axis-angle (a pose's ``pose[0]``): where the body's front (+Z at rest) points, in float64.
    A camera orbit that adds this yaw sees the body from the same side whatever way it turns."""
    import roma
    import torch

    R = roma.rotvec_to_rotmat(torch.as_tensor(np.asarray(root_rotvec, np.float64))).numpy()
    f = R @ np.array([0.0, 0.0, 1.0])
    return math.atan2(f[0], f[2])


def _unit(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    return v / max(float(np.linalg.norm(v)), 1e-12)


class PoseBuilder:
    """Accumulates world-axis joint rotations into Anny's (J, 3) axis-angle pose.

    Args:
        bone_names: the body's bones (``AnnyBody.bone_names``).
        joints: {COCO keypoint name: (3,) rest position, metres} of the subject's rest body.
    """

    def __init__(self, bone_names, joints: dict[str, np.ndarray]):
        self.index = {n: i for i, n in enumerate(bone_names)}
        self.pose = np.zeros((len(bone_names), 3))
        self.joints = joints

    def rotate(self, bone: str, axis, angle: float) -> None:
        """Add a rotation of ``angle`` about world ``axis`` (rest frame) to ``bone``."""
        import roma
        import torch

        i = self.index[bone]
        new = torch.as_tensor(_to_anny(_unit(axis) * angle))
        old = torch.as_tensor(self.pose[i])
        # Compose (new after old); both act in the same carried frame.
        R = roma.rotvec_to_rotmat(new) @ roma.rotvec_to_rotmat(old)
        self.pose[i] = roma.rotmat_to_rotvec(R).numpy()

    def limb_dir(self, a: str, b: str) -> np.ndarray:
        return _unit(self.joints[b] - self.joints[a])
