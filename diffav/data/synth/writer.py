"""The subject folder, file by file (every write atomic; ``params.json`` last marks it complete).

``DIR/subject_{i:05d}/``:

- ``scan.obj``, ``scan.mtl``, ``scan.png``: the textured scan (``v``, ``vt``, ``f v/vt``), posed
  and clothed, world frame (Y up, facing +Z), metres; the texture in sRGB, 8 bit, texture_res².
- ``scan_face_labels.npy``: (F_scan,) uint8 garment label per scan face (GARMENT_LABELS).
- ``gt_texture.png``: (uv_res, uv_res, 3) sRGB texture in the body's UV space.
- ``gt_segmentation.png``: (uv_res, uv_res) uint8 label map, 0 outside the layout.
- ``gt_displacement.exr``: rest-pose offsets in the local (tangent, bitangent, normal) frame of
  the rest body without offsets, metres: channels ``disp.T``, ``disp.B``, ``disp.N``.
- ``registration.npz``: float32 ``pose`` (J, 3), ``shape`` (6,), ``offsets`` (V, 3) (rest pose),
  ``vertices`` (V, 3) (posed clothed body): the exact ground-truth registration.
- ``preview.png`` (optional): front and back renders, texture and segmentation side by side.
- ``params.json``: what the subject was drawn from and what it holds.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from diffav.core.labels import GARMENT_LABELS
from diffav.data.synth.preview import preview_sheet
from diffav.io.atomic import remove_temporaries, write_bytes, write_json
from diffav.io.images import write_exr, write_png
from diffav.io.mesh import write_obj

FILES = (
    "scan.obj",
    "scan.mtl",
    "scan.png",
    "scan_face_labels.npy",
    "gt_texture.png",
    "gt_segmentation.png",
    "gt_displacement.exr",
    "registration.npz",
)


def _npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


def _npz_bytes(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # zip entries carry a fixed 1980 timestamp: same arrays, same bytes
    return buf.getvalue()


def params_of(subj, preset: str, uv_res: int, texture_res: int) -> dict:
    return {
        "id": subj.name,
        "seed": subj.seed,
        "index": subj.index,
        "preset": preset,
        "body": "anny",
        "phenotype": {k: round(float(v), 6) for k, v in subj.phenotype.items()},
        "pose_kind": subj.pose_kind,
        "outfit": subj.outfit,
        "uv_res": int(uv_res),
        "texture_res": int(texture_res),
        "labels": list(GARMENT_LABELS),
        "scan": {"vertices": len(subj.scan.vertices), "faces": len(subj.scan.faces), "texcoords": len(subj.scan.uv)},
        "files": list(FILES),
    }


def write_subject(folder: str | Path, subj, preset: str, uv_res: int, texture_res: int, preview: bool = True) -> Path:
    """Write one subject's folder (see the module docstring); ``params.json`` goes last."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    # A rerun over an older, different subject: drop its completion marker first, so a crash
    # halfway leaves a folder that reads as incomplete.
    (folder / "params.json").unlink(missing_ok=True)
    remove_temporaries(folder)  # of a run killed while writing this subject (the folder is its own)
    s = subj.scan
    write_obj(folder / "scan.obj", s.vertices, s.faces, s.uv, s.uv_faces, subj.texture, comment="diffav synthetic scan")
    write_bytes(folder / "scan_face_labels.npy", _npy_bytes(subj.scan_labels.astype(np.uint8)))
    write_png(folder / "gt_texture.png", subj.gt_texture)
    write_png(folder / "gt_segmentation.png", subj.segmentation.astype(np.uint8))
    d = subj.displacement
    write_exr(folder / "gt_displacement.exr", {"disp.T": d[..., 0], "disp.B": d[..., 1], "disp.N": d[..., 2]})
    write_bytes(
        folder / "registration.npz",
        _npz_bytes(
            pose=subj.pose.astype(np.float32),
            shape=subj.shape.astype(np.float32),
            offsets=subj.offsets.astype(np.float32),
            vertices=subj.vertices.astype(np.float32),
        ),
    )
    if preview:
        write_png(folder / "preview.png", preview_sheet(subj))
    write_json(folder / "params.json", params_of(subj, preset, uv_res, texture_res))
    return folder


def subject_complete(folder: str | Path, **expected) -> bool:
    """Whether ``folder`` holds a finished subject whose params match ``expected`` (e.g. seed,
    index, uv_res, texture_res, preset) and all of whose files exist."""
    folder = Path(folder)
    try:
        params = json.loads((folder / "params.json").read_text())
    except (OSError, ValueError):
        return False
    if any(params.get(k) != v for k, v in expected.items()):
        return False
    return all((folder / f).is_file() for f in FILES)
