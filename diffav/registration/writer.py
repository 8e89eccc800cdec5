"""The registered subject folder: the same files as a generated subject
(:mod:`diffav.data.synth.writer`), so ``diffav dataset build`` reads it unchanged; every write
atomic and ``params.json`` last.

- ``scan.obj``, ``scan.mtl``, ``scan.png``: the scan in the diffav frame (Y up, facing +Z,
  metres), its texture coordinates re-parameterised into the body's UV layout, and the colour
  baked at ``texture_res``; left without material when the scan had no colour. Written by
  :func:`diffav.io.mesh.write_obj` (the three as a set, the OBJ last).
- ``scan_face_labels.npy``: per-face labels (given, or read from the stitched segmentation).
- ``gt_texture.png``, ``gt_segmentation.png``, ``gt_displacement.exr``, ``registration.npz``
  (float32 ``pose`` (J, 3), ``shape`` (6,), ``offsets`` (V, 3) rest pose, ``vertices`` (V, 3)).
- ``register.json``: the whole report (stages, timings, metrics); ``contact_sheet.png``;
  ``views/``: the orbit and segmentation renders with their cameras and the keypoints found.
- ``params.json``: what a generated subject's holds, plus ``registration`` (the report's summary).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from diffav.io.atomic import write_bytes, write_json
from diffav.io.images import linear_to_srgb8, write_exr, write_png
from diffav.io.mesh import write_obj


def npz_bytes(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


def write_registered_subject(folder: Path, result) -> list[str]:
    """Write the subject folder of a :class:`~diffav.registration.pipeline.RegistrationResult`
    (``params.json`` last). Returns the file names written, params.json excluded."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "params.json").unlink(missing_ok=True)
    files = []

    def put(name, fn, *args):
        fn(folder / name, *args)
        files.append(name)

    scan = result.scan
    texture8 = linear_to_srgb8(result.texture.texture) if result.texture is not None else None
    # scan.obj with scan.mtl and scan.png as a set (no material without colour).
    obj = write_obj(folder / "scan.obj", scan.vertices, scan.faces, result.scan_uv, result.scan_uv_faces, texture8,
                    comment="diffav registered scan")
    files += [obj[k].name for k in ("obj", "mtl", "png") if k in obj]
    if texture8 is not None:
        put("gt_texture.png", write_png, result.gt_texture)
    if result.face_labels is not None:
        put("scan_face_labels.npy", write_bytes, npy_bytes(np.asarray(result.face_labels, np.uint8)))
    if result.segmentation is not None:
        put("gt_segmentation.png", write_png, result.segmentation.labels.astype(np.uint8))
    d = result.displacement
    put("gt_displacement.exr", write_exr, {"disp.T": d[..., 0], "disp.B": d[..., 1], "disp.N": d[..., 2]})
    put(
        "registration.npz",
        write_bytes,
        npz_bytes(
            pose=result.pose.astype(np.float32),
            shape=result.shape.astype(np.float32),
            offsets=result.offsets.astype(np.float32),
            vertices=result.vertices.astype(np.float32),
        ),
    )
    if result.contact_sheet is not None:
        put("contact_sheet.png", write_png, result.contact_sheet)
    put("register.json", write_json, result.report)
    write_json(folder / "params.json", result.params(files))
    return files
