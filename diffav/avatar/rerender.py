"""Does the avatar look like its photo? Render it from the photo's camera under the photo's
lighting and compare inside the person mask (PSNR, SSIM, an error heatmap); and render it from
other cameras next to the ground truth seen from the same cameras (synthetic subjects).

Images are compared as sRGB in [0, 1], the way photos are stored and looked at. Pixels outside
the mask are set to 0 in both images before comparing, so the background never counts, while a
person pixel that the avatar misses (it shows background there) does.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from diffav.core import metrics
from diffav.errors import InputError
from diffav.io.images import linear_to_srgb
from diffav.render.lighting import (
    apply_appearance,
    background_image,
    neutral_appearance,
)
from diffav.render.passes import render_surface
from diffav.render.scene import RenderScene, RenderSettings, load_preset

# Mean absolute sRGB error that saturates the heatmap's colour scale.
HEATMAP_MAX = 0.25


# ------------------------------------------------------------------------------ metrics


def _pair(rendered, reference, mask) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = np.asarray(rendered, np.float64)
    b = np.asarray(reference, np.float64)
    m = np.asarray(mask, bool)
    if a.shape != b.shape or a.ndim != 3 or a.shape[2] != 3:
        raise InputError(f"images must both be (H, W, 3), got {a.shape} and {b.shape}")
    if m.shape != a.shape[:2]:
        raise InputError(f"mask must be {a.shape[:2]}, got {m.shape}")
    return a * m[..., None], b * m[..., None], m


def masked_psnr(rendered: np.ndarray, reference: np.ndarray, mask: np.ndarray) -> float:
    """PSNR in dB over the mask's pixels, values in [0, 1] (:mod:`diffav.core.metrics`).

    Args:
        rendered, reference: (H, W, 3) sRGB in [0, 1]. mask: (H, W) bool.
    """
    return metrics.masked_psnr(*_pair(rendered, reference, mask))


def masked_ssim(rendered: np.ndarray, reference: np.ndarray, mask: np.ndarray) -> float:
    """Mean SSIM over the mask's pixels (:mod:`diffav.core.metrics`); 1 when identical."""
    return metrics.masked_ssim(*_pair(rendered, reference, mask))


def compare_images(rendered: np.ndarray, reference: np.ndarray, mask: np.ndarray) -> dict:
    """{psnr (dB), ssim, mae (mean absolute sRGB error), pixels (in the mask)}."""
    a, b, m = _pair(rendered, reference, mask)
    mae = float(np.mean(np.abs(a[m] - b[m]))) if m.any() else float("nan")
    return {"psnr": masked_psnr(rendered, reference, mask), "ssim": masked_ssim(rendered, reference, mask),
            "mae": mae, "pixels": int(m.sum())}


