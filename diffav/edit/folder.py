"""Avatar folders as the edits read and write them: the maps ``diffav avatar`` writes
(:func:`diffav.photo.pipeline.write_outputs`), checked before any work, and a new folder of the
same kind for the edited avatar.

An avatar folder holds, at the completion's UV resolution R: ``texture.png``,
``segmentation.png`` and ``displacement.exr`` (the completed maps), ``partial_texture.png``,
``partial_segmentation.png`` and ``visibility.png`` (what the completion saw), plus ``avatar.png``
(the export texture, T x T), ``fit.json`` (pose and shape) and the meshes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from diffav.core.labels import GARMENT_LABELS
from diffav.errors import InputError
from diffav.io.images import read_exr, read_image, read_label_map
from diffav.io.jsonfile import read_json

MAPS = ("texture.png", "segmentation.png", "displacement.exr", "partial_texture.png", "partial_segmentation.png",
        "visibility.png", "avatar.png", "fit.json")


@dataclass
class AvatarMaps:
    """One avatar's maps (R = UV resolution, T = export texture size).

    Attributes:
        texture: (R, R, 3) float32 sRGB in [0, 1], the completed texture (exactly k / 255).
        segmentation: (R, R) int64 completed labels (:data:`GARMENT_LABELS`).
        displacement: (R, R, 3) float32 metres (tangent, bitangent, normal).
        partial_texture: (R, R, 3) float32, 0 where unseen. partial_segmentation: (R, R) int64.
        visibility: (R, R) bool texels the completion saw.
        export_texture: (T, T, 3) float32 sRGB in [0, 1] (``avatar.png``).
        fit: fit.json's contents (pose, shape, camera).
        source: the folder it was read from ("" when made in memory).
    """

    texture: np.ndarray
    segmentation: np.ndarray
    displacement: np.ndarray
    partial_texture: np.ndarray
    partial_segmentation: np.ndarray
    visibility: np.ndarray
    export_texture: np.ndarray
    fit: dict = field(default_factory=dict)
    source: str = ""

    @property
    def uv_res(self) -> int:
        return int(self.texture.shape[0])

    def shape_vector(self) -> np.ndarray | None:
        """(6,) float32 phenotypes from fit.json (None: the average body)."""
        from diffav.body.anny_body import PHENOTYPES

        shape = self.fit.get("shape")
        if isinstance(shape, dict):
            return np.array([float(shape[k]) for k in PHENOTYPES], np.float32)
        return None if shape is None else np.asarray(shape, np.float32)

    def pose_array(self) -> np.ndarray | None:
        pose = self.fit.get("pose")
        return None if pose is None else np.asarray(pose, np.float32)

    def replaced(self, **kw) -> AvatarMaps:
        return replace(self, **kw)


def garment_label(name: str, allowed: tuple[str, ...]) -> int:
    """The label of garment ``name``, one of ``allowed``, else InputError."""
    if name not in allowed:
        raise InputError(f"unknown garment {name!r}; choose one of {', '.join(allowed)}")
    return GARMENT_LABELS.index(name)


def read_avatar(folder: str | Path) -> AvatarMaps:
    """Read and check an avatar folder written by ``diffav avatar`` (or an edit).

    Raises:
        InputError: no such folder; missing files (all named); unreadable maps; maps of
            different sizes; labels outside :data:`GARMENT_LABELS`; a fit.json without pose and shape.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: avatar folder not found")
    missing = [m for m in MAPS if not (folder / m).is_file()]
    if missing:
        raise InputError(f"{folder}: not a complete avatar folder, missing {', '.join(missing)} (written by 'diffav avatar')")
    tex = read_image(folder / "texture.png")[..., :3]
    ptex = read_image(folder / "partial_texture.png")[..., :3]
    big = read_image(folder / "avatar.png")[..., :3]
    seg = read_label_map(folder / "segmentation.png").astype(np.int64)
    pseg = read_label_map(folder / "partial_segmentation.png").astype(np.int64)
    vis = read_label_map(folder / "visibility.png") > 127
    try:
        ch = read_exr(folder / "displacement.exr")
        disp = np.stack([ch["disp.T"], ch["disp.B"], ch["disp.N"]], -1).astype(np.float32)
    except KeyError as exc:
        raise InputError(f"{folder / 'displacement.exr'}: no channel {exc} (expected disp.T, disp.B, disp.N)") from None
    r = tex.shape[0]
    sizes = {"texture.png": tex.shape[:2], "segmentation.png": seg.shape, "displacement.exr": disp.shape[:2],
             "partial_texture.png": ptex.shape[:2], "partial_segmentation.png": pseg.shape, "visibility.png": vis.shape}
    bad = [f"{k} {v[0]}x{v[1]}" for k, v in sizes.items() if tuple(v) != (r, r)]
    if bad or big.shape[0] != big.shape[1]:
        raise InputError(f"{folder}: maps differ in size (texture.png {r}x{tex.shape[1]}; {', '.join(bad) or f'avatar.png {big.shape[0]}x{big.shape[1]}'})")
    for name, lab in (("segmentation.png", seg), ("partial_segmentation.png", pseg)):
        if lab.min() < 0 or lab.max() >= len(GARMENT_LABELS):
            raise InputError(f"{folder / name}: label {int(lab.max())} outside 0..{len(GARMENT_LABELS) - 1} ({', '.join(GARMENT_LABELS)})")
    fit = read_json(folder / "fit.json", "fit")
    if not isinstance(fit, dict) or "pose" not in fit or "shape" not in fit:
        raise InputError(f"{folder / 'fit.json'}: no pose and shape (written by 'diffav avatar')")
    out = AvatarMaps(tex.astype(np.float32), seg, disp, ptex.astype(np.float32), pseg, vis, big.astype(np.float32), fit, str(folder))
    try:
        out.shape_vector(), out.pose_array()
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{folder / 'fit.json'}: unreadable pose or shape ({exc})") from None
    return out


def check_same_resolution(a: AvatarMaps, b: AvatarMaps) -> None:
    if a.uv_res != b.uv_res:
        raise InputError(f"{a.source or 'avatar A'} is at {a.uv_res}² UV but {b.source or 'avatar B'} at {b.uv_res}²; "
                         "both avatars must come from models of one UV resolution")
