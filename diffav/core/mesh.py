"""Meshes as the renderer sees them: UV seams split, so every render vertex has one uv."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diffav.core.geometry import unique_pairs
from diffav.errors import InputError


@dataclass
class SeamSplit:
    """Index maps from a (faces, uv_faces) mesh to one whose vertices each carry one uv.

    Attributes:
        vertex_index: (R,) index of each render vertex into the original vertices.
        uv_index: (R,) index of each render vertex into the original uv array.
        faces: (F, 3) render-vertex indices.
    """

    vertex_index: np.ndarray
    uv_index: np.ndarray
    faces: np.ndarray


def split_uv_seams(faces: np.ndarray, uv_faces: np.ndarray) -> SeamSplit:
    """Split vertices along UV seams. faces, uv_faces: (F, 3) -> :class:`SeamSplit`."""
    faces = np.asarray(faces, np.int64)
    uv_faces = np.asarray(uv_faces, np.int64)
    if faces.shape != uv_faces.shape or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces and uv_faces must both be (F, 3), got {faces.shape} and {uv_faces.shape}")
    unique, inverse = unique_pairs(faces.ravel(), uv_faces.ravel(), return_inverse=True)
    return SeamSplit(unique[:, 0], unique[:, 1], inverse.reshape(-1, 3))


@dataclass
class RenderMesh:
    """A triangle mesh with its appearance, ready to hand to a scene.

    Attributes:
        vertices: (V, 3) metres, world frame.
        faces: (F, 3) vertex indices.
        uv: (V, 2) per-vertex texture coordinates, v up (OBJ convention), or None.
        texture: (H, W, 3) linear RGB in [0, 1] (row 0 is v = 1), or None.
        vertex_colors: (V, 3) linear RGB, or None. Used when there is no texture.
        face_parts: (F,) int body-part id per face for the part pass, or None (every face 1).
        label_map: (H, W) int UV label map for the segmentation pass, or None.
        albedo: RGB used when there is neither texture nor vertex colours.
        name: scene id; letters, digits and underscores.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None
    face_parts: np.ndarray | None = None
    label_map: np.ndarray | None = None
    albedo: tuple[float, float, float] = (0.6, 0.6, 0.6)
    name: str = "mesh"

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise InputError(f"mesh '{self.name}': vertices must be (V, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise InputError(f"mesh '{self.name}': has no triangle faces")
        if not np.isfinite(self.vertices).all():
            raise InputError(f"mesh '{self.name}': vertices contain NaN or infinite values")
        if self.faces.min() < 0 or self.faces.max() >= len(self.vertices):
            raise InputError(f"mesh '{self.name}': face indices out of range")
        if self.uv is not None:
            self.uv = np.ascontiguousarray(self.uv, dtype=np.float32)
            if self.uv.shape != (len(self.vertices), 2):
                raise InputError(f"mesh '{self.name}': uv must be (V, 2) = ({len(self.vertices)}, 2), got {self.uv.shape}")
        if self.texture is not None:
            tex = np.asarray(self.texture, dtype=np.float32)
            if tex.ndim == 2:
                tex = np.repeat(tex[..., None], 3, axis=2)
            if tex.ndim != 3 or tex.shape[2] not in (3, 4):
                raise InputError(f"mesh '{self.name}': texture must be (H, W, 3), got {tex.shape}")
            self.texture = np.ascontiguousarray(tex[..., :3])
            if self.uv is None:
                raise InputError(f"mesh '{self.name}': a texture needs uv coordinates")
        if self.vertex_colors is not None:
            self.vertex_colors = np.ascontiguousarray(self.vertex_colors, dtype=np.float32)[:, :3]


def body_render_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    uv: np.ndarray,
    uv_faces: np.ndarray,
    texture: np.ndarray | None = None,
    face_parts: np.ndarray | None = None,
    label_map: np.ndarray | None = None,
    name: str = "body",
) -> tuple[RenderMesh, SeamSplit]:
    """A :class:`RenderMesh` for a body model's output, seams split.

    Args:
        vertices: (V, 3) posed vertices. faces, uv_faces: (F, 3). uv: (U, 2).
    Returns:
        the mesh, and the split (so later vertex updates can use ``vertices[split.vertex_index]``).
    """
    split = split_uv_seams(faces, uv_faces)
    mesh = RenderMesh(
        vertices=np.asarray(vertices)[split.vertex_index],
        faces=split.faces,
        uv=np.asarray(uv)[split.uv_index],
        texture=texture,
        face_parts=face_parts,
        label_map=label_map,
        name=name,
    )
    return mesh, split
