"""One synthetic clothed subject, end to end, and the loop that writes a folder of them.

Subject ``i`` of seed ``s`` depends on ``(s, i)`` alone (``np.random.SeedSequence([s, i])``, one
child stream each for the body, the pose, the outfit and the scan mesh), so a subject is the
same whatever ``n`` is, whichever other subjects exist, and on whichever worker it is made.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from diffav.body import default_body
from diffav.body.anny_body import PHENOTYPES
from diffav.data.synth.cases import apply_cases, case_streams, draw_flags
from diffav.data.synth.config import SynthConfig, get_preset
from diffav.data.synth.garments import (
    LAYER_LABEL,
    RestGeometry,
    SurfacePoints,
    garment_layers,
    garment_layout,
    rest_geometry,
)
from diffav.data.synth.geometry import ScanMesh, build_scan, clothing_offsets
from diffav.data.synth.outfit import sample_outfit
from diffav.data.synth.patterns import paint_texture
from diffav.data.synth.subject import (
    hand_front_arm,
    hands_clear,
    sample_phenotype,
    sample_pose,
)
from diffav.data.synth.writer import subject_complete, write_subject
from diffav.io.atomic import ensure_writable_dir
from diffav.uv import DisplacementCodec, dilate_map, rasterize_uv

# Gutter texels filled around UV islands in the textures, so bilinear lookups at island borders
# (and the downsized gt_texture) don't read black.
_GUTTER = 16
_POSE_TRIES = 8


@dataclass
class Subject:
    """Everything generated for one subject (see :mod:`diffav.data.synth.writer` for the files).

    Attributes:
        name: folder name, ``subject_{index:05d}``. seed, index: what it was drawn from.
        phenotype: {name: value} Anny phenotypes. shape: (6,) the same as a vector.
        pose: (J, 3) axis-angle. pose_kind: "standing" or a hard pose's name.
        outfit: the outfit dict (JSON types).
        offsets: (V, 3) rest-pose clothing offsets, metres. vertices: (V, 3) posed clothed body.
        rest_vertices: (V, 3) the rest body without offsets.
        scan: the scan mesh. scan_labels: (Fs,) uint8 garment label per scan face.
        texture: (T, T, 3) uint8 sRGB. gt_texture: (R, R, 3) uint8 sRGB, the same resized.
        segmentation: (R, R) uint8 labels, 0 outside the layout.
        displacement: (R, R, 3) float32 local (t, b, n) offsets, metres.
    """

    name: str
    seed: int
    index: int
    phenotype: dict
    shape: np.ndarray
    pose: np.ndarray
    pose_kind: str
    outfit: dict
    offsets: np.ndarray
    vertices: np.ndarray
    rest_vertices: np.ndarray
    scan: ScanMesh
    scan_labels: np.ndarray
    texture: np.ndarray
    gt_texture: np.ndarray
    segmentation: np.ndarray
    displacement: np.ndarray


def subject_name(index: int) -> str:
    return f"subject_{index:05d}"


def subject_rngs(seed: int, index: int) -> dict[str, np.random.Generator]:
    """Independent generators for the parts of subject ``index``: body, pose, outfit, scan.

    (The cases of :mod:`diffav.data.synth.cases` draw from a fifth child of the same sequence;
    ``SeedSequence.spawn`` numbers its children, so these four are the same either way.)
    """
    children = np.random.SeedSequence([int(seed), int(index)]).spawn(4)
    return {k: np.random.default_rng(s) for k, s in zip(("body", "pose", "outfit", "scan"), children)}


def texel_layers(geom: RestGeometry, outfit: dict, resolution: int):
    """(raster, surface points of the covered texels, their layers) at a map resolution."""
    raster = rasterize_uv(geom.uv, geom.uv_faces, resolution)
    sp = SurfacePoints.of_barycentric(geom, raster.face_index[raster.mask], raster.barycentric[raster.mask].astype(np.float64))
    return raster, sp, garment_layers(geom, outfit, sp)


def generate_subject(body, seed: int, index: int, cfg: SynthConfig, uv_res: int = 512, texture_res: int = 1024) -> Subject:
    """Draw and build subject ``index`` of ``seed`` (see the module docstring).

    Args:
        body: the Anny body (``diffav.body.default_body()``).
        cfg: the distributions (a preset from :data:`diffav.data.synth.config.PRESETS`).
        uv_res: size of the ground-truth maps. texture_res: size of the scan's texture.
    """
    import cv2
    import torch

    rngs = subject_rngs(seed, index)
    phen = sample_phenotype(rngs["body"], cfg)
    shape = np.array([phen[k] for k in PHENOTYPES], np.float32)
    shape_t = torch.from_numpy(shape)[None].to(body.dtype)
    geom = rest_geometry(body, shape_t)
    # Redraw (a few times) poses that put a hand into the head or the torso.
    parts = body.part_labels.cpu().numpy()
    flags, case_rngs = case_streams(seed, index)
    on = draw_flags(flags, cfg)
    front = None
    if "hand_front" in on:
        front = np.random.default_rng(case_rngs["hand_front"].integers(2**31))
        sides = [str(case_rngs["hand_front"].choice(["L", "R"]))]
        if case_rngs["hand_front"].random() < 0.25:
            sides = ["L", "R"]
    for _ in range(_POSE_TRIES):
        override = {sd: hand_front_arm(front, sd) for sd in sides} if front is not None else None
        pose, kind = sample_pose(rngs["pose"], cfg, body.bone_names, geom.joints, override)
        with torch.no_grad():
            v = body(pose=torch.from_numpy(pose)[None].to(body.dtype), shape=shape_t).vertices[0].cpu().numpy()
        # A hand in front of the torso comes closer to it than an ordinary pose's.
        if hands_clear(v, parts, body.part_names, 0.02 if front is not None else 0.03):
            break
    outfit = apply_cases(sample_outfit(rngs["outfit"], cfg, phen["age"]), on, case_rngs, cfg)
    if front is not None:
        outfit["cases"]["hand_front"] = {"sides": sides}

    layout = garment_layout(geom, outfit)
    offsets = clothing_offsets(geom, layout, outfit, cfg)
    with torch.no_grad():
        out = body(pose=torch.from_numpy(pose)[None].to(body.dtype), shape=shape_t, offsets=torch.from_numpy(offsets)[None].to(body.dtype))
    posed = out.vertices[0].double().cpu().numpy()

    scan = build_scan(posed, geom, rngs["scan"], cfg)
    scan_labels = LAYER_LABEL[garment_layers(geom, outfit, SurfacePoints.of_barycentric(geom, scan.parent, scan.bary))]

    raster, sp, layers = texel_layers(geom, outfit, texture_res)
    tex = dilate_map(paint_texture(geom, outfit, raster, layers, sp), raster.mask, _GUTTER)
    texture = (np.clip(tex, 0, 1) * 255 + 0.5).astype(np.uint8)
    gt_texture = cv2.resize(texture, (uv_res, uv_res), interpolation=cv2.INTER_AREA) if uv_res != texture_res else texture.copy()

    seg_raster, _, seg_layers = texel_layers(geom, outfit, uv_res)
    segmentation = np.zeros(seg_raster.resolution, np.uint8)
    segmentation[seg_raster.mask] = LAYER_LABEL[seg_layers]

    codec = DisplacementCodec(geom.faces, geom.uv, geom.uv_faces, uv_res)
    displacement = codec.encode(offsets.astype(np.float64), geom.rest_vertices).astype(np.float32)
    return Subject(
        name=subject_name(index),
        seed=int(seed),
        index=int(index),
        phenotype=phen,
        shape=shape,
        pose=pose.astype(np.float32),
        pose_kind=kind,
        outfit=outfit,
        offsets=offsets.astype(np.float32),
        vertices=posed.astype(np.float32),
        rest_vertices=geom.rest_vertices.astype(np.float32),
        scan=scan,
        scan_labels=scan_labels.astype(np.uint8),
        texture=texture,
        gt_texture=gt_texture,
        segmentation=segmentation,
        displacement=displacement,
    )


def generate_scans(
    out: str | Path,
    n: int,
    seed: int = 0,
    start: int = 0,
    uv_res: int = 512,
    texture_res: int = 1024,
    preset: str = "default",
    resume: bool = True,
    progress: bool = True,
    preview: bool = True,
) -> dict:
    """Write subjects ``start .. start + n - 1`` of ``seed`` into ``out/subject_{i:05d}/``.

    A subject whose ``params.json`` (written last) matches is skipped when ``resume``; a subject
    that fails is reported on one line and the run goes on.

    Returns:
        summary: {"out", "requested", "generated", "skipped", "failed": [names], "errors":
        {name: message}, "seconds", "seconds_per_subject"}.
    """
    from tqdm import tqdm

    cfg = get_preset(preset)
    t0 = time.perf_counter()
    out_dir = ensure_writable_dir(out)
    body = None
    generated, skipped, failed, errors = [], [], [], {}
    gen_time = 0.0
    for index in tqdm(range(start, start + n), desc="synth", unit="subject", disable=not progress):
        name = subject_name(index)
        folder = out_dir / name
        if resume and subject_complete(folder, seed=seed, index=index, uv_res=uv_res, texture_res=texture_res, preset=preset):
            skipped.append(name)
            continue
        t1 = time.perf_counter()
        try:
            if body is None:
                body = default_body()
            subj = generate_subject(body, seed, index, cfg, uv_res, texture_res)
            write_subject(folder, subj, preset=preset, uv_res=uv_res, texture_res=texture_res, preview=preview)
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # noqa: BLE001 (one bad subject must not end a long run)
            msg = " ".join(str(exc).split()) or exc.__class__.__name__
            failed.append(name)
            errors[name] = f"{exc.__class__.__name__}: {msg}"
            tqdm.write(f"diffav synth: {name} failed: {errors[name]}", file=sys.stderr)
            continue
        generated.append(name)
        gen_time += time.perf_counter() - t1
    total = time.perf_counter() - t0
    return {
        "out": str(out_dir),
        "requested": int(n),
        "generated": len(generated),
        "skipped": len(skipped),
        "failed": failed,
        "errors": errors,
        "seconds": round(total, 3),
        "seconds_per_subject": round(gen_time / len(generated), 3) if generated else None,
    }
