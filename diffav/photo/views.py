"""The novel-view protocols: the avatar (or a texture) against the ground truth from the photo
camera turned about the body, used by ``diffav demo`` and the benchmarks (bench_photo,
bench_novel_views).

**Turned cameras.** One photo cannot tell a person's size from their distance, and the fit's
focal length is only a default, so the truth and the avatar are not put in one frame. Each camera
turns about its own body instead: the true camera about the true body's hip centre, the fitted
camera about the fitted body's, both about the true vertical as seen from the photo camera (the
same rotation in camera coordinates). A body that is right up to the depth-size ambiguity (scaled
about the camera centre) then gives the same image from every yaw, since the pivot scales with
it. Both sides are rendered under the same even light (:class:`diffav.photo.flat.FlatView`, the
backdrop :data:`NOVEL_BACKGROUND`), with the same sampler seed per yaw.

Two ways to score an unseen view:

- :func:`turned_views`: the true scan against the avatar (its fitted geometry and its texture).
  The fit's misalignment is in the score, and it caps it: the true texture on the fitted body
  (the *geometry ceiling*) scores only a little better than any completion.
- :func:`texture_only_views`: a texture on the TRUE body (the scan: true pose, shape and
  clothing offsets, the body's UV layout) against the true texture on the same body, from the
  true camera turned about the true hips. The geometry, the camera and the sampler's noise are
  the same on both sides, so only the texture counts, and the true texture scores
  :data:`~diffav.core.metrics.PSNR_CAP_DB` on itself. :func:`texture_view_scores` gives the
  masked PSNR and SSIM and, per garment label (the truth's segmentation pass), the PSNR and the
  mean per-pixel ΔE00 (:func:`diffav.core.colour.delta_e_ciede2000`).

In UV space, :func:`uv_metrics` scores the completed maps on the whole layout and
:func:`uv_texture_scores` a texture per garment on a region (the texels the photo did not see).
:func:`paired_bootstrap` gives a mean per-subject difference between two methods with a
bootstrap interval.
"""

from __future__ import annotations

import math

import numpy as np

from diffav.avatar.rerender import compare_images
from diffav.core.labels import GARMENT_LABELS
from diffav.core.metrics import masked_psnr, masked_ssim, ssim_map
from diffav.io.images import srgb_to_linear
from diffav.photo.flat import FlatView
from diffav.photo.inputs import KEYPOINT_NAMES
from diffav.render.camera import Camera

# Even light for both sides of the novel views, and the backdrop a missed person pixel shows.
NOVEL_BACKGROUND = (0.8, 0.8, 0.8)
HIPS = ("left_hip", "right_hip")
# The garment labels scored one by one (the face is seen in a frontal photo; the background is 0).
SCORED_GARMENTS: tuple[str, ...] = ("skin", "hair", "upper", "lower", "shoes")
# A garment is scored in a view (UV region) with at least this many pixels (texels).
MIN_GARMENT_PIXELS = 50


def axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about the unit ``axis`` (right-handed, Rodrigues)."""
    a = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def turned_camera(camera, pivot: np.ndarray, axis: np.ndarray, yaw_deg: float, name: str = ""):
    """``camera`` moved ``yaw_deg`` degrees around ``pivot`` about ``axis``, both in the camera's
    own coordinates (OpenCV), the sense :func:`~diffav.render.camera.orbit_camera`'s yaw turns
    for an upward axis. The scene, seen from the new camera, is the scene turned the other way
    about the pivot: x' = Q (x - p) + p with Q the rotation by -yaw, so R' = Q R, t' = Q (t - p) + p."""
    Q = axis_rotation(axis, -math.radians(yaw_deg))
    p = np.asarray(pivot, np.float64)
    return Camera(camera.K, Q @ camera.R, Q @ (camera.t - p) + p, camera.width, camera.height, name)


