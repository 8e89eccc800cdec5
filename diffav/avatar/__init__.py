"""Avatars from completed UV maps: assembly on the body (:mod:`~diffav.avatar.assemble`), GLB and
OBJ export (:mod:`~diffav.avatar.export`), re-render checks against the photo and the ground truth
(:mod:`~diffav.avatar.rerender`). The photo -> avatar demo job is :mod:`diffav.demo`, above the photo job.

Imports are light: Mitsuba, trimesh and the body model load when a function needs them.
"""

from diffav.avatar.assemble import (
    Avatar,
    assemble_avatar,
    avatar_render_mesh,
    upsample_texture,
)
from diffav.avatar.export import export_glb, export_obj
from diffav.avatar.rerender import (
    compare_images,
    error_heatmap,
    masked_psnr,
    masked_ssim,
    novel_views,
    rerender_check,
)

__all__ = [
    "Avatar",
    "assemble_avatar",
    "avatar_render_mesh",
    "compare_images",
    "error_heatmap",
    "export_glb",
    "export_obj",
    "masked_psnr",
    "masked_ssim",
    "novel_views",
    "rerender_check",
    "upsample_texture",
]
