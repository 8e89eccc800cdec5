"""``report.json`` and ``report.png`` of a photo -> avatar run.

report.png, first row: the photo with its keypoints (input, red) and the fitted body's (green)
and the mask outline; the re-render from the photo's camera; its error heatmap (and the same
after ``--refine``). Second row: the partial texture, the avatar's texture (completion plus the
photo's colours, refined with ``--refine``), the completed segmentation,
and the avatar from three novel cameras (side, back, other side).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from diffav.io.atomic import json_safe, write_json
from diffav.io.images import to_uint8, write_png
from diffav.render.camera import orbit_camera
from diffav.render.outputs import contact_sheet

NOVEL_YAWS = (90.0, 180.0, 270.0)


def _square(img: np.ndarray, fill: int = 255) -> np.ndarray:
    """Letterbox an (H, W, 3) uint8 image to a square."""
    h, w = img.shape[:2]
    s = max(h, w)
    out = np.full((s, s, 3), fill, np.uint8)
    y, x = (s - h) // 2, (s - w) // 2
    out[y : y + h, x : x + w] = img[..., :3]
    return out


def overlay(photo_srgb8: np.ndarray, mask: np.ndarray, keypoints: np.ndarray, fitted: np.ndarray) -> np.ndarray:
    """The photo with the mask outline (yellow), input keypoints (red) and fitted ones (green)."""
    import cv2

    img = np.ascontiguousarray(photo_srgb8[..., :3]).copy()
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    t = max(1, round(max(img.shape[:2]) / 256))
    cv2.drawContours(img, contours, -1, (255, 220, 0), t)
    for (x, y, c), (fx, fy) in zip(keypoints, fitted):
        if c > 0.1:
            cv2.circle(img, (int(round(x)), int(round(y))), 2 * t, (230, 30, 30), -1)
            cv2.line(img, (int(round(x)), int(round(y))), (int(round(fx)), int(round(fy))), (255, 255, 255), 1)
        cv2.circle(img, (int(round(fx)), int(round(fy))), t + 1, (30, 200, 60), -1)
    return img


def novel_views(avatar, res: int, spp: int, film=None) -> list[tuple[str, np.ndarray]]:
    """The avatar from :data:`NOVEL_YAWS` (degrees from its front), (H, W, 3) uint8 each, through
    ``film`` (its :class:`~diffav.photo.animate.AvatarFilm` at ``res`` and ``spp``, e.g. the
    turntable's) or a new one."""
    from dataclasses import replace

    from diffav.body.posing import facing_yaw
    from diffav.photo.animate import AvatarFilm

    film = film or AvatarFilm(avatar, res, spp)
    yaw0 = facing_yaw(avatar.pose[0])
    rig = replace(film.rig, elevation=0.1)
    return [(f"yaw {dy:g}", film.frame(orbit_camera(yaw0 + math.radians(dy), res, res, rig, f"novel_{dy:g}"), seed=i))
            for i, dy in enumerate(NOVEL_YAWS)]


def sheet_rows(photo, evidence, fit, partial, completion, rerender, refined, avatar, palette) -> list[list[tuple[np.ndarray, str]]]:
    """The sheet's first two rows as (image, label) tiles: the photo with keypoints and mask, the
    re-render and its error (and after ``--refine``); the partial texture, the avatar's texture
    and the completed segmentation. :func:`report_sheet` and the demo's sheet both start with
    them."""
    def db(x):
        return "inf" if not math.isfinite(x) else f"{x:.1f} dB"

    proj, _ = fit.camera.project(fit.joints.astype(np.float64))
    m = rerender["metrics"]
    row1 = [(overlay(photo.srgb8, evidence.mask, evidence.keypoints, proj), "input, keypoints, mask"),
            (to_uint8(rerender["image"]), f"re-render {db(m['psnr'])}"), (rerender["heatmap"], f"error, SSIM {m['ssim']:.3f}")]
    if refined is not None:
        r = refined.rerender["metrics"]
        row1 += [(to_uint8(refined.rerender["image"]), f"refined {db(r['psnr'])}"), (refined.rerender["heatmap"], f"error, SSIM {r['ssim']:.3f}")]
    seg = (np.asarray(palette)[completion.segmentation.cpu().numpy()] * 255 + 0.5).astype(np.uint8)
    # The avatar's own texture (what avatar.png holds): the completion, with the photo's colours
    # at the export resolution on the texels it sees, refined when --refine ran.
    row2 = [(to_uint8(partial.texture), f"partial texture {partial.coverage:.0%}"),
            (to_uint8(avatar.texture), "avatar texture" + (" (refined)" if refined is not None else "")), (seg, "segmentation")]
    return [row1, row2]


def grid(rows: list[list[tuple[np.ndarray, str]]], tile: int = 224) -> np.ndarray:
    """(H, W, 3) uint8: rows of (image, label) tiles, each letterboxed square, short rows padded white."""
    cols = max(len(r) for r in rows)
    blank = (np.full((8, 8, 3), 255, np.uint8), "")
    tiles = [t for r in rows for t in r + [blank] * (cols - len(r))]
    return contact_sheet([_square(i) for i, _ in tiles], columns=cols, labels=[lab for _, lab in tiles], tile=tile)


def report_sheet(photo, evidence, fit, partial, completion, rerender, refined, avatar, palette, res: int, spp: int,
                 film=None) -> np.ndarray:
    rows = sheet_rows(photo, evidence, fit, partial, completion, rerender, refined, avatar, palette)
    rows[1] += [(img, f"avatar {name}") for name, img in novel_views(avatar, res, spp, film)]
    return grid(rows)


def build_report(out: Path, cfg, photo, evidence, fit, partial, label_source, focal: dict, completer, rerender, refined,
                 outputs, timings, consistency: dict | None = None) -> dict:
    """What report.json holds, less report.png's entries and the total time.

    Args:
        consistency: the garment-consistency score of the final texture (no ground truth; see
            :mod:`diffav.completion.consistency`, whose NATURAL_RANGE the report carries beside it).
    """
    from diffav.completion.consistency import NATURAL_RANGE

    return {
        "photo": photo.path,
        "out": str(out),
        "settings": asdict(cfg),
        "input": {"size": list(photo.original_size), "working_size": [photo.width, photo.height], "sources": evidence.sources,
                  "labels": label_source, "focal": focal, "cut_off": evidence.cut_off,
                  "completion": getattr(cfg, "completion", "model")},
        "warnings": evidence.warnings,
        "metrics": {
            "fit": {
                "keypoint_error_px": _last(fit.metrics["keypoint_error_px"]),
                "silhouette_iou": _last(fit.metrics.get("silhouette_iou", {"-": float("nan")})),
                "stages": fit.metrics,
            },
            "partial": {"uv_res": completer.uv_res, "coverage": partial.coverage, "visible_texels": int(partial.visibility.sum()),
                        "mask_erosion_px": partial.erode},
            "rerender": rerender["metrics"],
            "avatar_iou": _iou(rerender["mask"], evidence.mask),
            "refined": refined.rerender["metrics"] if refined is not None else None,
            "refined_avatar_iou": _iou(refined.rerender["mask"], evidence.mask) if refined is not None else None,
            "refine": refined.info if refined is not None else None,
            "heatmap_max_error": 0.25,
            "garment_consistency": consistency,
            "garment_consistency_natural_range": NATURAL_RANGE if consistency is not None else None,
        },
        "timings_s": dict(timings),
        "outputs": {k: Path(v).name for k, v in outputs.items()},
    }


def write_report(out: Path, cfg, photo, evidence, fit, partial, label_source, focal: dict, completion, completer, rerender, refined,
                 avatar, outputs, timings, t_start, consistency: dict | None = None, film=None) -> dict:
    """Write report.png and report.json; returns the report. ``film``: the avatar's
    :class:`~diffav.photo.animate.AvatarFilm` when one is built already (the turntable's)."""
    report = build_report(out, cfg, photo, evidence, fit, partial, label_source, focal, completer, rerender, refined, outputs, timings,
                          consistency)
    t0 = time.perf_counter()
    sheet = report_sheet(photo, evidence, fit, partial, completion, rerender, refined, avatar, completer.ctx.palette, cfg.turntable_res, cfg.spp,
                         film)
    write_png(out / "report.png", sheet)
    report["timings_s"]["report_png"] = round(time.perf_counter() - t0, 3)
    report["outputs"].update({"report_png": "report.png", "report_json": "report.json"})
    report["timings_s"]["total"] = round(time.perf_counter() - t_start, 3)
    report = json_safe(report)
    write_json(out / "report.json", report)
    return report


def _last(stages: dict) -> float:
    vals = list(stages.values())
    return float(vals[-1]) if vals else float("nan")


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum()) / max(float((a | b).sum()), 1.0)
