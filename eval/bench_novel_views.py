"""Unseen-view benchmark: the photo job, given the photo alone, against the true subject from the
sides and back the photo never saw. Appends a dated section to BENCHMARKS.md and writes contact
sheets of the back views (truth | each method), on the fitted body and texture only.

    .venv/bin/python eval/bench_novel_views.py [--quick] [--subjects 20] [--first 0] [--seed 31] [--res 384]
        [--methods guided,model,prior,mirror] [--reference guided] [--no-ceiling] [--work DIR]
        [--out BENCHMARKS.md] [--sheet eval_out/bench_novel_views/back_views.png] [--release] [--keys FIT_KEY/REC_KEY]

Seeds. Subjects are indices 0..N-1 of one generator seed, each seed with one use fixed in advance:

- **validation: seed 31** (the default). It was scored at least 8 times between code changes
  and chose today's default (``guided``): compare methods on it, tune on it, never quote it as a
  held-out result.
- **test: seed 53**, fixed here before any run of it (2026-12-22). It is scored once per release
  (``--seed 53 --release``; without ``--release`` the bench refuses it), and its numbers are never
  used to choose anything: no default, threshold, rule or checkpoint.
- taken by other uses, so neither validation nor test: the completion networks (texture,
  segmentation, displacement) were trained on ``diffav synth`` seed 0 (scans 0-399, the
  dataset build's own seed 0 in the model card, 1 in train/README.md's recipe), the garment
  parser on dataset views (train/train_parser.py), the texture prior on seed 41, the length
  network on seed 14; guided was tuned on seed 30, the photo refinement on seed 1 (and seed 30's
  photos); bench_photo.py uses seed 29 (also the
  prior's held-out evaluation), bench_register.py seed 11 (train/README.md,
  diffav/assets/models/MODEL_CARD.md).

Even indices are drawn from the generator's ``default`` synth preset (standing), odd ones from its
``hard`` preset (looser clothes, busier patterns, half of them in hard poses); each subject's pose
kind, sleeve and leg kind are recorded. Solid or printed garments and their lengths come from the
generator.

The photos are lit in a way training never saw: ``scenes/outdoor.json`` (a small high sun to one
side, a sky panel, a ground bounce; mirrored left/right for half the subjects) over a
sky / horizon / ground backdrop, where training used the ``studio`` rig over plain colours and
diagonal gradient, noise or blob images. The photo is built here from the lower-level calls
:func:`diffav.photo.synthetic.synthetic_photo` makes (same subject, framing and camera), only the
scene and the backdrop differ.

Each photo goes through the job as a user runs it, ``diffav avatar photo.png --completion METHOD``:
MediaPipe mask and keypoints, the shipped garment parser, the default focal length, no refine.
The stages before the completion (detection, fit, labels, partial maps) do not depend on the
method, so they run once per subject (:func:`fit_subject`, by the very functions the job calls)
and are cached under ``--work``; every method then completes the same partial maps and is
assembled and given the photo's colours as the job does (:func:`complete_avatar`); the re-render,
export and animations, which do not change the avatar, are skipped. METHODS: ``guided`` (the
default: the networks held to the structural prior by rules, :mod:`diffav.completion.guided`),
``model`` (the networks alone), ``learned`` (the structural prior corrected by the residual
generator, :mod:`diffav.completion.residual`, off by default) and the baselines ``mirror``, ``telea``, ``mean-part``, ``prior``.

Scores, in the views the photo never saw (photo + 90, 135, 180, 225, 270 degrees), at 256², 16 spp:

- **texture only** (:func:`diffav.photo.views.texture_only_views`): the method's completed
  texture (the avatar's texture: the completion, with the photo's colours on the texels it saw)
  put on the TRUE body (the scan: true pose, shape and clothing offsets, the body's UV layout),
  against the true texture on the same body, from the true photo camera turned about the true
  hips, under even light. Nothing but the texture differs, so the fit's misalignment does not
  count, and the truth would score the PSNR cap (100 dB). Masked PSNR and SSIM; per garment
  label (the truth's segmentation pass), the PSNR and the mean per-pixel ΔE00;
- **UV space** (:func:`diffav.photo.views.uv_texture_scores`): the completed texture at the
  completion's resolution against the true albedo (``gt_texture``) on the layout texels the photo
  did not see, PSNR and mean per-texel ΔE00, all and per true garment label;
- **on the fitted body** (:func:`diffav.photo.views.turned_views`): the truth's scan and the
  avatar, each camera turned about its own body's hips about the true vertical, so the scale and
  depth that one photo leaves open do not count: masked PSNR, SSIM, silhouette IoU; per garment
  label the CIEDE2000 difference of the mean colour (mean of CIELAB over the pixels) of the two
  renders over the truth's labels eroded by 2 px inside the avatar's silhouette (so what is scored
  is the colour the avatar shows where the true garment is, whatever its own segmentation says),
  a label being scored in a view with at least 50 such pixels;
- **the geometry ceiling** (row ``ceiling``): the TRUE texture on the fitted body (the
  ``--reference`` method's avatar, its texture replaced), scored as the fitted-body rows are. It
  bounds what any texture can score there;
- **paired differences**: per subject, each method minus the ``--reference`` method (texture-only
  PSNR over the unseen views and at the back, UV ΔE00 per garment, fitted-body PSNR), the mean
  with a percentile bootstrap 95 % interval over subjects (:func:`diffav.photo.views.paired_bootstrap`,
  10,000 draws, seed 0);
- the job's own garment-consistency score (no ground truth), its worst label;
- long sleeves / long trousers survive: over the subjects wearing them (a long-sleeved top or a
  jacket; trousers), the share of the forearm texels (body parts lower_arm_l/r of the UV context)
  that the true segmentation labels upper which the completed segmentation also labels upper, and
  likewise the calf texels (lower_leg_l/r) labelled lower; a subject counts as kept at >= 90 %.

Caches. Finished runs are kept in ``--work`` (per subject: the fit, and one JSON per method with
its back views), so a killed benchmark, rerun, goes on where it stopped. The folder is keyed on a
hash of the code and settings they came from (:func:`cache_key`: every file of the ``diffav``
package but its Markdown, the shipped models among them, this script and the eval scripts it
imports, the versions of torch, Mitsuba, Dr.Jit, Anny and MediaPipe, and the seed, photo size,
views and samples): a record of other code is never reused. Two keys: the photos and fits under
one that leaves out what they cannot depend on (:data:`NOT_IN_THE_FIT`: the completion, avatar,
edit, animation and CLI code, the completion models), the scored records under one over all of
it; the report's own code is in neither. A run that changes the code midway (another
checkout's edits) would mix them: the keys are taken once, at the start. ``--keys`` reports the
records of the keys a section names, computing nothing (it stops at the first one missing): the
table is rebuilt, never the records.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import time
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "eval"))
from bench_photo import scan_mesh  # eval/ scripts share it
from bench_render import append_section, machine, section_text

UNSEEN_YAWS = (90.0, 135.0, 180.0, 225.0, 270.0)
BACK_YAW = 180.0
CHECK_RES, CHECK_SPP = 256, 16  # as bench_photo's truth_checks
COLOUR_LABELS = ("skin", "hair", "upper", "lower", "shoes")
MIN_PIXELS = 50
KEEP = 0.9  # a long sleeve / trouser leg "survives" when at least this share of its texels stays labelled
METHODS = ("model", "guided", "learned", "mirror", "telea", "mean-part", "prior")
DEFAULT_METHODS = ("guided", "model", "prior", "mirror")
CEILING = "ceiling"  # the true texture on the fitted body: a row, not a --completion
VALIDATION_SEED = 31
TEST_SEED = 53  # fixed 2026-12-22 before any run; scored once per release (see the docstring)
BOOTSTRAP_RESAMPLES = 10000


def subject_config(index: int) -> str:
    """Synth preset of subject ``index``: odd indices use the 'hard' preset (hard poses etc.)."""
    return "hard" if index % 2 else "default"


def outfit_kinds(subj) -> dict:
    """What the subject wears, as far as the long-sleeve / long-trouser rows need."""
    o = subj.outfit
    up, lo, jk = o["upper"], o["lower"], o.get("jacket")
    return {"pose_kind": subj.pose_kind, "upper": up["garment"], "upper_pattern": up["texture"].get("kind"),
            "chest_print": up.get("chest_print") is not None, "jacket": jk["garment"] if jk else None,
            "sleeve": float(jk["sleeve"] if jk else up["sleeve"]), "lower": lo["type"], "lower_pattern": lo["texture"].get("kind"),
            "leg": float(lo["length"]), "long_sleeves": bool(jk is not None or up["garment"] == "longsleeve"),
            "long_trousers": lo["type"] == "trousers"}


def outdoor_backdrop(width: int, height: int, rng) -> np.ndarray:
    """(H, W, 3) linear RGB: a sky gradient over a horizon, a darker ground below (training never
    used one)."""
    from diffav.io.images import srgb_to_linear

    horizon = rng.uniform(0.55, 0.7) * height
    y = np.arange(height, dtype=np.float32)[:, None, None]
    sky_top = np.array([0.35, 0.55, 0.85]) * rng.uniform(0.85, 1.1)
    sky_low = np.array([0.78, 0.85, 0.92])
    ground = np.array([0.42, 0.45, 0.33]) * rng.uniform(0.7, 1.2)
    t = np.clip(y / horizon, 0, 1)
    sky = sky_top * (1 - t) + sky_low * t
    g = ground * (1 - 0.25 * np.clip((y - horizon) / max(height - horizon, 1), 0, 1))
    img = np.where(y < horizon, sky, g) * np.ones((1, width, 1))
    img = img * (1 + rng.normal(0, 0.015, (height, width, 1)))
    return srgb_to_linear(np.clip(img, 0, 1)).astype(np.float32)


def outdoor_photo(body, seed: int, index: int, res: int, spp: int = 32):
    """Subject ``index`` of ``seed`` as a photo under scenes/outdoor.json over an outdoor backdrop:
    the lines of :func:`diffav.photo.synthetic.synthetic_photo` with another scene. Returns
    (photo sRGB uint8, a namespace with the truth: subject, camera, pose, shape, mask)."""
    from diffav.data.dataset.views import (
        FRONTAL_MARGIN,
        ORBIT_ELEVATION,
        framing,
        stable_seed,
    )
    from diffav.data.synth.config import get_preset
    from diffav.data.synth.generate import generate_subject
    from diffav.io.images import linear_to_srgb8
    from diffav.io.mesh import bounds
    from diffav.render.camera import orbit_camera
    from diffav.render.passes import render_surface
    from diffav.render.scene import RenderScene, RenderSettings, load_preset

    subj = generate_subject(body, seed, index, get_preset(subject_config(index)), uv_res=128, texture_res=256)
    sp = SimpleNamespace(subject=subj)
    mesh = scan_mesh(sp)
    rig = replace(framing(*bounds([mesh]), fov=40.0), margin=FRONTAL_MARGIN, elevation=ORBIT_ELEVATION)
    cam = orbit_camera(0.0, res, res, rig, "photo")
    rng = np.random.default_rng(stable_seed(seed, index, "outdoor-light"))
    preset = load_preset("outdoor")
    if rng.random() < 0.5:  # the sun from the camera's left or right
        preset.lights = [replace(lt, position=(-lt.position[0], *lt.position[1:])) for lt in preset.lights]
    gain = float(rng.uniform(0.8, 1.2))
    preset.lights = [replace(lt, radiance=tuple(c * gain for c in lt.radiance)) for lt in preset.lights]
    rs = RenderScene([mesh], cam, preset, RenderSettings(spp=spp))
    img = np.array(rs.mi.render(rs.scene, spp=spp, seed=stable_seed(seed, index, "outdoor-sampler")), dtype=np.float32)
    alpha = np.clip(img[..., 3], 0.0, 1.0)
    rgb = img[..., :3] + (1.0 - alpha)[..., None] * outdoor_backdrop(res, res, rng)
    surf = render_surface(rs)
    sp.camera, sp.pose, sp.shape, sp.mask = cam, subj.pose.astype(np.float32), subj.shape.astype(np.float32), surf.mask.copy()
    return linear_to_srgb8(rgb), sp


def true_joints(body, sp) -> np.ndarray:
    """The true body's joints (world frame), as in bench_photo's truth_checks."""
    import torch

    with torch.no_grad():
        joints = body(pose=torch.from_numpy(sp.pose)[None].to(body.dtype), shape=torch.from_numpy(sp.shape)[None].to(body.dtype)).joints[0]
    return joints.cpu().numpy().astype(np.float64)


def avatar_masks(result, axis: np.ndarray, yaws) -> list[np.ndarray]:
    """The avatar's silhouette from each turned fit camera of turned_views (same cameras: the
    fitted photo camera at CHECK_RES, turned about the fitted hips about the true vertical)."""
    from diffav.avatar.assemble import avatar_render_mesh
    from diffav.photo.flat import FlatView
    from diffav.photo.inputs import KEYPOINT_NAMES
    from diffav.photo.views import HIPS, NOVEL_BACKGROUND, turned_camera
    from diffav.render.passes import render_surface

    fit = result.fit
    hips = [KEYPOINT_NAMES.index(n) for n in HIPS]
    cam = fit.camera.resized(CHECK_RES, CHECK_RES)
    cam.K[1, 1] = cam.K[0, 0]
    pivot = fit.camera.R @ fit.joints[hips].astype(np.float64).mean(0) + fit.camera.t
    fv = FlatView([avatar_render_mesh(result.avatar)[0]], cam, NOVEL_BACKGROUND, 1)
    out = []
    for dy in yaws:
        fv.rs.set_camera(turned_camera(cam, pivot, axis, dy, f"yaw_{dy:g}"))
        out.append(render_surface(fv.rs).mask.copy())
    return out


def garment_delta_e(truth_img, avatar_img, labels, avatar_mask) -> dict:
    """CIEDE2000 between the mean CIELAB colour of each label's pixels (the truth's labels, eroded
    2 px, inside the avatar's silhouette) in the truth's and the avatar's render."""
    import cv2
    import torch

    from diffav.core.colour import delta_e_ciede2000, srgb_to_lab_np
    from diffav.core.labels import GARMENT_LABELS

    lt, la = srgb_to_lab_np(np.clip(truth_img, 0, 1)), srgb_to_lab_np(np.clip(avatar_img, 0, 1))
    out = {}
    for name in COLOUR_LABELS:
        m = cv2.erode((labels == GARMENT_LABELS.index(name)).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & avatar_mask
        if m.sum() >= MIN_PIXELS:
            out[name] = float(delta_e_ciede2000(torch.from_numpy(lt[m].mean(0)), torch.from_numpy(la[m].mean(0))))
    return out


def survival(result, subj) -> dict:
    """Share of the forearm texels the truth labels upper that the completion keeps upper (and of
    the calf texels labelled lower), all and unseen only."""
    import cv2

    from diffav.body.base import PART_NAMES
    from diffav.core.labels import GARMENT_LABELS

    ctx = result.completer.ctx
    r = ctx.resolution
    seg = result.completion.segmentation.cpu().numpy()
    gt = cv2.resize(subj.segmentation.astype(np.uint8), (r, r), interpolation=cv2.INTER_NEAREST)
    seen = np.squeeze(np.asarray(result.partial.visibility)) > 0.5
    out = {}
    for key, parts, label in (("forearm_upper", ("lower_arm_l", "lower_arm_r"), "upper"), ("calf_lower", ("lower_leg_l", "lower_leg_r"), "lower")):
        lab = GARMENT_LABELS.index(label)
        m = np.isin(ctx.parts, [PART_NAMES.index(p) for p in parts]) & ctx.layout & (gt == lab)
        mu = m & ~seen
        out[key] = {"texels": int(m.sum()), "kept": float((seg[m] == lab).mean()) if m.any() else None,
                    "unseen_texels": int(mu.sum()), "kept_unseen": float((seg[mu] == lab).mean()) if mu.any() else None}
    return out


def fit_subject(body, photo: Path, completer, cache: Path):
    """The job's stages up to the completion, run once per subject and kept in ``cache`` (so every
    method completes the very same fit and partial maps, and a killed run resumes): the photo,
    MediaPipe's mask and keypoints, the default focal length, the fit, the shipped parser's labels
    and the partial maps, each by the function :func:`diffav.photo.pipeline.photo_avatar` calls.
    Returns (photo, mask, fit, partial, sources)."""
    from diffav.io.atomic import atomic_path, write_json
    from diffav.photo.fit import BodyFit, FitConfig, fit_body
    from diffav.photo.inputs import load_photo
    from diffav.photo.partial import PhotoPartial, photo_partial_maps
    from diffav.photo.pipeline import (
        PhotoAvatarConfig,
        garment_labels,
        gather_evidence,
        intrinsics_for,
    )
    from diffav.render.camera import Camera

    cfg = PhotoAvatarConfig(photo=str(photo), out=str(cache), views=0, progress=False)
    ph = load_photo(cfg.photo, cfg.max_side)
    arrays, meta = cache / "fit.npz", cache / "fit.json"
    if arrays.is_file() and meta.is_file():
        md = json.loads(meta.read_text())
        with np.load(arrays) as z:
            a = {k: z[k] for k in z.files}
        fit = BodyFit(a["pose"], a["shape"], Camera.from_dict(md["camera"]), a["vertices"], a["joints"], md["metrics"],
                      clothed_vertices=a["clothed_vertices"])
        partial = PhotoPartial(a["p_texture"], a["p_visibility"], a["p_confidence"], a["p_segmentation"], md["coverage"], md["erode"])
        return ph, a["mask"], fit, partial, md["sources"]
    evidence = gather_evidence(ph, cfg)
    K, _ = intrinsics_for(ph, cfg)
    fcfg = FitConfig(keypoint_iters=cfg.keypoint_iters, silhouette_iters=cfg.silhouette_iters, silhouette_res=cfg.silhouette_res)
    fit = fit_body(body, evidence.keypoints, K, ph.width, ph.height, evidence.mask, evidence.cut_off, fcfg)
    labels, label_source = garment_labels(ph, evidence, cfg, body, fit)
    partial = photo_partial_maps(ph.srgb, evidence.mask, body, fit.clothed_vertices, fit.camera, completer.uv_res, labels)
    sources = {**evidence.sources, "labels": label_source}
    cache.mkdir(parents=True, exist_ok=True)
    with atomic_path(arrays) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, pose=fit.pose, shape=fit.shape, vertices=fit.vertices, joints=fit.joints,
                            clothed_vertices=fit.clothed_vertices, mask=evidence.mask, p_texture=partial.texture,
                            p_visibility=partial.visibility, p_confidence=partial.confidence, p_segmentation=partial.segmentation)
    write_json(meta, {"camera": fit.camera.to_dict(), "metrics": fit.metrics, "coverage": partial.coverage, "erode": partial.erode,
                      "sources": sources})
    return ph, evidence.mask, fit, partial, sources


