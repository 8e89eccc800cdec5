"""The body-model interface shared by every backend: M(pose, shape, offsets) -> vertices.

Following the paper, T = T_mu + B_s(shape) + B_p(pose) + D with per-vertex free-form offsets D
added in the rest pose before skinning. Every backend returns its vertices in the diffav world
frame: **Y up, the body facing +Z, metres** (Mitsuba's and SMPL's convention); the person's left
is +X.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from diffav.core.keypoint_names import COCO17_NAMES  # noqa: F401  (re-exported; torch-free there, for the photo inputs)
from diffav.uv import part_map, rasterize_uv

# Coarse body parts, DensePose-like but without its front/back split. 0 is background.
PART_NAMES: tuple[str, ...] = (
    "background",
    "torso",
    "head",
    "upper_arm_l",
    "upper_arm_r",
    "lower_arm_l",
    "lower_arm_r",
    "hand_l",
    "hand_r",
    "upper_leg_l",
    "upper_leg_r",
    "lower_leg_l",
    "lower_leg_r",
    "foot_l",
    "foot_r",
)


@dataclass
class BodyOutput:
    """Result of a body-model forward pass.

    Attributes:
        vertices: (B, V, 3) posed vertices with offsets, metres, world frame.
        rest_vertices: (B, V, 3) rest-pose vertices with offsets (T in the paper), metres, in the
            model's rest frame with world axes. This frame is not the posed output's: Anny's zero
            pose moves the body a few centimetres from its rest template.
        joints: (B, K, 3) keypoints of the posed body without offsets; the first 17 are COCO-17
            in COCO order, see :attr:`BodyModel.joint_names`.
    """

    vertices: torch.Tensor
    rest_vertices: torch.Tensor
    joints: torch.Tensor

    @property
    def coco17(self) -> torch.Tensor:
        """(B, 17, 3) COCO-17 keypoints."""
        return self.joints[:, :17]


class BodyModel(torch.nn.Module):
    """Base class of body backends. Subclasses set the buffers below and implement ``forward``.

    Buffers (non-persistent, so ``.to(device)`` moves them and checkpoints stay small):
        faces: (F, 3) int64 vertex indices.
        uv: (U, 2) texture coordinates in [0, 1], v up (OBJ convention: image row 0 is v = 1).
        uv_faces: (F, 3) int64 indices into ``uv``; UV seams make U > V.
        part_labels: (V,) int64 index into :data:`PART_NAMES`.
    """

    faces: torch.Tensor
    uv: torch.Tensor
    uv_faces: torch.Tensor
    part_labels: torch.Tensor
    joint_names: tuple[str, ...]
    part_names: tuple[str, ...] = PART_NAMES

    @property
    def num_vertices(self) -> int:
        return int(self.part_labels.shape[0])

    @property
    def num_joints(self) -> int:
        """Number of pose joints J in ``pose`` of shape (B, J, 3)."""
        raise NotImplementedError

    @property
    def shape_dim(self) -> int:
        """Number of shape parameters S in ``shape`` of shape (B, S)."""
        raise NotImplementedError

    def default_shape(self, batch_size: int = 1) -> torch.Tensor:
        """(B, S) the average body's shape parameters."""
        raise NotImplementedError

    def face_part_labels(self) -> torch.Tensor:
        """(F,) int64 part label per face, by majority of its vertices (first vertex on ties)."""
        lab = self.part_labels[self.faces]  # (F, 3)
        a, b, c = lab[:, 0], lab[:, 1], lab[:, 2]
        return torch.where((b == c) & (a != b), b, a)

    def uv_part_map(self, resolution: int | tuple[int, int]):
        """(H, W) int64 body-part region map in UV, 0 outside the layout (see :data:`PART_NAMES`)."""
        raster = rasterize_uv(self.uv.cpu().numpy(), self.uv_faces.cpu().numpy(), resolution)
        return part_map(raster, self.face_part_labels().cpu().numpy())

    def forward(
        self,
        pose: torch.Tensor | None = None,
        shape: torch.Tensor | None = None,
        offsets: torch.Tensor | None = None,
        transl: torch.Tensor | None = None,
    ) -> BodyOutput:
        """Pose and shape the body.

        Args:
            pose: (B, J, 3) axis-angle rotations, radians. ``pose[:, 0]`` is the global orientation
                in the world frame, about the body's root (Anny: the origin of its frame, at the
                pelvis; SMPL: the pelvis joint); the rest are local joint rotations.
                None is the rest pose.
            shape: (B, S) shape parameters. None is the average body.
            offsets: (B, V, 3) free-form offsets D in metres, world axes, added in the rest pose.
            transl: (B, 3) global translation in metres.
        """
        raise NotImplementedError


def batch_size_of(*tensors: torch.Tensor | None) -> int:
    """The batch size shared by the given tensors (1 when all are None)."""
    sizes = {int(t.shape[0]) for t in tensors if t is not None}
    if len(sizes) > 1:
        raise ValueError(f"inconsistent batch sizes {sorted(sizes)}")
    return sizes.pop() if sizes else 1
