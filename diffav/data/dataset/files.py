"""The files of a subject: per-view images, IUV EXRs and cameras, the partial maps, the copied
ground truth and the contact sheet. Every file is written atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from diffav.data.dataset import inputs
from diffav.data.dataset.corrupt import IUV
from diffav.data.dataset.views import ViewPlan
from diffav.io.atomic import write_bytes, write_json
from diffav.io.images import (
    linear_to_srgb8,
    read_exr,
    read_image,
    read_label_map,
    to_uint8,
    write_exr,
    write_png,
)
from diffav.render.outputs import as_rgb8, contact_sheet
from diffav.uv import colorize_labels

VIEW_FILES = {"rgb": "rgb.png", "mask": "mask.png", "iuv": "iuv.exr", "segmentation": "segmentation.png", "camera": "camera.json"}
PARTIAL_FILES = {"partial_texture": "partial_texture.png", "partial_segmentation": "partial_segmentation.png",
                 "visibility": "visibility.png"}


def iuv_channels(iuv: IUV, depth: bool = True) -> dict:
    """EXR channels of an IUV: uv.U/uv.V float32, uv.I (part), mask, segmentation half, Z."""
    ch = {"uv.U": iuv.uv[..., 0].astype(np.float32), "uv.V": iuv.uv[..., 1].astype(np.float32),
          "uv.I": iuv.part.astype(np.float16), "mask": iuv.mask.astype(np.float16),
          "segmentation": iuv.labels.astype(np.float16)}
    if depth:
        ch["Z"] = iuv.depth.astype(np.float32)
    return ch


def write_view(vdir: Path, plan: ViewPlan, rgb: np.ndarray, iuv: IUV) -> None:
    vdir.mkdir(parents=True, exist_ok=True)
    write_png(vdir / "rgb.png", linear_to_srgb8(rgb))
    write_png(vdir / "mask.png", to_uint8(iuv.mask.astype(np.float32)), rle=True)
    write_png(vdir / "segmentation.png", iuv.labels.astype(np.uint8), rle=True)
    write_exr(vdir / "iuv.exr", iuv_channels(iuv), compression="rle")
    write_json(vdir / "camera.json", plan.camera.to_dict())


def write_partial(vdir: Path, pm, corrupted: IUV | None) -> None:
    vdir.mkdir(parents=True, exist_ok=True)
    write_png(vdir / "partial_texture.png", linear_to_srgb8(pm.texture))
    write_png(vdir / "partial_segmentation.png", pm.segmentation.astype(np.uint8), rle=True)
    write_png(vdir / "visibility.png", to_uint8(pm.visibility.astype(np.float32)), rle=True)
    if corrupted is not None:
        write_exr(vdir / "iuv_corrupt.exr", iuv_channels(corrupted), compression="rle")


def copy_gt(gt: dict[str, Path], folder: Path, dest: Path, uv_res: int, out: Path) -> dict[str, str]:
    """Copy the ground-truth maps into the dataset, resampled to uv_res when they differ
    (texture: area filter, labels: nearest, displacement: bilinear). Returns relative paths by kind."""
    import cv2

    if not gt:
        return {}
    dest.mkdir(parents=True, exist_ok=True)
    rel = {}
    names = {"texture": "texture.png", "segmentation": "segmentation.png", "displacement": "displacement.exr"}
    size = (uv_res, uv_res)
    for kind, src in sorted(gt.items()):
        target = dest / names[kind]
        if kind == "texture" and read_image(src).shape[:2] != size:
            write_png(target, cv2.resize(read_image(src)[..., :3], size, interpolation=cv2.INTER_AREA))
        elif kind == "segmentation" and read_label_map(src).shape != size:
            write_png(target, cv2.resize(read_label_map(src).astype(np.uint8), size, interpolation=cv2.INTER_NEAREST))
        elif kind == "displacement" and next(iter(read_exr(src).values())).shape != size:
            ch = read_exr(src)
            write_exr(target, {k: cv2.resize(ch[k], size, interpolation=cv2.INTER_LINEAR) for k in inputs.DISPLACEMENT_CHANNELS})
        else:
            write_bytes(target, src.read_bytes())
        rel[kind] = target.relative_to(out).as_posix()
    return rel


def copy_metadata(folder: Path, dest: Path, out: Path) -> dict[str, str]:
    """Copy params.json (and registration.npz when present) beside the subject's views."""
    dest.mkdir(parents=True, exist_ok=True)
    rel = {}
    for kind, name in (("params", inputs.PARAMS), ("registration", inputs.REGISTRATION)):
        if (folder / name).is_file():
            write_bytes(dest / name, (folder / name).read_bytes())
            rel[kind] = (dest / name).relative_to(out).as_posix()
    return rel


def colorize(labels: np.ndarray) -> np.ndarray:
    return colorize_labels(np.asarray(labels, np.int64), 256)


def write_sheet(path: Path, sheet: dict, scan, uv_res: int) -> None:
    """Frontal views, their partial textures, orbit views, a few segmentation views, and the
    full texture and segmentation in UV; each group starts a new row."""
    import cv2

    def rgb8(img):
        return img if img.dtype == np.uint8 else linear_to_srgb8(img)

    groups = [("frontal", [rgb8(x) for x in sheet["frontal"]]), ("partial", [rgb8(x) for x in sheet["partial"]]),
              ("orbit", [rgb8(x) for x in sheet["orbit"]]), ("seg", sheet["seg"][:8])]
    tex = as_rgb8(read_image(scan.gt["texture"])) if "texture" in scan.gt else linear_to_srgb8(scan.meshes[0].texture)
    uvmaps = [cv2.resize(tex, (uv_res, uv_res), interpolation=cv2.INTER_AREA)]
    if scan.label_map is not None:
        uvmaps.append(cv2.resize(colorize(scan.label_map), (uv_res, uv_res), interpolation=cv2.INTER_NEAREST))
    groups.append(("uv", uvmaps))
    groups = [(n, g) for n, g in groups if g]
    cols = min(10, max(len(g) for _, g in groups))
    images, labels = [], []
    for name, group in groups:
        for start in range(0, len(group), cols):
            row = group[start : start + cols]
            images += row + [np.full_like(row[0], 255)] * (cols - len(row))
            labels += [f"{name} {start + k}" for k in range(len(row))] + [""] * (cols - len(row))
    path.parent.mkdir(parents=True, exist_ok=True)
    write_png(path, contact_sheet(images, columns=cols, labels=labels, tile=128))