def complete_avatar(body, completer, ph, mask, fit, partial, method: str):
    """The job's completion and assembly on a cached fit, by the functions photo_avatar calls
    (no re-render, export or animations: they do not change the avatar). Returns (a namespace
    like photo_avatar's result, seconds of the completion step alone)."""
    from diffav.avatar.assemble import assemble_avatar
    from diffav.photo.pipeline import (
        PhotoAvatarConfig,
        complete_maps,
        garment_consistency_of,
        photo_texture,
    )

    cfg = PhotoAvatarConfig(completion=method)
    t0 = time.perf_counter()
    completion = complete_maps(completer, partial, cfg.completion)
    seconds = time.perf_counter() - t0
    avatar = assemble_avatar(body, completion, shape=fit.shape, pose=fit.pose, texture_size=cfg.texture_size)
    avatar = photo_texture(avatar, ph, mask, body, fit, completion)
    consistency = garment_consistency_of(avatar, completion, partial, completer.ctx)
    return SimpleNamespace(fit=fit, avatar=avatar, completion=completion, partial=partial, completer=completer,
                           consistency=consistency), seconds


# What the photo and the fit cannot depend on (fit_subject calls none of it): left out of their key,
# so that work on the completion does not throw away the fits.
NOT_IN_THE_FIT = ("diffav/completion/", "diffav/avatar/", "diffav/edit/", "diffav/cli/", "diffav/anim/", "diffav/demo.py",
                  "diffav/render_job.py", *(f"diffav/assets/models/{n}.safetensors" for n in
                                            ("texture", "texture_prior", "segmentation", "displacement", "length")))


