"""Where each texel of a UV map lies on the rest body: what the edits measure lengths and lay
samples out with."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from diffav.data.synth.garments import SurfacePoints, rest_geometry


@dataclass(frozen=True)
class TexelSurface:
    """The body surface under a UV map's texels (R = resolution).

    Attributes:
        mask: (R, R) bool texels on the layout. geom: the body's
            :class:`~diffav.data.synth.garments.RestGeometry` (zero pose).
        points: :class:`~diffav.data.synth.garments.SurfacePoints` of the layout texels, in
            ``mask`` order (row-major), metres.
    """

    mask: np.ndarray
    geom: object
    points: object


def texel_surface(body, resolution: int, shape=None) -> TexelSurface:
    """:class:`TexelSurface` of ``body`` with phenotypes ``shape`` (6,) (None: the average body);
    cached (a few per process)."""
    key = None if shape is None else tuple(float(x) for x in np.asarray(shape, np.float64).ravel())
    return _texel_surface(body, int(resolution), key)


@functools.lru_cache(maxsize=6)
def _texel_surface(body, resolution: int, shape: tuple | None) -> TexelSurface:
    import torch

    from diffav.uv import rasterize_uv

    geom = rest_geometry(body, None if shape is None else torch.tensor([shape], dtype=body.dtype))
    raster = rasterize_uv(geom.uv, geom.uv_faces, resolution)
    mask = np.asarray(raster.mask)
    sp = SurfacePoints.of_barycentric(geom, raster.face_index[mask], raster.barycentric[mask].astype(np.float64))
    return TexelSurface(mask, geom, sp)
