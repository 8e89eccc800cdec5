"""An avatar from completed UV maps: the body (average, or a given shape and pose) with the
completed displacement decoded onto it as rest-pose offsets, and the completed texture and
segmentation in its UV layout.

The maps come out of the networks at the model's UV resolution R (128² for the shipped models);
the export texture is upsampled from it. Texels off the layout are filled from their nearest
island texel first, so bilinear lookups at island borders (in the renderer, in a viewer, in the
displacement decoder) never blend in the networks' off-layout values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from diffav.core.mesh import body_render_mesh
from diffav.errors import InputError
from diffav.io.images import srgb_to_linear, to_uint8
from diffav.uv import dilate_map, rasterize_uv
from diffav.uv.displacement import decode_displacement

# Gutter texels filled around the UV islands before upsampling or decoding (texels at R).
GUTTER = 4


@dataclass
class Avatar:
    """A textured, clothed body mesh in the body model's topology and UV layout.

    Attributes:
        vertices: (V, 3) float32 posed, clothed vertices, metres (world frame: Y up, facing +Z).
        rest_vertices: (V, 3) float32 clothed vertices in the rest pose.
        offsets: (V, 3) float32 rest-pose clothing offsets decoded from the displacement, metres.
        faces: (F, 3) int64 vertex indices. uv: (U, 2) float32, v up. uv_faces: (F, 3) into ``uv``.
        texture: (T, T, 3) float32 sRGB in [0, 1], row 0 at v = 1 (the export texture).
        segmentation: (R, R) int32 garment labels (:data:`diffav.core.labels.GARMENT_LABELS`).
        displacement: (R, R, 3) float32 (tangent, bitangent, normal) offsets, metres, gutters filled.
        shape: (S,) float32 body shape the avatar was built on. pose: (J, 3) float32 axis-angle.
        face_parts: (F,) int64 body part per face (:data:`diffav.body.PART_NAMES`).
    """

    vertices: np.ndarray
    rest_vertices: np.ndarray
    offsets: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    uv_faces: np.ndarray
    texture: np.ndarray
    segmentation: np.ndarray
    displacement: np.ndarray
    shape: np.ndarray
    pose: np.ndarray
    face_parts: np.ndarray

    @property
    def texture8(self) -> np.ndarray:
        """(T, T, 3) uint8 sRGB texture, as written to PNG and GLB."""
        return to_uint8(self.texture)


def _hwc(x, channels: int, what: str) -> np.ndarray:
    """(C, R, R) tensor / array or (R, R, C) array -> (R, R, C) float32."""
    a = x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
    if a.ndim == 3 and a.shape[0] == channels and a.shape[-1] != channels:
        a = np.moveaxis(a, 0, -1)
    if a.ndim != 3 or a.shape[-1] != channels or a.shape[0] != a.shape[1]:
        raise InputError(f"{what} must be ({channels}, R, R) or (R, R, {channels}), got {tuple(a.shape)}")
    return np.ascontiguousarray(a, np.float32)


def layout_mask(body, resolution: int) -> np.ndarray:
    """(R, R) bool texels covered by the body's UV layout."""
    return np.asarray(rasterize_uv(body.uv.cpu().numpy(), body.uv_faces.cpu().numpy(), resolution).mask)


def upsample_texture(texture, size: int, layout: np.ndarray | None = None, gutter: int = GUTTER) -> np.ndarray:
    """A completed texture at export size.

    Args:
        texture: (3, R, R) or (R, R, 3) sRGB in [0, 1].
        size: output side T, texels. Bicubic when enlarging (the networks' texture is smooth at
            R, so bicubic keeps edges sharper than bilinear), area filter when shrinking.
        layout: (R, R) bool layout mask; off-layout texels within ``gutter`` of it take their
            nearest island value first.

    Returns:
        (T, T, 3) float32 in [0, 1].
    """
    import cv2

    tex = _hwc(texture, 3, "texture")
    if layout is not None:
        tex = np.asarray(dilate_map(tex, layout, gutter), np.float32)
    r = tex.shape[0]
    if size != r:
        interp = cv2.INTER_CUBIC if size > r else cv2.INTER_AREA
        tex = cv2.resize(tex, (size, size), interpolation=interp)
    return np.clip(tex, 0.0, 1.0).astype(np.float32)