def cache_key(settings: dict, functions=(), files=(), parent: str = "", exclude=()) -> str:
    """16 hex digits of a SHA-256 over the code and the settings a record comes from: every file of
    the ``diffav`` package but its Markdown, its bytecode and the paths starting with one of
    ``exclude`` (the shipped models and scene presets are files of it), the source of this
    script's ``functions`` that make the record, the eval ``files`` it imports, the versions of
    the libraries that render, fit and detect, ``settings`` (JSON types) and the ``parent`` key
    of the records it starts from. The report's own code is in no key: changing how the table
    reads reuses the records."""
    import inspect
    from importlib.metadata import PackageNotFoundError, version

    h = hashlib.sha256(parent.encode())
    paths = sorted(p for p in (ROOT / "diffav").rglob("*") if p.is_file() and "__pycache__" not in p.parts and p.suffix not in (".md", ".pyc")
                   and not str(p.relative_to(ROOT)).startswith(tuple(exclude)))
    for f in [*paths, *(ROOT / "eval" / n for n in files)]:
        h.update(str(f.relative_to(ROOT)).encode() + b"\0" + f.read_bytes() + b"\0")
    for fn in functions:
        h.update(inspect.getsource(fn).encode() + b"\0")
    libs = {}
    for name in ("torch", "mitsuba", "drjit", "anny", "mediapipe", "numpy", "opencv-python-headless", "scikit-image"):
        try:
            libs[name] = version(name)
        except PackageNotFoundError:
            libs[name] = None
    h.update(json.dumps({"libraries": libs, "settings": settings}, sort_keys=True).encode())
    return h.hexdigest()[:16]


