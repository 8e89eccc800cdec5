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

from diffav.avatar.rerender import compare_images, error_heatmap
from diffav.io.images import linear_to_srgb, srgb_to_linear
from diffav.render.mesh import set_vertex_positions
from diffav.render.passes import render_rgb, render_surface
from diffav.render.scene import RenderScene, RenderSettings, load_preset


def flat_preset(background=(0.8, 0.8, 0.8)):
    """The ``plain`` preset (white dome, no lights) with a linear-RGB ``background``."""
    return replace(load_preset("plain"), background=tuple(float(c) for c in background))


def background_plate(photo_srgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 linear RGB: the photo with the person painted out (OpenCV's Telea
    inpainting of the mask, dilated a little), what the avatar is composited over when it is
    compared with the photo. Silhouette pixels of a photo mix the person with the background
    right behind them, so a flat colour there would count as error what is only the backdrop."""
    import cv2

    m = cv2.dilate(np.asarray(mask, np.uint8), np.ones((5, 5), np.uint8))
    img8 = (np.clip(photo_srgb, 0.0, 1.0) * 255 + 0.5).astype(np.uint8)
    if m.all():
        plate = np.full_like(img8, 128)
    else:
        r = max(3, round(max(mask.shape) / 100))
        # Inpainting a large hole at full size is slow; do it small and take the result up.
        s = min(1.0, 256 / max(mask.shape))
        small = cv2.resize(img8, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else img8
        sm = cv2.resize(m, (small.shape[1], small.shape[0]), interpolation=cv2.INTER_NEAREST) if s < 1 else m
        filled = cv2.inpaint(small, sm, r, cv2.INPAINT_TELEA)
        if s < 1:
            filled = cv2.resize(filled, (img8.shape[1], img8.shape[0]), interpolation=cv2.INTER_LINEAR)
        plate = np.where(m[..., None] > 0, filled, img8)
    return srgb_to_linear(plate.astype(np.float32) / 255.0).astype(np.float32)


def photo_background(photo_srgb: np.ndarray, mask: np.ndarray) -> tuple[float, float, float]:
    """The photo's mean background colour, linear RGB (mid grey when it has none)."""
    bg = photo_srgb[~mask].mean(0) if (~mask).any() else np.full(3, 0.5)
    return tuple(float(c) for c in srgb_to_linear(np.asarray(bg, np.float64)))


class FlatView:
    """A path-traced scene of meshes under even light, reused across cameras and vertex updates."""

    def __init__(self, meshes, camera, background=(0.8, 0.8, 0.8), spp: int = 16):
        self.rs = RenderScene(list(meshes), camera, flat_preset(background), RenderSettings(spp=int(spp)))
        self.spp = int(spp)

    def set_vertices(self, name: str, vertices: np.ndarray) -> None:
        """Move the render vertices (seams split) of mesh ``name``."""
        set_vertex_positions(self.rs, name, vertices)

    def render(self, camera, seed: int = 0, surface: bool = False, plate: np.ndarray | None = None):
        """(H, W, 3) float32 sRGB in [0, 1] over the background (or over ``plate``, (H, W, 3)
        linear RGB, through the render's alpha), and the exact surface passes when ``surface``."""
        self.rs.set_camera(camera)
        p = render_rgb(self.rs, self.spp, seed)
        rgb = p.rgb
        if plate is not None:
            rgb = rgb - (1.0 - p.alpha)[..., None] * self.rs.background() + (1.0 - p.alpha)[..., None] * plate
        img = linear_to_srgb(np.clip(rgb, 0.0, None)).astype(np.float32)
        return (img, render_surface(self.rs)) if surface else img


def rerender_flat(avatar_mesh, camera, photo_srgb: np.ndarray, mask: np.ndarray, spp: int = 16, seed: int = 0) -> dict:
    """Render the avatar from the photo's camera under even light, put it back into the photo
    (over :func:`background_plate`) and compare inside the mask.

    Returns:
        {"metrics": :func:`~diffav.avatar.rerender.compare_images` (PSNR, SSIM, MAE), "image":
        (H, W, 3) sRGB, "heatmap": (H, W, 3) uint8, "mask": (H, W) bool avatar coverage}.
    """
    photo = np.asarray(photo_srgb, np.float32)
    view = FlatView([avatar_mesh], camera, photo_background(photo, mask), spp)
    img, surf = view.render(camera, seed, surface=True, plate=background_plate(photo, mask))
    return {"metrics": compare_images(img, photo, mask), "image": img, "heatmap": error_heatmap(img, photo, mask), "mask": surf.mask}
