"""The pose space of the fits, and a hand-built pose prior for Anny, which ships no learned one.

The fits move a subset of Anny's bones (:data:`FREE_BONES`: spine, neck, head, clavicles,
shoulders, arms, wrists, legs and feet; fingers, toes and face stay at rest). Each free bone's
rotation is expressed as a rotation vector about the axes of the diffav world frame in the rest
configuration (x to the person's left, y up, z forward), which is what Anny's "local-ref"
parameterisation carries down the chain: ``pose_anny = C^T w``. :class:`PoseSpace` maps those
rotations (and the global orientation) to the body's full pose; the registration optimises them
directly, the photo fit through a smaller parameterisation on top
(:class:`diffav.photo.prior.PhotoSpace`: bone groups and hinge angles).

The prior on those rotation vectors ``w`` has two parts:

- **a Gaussian around standing poses**: independent per component, mean 0 (Anny's rest pose:
  upright, arms about 45 degrees down, which is the middle of the standing poses people are
  scanned in) and the standard deviations of :data:`FREE_BONES`, wide for the arms and narrow
  for the spine;
- **joint limits**: soft walls (squared hinge) outside a box per component, and for the two
  hinge joints a one-sided limit on flexion: the knee bends only backwards (+x) and the elbow
  only forwards about its hinge axis (perpendicular to the upper arm and to +z, taken from the
  rest skeleton), with little rotation about the other axes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

# name: (std (x, y, z), limit (x, y, z)) in radians, world axes of the rest pose.
FREE_BONES: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "spine01": ((0.12, 0.12, 0.08), (0.5, 0.5, 0.4)),
    "spine02": ((0.12, 0.12, 0.08), (0.5, 0.5, 0.4)),
    "spine03": ((0.12, 0.12, 0.08), (0.5, 0.5, 0.4)),
    "neck01": ((0.2, 0.3, 0.15), (0.7, 0.9, 0.5)),
    "head": ((0.2, 0.3, 0.15), (0.7, 0.9, 0.5)),
    "clavicle.L": ((0.1, 0.1, 0.15), (0.4, 0.4, 0.6)),
    "clavicle.R": ((0.1, 0.1, 0.15), (0.4, 0.4, 0.6)),
    "shoulder01.L": ((0.1, 0.1, 0.15), (0.4, 0.4, 0.6)),
    "shoulder01.R": ((0.1, 0.1, 0.15), (0.4, 0.4, 0.6)),
    "upperarm01.L": ((0.6, 0.4, 0.7), (2.0, 1.5, 2.4)),
    "upperarm01.R": ((0.6, 0.4, 0.7), (2.0, 1.5, 2.4)),
    "upperarm02.L": ((0.35, 0.35, 0.35), (1.2, 1.2, 1.2)),
    "upperarm02.R": ((0.35, 0.35, 0.35), (1.2, 1.2, 1.2)),
    "lowerarm01.L": ((0.7, 0.7, 0.7), (2.7, 2.7, 2.7)),
    "lowerarm01.R": ((0.7, 0.7, 0.7), (2.7, 2.7, 2.7)),
    "wrist.L": ((0.3, 0.3, 0.3), (1.0, 1.0, 1.0)),
    "wrist.R": ((0.3, 0.3, 0.3), (1.0, 1.0, 1.0)),
    "upperleg01.L": ((0.35, 0.15, 0.2), (1.8, 0.7, 0.8)),
    "upperleg01.R": ((0.35, 0.15, 0.2), (1.8, 0.7, 0.8)),
    "lowerleg01.L": ((0.6, 0.1, 0.1), (2.5, 0.3, 0.3)),
    "lowerleg01.R": ((0.6, 0.1, 0.1), (2.5, 0.3, 0.3)),
    "foot.L": ((0.25, 0.2, 0.2), (0.9, 0.6, 0.6)),
    "foot.R": ((0.25, 0.2, 0.2), (0.9, 0.6, 0.6)),
}
# Off-hinge rotation of the elbow (radians): forearm twist belongs to lowerarm02, which stays.
_ELBOW_OFF_AXIS = (0.15, 0.4)  # (std, limit)
_FLEX_RANGE = {"elbow": (-0.1, 2.7), "knee": (-0.05, 2.5)}
# Phenotypes (gender, age, muscle, weight, height, proportions): a weak pull to an average
# adult (Anny's age 0.5 is a teenager, 0.67 a young adult, 1 old), and the valid range [0, 1].
SHAPE_MEAN = (0.5, 0.8, 0.5, 0.5, 0.5, 0.5)
SHAPE_STD = 0.35


def elbow_hinge_axis(shoulder: np.ndarray, elbow: np.ndarray, sign: float) -> tuple[np.ndarray, np.ndarray]:
    """The rest axis an elbow flexes about: perpendicular to the upper arm and the body's
    forward axis (+Z), signed so that flexion is a positive angle (``sign`` 1 on the left,
    -1 on the right). Returns (hinge, upper-arm direction), unit (3,) vectors, in the joints' dtype."""
    d = elbow - shoulder
    d = d / max(np.linalg.norm(d), 1e-9)
    hinge = sign * np.cross(d, (0.0, 0.0, 1.0))
    return hinge / max(np.linalg.norm(hinge), 1e-9), d