def uv_unseen_scores(result, subj) -> dict:
    """:func:`diffav.photo.views.uv_texture_scores` of the completed texture against the true
    albedo on the layout texels the photo did not see, at the completion's resolution."""
    import cv2

    from diffav.completion.model import numpy_hwc
    from diffav.photo.views import uv_texture_scores

    ctx = result.completer.ctx
    r = ctx.resolution
    gt_tex = subj.gt_texture if subj.gt_texture.shape[0] == r else cv2.resize(subj.gt_texture, (r, r), interpolation=cv2.INTER_AREA)
    gt_seg = cv2.resize(subj.segmentation.astype(np.uint8), (r, r), interpolation=cv2.INTER_NEAREST).astype(np.int64)
    seen = np.squeeze(np.asarray(result.partial.visibility)) > 0.5
    return uv_texture_scores(numpy_hwc(result.completion.texture), gt_tex, gt_seg, ctx.layout & ~seen)


def fitted_views(sp, joints, labels, result, out: Path) -> tuple[dict, float]:
    """The fitted-body scores of ``result.avatar`` per unseen yaw (turned_views, and the garments'
    mean-colour ΔE00 over the truth's labels), its back views written to ``out``; and the depth ratio."""
    from diffav.io.images import write_png
    from diffav.photo.views import turned_views

    rows, align = turned_views(scan_mesh(sp), sp.camera, joints, result.fit, result.avatar, UNSEEN_YAWS, CHECK_RES, CHECK_SPP)
    views = {}
    axis = sp.camera.R @ np.array([0.0, 1.0, 0.0])  # the true vertical, about which turned_views turns both
    for dy, r, lab, amask in zip(UNSEEN_YAWS, rows, labels, avatar_masks(result, axis, UNSEEN_YAWS)):
        views[f"{dy:g}"] = {"psnr": r["metrics"]["psnr"], "ssim": r["metrics"]["ssim"], "silhouette_iou": r["metrics"]["silhouette_iou"],
                            "delta_e": garment_delta_e(r["truth"], r["avatar"], lab, amask)}
        if dy == BACK_YAW:
            write_png(out / "back_truth.png", (np.clip(r["truth"], 0, 1) * 255 + 0.5).astype(np.uint8))
            write_png(out / "back_avatar.png", (np.clip(r["avatar"], 0, 1) * 255 + 0.5).astype(np.uint8))
    return views, align["depth_ratio"]