def turned_views(scan_mesh, true_camera, true_joints_world: np.ndarray, fit, avatar, yaws, res: int, spp: int) -> tuple[list[dict], dict]:
    """The ground-truth scan and the avatar from the photo camera turned by each yaw (see the
    module docstring for how the two cameras are turned), under the same even light.

    Args:
        scan_mesh: the true subject's textured RenderMesh; true_camera: the photo's true camera.
        true_joints_world: (J, 3) the true body's joints (world frame), for the pivot.
        fit: the job's body fit (its camera and joints); avatar: the job's avatar.
        yaws: degrees, relative to the photo; res, spp: size and samples of each view.

    Returns:
        per yaw: {"camera": "yaw_<deg>", "metrics": PSNR, SSIM, MAE and pixels inside the truth's
        mask, and the silhouette IoU, "truth", "avatar": (T, T, 3) sRGB}; and the two pivots'
        depths from their cameras (metres) with their ratio, fitted over true.
    """
    from diffav.avatar.assemble import avatar_render_mesh

    hips = [KEYPOINT_NAMES.index(n) for n in HIPS]
    true_cam = true_camera.resized(res, res)
    fit_cam = fit.camera.resized(res, res)
    fit_cam.K[1, 1] = fit_cam.K[0, 0]  # rounding the size leaves fx, fy a hair apart
    # The true vertical, as the photo camera sees it, serves both: the fit's own world frame may
    # lean a little against the truth's, and the views must turn the same way about the photo.
    axis = true_camera.R @ np.array([0.0, 1.0, 0.0])
    true_pivot = true_camera.R @ np.asarray(true_joints_world, np.float64)[hips].mean(0) + true_camera.t
    fit_pivot = fit.camera.R @ fit.joints[hips].astype(np.float64).mean(0) + fit.camera.t
    mesh, _ = avatar_render_mesh(avatar)
    truth = FlatView([scan_mesh], true_cam, NOVEL_BACKGROUND, spp)
    ours = FlatView([mesh], fit_cam, NOVEL_BACKGROUND, spp)
    rows = []
    for i, dy in enumerate(yaws):
        name = f"yaw_{dy:g}"
        t_img, t_surf = truth.render(turned_camera(true_cam, true_pivot, axis, dy, name), seed=i, surface=True)
        a_img, a_surf = ours.render(turned_camera(fit_cam, fit_pivot, axis, dy, name), seed=i, surface=True)
        iou = float((t_surf.mask & a_surf.mask).sum()) / max(float((t_surf.mask | a_surf.mask).sum()), 1.0)
        rows.append({"camera": name, "metrics": {**compare_images(a_img, t_img, t_surf.mask), "silhouette_iou": iou},
                     "truth": t_img, "avatar": a_img})
    depth = {"true": float(true_pivot[2]), "fitted": float(fit_pivot[2])}
    return rows, {"hip_depth_m": depth, "depth_ratio": depth["fitted"] / depth["true"]}