def range_walls(x: torch.Tensor, lo: float | torch.Tensor, hi: float | torch.Tensor, width: float) -> torch.Tensor:
    """Soft walls (squared hinge) outside [lo, hi]: ``sum ((relu(lo - x) + relu(x - hi)) / width)^2``."""
    return ((torch.relu(lo - x) + torch.relu(x - hi)) / width).pow(2).sum()


@dataclass
class PriorTerms:
    """Energies of a pose and shape (dimensionless, summed squares of normalised residuals)."""

    gaussian: torch.Tensor
    limits: torch.Tensor
    shape: torch.Tensor

    @property
    def total(self) -> torch.Tensor:
        return self.gaussian + self.limits + self.shape


class PoseSpace(torch.nn.Module):
    """The free bones of a body and their mapping to the body's full pose.

    Args:
        body: an :class:`~diffav.body.anny_body.AnnyBody`.
        rest_joints: (K, 3) COCO keypoints of the rest body (zero pose), for the elbow hinges.
    """

    def __init__(self, body, rest_joints: np.ndarray):
        super().__init__()
        from diffav.body.anny_body import ANNY_TO_WORLD

        names = list(FREE_BONES)
        index = {n: i for i, n in enumerate(body.bone_names)}
        missing = [n for n in names if n not in index]
        if missing:
            raise ValueError(f"body lacks the bones {missing}")
        self.names = names
        self.num_joints = body.num_joints
        self.register_buffer("bone_index", torch.tensor([index[n] for n in names]), persistent=False)
        self.register_buffer("C", ANNY_TO_WORLD.to(torch.float32), persistent=False)
        std = torch.tensor([FREE_BONES[n][0] for n in names], dtype=torch.float32)
        lim = torch.tensor([FREE_BONES[n][1] for n in names], dtype=torch.float32)
        # Elbows: measure along the hinge, and off it, in the hinge's own frame.
        hinge_frames = torch.eye(3).repeat(len(names), 1, 1)
        flex = torch.zeros(len(names), 2)
        has_flex = torch.zeros(len(names), dtype=torch.bool)
        for side, s, (sh, el) in (("L", 1.0, (5, 7)), ("R", -1.0, (6, 8))):
            hinge, d = elbow_hinge_axis(rest_joints[sh], rest_joints[el], s)  # COCO shoulder, elbow
            k = names.index(f"lowerarm01.{side}")
            third = np.cross(hinge, d)
            hinge_frames[k] = torch.tensor(np.stack([hinge, d, third]), dtype=torch.float32)
            std[k] = torch.tensor([0.7, _ELBOW_OFF_AXIS[0], _ELBOW_OFF_AXIS[0]])
            lim[k] = torch.tensor([9.0, _ELBOW_OFF_AXIS[1], _ELBOW_OFF_AXIS[1]])
            flex[k] = torch.tensor(_FLEX_RANGE["elbow"])
            has_flex[k] = True
            kk = names.index(f"lowerleg01.{side}")
            flex[kk] = torch.tensor(_FLEX_RANGE["knee"])
            has_flex[kk] = True
        self.register_buffer("std", std, persistent=False)
        self.register_buffer("limit", lim, persistent=False)
        self.register_buffer("frames", hinge_frames, persistent=False)
        self.register_buffer("flex", flex, persistent=False)
        self.register_buffer("has_flex", has_flex, persistent=False)

    @property
    def num_free(self) -> int:
        return len(self.names)

    def full_pose(self, free: torch.Tensor, orient: torch.Tensor) -> torch.Tensor:
        """(1, J, 3) Anny pose from free world-axis rotation vectors (K, 3) and the global
        orientation (3,) (world axis-angle)."""
        pose = torch.zeros(1, self.num_joints, 3, dtype=free.dtype, device=free.device)
        pose = pose.index_put((torch.zeros_like(self.bone_index), self.bone_index), free @ self.C.to(free.dtype))
        return torch.cat([orient.reshape(1, 1, 3), pose[:, 1:]], dim=1)

    def free_from_pose(self, pose: torch.Tensor) -> torch.Tensor:
        """(K, 3) world-axis rotation vectors of the free bones of an Anny pose (1, J, 3)."""
        return pose[0, self.bone_index] @ self.C.T.to(pose.dtype)

    def prior(self, free: torch.Tensor, shape: torch.Tensor) -> PriorTerms:
        """Prior energies of free rotations (K, 3) and phenotypes (6,)."""
        local = torch.einsum("kij,kj->ki", self.frames.to(free.dtype), free)  # hinge frame for elbows
        gauss = ((local / self.std) ** 2).sum()
        over = torch.relu(local.abs() - self.limit)
        f = local[:, 0]
        lo, hi = self.flex[:, 0], self.flex[:, 1]
        flex_over = torch.where(self.has_flex, torch.relu(lo - f) + torch.relu(f - hi), torch.zeros_like(f))
        # Walls 100x steeper than the Gaussian at one standard deviation.
        limits = 100.0 * ((over / 0.1) ** 2).sum() + 100.0 * ((flex_over / 0.1) ** 2).sum()
        mean = torch.tensor(SHAPE_MEAN, dtype=shape.dtype, device=shape.device)
        shp = (((shape - mean) / SHAPE_STD) ** 2).sum() + 100.0 * range_walls(shape, 0.0, 1.0, 0.05)
        return PriorTerms(gauss, limits, shp)