def run_one(body, sp, joints, truth, fitted, method: str, work: Path, completer) -> dict:
    """One subject's cached fit completed with ``--completion method`` and scored three ways
    (texture only, UV, fitted body); the record (and its back views) is cached in ``work/method``.
    ``truth``: the true scan's :func:`~diffav.photo.views.turned_renders` at the unseen yaws."""
    from diffav.io.atomic import write_json
    from diffav.io.images import write_png
    from diffav.photo.views import texture_only_views

    out = work / method
    done = out / "record.json"
    if done.is_file():
        return json.loads(done.read_text())
    ph, mask, fit, partial, sources = fitted
    t0 = time.perf_counter()
    result, seconds = complete_avatar(body, completer, ph, mask, fit, partial, method)
    wall = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    views, depth_ratio = fitted_views(sp, joints, [surf.segmentation for _, surf in truth], result, out)
    tex_rows = texture_only_views(scan_mesh(sp), result.avatar.texture, sp.camera, joints, UNSEEN_YAWS, CHECK_RES, CHECK_SPP, truth=truth)
    texture_only = {}
    for dy, r in zip(UNSEEN_YAWS, tex_rows):
        texture_only[f"{dy:g}"] = r["metrics"]
        if dy == BACK_YAW:
            write_png(out / "back_texture_only.png", (np.clip(r["image"], 0, 1) * 255 + 0.5).astype(np.uint8))
    rec = {"method": method, "wall": wall, "completion_s": seconds, "sources": sources, "views": views, "texture_only": texture_only,
           "uv_unseen": uv_unseen_scores(result, sp.subject), "depth_ratio": depth_ratio, "consistency": result.consistency,
           "fit_iou_job_mask": fit.metrics["silhouette_iou"], "survival": survival(result, sp.subject)}
    write_json(done, rec)
    return rec


def run_ceiling(body, sp, joints, truth, fitted, method: str, work: Path, completer) -> dict:
    """The geometry ceiling: ``method``'s avatar (its fitted, clothed body) wearing the TRUE texture,
    scored on the fitted body as every method is; cached in ``work/ceiling``."""
    from dataclasses import replace as dc_replace

    import cv2

    from diffav.io.atomic import write_json

    out = work / CEILING
    done = out / "record.json"
    if done.is_file():
        return json.loads(done.read_text())
    ph, mask, fit, partial, _ = fitted
    result, _ = complete_avatar(body, completer, ph, mask, fit, partial, method)
    size = result.avatar.texture.shape[0]
    true_tex = cv2.resize(sp.subject.texture.astype(np.float32) / 255.0, (size, size), interpolation=cv2.INTER_LINEAR if size > sp.subject.texture.shape[0] else cv2.INTER_AREA)
    result.avatar = dc_replace(result.avatar, texture=np.clip(true_tex, 0, 1))
    out.mkdir(parents=True, exist_ok=True)
    views, depth_ratio = fitted_views(sp, joints, [surf.segmentation for _, surf in truth], result, out)
    rec = {"method": CEILING, "geometry_of": method, "views": views, "depth_ratio": depth_ratio}
    write_json(done, rec)
    return rec


def finite(vals) -> np.ndarray:
    return np.asarray([v for v in vals if v is not None and math.isfinite(v)], float)


def stat(vals, fmt="{:.2f}") -> str:
    """'mean (min a, max b)' of the finite values, 'n/a' for none."""
    vals = finite(vals)
    if not len(vals):
        return "n/a"
    return f"{fmt.format(np.mean(vals))} (min {fmt.format(np.min(vals))}, max {fmt.format(np.max(vals))})"


def interval(diffs, fmt="{:+.2f}") -> str:
    """'mean [low, high]' of per-subject paired differences (bootstrap 95 %)."""
    from diffav.photo.views import paired_bootstrap

    b = paired_bootstrap(diffs, BOOTSTRAP_RESAMPLES)
    if not b["n"]:
        return "n/a"
    return f"{fmt.format(b['mean'])} [{fmt.format(b['low'])}, {fmt.format(b['high'])}] (n={b['n']})"


def tex_psnr(rec, yaws=None) -> float:
    """A record's texture-only masked PSNR, averaged over ``yaws`` (keys; all unseen when None)."""
    t = rec["texture_only"]
    return float(np.mean([t[k]["psnr"] for k in (yaws or t)]))


def fit_psnr(rec, yaws=None) -> float:
    v = rec["views"]
    return float(np.mean([v[k]["psnr"] for k in (yaws or v)]))


def garment_de(rec, name: str, yaws=None) -> float:
    """A record's texture-only mean per-pixel ΔE00 of garment ``name``, pixel-weighted over ``yaws``."""
    t = rec["texture_only"]
    gs = [t[k]["garments"][name] for k in (yaws or t) if name in t[k]["garments"]]
    return float(sum(g["delta_e00"] * g["pixels"] for g in gs) / sum(g["pixels"] for g in gs)) if gs else math.nan


def uv_de(rec, name: str) -> float:
    g = rec["uv_unseen"]["garments"].get(name)
    return g["delta_e00"] if g else math.nan


