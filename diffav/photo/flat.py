"""Even-light renders of a photo-textured avatar.

A texture taken from a photo already carries the photo's shading, so the avatar is shown (and
compared with its photo) under an even white dome and nothing else: the ``plain`` preset, whose
only light is the constant environment. (Switching a studio preset's lights off is not the same:
the dark light panels would still shade the front.) The differentiable refinement renders with
the same preset, so what it optimises is what the check measures, up to the path tracer's
inter-reflections.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np


def flat_preset(background=(0.8, 0.8, 0.8)):
    """The ``plain`` preset (white dome, no lights) with a linear-RGB ``background``."""
    from diffav.render.scene import load_preset

    return replace(load_preset("plain"), background=tuple(float(c) for c in background))


def photo_background(photo_srgb: np.ndarray, mask: np.ndarray) -> tuple[float, float, float]:
    """The photo's mean background colour, linear RGB (mid grey when it has none)."""
    from diffav.io.images import srgb_to_linear

    bg = photo_srgb[~mask].mean(0) if (~mask).any() else np.full(3, 0.5)
    return tuple(float(c) for c in srgb_to_linear(np.asarray(bg, np.float64)))


class FlatView:
    """A path-traced scene of meshes under even light, reused across cameras and vertex updates."""

    def __init__(self, meshes, camera, background=(0.8, 0.8, 0.8), spp: int = 16):
        from diffav.render.scene import RenderScene, RenderSettings

        self.rs = RenderScene(list(meshes), camera, flat_preset(background), RenderSettings(spp=int(spp)))
        self.spp = int(spp)

    def set_vertices(self, name: str, vertices: np.ndarray) -> None:
        """Move the render vertices (seams split) of mesh ``name``."""
        rs = self.rs
        rs.params[f"{name}.vertex_positions"] = rs.mi.Float(np.ascontiguousarray(vertices, np.float32).ravel())
        rs.params.update()

    def render(self, camera, seed: int = 0, surface: bool = False):
        """(H, W, 3) float32 sRGB in [0, 1] over the background, and the exact surface passes
        when ``surface``."""
        from diffav.io.images import linear_to_srgb
        from diffav.render.passes import render_rgb, render_surface

        self.rs.set_camera(camera)
        img = linear_to_srgb(render_rgb(self.rs, self.spp, seed).rgb).astype(np.float32)
        return (img, render_surface(self.rs)) if surface else img


def rerender_flat(avatar_mesh, camera, photo_srgb: np.ndarray, mask: np.ndarray, spp: int = 16, seed: int = 0) -> dict:
    """Render the avatar from the photo's camera under even light and compare inside the mask.

    Returns:
        {"metrics": :func:`~diffav.avatar.rerender.compare_images` (PSNR, SSIM, MAE), "image":
        (H, W, 3) sRGB, "heatmap": (H, W, 3) uint8, "mask": (H, W) bool avatar coverage}.
    """
    from diffav.avatar.rerender import compare_images, error_heatmap

    photo = np.asarray(photo_srgb, np.float32)
    view = FlatView([avatar_mesh], camera, photo_background(photo, mask), spp)
    img, surf = view.render(camera, seed, surface=True)
    return {"metrics": compare_images(img, photo, mask), "image": img, "heatmap": error_heatmap(img, photo, mask), "mask": surf.mask}