def error_heatmap(rendered: np.ndarray, reference: np.ndarray, mask: np.ndarray, vmax: float = HEATMAP_MAX) -> np.ndarray:
    """(H, W, 3) uint8 RGB: per-pixel mean absolute error through the inferno colour map, 0 at
    black and ``vmax`` or more at yellow (a fixed scale, so heatmaps compare across runs); the
    reference, darkened and grey, outside the mask."""
    import cv2

    a, b, m = _pair(rendered, reference, mask)
    err = np.abs(a - b).mean(-1)
    level = np.clip(err / vmax * 255.0 + 0.5, 0, 255).astype(np.uint8)
    heat = cv2.applyColorMap(level, cv2.COLORMAP_INFERNO)[..., ::-1]
    grey = np.asarray(reference, np.float64).mean(-1)
    context = np.clip(grey * 0.35 * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return np.where(m[..., None], heat, context[..., None]).astype(np.uint8)


# ------------------------------------------------------------------------------ rendering


@dataclass
class View:
    """One rendered view.

    Attributes:
        rgb: (H, W, 3) float32 linear RGB, composited over the view's background.
        surface: the exact surface passes (:class:`~diffav.render.passes.SurfacePasses`).
    """

    rgb: np.ndarray
    surface: object

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool, a surface under the pixel centre."""
        return self.surface.mask

    @property
    def srgb(self) -> np.ndarray:
        """(H, W, 3) float32 sRGB in [0, 1]."""
        return linear_to_srgb(self.rgb).astype(np.float32)


@dataclass
class LitScene:
    """A scene and the appearance it is lit with (whose background renders are composited on)."""

    scene: object
    appearance: object


def lit_scene(meshes, camera, appearance=None, spp: int = 16) -> LitScene:
    """A :class:`~diffav.render.scene.RenderScene` under an appearance (lights, ambient and
    background of :mod:`diffav.render.lighting`; None: the studio preset's own)."""
    base = load_preset("studio")
    app = appearance if appearance is not None else neutral_appearance(base)
    rs = RenderScene(meshes, camera, copy.deepcopy(base), RenderSettings(spp=int(spp)))
    apply_appearance(rs, app, update=False)
    rs.set_camera(camera)  # places the appearance's lights and updates the parameters once
    return LitScene(rs, app)


def render_view(lit: LitScene, camera, spp: int, seed: int = 0) -> View:
    """Path trace ``camera`` in a :func:`lit_scene`, composited over its appearance's
    background, with the exact surface mask."""
    rs = lit.scene
    rs.set_camera(camera)
    img = np.array(rs.mi.render(rs.scene, spp=int(spp), seed=int(seed)), dtype=np.float32)
    alpha = np.clip(img[..., 3], 0.0, 1.0)
    # Emitters are hidden, so colour is premultiplied by coverage: composite with the alpha.
    rgb = img[..., :3] + (1.0 - alpha)[..., None] * background_image(lit.appearance.background, rs.width, rs.height)
    return View(rgb.astype(np.float32), render_surface(rs))


def rerender_check(avatar_mesh, camera, photo: np.ndarray, mask: np.ndarray, appearance=None, spp: int = 16, seed: int = 0) -> dict:
    """Render the avatar as the photo was taken and compare.

    Args:
        avatar_mesh: the avatar's :class:`~diffav.core.mesh.RenderMesh`.
        camera: the photo's camera. photo: (H, W, 3) sRGB in [0, 1] (uint8 is accepted).
        mask: (H, W) bool person mask of the photo. appearance: the photo's lighting, if known.

    Returns:
        {"metrics": :func:`compare_images`, "image": (H, W, 3) float32 sRGB re-render,
        "heatmap": (H, W, 3) uint8, "mask": (H, W) bool avatar coverage}.
    """
    photo = np.asarray(photo)
    photo = photo.astype(np.float32) / 255.0 if photo.dtype == np.uint8 else photo.astype(np.float32)
    if photo.shape[:2] != (camera.height, camera.width):
        raise InputError(f"photo is {photo.shape[1]}x{photo.shape[0]} but the camera is {camera.width}x{camera.height}")
    view = render_view(lit_scene([avatar_mesh], camera, appearance, spp), camera, spp, seed)
    img = view.srgb
    return {"metrics": compare_images(img, photo, mask), "image": img, "heatmap": error_heatmap(img, photo, mask), "mask": view.mask}


def novel_views(avatar_mesh, truth_meshes, cameras, spp: int = 16, seed: int = 0) -> list[dict]:
    """Avatar and ground truth rendered from the same cameras under the same (studio) light,
    compared inside the ground truth's mask.

    Returns:
        per camera: {"camera": name, "metrics": :func:`compare_images`, "avatar": (H, W, 3)
        sRGB, "truth": (H, W, 3) sRGB}.
    """
    if not cameras:
        return []
    ours = lit_scene([avatar_mesh], cameras[0], None, spp)
    theirs = lit_scene(list(truth_meshes), cameras[0], None, spp)
    out = []
    for cam in cameras:
        a = render_view(ours, cam, spp, seed)
        t = render_view(theirs, cam, spp, seed)
        out.append({"camera": cam.name, "metrics": compare_images(a.srgb, t.srgb, t.mask), "avatar": a.srgb, "truth": t.srgb})
    return out
