"""UV-space toolkit: rasterise a UV layout, move values between vertices and maps, part maps,
and a displacement-map codec. Pure numpy/torch (no Mitsuba or Anny).

Conventions: ``faces`` (F, 3) vertex indices, ``uv`` (U, 2) in [0, 1] with v up, ``uv_faces``
(F, 3) indices into ``uv`` (seams make U > V). Image row 0 is v = 1; texel (i, j) has its centre
at u = (j + 0.5) / W, v = 1 - (i + 0.5) / H.
"""

from diffav.uv.displacement import (
    DisplacementCodec,
    decode_displacement,
    encode_displacement,
    tangent_frames,
    vertex_normals,
)
from diffav.uv.parts import colorize_labels, label_colors, part_map
from diffav.uv.raster import (
    UVRaster,
    clear_raster_cache,
    dilate_raster,
    rasterize_uv,
    texel_centers,
)
from diffav.uv.sample import (
    Splat,
    dilate_map,
    interpolate_vertex_values,
    sample_at_vertices,
    sample_uv_map,
    splat_points,
    splat_uv,
    surface_uv,
    vertex_uv_pairs,
)

__all__ = [
    "DisplacementCodec",
    "Splat",
    "UVRaster",
    "clear_raster_cache",
    "colorize_labels",
    "decode_displacement",
    "dilate_map",
    "dilate_raster",
    "encode_displacement",
    "interpolate_vertex_values",
    "label_colors",
    "part_map",
    "rasterize_uv",
    "sample_at_vertices",
    "sample_uv_map",
    "splat_points",
    "splat_uv",
    "surface_uv",
    "tangent_frames",
    "texel_centers",
    "vertex_normals",
    "vertex_uv_pairs",
]
