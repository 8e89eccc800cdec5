"""Avatars from completed UV maps: assembly on the body (:mod:`~diffav.avatar.assemble`), the
rigged GLB and the OBJ export (:mod:`~diffav.avatar.export`, :mod:`~diffav.avatar.skin`,
:mod:`~diffav.avatar.gltf`), the HTML viewer (:mod:`~diffav.avatar.viewer`), re-render checks
against the photo and the ground truth (:mod:`~diffav.avatar.rerender`). The photo -> avatar demo
job is :mod:`diffav.demo`, above the photo job.

Imports are light: the names below load their module on first use (assembly imports torch, which
``diffav view`` does not need), and Mitsuba, trimesh and the body model load when a function
needs them.
"""

import importlib

_WHERE = {
    "Avatar": "assemble",
    "assemble_avatar": "assemble",
    "avatar_render_mesh": "assemble",
    "upsample_texture": "assemble",
    "export_glb": "export",
    "export_obj": "export",
    "compare_images": "rerender",
    "error_heatmap": "rerender",
    "masked_psnr": "rerender",
    "masked_ssim": "rerender",
    "novel_views": "rerender",
    "rerender_check": "rerender",
}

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


def __getattr__(name):
    if name in _WHERE:
        return getattr(importlib.import_module(f"diffav.avatar.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'diffav.avatar' has no attribute {name!r}")