def _batched(x, width: int, what: str, dtype) -> torch.Tensor | None:
    if x is None:
        return None
    t = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x).to(dtype)
    if t.ndim == width:
        t = t[None]
    if t.ndim != width + 1 or t.shape[0] != 1:
        raise InputError(f"{what} must be one subject's, got shape {tuple(t.shape)}")
    return t


@torch.no_grad()
def assemble_avatar(body, completion, shape=None, pose=None, texture_size: int = 512) -> Avatar:
    """Build the avatar of one completed subject.

    Args:
        body: the body model the maps are in (``diffav.body.default_body()``).
        completion: a :class:`~diffav.completion.model.Completion` (texture (3, R, R) sRGB,
            segmentation (R, R), displacement (3, R, R) metres, tangent/bitangent/normal).
        shape: (S,) or (1, S) body shape; None for the average body.
        pose: (J, 3) or (1, J, 3) axis-angle; None for the rest pose.
        texture_size: side of the export texture, texels.

    The displacement is decoded in the frames of the bare rest body of ``shape`` (a local-frame
    map carries over to any shape of the same topology) and added in the rest pose, so the
    clothing deforms with the pose like the skin under it.
    """
    disp = _hwc(completion.displacement, 3, "displacement")
    r = disp.shape[0]
    tex = _hwc(completion.texture, 3, "texture")
    seg = completion.segmentation
    seg = np.asarray(seg.detach().cpu().numpy() if isinstance(seg, torch.Tensor) else seg)
    if tex.shape[0] != r or seg.shape != (r, r):
        raise InputError(f"completed maps differ in size: texture {tex.shape[:2]}, segmentation {seg.shape}, displacement {disp.shape[:2]}")
    if texture_size <= 0:
        raise InputError(f"texture size must be positive, got {texture_size}")
    layout = layout_mask(body, r)
    disp = np.asarray(dilate_map(disp, layout, GUTTER), np.float32)

    dtype = body.dtype
    shape_t = _batched(shape, 1, "shape", dtype)
    pose_t = _batched(pose, 2, "pose", dtype)
    faces, uv, uvf = (body.faces.cpu().numpy(), body.uv.cpu().numpy(), body.uv_faces.cpu().numpy())
    bare = body(shape=shape_t).rest_vertices[0]
    offsets = decode_displacement(torch.from_numpy(disp).to(bare.dtype), bare, faces, uv, uvf)
    out = body(pose=pose_t, shape=shape_t, offsets=offsets[None])
    shape_np = (shape_t if shape_t is not None else body.default_shape(1))[0]
    pose_np = (pose_t if pose_t is not None else body.rest_pose(1))[0]
    return Avatar(
        vertices=out.vertices[0].cpu().numpy().astype(np.float32),
        rest_vertices=out.rest_vertices[0].cpu().numpy().astype(np.float32),
        offsets=offsets.cpu().numpy().astype(np.float32),
        faces=faces.astype(np.int64),
        uv=uv.astype(np.float32),
        uv_faces=uvf.astype(np.int64),
        texture=upsample_texture(tex, texture_size, layout),
        segmentation=seg.astype(np.int32),
        displacement=disp,
        shape=shape_np.cpu().numpy().astype(np.float32),
        pose=pose_np.cpu().numpy().astype(np.float32),
        face_parts=body.face_part_labels().cpu().numpy().astype(np.int64),
    )


def avatar_render_mesh(avatar: Avatar, name: str = "avatar"):
    """The avatar as the renderer (and the GLB) sees it: UV seams split, so each vertex has one
    uv; the texture linearised; the segmentation as its label map.

    Returns:
        (:class:`~diffav.core.mesh.RenderMesh`, :class:`~diffav.core.mesh.SeamSplit`).
    """
    return body_render_mesh(
        avatar.vertices, avatar.faces, avatar.uv, avatar.uv_faces,
        texture=srgb_to_linear(avatar.texture).astype(np.float32),
        face_parts=avatar.face_parts, label_map=avatar.segmentation, name=name,
    )
