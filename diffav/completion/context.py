"""What every completion stage knows about the body's UV layout at one resolution: which texels
exist, their body parts, their 3D mirrors, their coordinates, and the garment palette."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

from diffav.body import default_body
from diffav.core.labels import GARMENT_LABELS
from diffav.uv import part_map, rasterize_uv
from diffav.uv.mirror import MirrorMaps, reflection_maps
from diffav.uv.parts import label_colors
from diffav.uv.raster import nearest_valid


@dataclass(frozen=True)
class UVContext:
    """Attributes (R = resolution):
        resolution: R.
        layout: (R, R) bool texels covered by the body's UV layout.
        parts: (R, R) int64 body-part id per texel (:data:`diffav.body.base.PART_NAMES`), 0 off the layout.
        mirror: 3D front/back and left/right mirror texels (:mod:`diffav.uv.mirror`).
        palette: (L, 3) float32 garment label colours in [0, 1], row 0 background (black).
        labels: garment label names, :data:`diffav.core.labels.GARMENT_LABELS`.
        nearest: (R * R,) int64 flat index of the nearest layout texel (itself on the layout):
            fills the gutter so bilinear lookups at island borders read body colours.
    """

    resolution: int
    layout: np.ndarray
    parts: np.ndarray
    mirror: MirrorMaps
    palette: np.ndarray
    labels: tuple[str, ...]
    nearest: np.ndarray | None = None

    def nearest_index(self) -> np.ndarray:
        """:attr:`nearest`, computed from the layout when the context was built without it."""
        if self.nearest is not None:
            return self.nearest

        return nearest_valid(self.layout, None)[0].reshape(-1)

    @property
    def num_labels(self) -> int:
        return len(self.labels)

    def coords(self) -> torch.Tensor:
        """(2, R, R) texel centre (u, v) in [-1, 1]: tells a convolutional net where in the layout it is."""
        r = self.resolution
        t = (torch.arange(r, dtype=torch.float32) + 0.5) / r * 2 - 1
        vv, uu = torch.meshgrid(t, t, indexing="ij")
        return torch.stack([uu, vv])

    def layout_tensor(self) -> torch.Tensor:
        """(1, R, R) float32 0/1."""
        return torch.from_numpy(self.layout.astype(np.float32))[None]


def make_context(vertices, faces, uv, uv_faces, face_parts, resolution: int, labels=GARMENT_LABELS) -> UVContext:
    """A context for any body: rest vertices (V, 3), faces (F, 3), uv (U, 2), uv_faces (F, 3), face_parts (F,)."""
    raster = rasterize_uv(np.asarray(uv), np.asarray(uv_faces), resolution)
    mirror = reflection_maps(vertices, faces, uv, uv_faces, resolution, face_parts)
    return UVContext(
        resolution=int(resolution),
        layout=np.array(raster.mask),
        parts=np.array(part_map(raster, np.asarray(face_parts))),
        mirror=mirror,
        palette=label_colors(len(labels)).astype(np.float32) / 255.0,
        labels=tuple(labels),
        nearest=nearest_valid(np.asarray(raster.mask), None)[0].reshape(-1),
    )


@lru_cache(maxsize=4)
def body_context(resolution: int) -> UVContext:
    """The default body's (Anny's) context at ``resolution``; cached, built in about 0.4 s at 128²
    once the body is loaded."""
    body = default_body()
    with torch.no_grad():
        rest = body().rest_vertices[0]
    return make_context(
        rest.cpu().numpy(), body.faces.cpu().numpy(), body.uv.cpu().numpy(), body.uv_faces.cpu().numpy(),
        body.face_part_labels().cpu().numpy(), resolution,
    )