def fail(msg: str) -> None:
    """Bad input: one line, exit 2."""
    print(f"bench_novel_views: {msg}", file=sys.stderr)
    sys.exit(2)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="two subjects, two methods (smoke run)")
    ap.add_argument("--subjects", type=int, default=20)
    ap.add_argument("--first", type=int, default=0, help="start at this subject (a second process can take the last ones)")
    ap.add_argument("--seed", type=int, default=VALIDATION_SEED,
                    help=f"{VALIDATION_SEED}: validation (the default); {TEST_SEED}: the test seed, with --release only")
    ap.add_argument("--release", action="store_true", help=f"allow the test seed {TEST_SEED} (scored once per release)")
    ap.add_argument("--res", type=int, default=384)
    ap.add_argument("--methods", default=",".join(DEFAULT_METHODS), help=f"comma-separated, of {', '.join(METHODS)}")
    ap.add_argument("--reference", default="guided", help="the method the others are paired against (and the ceiling's geometry)")
    ap.add_argument("--no-ceiling", action="store_true", help="skip the geometry ceiling (the true texture on the fitted body)")
    ap.add_argument("--keys", default=None, metavar="FIT_KEY/REC_KEY",
                    help="report the records of these keys (a section names them) and compute nothing: every record must exist")
    ap.add_argument("--work", default=str(ROOT / "eval_out" / "bench_novel_views"), help="finished runs are kept here (resume)")
    ap.add_argument("--out", default=str(ROOT / "BENCHMARKS.md"))
    ap.add_argument("--note", default="", help="added to the machine line (e.g. what else was running)")
    ap.add_argument("--sheet", default=str(ROOT / "eval_out" / "bench_novel_views" / "back_views.png"),
                    help="contact sheet of the back views (truth | each method); the texture-only one is written beside it")
    args = ap.parse_args()
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    if args.quick:
        methods = methods[:2]
    if not methods or any(m not in METHODS for m in methods):
        fail(f"--methods takes {', '.join(METHODS)}, got {args.methods!r}")
    if args.reference not in methods:
        fail(f"--reference {args.reference!r} is not one of --methods ({', '.join(methods)})")
    if args.seed == TEST_SEED and not args.release:
        fail(f"seed {TEST_SEED} is the test seed, scored once per release: add --release (validate on seed {VALIDATION_SEED})")
    n = 2 if args.quick else args.subjects
    if n <= args.first or args.first < 0:
        fail(f"no subjects: --first {args.first}, --subjects {n}")

    import torch
    from tqdm import tqdm

    import diffav
    from diffav.body import default_body
    from diffav.completion.model import Completer, shipped_models_dir
    from diffav.io.atomic import write_json
    from diffav.io.images import read_image, write_png
    from diffav.photo.views import turned_renders
    from diffav.render.outputs import contact_sheet

    completer = Completer.load(shipped_models_dir())
    if args.keys:
        fit_key, _, rec_key = args.keys.partition("/")
    else:
        fit_key = cache_key({"seed": args.seed, "res": args.res, "photo_spp": 32, "uv_res": completer.uv_res}, files=("bench_photo.py",),
                            functions=(subject_config, outfit_kinds, outdoor_backdrop, outdoor_photo, true_joints, fit_subject),
                            exclude=NOT_IN_THE_FIT)
        rec_key = cache_key({"yaws": UNSEEN_YAWS, "check_res": CHECK_RES, "check_spp": CHECK_SPP, "min_pixels": MIN_PIXELS, "keep": KEEP},
                            functions=(avatar_masks, garment_delta_e, survival, complete_avatar, uv_unseen_scores, fitted_views, run_one,
                                       run_ceiling), parent=fit_key)
    key = f"{fit_key}/{rec_key}"
    diffav.set_backend()
    body = default_body()
    work = Path(args.work) / f"seed{args.seed}_res{args.res}_{fit_key}"
    ceiling = not args.no_ceiling
    recs = {m: [] for m in [*methods, *([CEILING] if ceiling else [])]}
    kinds, sheets, sheet_labels = [], {"fitted": [], "texture": []}, []
    t_run = time.perf_counter()
    for i in tqdm(range(args.first, n), desc="bench_novel_views", unit="subject"):
        sw = work / f"subject_{i:03d}"  # the photo and the fit (fit_key)
        rw = sw / f"records_{rec_key}"  # what is scored on them
        info_path = sw / "subject.json"
        names = [*methods, *([CEILING] if ceiling else [])]
        cached = info_path.is_file() and all((rw / m / "record.json").is_file() for m in names)
        if cached:
            info = json.loads(info_path.read_text())
        elif args.keys:
            fail(f"{rw}: no records of every method ({', '.join(names)}) under --keys {args.keys}; run without --keys to compute them")
        else:
            srgb8, sp = outdoor_photo(body, args.seed, i, args.res)
            (sw / "input").mkdir(parents=True, exist_ok=True)
            photo = write_png(sw / "input" / "photo.png", srgb8)
            joints = true_joints(body, sp)
            truth = turned_renders(scan_mesh(sp), sp.camera, joints, UNSEEN_YAWS, CHECK_RES, CHECK_SPP)
            rw.mkdir(parents=True, exist_ok=True)
            write_png(rw / "back_truth_texture_only.png", (np.clip(truth[UNSEEN_YAWS.index(BACK_YAW)][0], 0, 1) * 255 + 0.5).astype(np.uint8))
            info = outfit_kinds(sp.subject)
            write_json(info_path, info)
            fitted = fit_subject(body, photo, completer, sw / "fit")
        kinds.append(info)
        for m in names:
            if cached:
                rec = json.loads((rw / m / "record.json").read_text())
            elif m == CEILING:
                rec = run_ceiling(body, sp, joints, truth, fitted, args.reference, rw, completer)
            else:
                rec = run_one(body, sp, joints, truth, fitted, m, rw, completer)
            recs[m].append(rec)
            line = f"subject {i} ({info['pose_kind']}, {info['upper']}/{info['lower']}) {m}: fitted PSNR {fit_psnr(rec):.2f}"
            if m != CEILING:
                line += (f", texture only {tex_psnr(rec):.2f} (back {rec['texture_only'][f'{BACK_YAW:g}']['psnr']:.2f}), UV unseen ΔE00 "
                         + ", ".join(f"{k} {v['delta_e00']:.1f}" for k, v in rec["uv_unseen"]["garments"].items()))
            print(line, flush=True)
        sheets["fitted"] += [(read_image(t)[..., :3] * 255 + 0.5).astype(np.uint8)
                             for t in [rw / methods[0] / "back_truth.png", *(rw / m / "back_avatar.png" for m in names)]]
        sheets["texture"] += [(read_image(t)[..., :3] * 255 + 0.5).astype(np.uint8)
                              for t in [rw / "back_truth_texture_only.png", *(rw / m / "back_texture_only.png" for m in methods)]]
        sheet_labels.append(i)
    run_minutes = (time.perf_counter() - t_run) / 60

    rows = []

    def row(bench, config, value, target="", ok=""):
        rows.append(tuple(str(x).replace("|", "\\|") for x in (bench, config, value, target, ok)))  # a '|' would split the cell
        print(f"{bench:60s} {config:48s} {value:>22s}", flush=True)

    yaw_keys = [f"{dy:g}" for dy in UNSEEN_YAWS]
    back = f"{BACK_YAW:g}"
    hard = sum(k["pose_kind"] != "standing" for k in kinds)
    nls, nlt = sum(k["long_sleeves"] for k in kinds), sum(k["long_trousers"] for k in kinds)
    role = {VALIDATION_SEED: "the validation seed", TEST_SEED: "THE TEST SEED (release)"}.get(args.seed, "an ad-hoc seed")
    subj = f"{n - args.first} photos {args.res}², seed {args.seed} ({role}) subjects {args.first}-{n - 1}, outdoor light + backdrop, as a user"
    row("subjects", subj, f"{hard} hard poses, {n - args.first - hard} standing; {nls} long sleeves, {nlt} long trousers")
    ref = recs[args.reference]
    for m in methods:
        rs = recs[m]
        cfg = f"--completion {m}; {subj}"
        row(f"[{m}] completion step | completion + assembly + photo texture", cfg + ", on the cached fit, models loaded once",
            stat([r["completion_s"] for r in rs]) + " s | " + stat([r["wall"] for r in rs], "{:.1f}") + " s")
        tcfg = cfg + ", texture only: its texture on the TRUE body vs the true texture, true camera turned about the true hips"
        for k in yaw_keys:
            row(f"[{m}] texture only, photo + {k}°: masked PSNR | SSIM", tcfg,
                f"{stat([r['texture_only'][k]['psnr'] for r in rs])} dB | {np.mean([r['texture_only'][k]['ssim'] for r in rs]):.3f}")
        row(f"[{m}] texture only, all unseen views: masked PSNR | SSIM", tcfg,
            f"{np.mean([tex_psnr(r) for r in rs]):.2f} dB | {np.mean([v['ssim'] for r in rs for v in r['texture_only'].values()]):.3f}")
        for lab in COLOUR_LABELS:
            per = [garment_de(r, lab) for r in rs]
            if len(finite(per)):
                row(f"[{m}] texture only, '{lab}': mean per-pixel ΔE00, all unseen views | back | PSNR all unseen", tcfg + f", truth's labels, ≥{MIN_PIXELS} px",
                    f"{stat(per, '{:.1f}')} | {stat([garment_de(r, lab, [back]) for r in rs], '{:.1f}')} | "
                    f"{stat([v['garments'][lab]['psnr'] for r in rs for v in r['texture_only'].values() if lab in v['garments']])} dB")
        ucfg = cfg + ", UV: completed texture vs the true albedo on the layout texels the photo did not see, at the completion's resolution"
        row(f"[{m}] UV unseen texels: PSNR | mean ΔE00", ucfg,
            f"{stat([r['uv_unseen']['psnr'] for r in rs])} dB | {stat([r['uv_unseen']['delta_e00'] for r in rs], '{:.1f}')}")
        for lab in COLOUR_LABELS:
            per = [uv_de(r, lab) for r in rs]
            if len(finite(per)):
                row(f"[{m}] UV unseen texels, '{lab}': mean ΔE00 | PSNR", ucfg + f", true labels, ≥{MIN_PIXELS} texels",
                    f"{stat(per, '{:.1f}')} | {stat([r['uv_unseen']['garments'][lab]['psnr'] for r in rs if lab in r['uv_unseen']['garments']])} dB")
        fit_rows(row, m, rs, cfg, kinds, yaw_keys, back)
        if m != args.reference:
            pcfg = f"per subject, {m} minus {args.reference}, mean [bootstrap 95 % interval]; {subj}"
            row(f"[{m} − {args.reference}] texture only: masked PSNR, all unseen views | back", pcfg,
                f"{interval([tex_psnr(a) - tex_psnr(b) for a, b in zip(rs, ref)])} dB | "
                f"{interval([tex_psnr(a, [back]) - tex_psnr(b, [back]) for a, b in zip(rs, ref)])} dB")
            for lab in COLOUR_LABELS:
                d = [uv_de(a, lab) - uv_de(b, lab) for a, b in zip(rs, ref)]
                dv = [garment_de(a, lab) - garment_de(b, lab) for a, b in zip(rs, ref)]
                if len(finite(d)) or len(finite(dv)):
                    row(f"[{m} − {args.reference}] '{lab}' ΔE00: texture-only views | UV unseen texels (negative: closer to the truth)", pcfg,
                        f"{interval(dv, '{:+.1f}')} | {interval(d, '{:+.1f}')}")
            row(f"[{m} − {args.reference}] fitted body: masked PSNR, all unseen views", pcfg,
                f"{interval([fit_psnr(a) - fit_psnr(b) for a, b in zip(rs, ref)])} dB")
    if ceiling:
        rs = recs[CEILING]
        cfg = f"the TRUE texture on the fitted body ({args.reference}'s avatar); {subj}"
        fit_rows(row, CEILING, rs, cfg, kinds, yaw_keys, back)
        row(f"[{CEILING} − {args.reference}] fitted body: masked PSNR, all unseen views", f"per subject, mean [bootstrap 95 % interval]; {subj}",
            f"{interval([fit_psnr(a) - fit_psnr(b) for a, b in zip(rs, ref)])} dB")
    sheet_path = Path(args.sheet)
    names = [*methods, *([CEILING] if ceiling else [])]
    tex_sheet = sheet_path.with_name(sheet_path.stem + "_texture_only" + sheet_path.suffix)
    if sheets["fitted"]:
        sheet_path.parent.mkdir(parents=True, exist_ok=True)
        write_png(sheet_path, contact_sheet(sheets["fitted"], columns=1 + len(names), tile=192,
                                            labels=[f"s{i} {m}" for i in sheet_labels for m in ["truth", *names]]))
        write_png(tex_sheet, contact_sheet(sheets["texture"], columns=1 + len(methods), tile=192,
                                           labels=[f"s{i} {m}" for i in sheet_labels for m in ["truth", *methods]]))
        print(f"wrote {sheet_path}, {tex_sheet}")
    models_note = "shipped completion models" if (shipped_models_dir() / "texture.safetensors").is_file() else "NO shipped models"
    note = f" {args.note}" if args.note else ""
    load = " ".join(f"{x:.1f}" for x in os.getloadavg())

    def rel(p):
        return p.relative_to(ROOT) if p.is_relative_to(ROOT) else p

    append_section(args.out, section_text("bench_novel_views.py", [
        (f"Machine: {machine()}; torch threads {torch.get_num_threads()}; {models_note}; load average at the end {load}; "
         f"this run {run_minutes:.1f} min wall (cached records count 0).{note}"),
        (f"Unseen views only (photo + {', '.join(yaw_keys)}°), no ground truth given to the job: photos under a light and backdrop training "
         "never used (scenes/outdoor.json over a sky / ground backdrop), run as a user would, each completion method through the same job. "
         "Texture only: the method's texture (the avatar's: completion plus the photo's colours where it saw) on the TRUE body against "
         "the true texture on it, the same camera and noise, so only the texture counts (the truth itself scores the 100 dB cap); "
         "garment ΔE00 there is the mean per pixel over the truth's labels. UV: the unseen texels against the true albedo. Fitted body: "
         "the avatar against the true scan, each camera turned about its own body's hips; its ΔE00 is of each garment's mean colour; "
         f"`{CEILING}` is the true texture on the fitted body. Records keyed `{key}` (code + settings hash). "
         f"Back views: `{rel(sheet_path)}` (fitted body: truth | {' | '.join(names)}), `{rel(tex_sheet)}` (texture only: truth | "
         + " | ".join(methods) + ").")], rows))


