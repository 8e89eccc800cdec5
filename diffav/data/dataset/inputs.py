"""The scan-folder contract: one folder per subject, holding

- ``scan.obj`` + ``scan.mtl`` + ``scan.png``: the textured scan (posed, clothed, world frame,
  metres), its texture coordinates in the body's UV layout;
- ``scan_face_labels.npy``: (F_scan,) garment labels per face (optional);
- ``gt_texture.png``, ``gt_segmentation.png``, ``gt_displacement.exr`` (channels disp.T, disp.B,
  disp.N), ``registration.npz``: ground truth in UV (optional: real scans may have none);
- ``params.json``: written last; a folder without it is incomplete and skipped.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from diffav.errors import InputError
from diffav.io.images import read_exr, read_image, read_label_map
from diffav.io.mesh import load_meshes

log = logging.getLogger(__name__)

SCAN = "scan.obj"
PARAMS = "params.json"
FACE_LABELS = "scan_face_labels.npy"
REGISTRATION = "registration.npz"
GT_FILES = {"texture": "gt_texture.png", "segmentation": "gt_segmentation.png", "displacement": "gt_displacement.exr"}
DISPLACEMENT_CHANNELS = ("disp.T", "disp.B", "disp.N")


def discover_subjects(scans: str | Path) -> tuple[list[str], list[str]]:
    """(complete, incomplete) subject folder names under ``scans``, sorted by name.

    Raises:
        InputError: ``scans`` is missing, not a folder, or holds no complete subject.
    """
    scans = Path(scans)
    if not scans.exists():
        raise InputError(f"{scans}: scan folder not found")
    if not scans.is_dir():
        raise InputError(f"{scans}: is a file, not a folder of subject folders")
    folders = sorted(p.name for p in scans.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not folders:
        raise InputError(f"{scans}: no subject folders (expected one folder per subject with {SCAN} and {PARAMS})")
    complete = [f for f in folders if (scans / f / PARAMS).is_file()]
    incomplete = [f for f in folders if f not in complete]
    for f in incomplete:
        log.warning("%s: no %s (the subject is incomplete); skipped", scans / f, PARAMS)
    if not complete:
        raise InputError(f"{scans}: none of its {len(folders)} subject folder(s) is complete (no {PARAMS} in any)")
    return complete, incomplete


def input_files(folder: Path) -> list[Path]:
    """The files of a subject folder that its outputs depend on, sorted."""
    names = {SCAN, "scan.mtl", "scan.png", PARAMS, FACE_LABELS, REGISTRATION, *GT_FILES.values()}
    return sorted(p for p in folder.iterdir() if p.is_file() and p.name in names)


def input_hash(folder: Path) -> str:
    """Digest of the names and contents of a subject's input files: a resumed build redoes a
    subject whose scan or ground truth changed since its samples were written."""
    h = hashlib.blake2b(digest_size=8)
    for p in input_files(folder):
        h.update(p.name.encode() + b"\0")
        with open(p, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


@dataclass
class Scan:
    """A loaded subject.

    Attributes:
        meshes: the scan's RenderMeshes, textured, in body UV.
        face_labels: per mesh, (F,) int32 garment labels, or None.
        label_map: (H, W) int32 gt segmentation in UV, or None.
        gt: ground-truth maps present, by kind (texture, segmentation, displacement).
    """

    meshes: list
    face_labels: list | None
    label_map: np.ndarray | None
    gt: dict[str, Path]


def load_scan(folder: Path) -> Scan:
    """Load and check a subject folder. Raises InputError naming the bad file."""
    path = folder / SCAN
    meshes = load_meshes(path, name="scan")
    check_texture_reference(path)
    for m in meshes:
        if m.uv is None or m.texture is None:
            raise InputError(f"{path}: the scan has no texture (needs scan.mtl with 'map_Kd scan.png' and uv coordinates)")
    gt = {k: folder / name for k, name in GT_FILES.items() if (folder / name).is_file()}
    label_map = None
    if "segmentation" in gt:
        label_map = read_label_map(gt["segmentation"])
        if label_map.min() < 0 or label_map.max() > 255:
            raise InputError(f"{gt['segmentation']}: labels must be in [0, 255], got [{label_map.min()}, {label_map.max()}]")
        for m in meshes:
            m.label_map = label_map
    face_labels = None
    fl_path = folder / FACE_LABELS
    if fl_path.is_file():
        try:
            labels = np.load(fl_path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(f"{fl_path}: not a readable .npy array ({exc})") from None
        total = sum(len(m.faces) for m in meshes)
        if labels.ndim != 1 or not np.issubdtype(labels.dtype, np.integer) or len(labels) != total:
            got = f"{labels.shape} {labels.dtype}"
            raise InputError(f"{fl_path}: expected ({total},) integer labels, one per scan face, got {got}")
        # Face labels follow the file's face order; meshes come out of the file in that order.
        offsets = np.cumsum([0] + [len(m.faces) for m in meshes])
        face_labels = [labels[a:b].astype(np.int32) for a, b in zip(offsets[:-1], offsets[1:])]
    return Scan(meshes, face_labels, label_map, gt)


def check_texture_reference(obj: Path) -> None:
    """Fail unless the OBJ names a material library whose ``map_Kd`` image exists.

    Checked in the files because trimesh invents a 2x2 grey texture for an OBJ with texture
    coordinates but no (or a missing) material, so the loaded mesh alone looks textured.
    """
    libs = []
    with open(obj, "rb") as f:
        for line in f:
            if line.startswith(b"mtllib"):
                libs += line.split()[1:]
    if not libs:
        raise InputError(f"{obj}: the scan has no texture (no 'mtllib' line; needs scan.mtl with 'map_Kd scan.png')")
    for name in libs:
        mtl = obj.parent / name.decode(errors="replace")
        if not mtl.is_file():
            raise InputError(f"{obj}: the scan has no texture (its material file {mtl.name} is missing)")
        for line in mtl.read_text(errors="replace").splitlines():
            parts = line.split()
            if parts and parts[0] == "map_Kd" and len(parts) > 1:
                image = obj.parent / parts[-1]
                if not image.is_file():
                    raise InputError(f"{obj}: the scan has no texture ({mtl.name} names {parts[-1]}, which is missing)")
                return
    raise InputError(f"{obj}: the scan has no texture (no 'map_Kd' in {', '.join(n.decode() for n in libs)})")


def check_gt(gt: dict[str, Path]) -> None:
    """Read the ground-truth maps once, so a corrupt one fails its subject with its name."""
    if "texture" in gt:
        read_image(gt["texture"])
    if "displacement" in gt:
        ch = read_exr(gt["displacement"])
        missing = [c for c in DISPLACEMENT_CHANNELS if c not in ch]
        if missing:
            raise InputError(f"{gt['displacement']}: lacks channel(s) {', '.join(missing)} (has {', '.join(sorted(ch))})")
