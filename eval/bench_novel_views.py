"""Unseen-view benchmark: the photo job, given the photo alone, against the true subject from the
sides and back the photo never saw. Appends a dated section to BENCHMARKS.md and writes a contact
sheet of the back views (truth | each method).

    .venv/bin/python eval/bench_novel_views.py [--quick] [--subjects 20] [--first 0] [--seed 31] [--res 384]
        [--methods model,guided,mirror,telea,mean-part,prior] [--work DIR] [--out BENCHMARKS.md]
        [--sheet eval_out/bench_novel_views/back_views.png]

Subjects: ``--seed 31``, indices 0..N-1, fixed in advance and used for nothing else (the models
were trained on seed 0, the refinement tuned on seed 1, bench_photo.py uses seed 29). Even indices
are drawn from the generator's ``default`` synth preset (standing), odd ones from its ``hard``
preset (looser clothes, busier patterns, half of them in hard poses); each subject's pose kind,
sleeve and leg kind are recorded. Solid or printed garments and their lengths come from the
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
export and animations, which do not change the avatar, are skipped. METHODS: ``model`` (the
networks), ``guided`` (the networks held to the structural prior,
:mod:`diffav.completion.guided`) and the baselines ``mirror``, ``telea``, ``mean-part``,
``prior``.

Scores, in the views the photo never saw (photo + 90, 135, 180, 225, 270 degrees):

- masked PSNR and SSIM from :func:`diffav.demo.turned_views`: the truth's scan and the
  avatar under the same even light, each camera turned about its own body's hips about the true
  vertical, so the scale and depth that one photo leaves open do not count;
- per garment label (skin, hair, upper, lower, shoes), the CIEDE2000 difference of the mean colour
  (mean of CIELAB over the pixels) of the truth's render and the avatar's render of the same view,
  over the same pixels: the **truth's** labels (the scan's segmentation pass from the turned truth
  camera), eroded by 2 px and intersected with the avatar's silhouette, so what is scored is the
  colour the avatar shows where the true garment is, whatever its own segmentation says; a label
  is scored in a view with at least 50 such pixels;
- the job's own garment-consistency score (no ground truth), its worst label;
- long sleeves / long trousers survive: over the subjects wearing them (a long-sleeved top or a
  jacket; trousers), the share of the forearm texels (body parts lower_arm_l/r of the UV context)
  that the true segmentation labels upper which the completed segmentation also labels upper, and
  likewise the calf texels (lower_leg_l/r) labelled lower; a subject counts as kept at >= 90 %.

Finished runs are kept in ``--work`` (one JSON per subject and method, with its back views), so a
killed benchmark, rerun, goes on where it stopped.
"""

from __future__ import annotations

import argparse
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
METHODS = ("model", "guided", "mirror", "telea", "mean-part", "prior")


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


def truth_label_views(sp, joints: np.ndarray, yaws) -> list[np.ndarray]:
    """The truth scan's segmentation pass from each turned truth camera of turned_views (the same
    cameras: photo camera at CHECK_RES, turned about the true hips about the true vertical)."""
    from diffav.demo import HIPS, NOVEL_BACKGROUND, turned_camera
    from diffav.photo.flat import FlatView
    from diffav.photo.inputs import KEYPOINT_NAMES
    from diffav.render.passes import render_surface

    hips = [KEYPOINT_NAMES.index(n) for n in HIPS]
    cam = sp.camera.resized(CHECK_RES, CHECK_RES)
    axis = sp.camera.R @ np.array([0.0, 1.0, 0.0])
    pivot = sp.camera.R @ joints[hips].mean(0) + sp.camera.t
    fv = FlatView([scan_mesh(sp)], cam, NOVEL_BACKGROUND, 1)
    out = []
    for dy in yaws:
        fv.rs.set_camera(turned_camera(cam, pivot, axis, dy, f"yaw_{dy:g}"))
        out.append(render_surface(fv.rs).segmentation.astype(np.int32))
    return out