def uv_metrics(completion, subj, layout: np.ndarray, avatar_texture: np.ndarray | None = None) -> dict:
    """The completed maps against the subject's ground truth, on the layout's texels at the
    models' resolution R: texture PSNR (sRGB) and SSIM, segmentation accuracy, displacement
    mean absolute error (millimetres); and, when given, the avatar's own texture ((T, T, 3)
    sRGB: the completion with the photo's colours on the texels it saw) taken down to R."""
    import cv2

    from diffav.completion.model import numpy_hwc

    r = layout.shape[0]
    gt_tex = cv2.resize(subj.gt_texture, (r, r), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    gt_seg = cv2.resize(subj.segmentation.astype(np.uint8), (r, r), interpolation=cv2.INTER_NEAREST).astype(np.int64)
    gt_disp = cv2.resize(subj.displacement.astype(np.float32), (r, r), interpolation=cv2.INTER_LINEAR)
    tex = compare_images(numpy_hwc(completion.texture), gt_tex, layout)
    seg = completion.segmentation.cpu().numpy()
    disp = numpy_hwc(completion.displacement)
    out = {
        "texture_psnr": tex["psnr"], "texture_ssim": tex["ssim"],
        "segmentation_accuracy": float(np.mean(seg[layout] == gt_seg[layout])),
        "displacement_mae_mm": float(np.mean(np.abs(disp[layout] - gt_disp[layout]))) * 1000.0,
        "texels": int(layout.sum()),
    }
    if avatar_texture is not None:
        own = compare_images(cv2.resize(np.asarray(avatar_texture, np.float32), (r, r), interpolation=cv2.INTER_AREA), gt_tex, layout)
        out.update({"avatar_texture_psnr": own["psnr"], "avatar_texture_ssim": own["ssim"]})
    return out




# ------------------------------------------------------------------------------ texture only


def hip_pivot(camera, joints_world: np.ndarray) -> np.ndarray:
    """(3,) the hip centre of ``joints_world`` ((J, 3), world frame, :data:`diffav.photo.inputs.KEYPOINT_NAMES`)
    in ``camera``'s coordinates: the point the views turn about."""
    hips = [KEYPOINT_NAMES.index(n) for n in HIPS]
    return camera.R @ np.asarray(joints_world, np.float64)[hips].mean(0) + camera.t


def retextured(mesh, texture_srgb: np.ndarray, size: int | None = None, name: str | None = None):
    """A copy of the RenderMesh ``mesh`` (with uv) wearing another texture in the same UV layout.

    Args:
        texture_srgb: (T, T, 3) sRGB, float in [0, 1] or uint8, row 0 at v = 1 (as
            :attr:`diffav.avatar.assemble.Avatar.texture` and the synthetic subject's texture).
        size: resample it to (size, size) first (area filter down, linear up), so that two
            textures compared on one mesh are filtered alike; None keeps it.
        name: the copy's scene id (default the mesh's).
    """
    from dataclasses import replace

    import cv2

    tex = np.asarray(texture_srgb)
    if tex.ndim != 3 or tex.shape[2] != 3:
        raise ValueError(f"texture must be (T, T, 3), got {tex.shape}")
    if size is not None and tex.shape[:2] != (size, size):
        tex = cv2.resize(tex.astype(np.float32) / (255.0 if tex.dtype == np.uint8 else 1.0), (size, size),
                         interpolation=cv2.INTER_AREA if size < tex.shape[0] else cv2.INTER_LINEAR)
    # uint8 decoded in float64, as the synthetic subject's scan is: its own texture comes out bit-identical
    tex = tex / 255.0 if tex.dtype == np.uint8 else tex
    return replace(mesh, texture=srgb_to_linear(tex).astype(np.float32), name=name or mesh.name)


def turned_renders(mesh, camera, joints_world: np.ndarray, yaws, res: int, spp: int) -> list[tuple[np.ndarray, object]]:
    """``mesh`` from ``camera`` (at res²) turned by each yaw about the hips of ``joints_world``
    about the camera's vertical, under even light: the cameras and sampler seeds (the yaw's index)
    of the truth's side of :func:`turned_views`. Returns per yaw ((res, res, 3) float32 sRGB, the
    exact surface passes: mask, segmentation, ...)."""
    cam = camera.resized(res, res)
    axis = camera.R @ np.array([0.0, 1.0, 0.0])
    pivot = hip_pivot(camera, joints_world)
    fv = FlatView([mesh], cam, NOVEL_BACKGROUND, spp)
    return [fv.render(turned_camera(cam, pivot, axis, dy, f"yaw_{dy:g}"), seed=i, surface=True) for i, dy in enumerate(yaws)]


def texture_view_scores(image: np.ndarray, truth: np.ndarray, mask: np.ndarray, labels: np.ndarray,
                        garments=SCORED_GARMENTS, min_pixels: int = MIN_GARMENT_PIXELS) -> dict:
    """One texture-only view against the truth's: the same body, camera and noise, only the
    texture differs.

    Args:
        image, truth: (H, W, 3) sRGB in [0, 1]. mask: (H, W) bool, the body's pixels.
        labels: (H, W) int garment labels of the truth (its segmentation pass).
        garments: label names to score one by one; min_pixels: fewer pixels, that label is left out.

    Returns:
        {"psnr" (dB, capped at PSNR_CAP_DB), "ssim", "pixels", "garments": {name: {"psnr",
        "delta_e00" (the mean per-pixel ΔE00), "pixels"}}}.
    """
    import torch

    from diffav.core.colour import delta_e_ciede2000, srgb_to_lab

    a, b = np.clip(np.asarray(image, np.float64), 0, 1), np.clip(np.asarray(truth, np.float64), 0, 1)
    mask = np.asarray(mask, bool)
    full = ssim_map(a, b)
    de = delta_e_ciede2000(srgb_to_lab(torch.from_numpy(a)), srgb_to_lab(torch.from_numpy(b))).numpy()
    out = {"psnr": masked_psnr(a, b, mask), "ssim": masked_ssim(a, b, mask, full=full), "pixels": int(mask.sum()), "garments": {}}
    for name in garments:
        m = mask & (np.asarray(labels) == GARMENT_LABELS.index(name))
        if m.sum() >= min_pixels:
            out["garments"][name] = {"psnr": masked_psnr(a, b, m), "delta_e00": float(de[m].mean()), "pixels": int(m.sum())}
    return out


def texture_only_views(true_mesh, texture_srgb: np.ndarray, true_camera, true_joints_world: np.ndarray, yaws, res: int,
                       spp: int, truth: list | None = None) -> list[dict]:
    """A texture on the TRUE body against the true texture on the same body (see the module
    docstring), from the photo camera turned by each yaw about the true hips.

    Args:
        true_mesh: the true subject's textured RenderMesh (its scan, in the body's UV layout).
        texture_srgb: (T, T, 3) the texture to score, sRGB in [0, 1] (or uint8), in the same UV
            layout; resampled to the true texture's size.
        true_camera: the photo's true camera; true_joints_world: (J, 3) the true body's joints.
        yaws: degrees, relative to the photo; res, spp: size and samples of each view.
        truth: :func:`turned_renders` of ``true_mesh`` with the same arguments, to reuse
            across textures (rendered here when None).

    Returns:
        per yaw: {"camera": "yaw_<deg>", "metrics": :func:`texture_view_scores`, "image",
        "truth": (res, res, 3) sRGB}.
    """
    truth = truth if truth is not None else turned_renders(true_mesh, true_camera, true_joints_world, yaws, res, spp)
    if len(truth) != len(yaws):
        raise ValueError(f"truth has {len(truth)} views for {len(yaws)} yaws")
    mesh = retextured(true_mesh, texture_srgb, size=true_mesh.texture.shape[0])
    ours = turned_renders(mesh, true_camera, true_joints_world, yaws, res, spp)
    rows = []
    for dy, (t_img, t_surf), (a_img, _) in zip(yaws, truth, ours):
        rows.append({"camera": f"yaw_{dy:g}", "metrics": texture_view_scores(a_img, t_img, t_surf.mask, t_surf.segmentation),
                     "image": a_img, "truth": t_img})
    return rows


def uv_texture_scores(texture: np.ndarray, truth: np.ndarray, labels: np.ndarray, region: np.ndarray,
                      garments=SCORED_GARMENTS, min_texels: int = MIN_GARMENT_PIXELS) -> dict:
    """A texture against the true albedo on the texels of ``region``, per garment.

    Args:
        texture, truth: (R, R, 3) sRGB (float in [0, 1], or uint8), the same UV layout.
        labels: (R, R) int true garment labels. region: (R, R) bool (e.g. the layout's texels
            the photo did not see).

    Returns:
        {"psnr", "delta_e00" (mean per texel), "texels", "garments": {name: {"psnr",
        "delta_e00", "texels"}}} (a garment with fewer than ``min_texels`` texels is left out).
    """
    import torch

    from diffav.core.colour import delta_e_ciede2000, srgb_to_lab

    def unit(x):
        x = np.asarray(x)
        return x.astype(np.float64) / 255.0 if x.dtype == np.uint8 else np.clip(x.astype(np.float64), 0, 1)

    a, b = unit(texture), unit(truth)
    region, labels = np.asarray(region, bool), np.asarray(labels)
    if a.shape != b.shape or a.shape[:2] != region.shape or labels.shape != region.shape:
        raise ValueError(f"texture {a.shape}, truth {b.shape}, labels {labels.shape} and region {region.shape} must agree")
    de = delta_e_ciede2000(srgb_to_lab(torch.from_numpy(a)), srgb_to_lab(torch.from_numpy(b))).numpy()
    out = {"psnr": masked_psnr(a, b, region), "delta_e00": float(de[region].mean()) if region.any() else math.nan,
           "texels": int(region.sum()), "garments": {}}
    for name in garments:
        m = region & (labels == GARMENT_LABELS.index(name))
        if m.sum() >= min_texels:
            out["garments"][name] = {"psnr": masked_psnr(a, b, m), "delta_e00": float(de[m].mean()), "texels": int(m.sum())}
    return out


def paired_bootstrap(differences, resamples: int = 10000, level: float = 0.95, seed: int = 0) -> dict:
    """The mean of per-subject paired differences (method A minus method B on the same subjects)
    and its percentile bootstrap interval: subjects are resampled with replacement.

    Args:
        differences: (N,) finite numbers, one per subject (NaNs are dropped).
        resamples, level: bootstrap draws and the interval's coverage; seed: the draws' seed
            (fixed, so a report is reproducible).

    Returns:
        {"mean", "low", "high", "n"}; NaNs for no subjects, the mean itself as both ends for one.
    """
    d = np.asarray([x for x in np.asarray(differences, np.float64).ravel() if math.isfinite(x)])
    if len(d) == 0:
        return {"mean": math.nan, "low": math.nan, "high": math.nan, "n": 0}
    means = d[np.random.default_rng(seed).integers(0, len(d), (resamples, len(d)))].mean(1)
    tail = 100 * (1 - level) / 2
    return {"mean": float(d.mean()), "low": float(np.percentile(means, tail)), "high": float(np.percentile(means, 100 - tail)),
            "n": len(d)}