def fit_rows(row, m, rs, cfg, kinds, yaw_keys, back) -> None:
    """The fitted-body rows of one method (or the ceiling): per yaw PSNR | SSIM | IoU, all unseen,
    the garments' mean-colour ΔE00, and for methods the consistency score and sleeve survival."""
    fcfg = cfg + ", fitted body: each camera turned about its own body's hips"
    for k in yaw_keys:
        row(f"[{m}] fitted body, photo + {k}°: masked PSNR | SSIM | silhouette IoU", fcfg,
            f"{stat([r['views'][k]['psnr'] for r in rs])} dB | {np.mean([r['views'][k]['ssim'] for r in rs]):.3f} | "
            f"{np.mean([r['views'][k]['silhouette_iou'] for r in rs]):.3f}")
    row(f"[{m}] fitted body, all unseen views: masked PSNR | SSIM", fcfg, f"{np.mean([fit_psnr(r) for r in rs]):.2f} dB | "
        f"{np.mean([v['ssim'] for r in rs for v in r['views'].values()]):.3f}")
    for lab in COLOUR_LABELS:
        vals = [v["delta_e"][lab] for r in rs for v in r["views"].values() if lab in v["delta_e"]]
        if vals:
            row(f"[{m}] fitted body, ΔE00 of the mean colour of '{lab}', all unseen views | back", fcfg + f", truth's labels, ≥{MIN_PIXELS} px",
                f"{stat(vals, '{:.1f}')} | {stat([r['views'][back]['delta_e'].get(lab) for r in rs], '{:.1f}')}")
    if m == CEILING:
        return
    gc = [r["consistency"] for r in rs if r.get("consistency") and r["consistency"].get("worst_delta_e")]
    if gc:
        worst = {}
        for g in gc:
            worst[g["worst_delta_e"]["label"]] = worst.get(g["worst_delta_e"]["label"], 0) + 1
        row(f"[{m}] garment consistency, worst label: ΔE of unseen vs seen median | chroma-spread ratio", cfg + " (no ground truth)",
            f"{stat([g['worst_delta_e']['value'] for g in gc], '{:.1f}')} | {stat([g['worst_spread']['value'] for g in gc])}; worst: "
            + ", ".join(f"{k} ×{v}" for k, v in sorted(worst.items())))
        # the targets bound each subject's largest shift and largest spread (the worst-label
        # spread above is the one furthest from 1, a flat print's 0.1 before a rainbow's 1.6)
        top_de = [max(v["delta_e"] for v in g["labels"].values()) for g in gc]
        top_sp = [max(v["spread"] for v in g["labels"].values()) for g in gc]
        row(f"[{m}] garment consistency, each subject's largest ΔE | largest spread, any label", cfg + " (no ground truth)",
            f"{stat(top_de, '{:.1f}')} | {stat(top_sp)}; subjects within 8 ΔE and 1.5: "
            f"{sum(d <= 8 and s <= 1.5 for d, s in zip(top_de, top_sp))}/{len(gc)}", "≤ 8 ΔE, ≤ 1.5",
            "yes" if max(top_de) <= 8 and max(top_sp) <= 1.5 else "no")
        sd = [g["worst_spread_delta_e"]["value"] for g in gc if g.get("worst_spread_delta_e")]
        if sd:  # records made before the score kept both percentiles have no such field
            row(f"[{m}] garment consistency: the spread difference furthest from 0, unseen minus seen (ΔE in a*b*, 90th percentiles)",
                cfg + " (no ground truth)", stat(sd, "{:+.1f}"))
    for key, kind, what in (("forearm_upper", "long_sleeves", "long sleeves"), ("calf_lower", "long_trousers", "long trousers")):
        sv = [r["survival"][key] for r, k in zip(rs, kinds) if k[kind] and r["survival"][key]["kept"] is not None]
        if sv:
            kept = sum(s["kept"] >= KEEP for s in sv)
            row(f"[{m}] {what} survive: subjects keeping ≥{KEEP:.0%} of the texels labelled | mean share (all | unseen)",
                cfg + f", {len(sv)} wearing them", f"{kept}/{len(sv)} | {np.mean([s['kept'] for s in sv]):.1%} | "
                f"{stat([s['kept_unseen'] for s in sv], '{:.3f}')}")


if __name__ == "__main__":
    sys.exit(main())