def avatar_masks(result, axis: np.ndarray, yaws) -> list[np.ndarray]:
    """The avatar's silhouette from each turned fit camera of turned_views (same cameras: the
    fitted photo camera at CHECK_RES, turned about the fitted hips about the true vertical)."""
    from diffav.avatar.assemble import avatar_render_mesh
    from diffav.demo import HIPS, NOVEL_BACKGROUND, turned_camera
    from diffav.photo.flat import FlatView
    from diffav.photo.inputs import KEYPOINT_NAMES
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
    from skimage.color import deltaE_ciede2000, rgb2lab

    from diffav.core.labels import GARMENT_LABELS

    lt, la = rgb2lab(np.clip(truth_img, 0, 1)), rgb2lab(np.clip(avatar_img, 0, 1))
    out = {}
    for name in COLOUR_LABELS:
        m = cv2.erode((labels == GARMENT_LABELS.index(name)).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & avatar_mask
        if m.sum() >= MIN_PIXELS:
            out[name] = float(deltaE_ciede2000(lt[m].mean(0)[None], la[m].mean(0)[None])[0])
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


def run_one(body, sp, joints, labels, fitted, method: str, work: Path, completer) -> dict:
    """One subject's cached fit completed with ``--completion method``; the record (and its back
    views) is cached in ``work/method``."""
    from diffav.demo import turned_views
    from diffav.io.atomic import write_json
    from diffav.io.images import write_png

    out = work / method
    done = out / "record.json"
    if done.is_file():
        return json.loads(done.read_text())
    ph, mask, fit, partial, sources = fitted
    t0 = time.perf_counter()
    result, seconds = complete_avatar(body, completer, ph, mask, fit, partial, method)
    wall = time.perf_counter() - t0
    rows, align = turned_views(scan_mesh(sp), sp.camera, joints, result.fit, result.avatar, UNSEEN_YAWS, CHECK_RES, CHECK_SPP)
    out.mkdir(parents=True, exist_ok=True)
    views = {}
    axis = sp.camera.R @ np.array([0.0, 1.0, 0.0])  # the true vertical, about which turned_views turns both
    for dy, r, lab, amask in zip(UNSEEN_YAWS, rows, labels, avatar_masks(result, axis, UNSEEN_YAWS)):
        views[f"{dy:g}"] = {"psnr": r["metrics"]["psnr"], "ssim": r["metrics"]["ssim"], "silhouette_iou": r["metrics"]["silhouette_iou"],
                            "delta_e": garment_delta_e(r["truth"], r["avatar"], lab, amask)}
        if dy == BACK_YAW:
            write_png(out / "back_truth.png", (np.clip(r["truth"], 0, 1) * 255 + 0.5).astype(np.uint8))
            write_png(out / "back_avatar.png", (np.clip(r["avatar"], 0, 1) * 255 + 0.5).astype(np.uint8))
    rec = {"method": method, "wall": wall, "completion_s": seconds, "sources": sources, "views": views,
           "depth_ratio": align["depth_ratio"], "consistency": result.consistency,
           "fit_iou_job_mask": fit.metrics["silhouette_iou"], "survival": survival(result, sp.subject)}
    write_json(done, rec)
    return rec


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="two subjects, two methods (smoke run)")
    ap.add_argument("--subjects", type=int, default=20)
    ap.add_argument("--first", type=int, default=0, help="start at this subject (a second process can take the last ones)")
    ap.add_argument("--seed", type=int, default=31, help="held out: training used 0, tuning 1, bench_photo 29")
    ap.add_argument("--res", type=int, default=384)
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--work", default=str(ROOT / "eval_out" / "bench_novel_views"), help="finished runs are kept here (resume)")
    ap.add_argument("--out", default=str(ROOT / "BENCHMARKS.md"))
    ap.add_argument("--note", default="", help="added to the machine line (e.g. what else was running)")
    ap.add_argument("--sheet", default=str(ROOT / "eval_out" / "bench_novel_views" / "back_views.png"),
                    help="contact sheet of the back views (truth | each method)")
    args = ap.parse_args()
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    if args.quick:
        methods = methods[:2]
    if not methods or any(m not in METHODS for m in methods):
        sys.exit(f"bench_novel_views: --methods takes {', '.join(METHODS)}")

    import torch
    from tqdm import tqdm

    import diffav
    from diffav.body import default_body
    from diffav.completion.model import Completer, shipped_models_dir
    from diffav.io.atomic import write_json
    from diffav.io.images import read_image, write_png
    from diffav.render.outputs import contact_sheet

    diffav.set_backend()
    body = default_body()
    completer = Completer.load(shipped_models_dir())
    n = 2 if args.quick else args.subjects
    work = Path(args.work) / f"seed{args.seed}_res{args.res}"
    recs = {m: [] for m in methods}
    kinds, sheet, sheet_labels = [], [], []
    for i in tqdm(range(args.first, n), desc="bench_novel_views", unit="subject"):
        sw = work / f"subject_{i:03d}"
        info_path = sw / "subject.json"
        cached = info_path.is_file() and all((sw / m / "record.json").is_file() for m in methods)
        if cached:
            info = json.loads(info_path.read_text())
        else:
            srgb8, sp = outdoor_photo(body, args.seed, i, args.res)
            (sw / "input").mkdir(parents=True, exist_ok=True)
            photo = write_png(sw / "input" / "photo.png", srgb8)
            joints = true_joints(body, sp)
            labels = truth_label_views(sp, joints, UNSEEN_YAWS)
            info = outfit_kinds(sp.subject)
            write_json(info_path, info)
            fitted = fit_subject(body, photo, completer, sw / "fit")
        kinds.append(info)
        for m in methods:
            rec = run_one(body, sp, joints, labels, fitted, m, sw, completer) if not cached else json.loads((sw / m / "record.json").read_text())
            recs[m].append(rec)
            print(f"subject {i} ({info['pose_kind']}, {info['upper']}/{info['lower']}) {m}: {rec['wall']:.1f} s, PSNR "
                  + ", ".join(f"{k}: {v['psnr']:.1f}" for k, v in rec["views"].items())
                  + "; ΔE00 back " + ", ".join(f"{k} {v:.1f}" for k, v in rec["views"][f"{BACK_YAW:g}"]["delta_e"].items()), flush=True)
        tiles = [sw / methods[0] / "back_truth.png"] + [sw / m / "back_avatar.png" for m in methods]
        sheet += [(read_image(t)[..., :3] * 255 + 0.5).astype(np.uint8) for t in tiles]
        sheet_labels += [f"s{i} truth"] + [f"s{i} {m}" for m in methods]

    rows = []

    def row(bench, config, value, target="", ok=""):
        rows.append(tuple(str(x).replace("|", "\\|") for x in (bench, config, value, target, ok)))  # a '|' would split the cell
        print(f"{bench:60s} {config:48s} {value:>22s}", flush=True)

    def stat(vals, fmt="{:.2f}"):
        vals = np.asarray([v for v in vals if v is not None and math.isfinite(v)], float)
        if not len(vals):
            return "n/a"
        return f"{fmt.format(np.mean(vals))} (min {fmt.format(np.min(vals))}, max {fmt.format(np.max(vals))})"

    hard = sum(k["pose_kind"] != "standing" for k in kinds)
    nls, nlt = sum(k["long_sleeves"] for k in kinds), sum(k["long_trousers"] for k in kinds)
    subj = f"{n - args.first} photos {args.res}², seed {args.seed} subjects {args.first}-{n - 1}, outdoor light + backdrop, as a user"
    row("subjects", subj, f"{hard} hard poses, {n - hard} standing; {nls} long sleeves, {nlt} long trousers")
    for m in methods:
        rs = recs[m]
        cfg = f"--completion {m}; {subj}"
        row(f"[{m}] completion step | completion + assembly + photo texture", cfg + ", on the cached fit, models loaded once",
            stat([r["completion_s"] for r in rs]) + " s | " + stat([r["wall"] for r in rs], "{:.1f}") + " s")
        for dy in UNSEEN_YAWS:
            k = f"{dy:g}"
            row(f"[{m}] unseen view photo + {k}°: masked PSNR | SSIM | silhouette IoU", cfg + ", each camera turned about its own body's hips",
                f"{stat([r['views'][k]['psnr'] for r in rs])} dB | {np.mean([r['views'][k]['ssim'] for r in rs]):.3f} | "
                f"{np.mean([r['views'][k]['silhouette_iou'] for r in rs]):.3f}")
        row(f"[{m}] all unseen views: masked PSNR | SSIM", cfg, f"{np.mean([v['psnr'] for r in rs for v in r['views'].values()]):.2f} dB | "
            f"{np.mean([v['ssim'] for r in rs for v in r['views'].values()]):.3f}")
        for lab in COLOUR_LABELS:
            vals = [v["delta_e"][lab] for r in rs for v in r["views"].values() if lab in v["delta_e"]]
            back = [r["views"][f"{BACK_YAW:g}"]["delta_e"].get(lab) for r in rs]
            if vals:
                row(f"[{m}] ΔE00 of the mean colour of '{lab}', all unseen views | back", cfg + f", truth's labels, ≥{MIN_PIXELS} px",
                    f"{stat(vals, '{:.1f}')} | {stat(back, '{:.1f}')}")
        gc = [r["consistency"] for r in rs if r.get("consistency") and r["consistency"].get("worst_delta_e")]
        if gc:
            worst = {}
            for g in gc:
                worst[g["worst_delta_e"]["label"]] = worst.get(g["worst_delta_e"]["label"], 0) + 1
            row(f"[{m}] garment consistency, worst label: ΔE of unseen vs seen median | chroma-spread ratio", cfg + " (no ground truth)",
                f"{stat([g['worst_delta_e']['value'] for g in gc], '{:.1f}')} | {stat([g['worst_spread']['value'] for g in gc])}; worst: "
                + ", ".join(f"{k} ×{v}" for k, v in sorted(worst.items())))
            # the targets bound each subject's largest shift and largest spread (the
            # worst-label spread above is the one furthest from 1, a flat print's 0.1 before a rainbow's 1.6)
            top_de = [max(v["delta_e"] for v in g["labels"].values()) for g in gc]
            top_sp = [max(v["spread"] for v in g["labels"].values()) for g in gc]
            row(f"[{m}] garment consistency, each subject's largest ΔE | largest spread, any label", cfg + " (no ground truth)",
                f"{stat(top_de, '{:.1f}')} | {stat(top_sp)}; subjects within 8 ΔE and 1.5: "
                f"{sum(d <= 8 and s <= 1.5 for d, s in zip(top_de, top_sp))}/{len(gc)}", "≤ 8 ΔE, ≤ 1.5",
                "yes" if max(top_de) <= 8 and max(top_sp) <= 1.5 else "no")
        for key, kind, what in (("forearm_upper", "long_sleeves", "long sleeves"), ("calf_lower", "long_trousers", "long trousers")):
            sv = [r["survival"][key] for r, k in zip(rs, kinds) if k[kind] and r["survival"][key]["kept"] is not None]
            if sv:
                kept = sum(s["kept"] >= KEEP for s in sv)
                row(f"[{m}] {what} survive: subjects keeping ≥{KEEP:.0%} of the texels labelled | mean share (all | unseen)",
                    cfg + f", {len(sv)} wearing them", f"{kept}/{len(sv)} | {np.mean([s['kept'] for s in sv]):.1%} | "
                    f"{stat([s['kept_unseen'] for s in sv], '{:.3f}')}")
    sheet_path = Path(args.sheet)
    if sheet:
        sheet_path.parent.mkdir(parents=True, exist_ok=True)
        write_png(sheet_path, contact_sheet(sheet, columns=1 + len(methods), labels=sheet_labels, tile=192))
        print(f"wrote {sheet_path}")
    models_note = "shipped completion models" if (shipped_models_dir() / "texture.safetensors").is_file() else "NO shipped models"
    note = f" {args.note}" if args.note else ""
    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    append_section(args.out, section_text("bench_novel_views.py", [
        f"Machine: {machine()}; torch threads {torch.get_num_threads()}; {models_note}; load average at the end {load}.{note}",
        ("Unseen views only, no ground truth given to the job: photos under a light and backdrop training never used "
         "(scenes/outdoor.json over a sky / ground backdrop), run as a user would, each completion method through the same job. "
         f"ΔE00 is of each garment's mean colour over the truth's label pixels. Back views: `{sheet_path.relative_to(ROOT) if sheet_path.is_relative_to(ROOT) else sheet_path}` (truth | "
         + " | ".join(methods) + ").")], rows))


if __name__ == "__main__":
    sys.exit(main())
