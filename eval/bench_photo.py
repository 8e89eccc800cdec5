"""Photo -> avatar benchmark, in two blocks that say what they measure. Appends a dated section to
BENCHMARKS.md.

    .venv/bin/python eval/bench_photo.py [--quick] [--subjects 20] [--seed 29] [--res 384]
    .venv/bin/python eval/bench_photo.py --speed [--baseline /path/to/older/checkout] [--speed-subjects 2]

``--speed`` times ``diffav avatar`` as a user runs it: one fresh process per photo, the photo
alone (MediaPipe mask and keypoints), Dr.Jit's kernel cache warm (a warm-up run of each photo
comes first and is not counted), on the shared real photo ``tests/data/ryota.png`` and 512²
synthetic photos, at the defaults and with ``--refine``. With ``--baseline`` the same runs of
another checkout (its package first on PYTHONPATH, the same venv) alternate with this one's, in
the same benchmark run, and the rows give both times, their ratio, the time of every stage and
the results (fit IoU, re-render PSNR, garment consistency) side by side. With ``--speed-batch 1``
(the default) every photo's default job also runs in one ``diffav avatar P1 P2 ...`` process of
this checkout: its wall time against the sum of the photos' own processes, and its outputs
compared byte for byte with theirs; and the same with ``--jobs 2`` (two processes at once).

Subjects: ``--seed 29``, indices 0..N-1, fixed in advance and never used to train (the models
saw seed 0) or to tune (the refinement was tuned on seed 1, the demo is seed 0). Each synthetic
photo runs the whole job at its defaults, and the first ``--refine-subjects`` also with
``--refine`` (the refinement costs about 2 minutes a photo on 2 cores), in two blocks:

- **as a user**: the photo alone, as ``diffav avatar photo.png`` runs it: MediaPipe mask and
  keypoints, the shipped garment parser, the default focal length (42 mm equivalent; 50 before issue 23);
- **oracle**: the exact mask, the keypoints projected from the true body and the true focal
  length given (``--mask --keypoints --focal-px``), labels still from the parser.

``--geometry`` runs only the fit, as a user (``--variants``: the focal length and fit terms before
and after issue 23), and scores the fitted body against the true scan without any texture:
silhouette IoU from each turned yaw, fitted / true hip depth, standing height error, PA-MPJPE.

The in-view re-render PSNR is measured in the photo's own view, inside the mask the job used:
it is the quantity ``--refine`` optimises, not a measure of the unseen sides. Those are checked
against the true subject from cameras the photo never saw (masked PSNR, SSIM, silhouette IoU;
see :func:`truth_checks` for the alignment). The real photo (ryota.png, when
../shared/data/photos is there) runs as a user would: its own alpha as the mask, MediaPipe
keypoints. Finished runs are kept in ``--work`` (one JSON per run), so a killed benchmark,
rerun, goes on where it stopped.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "eval"))
from bench_render import append_section, machine, section_text  # eval/ scripts share it


def truth_errors(body, sp, fit_json: dict) -> dict:
    """Fitted vs true: camera-relative body orientation (deg), hip depth (%), joints after hip
    alignment (cm)."""
    import roma
    import torch

    from diffav.render.camera import Camera

    cam = Camera.from_dict(fit_json["camera"])
    pose = np.asarray(fit_json["pose"], np.float32)
    shape = np.asarray([fit_json["shape"][k] for k in ("gender", "age", "muscle", "weight", "height", "proportions")], np.float32)
    with torch.no_grad():
        jf = body(pose=torch.from_numpy(pose)[None], shape=torch.from_numpy(shape)[None]).joints[0].numpy()
        jg = body(pose=torch.from_numpy(sp.pose)[None], shape=torch.from_numpy(sp.shape)[None]).joints[0].numpy()
    cg, cf = jg @ sp.camera.R.T + sp.camera.t, jf @ cam.R.T + cam.t
    hg, hf = cg[11:13].mean(0), cf[11:13].mean(0)

    def rel(c, p):
        return c.R @ roma.rotvec_to_rotmat(torch.as_tensor(p[0], dtype=torch.float64)).numpy()

    d = rel(sp.camera, sp.pose).T @ rel(cam, pose)
    return {"orientation_deg": math.degrees(math.acos(np.clip((np.trace(d) - 1) / 2, -1, 1))),
            "depth_pct": 100 * abs(hf[2] / hg[2] - 1), "mpjpe_cm": 100 * float(np.linalg.norm((cg - hg) - (cf - hf), axis=1).mean())}


CHECK_YAWS = (0.0, 90.0, 135.0, 180.0, 225.0, 270.0)  # 0: the photo's own view, against the truth


def scan_mesh(sp):
    """The true subject's textured scan as a RenderMesh (as synthetic_photo renders it)."""
    from diffav.core.mesh import body_render_mesh
    from diffav.io.images import srgb_to_linear

    s, subj = sp.subject.scan, sp.subject
    mesh, _ = body_render_mesh(s.vertices, s.faces, s.uv, s.uv_faces, texture=srgb_to_linear(subj.texture / 255.0).astype(np.float32),
                               label_map=subj.segmentation, name="subject")
    return mesh


def truth_checks(body, sp, result) -> dict:
    """The avatar against the true subject from the photo camera turned by each of CHECK_YAWS,
    with the demo's alignment (:func:`diffav.demo.turned_views`: each camera turns about
    its own body's hips, about the true vertical, so the scale and depth that one photo leaves
    open do not count): masked PSNR, SSIM and silhouette IoU per yaw, and the fitted / true hip depth."""
    import torch

    from diffav.demo import turned_views

    with torch.no_grad():
        joints = body(pose=torch.from_numpy(sp.pose)[None].to(body.dtype), shape=torch.from_numpy(sp.shape)[None].to(body.dtype)).joints[0]
    rows, align = turned_views(scan_mesh(sp), sp.camera, joints.cpu().numpy().astype(np.float64), result.fit, result.avatar,
                               CHECK_YAWS, 256, 16)
    return {"views": {f"{dy:g}": {k: r["metrics"][k] for k in ("psnr", "ssim", "silhouette_iou")} for dy, r in zip(CHECK_YAWS, rows)},
            "depth_ratio": align["depth_ratio"]}


BLOCKS = {"user": "as a user: MediaPipe mask + keypoints, parser labels, default focal",
          "oracle": "oracle: exact mask, true keypoints and focal given, parser labels"}


def run_one(body, sp, files: dict, block: str, refine: bool, work: Path) -> dict:
    """One photo through the job in one block, with or without --refine; the record is cached
    in ``work``."""
    from diffav.io.atomic import write_json
    from diffav.photo.pipeline import PhotoAvatarConfig, photo_avatar

    out = work / f"{block}{'_refine' if refine else ''}"
    done = out / "record.json"
    if done.is_file():
        return json.loads(done.read_text())
    given = {} if block == "user" else {"mask": str(files["mask"]), "keypoints": str(files["keypoints"]),
                                         "focal_px": float(sp.camera.K[0, 0])}
    # views=0: the turntable is timed by bench_render/bench_demo, not here.
    cfg = PhotoAvatarConfig(photo=str(files["photo"]), out=str(out / "avatar"), refine=refine, views=0, progress=False, **given)
    t0 = time.perf_counter()
    result = photo_avatar(cfg)
    wall = time.perf_counter() - t0
    rep = result.report
    fit_json = json.loads((Path(cfg.out) / "fit.json").read_text())
    m, t = rep["metrics"], rep["timings_s"]
    rec = {"wall": wall, "timings": t, "sources": rep["input"]["sources"], "labels": rep["input"]["labels"],
           "fit_iou_job_mask": m["fit"]["silhouette_iou"], "keypoint_error_px": m["fit"]["keypoint_error_px"],
           "psnr": m["rerender"]["psnr"], "ssim": m["rerender"]["ssim"], "coverage": m["partial"]["coverage"],
           "psnr_refined": (m.get("refined") or {}).get("psnr"), "ssim_refined": (m.get("refined") or {}).get("ssim"),
           "truth": truth_errors(body, sp, fit_json), "checks": truth_checks(body, sp, result),
           "consistency": m.get("garment_consistency"),
           "focal_px_true": float(sp.camera.K[0, 0]), "focal_px_used": fit_json["focal"]["focal_px"]}
    write_json(done, rec)
    return rec


# --geometry: the fit alone (no texture), as a user runs it, in variants: (label, --focal-35mm,
# whether the fit estimates the focal length from there (fit_body(estimate_focal=...)), FitConfig
# fields that differ from its defaults).
_LOGNORMAL = {"focal_prior": ((42.0, 0.3, 1.0),)}
_OLD = {"height_prior": None, "interior_weight": 0.0}  # the fit's terms before issue 23
GEOMETRY_VARIANTS = {
    "default50": ("the code before issue 23: 50 mm, no height prior, no interior term", 50.0, False, _OLD),
    "fixed36": ("36 mm, no height prior, no interior term", 36.0, False, _OLD),
    "fixed42": ("42 mm, no height prior, no interior term", 42.0, False, _OLD),
    "prior42": ("focal estimated from 42 mm (log-normal prior, log std 0.3), no height prior, no interior term", 42.0, True,
                {**_OLD, **_LOGNORMAL}),
    "fixed42h": ("42 mm and the height prior, no interior term", 42.0, False, {"interior_weight": 0.0}),
    "new": ("the defaults now: 42 mm, the height prior, the interior term", 42.0, False, {}),
    "world": ("the defaults and MediaPipe's world landmarks (world_weight 1)", 42.0, False, {"world_weight": 1.0}),
}


def procrustes_mpjpe_mm(pred: np.ndarray, true: np.ndarray) -> float:
    """Mean joint error (mm) of ``pred`` (J, 3) metres after the similarity (scale, rotation,
    translation) that best maps it onto ``true`` (Umeyama's closed form, no reflection)."""
    a, b = pred - pred.mean(0), true - true.mean(0)
    u, sv, vt = np.linalg.svd(b.T @ a)
    d = np.sign(np.linalg.det(u @ vt))
    D = np.diag([1.0, 1.0, d])
    R = u @ D @ vt
    scale = float((sv * np.diag(D)).sum() / max((a**2).sum(), 1e-12))
    return 1000.0 * float(np.linalg.norm(scale * a @ R.T - b, axis=1).mean())


def standing_height_m(body, shape: np.ndarray) -> float:
    """The body's height (metres) at rest for phenotypes ``shape`` (6,): the vertical extent of
    its rest mesh, soles to crown (what :class:`diffav.fit.skinning.StandingHeight` gives)."""
    import torch

    with torch.no_grad():
        v = body(shape=torch.as_tensor(np.asarray(shape, np.float32))[None].to(body.dtype)).rest_vertices[0].numpy()
    return float(v[:, 1].max() - v[:, 1].min())


def geometry_scores(body, sp, fit, res: int = 256) -> dict:
    """The fitted body (with its fitted clothing thickness, no texture, no displacement map)
    against the true subject's scan: silhouette IoU from the photo camera turned about each
    body's own hips (:func:`diffav.photo.views.turned_camera`, the alignment of
    :func:`~diffav.photo.views.turned_views`) per CHECK_YAWS, and there the depth error (mm,
    mean absolute, over the pixels both cover, each side's depth relative to its own hip pivot,
    the fitted one scaled by the true / fitted pivot depth: shape, not size); the fitted / true
    hip depth, the standing height's error (%), PA-MPJPE of the body's keypoints (mm)."""
    import torch

    from diffav.photo.fit import body_surface
    from diffav.photo.inputs import KEYPOINT_NAMES
    from diffav.photo.views import HIPS, turned_camera
    from diffav.render.passes import render_surface
    from diffav.render.scene import RenderScene, RenderSettings, load_preset

    with torch.no_grad():
        jt = body(pose=torch.from_numpy(sp.pose)[None].to(body.dtype), shape=torch.from_numpy(sp.shape)[None].to(body.dtype)).joints[0]
    jt = jt.cpu().numpy().astype(np.float64)
    jf = fit.joints.astype(np.float64)
    hips = [KEYPOINT_NAMES.index(n) for n in HIPS]
    true_cam, fit_cam = sp.camera.resized(res, res), fit.camera.resized(res, res)
    fit_cam.K[1, 1] = fit_cam.K[0, 0]
    axis = sp.camera.R @ np.array([0.0, 1.0, 0.0])
    true_pivot = sp.camera.R @ jt[hips].mean(0) + sp.camera.t
    fit_pivot = fit.camera.R @ jf[hips].mean(0) + fit.camera.t
    scan = scan_mesh(sp)
    views, depth_mm = {}, {}
    size = true_pivot[2] / fit_pivot[2]
    for dy in CHECK_YAWS:
        ts = render_surface(RenderScene([scan], turned_camera(true_cam, true_pivot, axis, dy), load_preset("plain"), RenderSettings(spp=1)))
        fs = body_surface(fit.clothed_vertices, body, turned_camera(fit_cam, fit_pivot, axis, dy))
        t_mask, f_mask = ts.mask, fs.mask
        views[f"{dy:g}"] = float((t_mask & f_mask).sum()) / max(float((t_mask | f_mask).sum()), 1.0)
        both = t_mask & f_mask  # the pivot stays where it was in each turned camera's frame
        dt, df = ts.depth[both] - true_pivot[2], (fs.depth[both] - fit_pivot[2]) * size
        depth_mm[f"{dy:g}"] = 1000.0 * float(np.abs(df - dt).mean()) if both.any() else float("nan")
    ht, hf = standing_height_m(body, sp.shape), standing_height_m(body, fit.shape)
    return {"silhouette_iou": views, "depth_error_mm": depth_mm, "depth_ratio": float(fit_pivot[2] / true_pivot[2]), "height_m": {"true": ht, "fitted": hf},
            "height_error_pct": 100.0 * (hf / ht - 1.0), "pa_mpjpe_mm": procrustes_mpjpe_mm(jf @ fit.camera.R.T, jt @ sp.camera.R.T)}


def geometry_one(body, sp, files: dict, variant: str, work: Path, evidence_cache: dict) -> dict:
    """One photo's fit as ``diffav avatar`` runs it as a user (MediaPipe mask and keypoints, the
    job's fit settings), with the focal length of ``variant``, and its :func:`geometry_scores`;
    the record is cached in ``work``."""
    from diffav.io.atomic import write_json
    from diffav.photo.fit import FitConfig, fit_body
    from diffav.photo.inputs import load_photo
    from diffav.photo.pipeline import PhotoAvatarConfig, gather_evidence, intrinsics_for

    done = work / f"geometry_{variant}.json"
    if done.is_file():
        return json.loads(done.read_text())
    _, f35, estimate, overrides = GEOMETRY_VARIANTS[variant]
    cfg = PhotoAvatarConfig(photo=str(files["photo"]), out=str(work / "unused"), views=0, progress=False, focal_35mm=f35)
    ph = load_photo(cfg.photo, cfg.max_side)
    key = str(files["photo"])
    if key not in evidence_cache:  # MediaPipe once per photo, whatever the variant
        evidence_cache.clear()
        evidence_cache[key] = gather_evidence(ph, cfg)
    ev = evidence_cache[key]
    K, _ = intrinsics_for(ph, cfg)
    fcfg = FitConfig(keypoint_iters=cfg.keypoint_iters, silhouette_iters=cfg.silhouette_iters, silhouette_res=cfg.silhouette_res,
                     **overrides)
    t0 = time.perf_counter()
    fit = fit_body(body, ev.keypoints, K, ph.width, ph.height, ev.mask, ev.cut_off, fcfg, estimate_focal=estimate,
                   world_landmarks=ev.world_landmarks, world_visibility=ev.world_visibility)  # used where world_weight > 0
    wall = time.perf_counter() - t0
    # focal lengths in the photo file's pixels (the truth's camera's)
    rec = {"fit_s": wall, "fit_iou_job_mask": fit.metrics["silhouette_iou"]["silhouette"],
           "focal_ratio": float(fit.camera.K[0, 0] / ph.scale / sp.camera.K[0, 0]),
           **geometry_scores(body, sp, fit)}
    write_json(done, rec)
    return rec


def geometry(args) -> None:
    """The ``--geometry`` block: the fit alone against the truth, in each of ``--variants``."""
    import torch
    from tqdm import tqdm

    import diffav
    from diffav.body import default_body
    from diffav.photo.synthetic import synthetic_photo

    variants = [v for v in args.variants.split(",") if v]
    if any(v not in GEOMETRY_VARIANTS for v in variants):
        print(f"bench_photo: --variants takes {', '.join(GEOMETRY_VARIANTS)}, got {args.variants!r}", file=sys.stderr)
        sys.exit(2)
    diffav.set_backend()
    body = default_body()
    n = 2 if args.quick else args.subjects
    work = Path(args.work) / f"seed{args.seed}_res{args.res}"
    recs: dict = {v: [] for v in variants}
    cache: dict = {}
    for i in tqdm(range(n), desc="bench_photo --geometry", unit="subject"):
        sp = synthetic_photo(body, seed=args.seed, index=i, res=args.res, spp=32)
        files = sp.write(work / f"subject_{i:03d}" / "input")
        for v in variants:
            r = geometry_one(body, sp, files, v, work / f"subject_{i:03d}", cache)
            recs[v].append(r)
            print(f"subject {i} {v}: fit {r['fit_s']:.1f} s, IoU own view {r['fit_iou_job_mask']:.4f}, focal/true {r['focal_ratio']:.3f}, "
                  f"depth {r['depth_ratio']:.3f}, height {r['height_error_pct']:+.1f} %, PA-MPJPE {r['pa_mpjpe_mm']:.0f} mm, IoU "
                  + " ".join(f"{k}:{x:.3f}" for k, x in r["silhouette_iou"].items()), flush=True)
    rows = []

    def row(bench, config, value, target="", ok=""):
        rows.append((bench, config, value, target, ok))
        print(f"{bench:60s} {config:40s} {value} {target} {ok}", flush=True)

    def stat(vals, fmt="{:.3f}"):
        vals = np.asarray(vals, float)
        return f"{fmt.format(np.mean(vals))} (min {fmt.format(np.min(vals))}, max {fmt.format(np.max(vals))})"

    subj = f"{n} synthetic photos {args.res}², seed {args.seed} subjects 0-{n - 1}, as a user"
    for v in variants:
        rs, cfg = recs[v], f"{GEOMETRY_VARIANTS[v][0]}; {subj}"
        for dy in CHECK_YAWS:
            view = "the photo's own view (vs truth)" if dy == 0 else f"unseen view, photo + {dy:g}°"
            row(f"[{v}] fitted body vs truth, {view}: silhouette IoU", cfg, stat([r["silhouette_iou"][f"{dy:g}"] for r in rs]))
            if all("depth_error_mm" in r for r in rs):
                row(f"[{v}] fitted body vs truth, {view}: depth error where both are seen (shape, not size)", cfg,
                    stat([r["depth_error_mm"][f"{dy:g}"] for r in rs], "{:.1f}") + " mm")
        row(f"[{v}] fit silhouette IoU against the job's own mask", cfg, stat([r["fit_iou_job_mask"] for r in rs], "{:.4f}"))
        row(f"[{v}] fitted / true hip depth", cfg, stat([r["depth_ratio"] for r in rs]), "1 ± 0.04",
            "yes" if all(abs(r["depth_ratio"] - 1) <= 0.04 for r in rs) else "no")
        row(f"[{v}] focal length used / true", cfg, stat([r["focal_ratio"] for r in rs]))
        row(f"[{v}] standing height error, fitted vs true (signed; mean of its size)", cfg,
            f"{stat([r['height_error_pct'] for r in rs], '{:+.1f}')} %; {np.mean([abs(r['height_error_pct']) for r in rs]):.1f} %", "≤ 3 %",
            "yes" if all(abs(r["height_error_pct"]) <= 3 for r in rs) else "no")
        row(f"[{v}] PA-MPJPE of the 23 body keypoints", cfg, stat([r["pa_mpjpe_mm"] for r in rs], "{:.1f}") + " mm")
        row(f"[{v}] fit time (fit_body, in-process)", cfg, stat([r["fit_s"] for r in rs], "{:.1f}") + " s")
    import os

    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    append_section(args.out, section_text("bench_photo.py --geometry", [
        f"Machine: {machine()}; torch threads {torch.get_num_threads()}; load average at the end {load}.{(' ' + args.note) if args.note else ''}",
        ("Geometry only, no texture: the fit of `diffav avatar` as a user (MediaPipe mask and keypoints, the job's fit settings), "
         "its body with the fitted clothing thickness against the true scan, each camera turned about its own body's hips; "
         "PA-MPJPE after a similarity (Procrustes) alignment; height at rest, soles to crown.")], rows))


def detector_errors(sp) -> dict:
    """MediaPipe's mask and keypoints against the truth (what the "as a user" block starts from)."""
    from diffav.photo.detect import detect_person

    det = detect_person(sp.srgb8)
    iou = float((det.mask & sp.mask).sum() / max(1, (det.mask | sp.mask).sum())) if det.found else 0.0
    seen = det.keypoints[:17, 2] > 0.5 if det.found else np.zeros(17, bool)
    err = np.linalg.norm(det.keypoints[:17, :2] - sp.keypoints[:17, :2], axis=1)[seen] if det.found else np.array([np.nan])
    return {"mask_iou": iou, "keypoint_median_px": float(np.median(err)), "found": bool(det.found)}


SPEED_STAGES = ("load", "detect", "fit", "labels", "partial maps", "completion", "assemble", "photo texture", "re-render", "refine",
                "consistency", "export", "animations", "report_png")


def cli_process(code_root: Path, photos: list[Path], out: Path, extra: list[str]) -> float:
    """``diffav avatar PHOTO... --out OUT`` in a fresh process with the package of ``code_root``;
    returns its wall time (process start to exit)."""
    import os
    import subprocess

    env = dict(os.environ, PYTHONPATH=str(code_root))
    # `python -c` puts the working directory first on sys.path: run from the output folder, so
    # that code_root's package is the one imported (checked before the job starts).
    out = out.resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    code = ("import sys, diffav; root = sys.argv.pop(1); assert diffav.__file__.startswith(root), diffav.__file__; "
            "import diffav.cli.main as m; m.entry() if hasattr(m, 'entry') else sys.exit(m.main())")  # the console script's exit
    cmd = [sys.executable, "-c", code, str(Path(code_root).resolve()), "avatar", *(str(Path(p).resolve()) for p in photos),
           "--out", str(out), "--no-progress", *extra]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, cwd=str(out.parent), capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return wall


def cli_run(code_root: Path, photo: Path, out: Path, refine: bool) -> dict:
    """``diffav avatar PHOTO`` in a fresh process (:func:`cli_process`): its wall time, the
    report's stage times and its results."""
    wall = cli_process(code_root, [photo], out, ["--refine"] if refine else [])
    rep = json.loads((out / "report.json").read_text())
    m = rep["metrics"]
    gc = m.get("garment_consistency") or {}
    return {"wall": wall, "timings": rep["timings_s"], "fit_iou": m["fit"]["silhouette_iou"], "keypoint_error_px": m["fit"]["keypoint_error_px"],
            "psnr": m["rerender"]["psnr"], "psnr_refined": (m.get("refined") or {}).get("psnr"),
            "delta_e": (gc.get("worst_delta_e") or {}).get("value"), "spread": (gc.get("worst_spread") or {}).get("value")}


# What the batch row compares, byte for byte, with each photo's own process.
BATCH_SAME = ("fit.json", "texture.png", "segmentation.png", "displacement.exr", "avatar.obj", "turntable.gif")


def batch_rows(work: Path, photos: list, records: dict, row) -> None:
    """Every default-job photo of the run through one ``diffav avatar P1 P2 ...`` process (this
    checkout), against the sum of their own processes' walls, and their outputs compared."""
    import shutil

    src = work / "batch_in"
    src.mkdir(parents=True, exist_ok=True)
    inputs = []
    for copy in ("", "_again"):  # each photo twice: two of each per process with --jobs 2
        for _, key, photo in photos:  # the synthetic photos are all photo.png: one stem each
            dst = src / f"{key}{copy}{Path(photo).suffix}"
            shutil.copyfile(photo, dst)
            inputs.append(dst)
    walls = {}
    for jobs in (1, 2):
        name = "batch" if jobs == 1 else f"batch_jobs{jobs}"
        done = work / f"{name}.json"
        if not done.is_file():
            shutil.rmtree(work / f"{name}_out", ignore_errors=True)  # a finished batch would skip every photo
            done.write_text(json.dumps({"wall": cli_process(ROOT, inputs, work / f"{name}_out", ["--jobs", str(jobs)])}))
        walls[jobs] = json.loads(done.read_text())["wall"]
    singles = [records[(name, False, "new")]["wall"] for name, _, _ in photos] * 2  # a photo's own process, its copy's the same
    n = len(inputs)
    row("[AS A USER] several photos in one process: wall time", f"{n} photos ({', '.join(k for _, k, _ in photos)}, each twice); "
        "`diffav avatar P1 P2 ... --out DIR`, warm kernel cache, this checkout",
        f"{sum(singles):.1f} s in {n} processes -> {walls[1]:.1f} s in one ({sum(singles) / walls[1]:.2f}×; "
        f"{(sum(singles) - walls[1]) / max(n - 1, 1):.1f} s saved per photo after the first)")
    row("[AS A USER] several photos, two processes at once (--jobs 2): wall time", f"the same {n} photos, this checkout",
        f"{sum(singles):.1f} s in {n} processes one after another -> {walls[2]:.1f} s ({sum(singles) / walls[2]:.2f}×)")

    def same(a: Path, b: Path) -> bool:
        if not (a.is_file() and b.is_file()):
            return a.is_file() == b.is_file()
        if a.suffix == ".json":  # it names the photo, and the batch's is a copy
            return {k: v for k, v in json.loads(a.read_text()).items() if k != "photo"} == \
                {k: v for k, v in json.loads(b.read_text()).items() if k != "photo"}
        return a.read_bytes() == b.read_bytes()

    differ = [f"{out}/{key}{copy}/{f}" for out in ("batch_out", "batch_jobs2_out") for copy in ("", "_again") for (_, key, _) in photos
              for f in BATCH_SAME if not same(work / out / f"{key}{copy}" / f, work / f"{key}_new" / "avatar" / f)]
    row("[AS A USER] several photos in one process: outputs",
        f"{', '.join(BATCH_SAME)} of each photo, both runs, against its own process (fit.json but for the photo's path)",
        "identical" if not differ else f"differ: {', '.join(differ)}", "identical", "yes" if not differ else "no")


def speed(args) -> None:
    """The ``--speed`` block (see the module docstring)."""
    from tqdm import tqdm

    import diffav
    from diffav.body import default_body
    from diffav.photo.synthetic import synthetic_photo

    work = Path(args.work) / "speed"
    photos = [("ryota.png (real, 512² RGBA)", "ryota", ROOT / "tests" / "data" / "ryota.png")]
    if args.speed_subjects:
        diffav.set_backend()
        body = default_body()
        for i in range(args.speed_subjects):
            files = synthetic_photo(body, seed=args.seed, index=i, res=512, spp=32).write(work / f"subject_{i:03d}")
            photos.append((f"synthetic 512², seed {args.seed} subject {i}", f"subject_{i:03d}", files["photo"]))
    versions = [("new", ROOT)] + ([("baseline", Path(args.baseline).resolve())] if args.baseline else [])
    refined = {key for _, key, _ in photos[: args.speed_refine]}
    runs = [(name, key, photo, refine, v, root) for name, key, photo in photos for refine in (False, True) for v, root in versions
            if not refine or key in refined]
    records: dict = {}
    for name, key, photo, refine, v, root in tqdm(runs, desc="bench_photo --speed", unit="run"):
        tag = f"{key}{'_refine' if refine else ''}_{v}"
        done = work / f"{tag}.json"
        if done.is_file():
            records[(name, refine, v)] = json.loads(done.read_text())
            continue
        if args.speed_warm and not (work / f"{key}_{v}_warm" / "report.json").is_file():  # fills Dr.Jit's kernel cache
            cli_run(root, photo, work / f"{key}_{v}_warm", refine=key in refined)
        rec = cli_run(root, photo, work / tag / "avatar", refine)
        done.parent.mkdir(parents=True, exist_ok=True)
        done.write_text(json.dumps(rec))
        records[(name, refine, v)] = rec
        print(f"{name}{' --refine' if refine else ''} [{v}]: {rec['wall']:.1f} s wall, fit {rec['timings'].get('fit', 0):.1f} s, "
              f"refine {rec['timings'].get('refine', 0):.1f} s, fit IoU {rec['fit_iou']:.4f}, PSNR {rec['psnr']:.2f}", flush=True)

    rows = []

    def row(bench, config, value, target="", ok=""):
        rows.append((bench, config, value, target, ok))
        print(f"{bench:60s} {config:50s} {value} {target} {ok}", flush=True)

    def rel(a, b):
        return 100.0 * (a - b) / abs(b) if a is not None and b else float("nan")

    user = "as a user: the photo alone (MediaPipe mask + keypoints, parser labels, default focal); fresh process, warm kernel cache"
    ratios = {False: [], True: []}
    for name, key, _ in photos:
        for refine in (False, True) if key in refined else (False,):
            job = "--refine" if refine else "default job"
            new = records[(name, refine, "new")]
            stages = ", ".join(f"{k} {new['timings'][k]:.1f}" for k in SPEED_STAGES if k in new["timings"])
            if not args.baseline:
                row(f"[AS A USER] {job} wall time", f"{name}; {user}", f"{new['wall']:.1f} s")
                row(f"[AS A USER] {job} stage times (s)", name, stages)
                continue
            old = records[(name, refine, "baseline")]
            r = old["wall"] / new["wall"]
            ratios[refine].append(r)
            tgt = "≥ 3×" if refine else "≥ 2.8×"
            row(f"[AS A USER] {job} wall time: before -> now (ratio)", f"{name}; {user}",
                f"{old['wall']:.1f} s -> {new['wall']:.1f} s ({r:.2f}×)", tgt, "yes" if r >= (3.0 if refine else 2.8) else "no")
            row(f"[AS A USER] {job} stage times (s), now", name, stages)
            row(f"[AS A USER] {job} stage times (s), before", name,
                ", ".join(f"{k} {old['timings'][k]:.1f}" for k in SPEED_STAGES if k in old["timings"]))
            checks = [("fit IoU", "fit_iou", "{:.4f}"), ("re-render PSNR", "psnr", "{:.2f} dB")]
            checks += [("refined PSNR", "psnr_refined", "{:.2f} dB")] if refine else []
            checks += [("consistency worst ΔE", "delta_e", "{:.2f}"), ("consistency worst spread", "spread", "{:.2f}")]
            vals = []
            ok = True
            for label, key, fmt in checks:
                a, b = new.get(key), old.get(key)
                if a is None or b is None:
                    continue
                d = rel(a, b)
                ok &= abs(d) <= 0.5
                vals.append(f"{label} {fmt.format(b)} -> {fmt.format(a)} ({d:+.2f} %)")
            row(f"[AS A USER] {job} results: before -> now", name, "; ".join(vals), "within 0.5 %", "yes" if ok else "no")
    if args.speed_batch and len(photos) > 1:
        batch_rows(work, photos, records, row)
    if args.baseline:
        for refine in (False, True):
            rs = ratios[refine]
            if not rs:
                continue
            row(f"[AS A USER] {'--refine' if refine else 'default job'} speed-up, mean over the photos", f"{len(rs)} photos, one run",
                f"{np.mean(rs):.2f}× (min {np.min(rs):.2f}, max {np.max(rs):.2f})", "≥ 3×" if refine else "≥ 2.8×",
                "yes" if np.min(rs) >= (3.0 if refine else 2.8) else "no")
    import os

    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    base = f" Before: {args.baseline} (the same venv), its runs alternating with this checkout's." if args.baseline else ""
    append_section(args.out, section_text("bench_photo.py --speed", [
        f"Machine: {machine()}; load average at the end {load}.{base}{(' ' + args.note) if args.note else ''}",
        ("Wall time: the `diffav avatar PHOTO --out DIR --no-progress [--refine]` process, start to exit, after a warm-up run of the "
         "same photo and code (Dr.Jit's kernel cache warm). Stage times from its report.json.")], rows))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="two subjects (smoke run)")
    ap.add_argument("--subjects", type=int, default=20)
    ap.add_argument("--seed", type=int, default=29, help="held out: never used to train (0) or tune (1)")
    ap.add_argument("--res", type=int, default=384)
    ap.add_argument("--blocks", default="user,oracle")
    ap.add_argument("--refine-subjects", type=int, default=3, help="the first N subjects also run with --refine")
    ap.add_argument("--work", default=str(ROOT / "eval_out" / "bench_photo"), help="finished runs are kept here (resume)")
    ap.add_argument("--out", default=str(ROOT / "BENCHMARKS.md"))
    ap.add_argument("--note", default="", help="added to the machine line (e.g. what else was running)")
    ap.add_argument("--speed", action="store_true", help="time fresh `diffav avatar` processes (see the module docstring)")
    ap.add_argument("--geometry", action="store_true", help="the fit alone against the truth, no texture (see geometry())")
    ap.add_argument("--variants", default=",".join(GEOMETRY_VARIANTS), help="--geometry: focal-length variants to run")
    ap.add_argument("--baseline", default="", help="--speed: another checkout to time side by side (e.g. a git worktree of main)")
    ap.add_argument("--speed-subjects", type=int, default=2, help="--speed: 512² synthetic photos besides ryota.png")
    ap.add_argument("--speed-refine", type=int, default=3, help="--speed: the first N photos (ryota.png first) also run with --refine")
    ap.add_argument("--speed-warm", type=int, default=1, help="--speed: 0 skips the warm-up runs (the kernel cache is known to be warm)")
    ap.add_argument("--speed-batch", type=int, default=1, help="--speed: 1 also runs every photo's default job in one process (0: not)")
    args = ap.parse_args()
    if args.speed:
        return speed(args)
    if args.geometry:
        return geometry(args)
    blocks = [b for b in args.blocks.split(",") if b]
    if any(b not in BLOCKS for b in blocks):
        sys.exit(f"bench_photo: --blocks takes {', '.join(BLOCKS)}")

    import torch
    from tqdm import tqdm

    import diffav
    from diffav.body import default_body
    from diffav.completion.model import shipped_models_dir
    from diffav.nn.parser import GarmentParser, shipped_parser_path
    from diffav.photo.synthetic import synthetic_photo

    diffav.set_backend()
    body = default_body()
    n = 2 if args.quick else args.subjects
    work = Path(args.work) / f"seed{args.seed}_res{args.res}"
    rows = []

    def row(bench, config, value, target="", ok=""):
        rows.append((bench, config, value, target, ok))
        print(f"{bench:44s} {config:56s} {value:>22s} {target} {ok}", flush=True)

    results = {b: [] for b in blocks}
    refined = {b: [] for b in blocks}
    detect = []
    for i in tqdm(range(n), desc="bench_photo", unit="subject"):
        sp = synthetic_photo(body, seed=args.seed, index=i, res=args.res, spp=32)
        files = sp.write(work / f"subject_{i:03d}" / "input")
        detect.append(detector_errors(sp))
        for b in blocks:
            for refine in (False, True) if i < args.refine_subjects else (False,):
                rec = run_one(body, sp, files, b, refine, work / f"subject_{i:03d}")
                (refined if refine else results)[b].append(rec)
                v = rec["checks"]["views"]
                after = f" -> {rec['psnr_refined']:.2f}" if refine else ""
                print(f"subject {i} {b}{' --refine' if refine else ''}: {rec['wall']:.1f} s, fit IoU {rec['fit_iou_job_mask']:.3f}, "
                      f"in-view psnr {rec['psnr']:.2f}{after}, vs truth IoU/PSNR "
                      + ", ".join(f"{k}: {x['silhouette_iou']:.3f}/{x['psnr']:.1f}" for k, x in v.items()), flush=True)

    def stat(vals, fmt="{:.3f}"):
        vals = np.asarray([v for v in vals if v is not None], float)
        return f"{fmt.format(np.mean(vals))} (min {fmt.format(np.min(vals))}, max {fmt.format(np.max(vals))})"

    subj = f"{n} synthetic photos {args.res}², seed {args.seed} subjects 0-{n - 1}"
    row("MediaPipe person mask vs exact mask", subj, f"IoU {stat([d['mask_iou'] for d in detect])}")
    row("MediaPipe keypoints vs true projected joints", subj + ", COCO-17 seen", f"median {stat([d['keypoint_median_px'] for d in detect], '{:.1f}')} px")
    for b in blocks:
        rs, rr = results[b], refined[b]
        cfg = f"{BLOCKS[b]}; {subj}"
        cfg_r = f"{BLOCKS[b]}; subjects 0-{len(rr) - 1} of the same"
        tag = "AS A USER" if b == "user" else "ORACLE"
        row(f"[{tag}] wall time, default job (no --refine)", cfg + ", no turntable, in-process", stat([r["wall"] for r in rs], "{:.1f}") + " s")
        for k in ("detect", "fit", "labels", "partial maps", "completion", "re-render"):
            row(f"[{tag}] stage time: {k}", cfg, f"{np.mean([r['timings'].get(k, 0.0) for r in rs]):.2f} s")
        for dy in CHECK_YAWS:
            k = f"{dy:g}"
            view = "the photo's own view" if dy == 0 else f"unseen view, photo + {dy:g}°"
            row(f"[{tag}] vs truth, {view}: silhouette IoU / masked PSNR / SSIM", cfg + ", each camera turned about its own body's hips",
                f"{stat([r['checks']['views'][k]['silhouette_iou'] for r in rs])} / {stat([r['checks']['views'][k]['psnr'] for r in rs], '{:.2f}')} dB / "
                f"{np.mean([r['checks']['views'][k]['ssim'] for r in rs]):.3f}")
        row(f"[{tag}] fitted / true hip depth", cfg, stat([r["checks"]["depth_ratio"] for r in rs]))
        row(f"[{tag}] focal length used / true", cfg, stat([r["focal_px_used"] / r["focal_px_true"] for r in rs]))
        row(f"[{tag}] fit silhouette IoU against the job's own mask", cfg, stat([r["fit_iou_job_mask"] for r in rs]))
        row(f"[{tag}] keypoint reprojection error of the fit", cfg, stat([r["keypoint_error_px"] for r in rs], "{:.2f}") + " px")
        for key, label, unit in (("orientation_deg", "body orientation error", "deg"), ("mpjpe_cm", "joint error after hip alignment", "cm")):
            row(f"[{tag}] {label}", cfg, stat([r["truth"][key] for r in rs], "{:.2f}") + f" {unit}")
        row(f"[{tag}] in-view re-render PSNR / SSIM, default job (photo's own view, job's mask: what --refine optimises)", cfg,
            f"{stat([r['psnr'] for r in rs], '{:.2f}')} dB / {np.mean([r['ssim'] for r in rs]):.3f}")
        gc = [r["consistency"] for r in rs if r.get("consistency") and r["consistency"].get("worst_delta_e")]
        if gc:
            row(f"[{tag}] garment consistency, worst label: ΔE of unseen vs seen median / chroma-spread ratio", cfg + " (no ground truth)",
                f"{stat([g['worst_delta_e']['value'] for g in gc], '{:.1f}')} / {stat([g['worst_spread']['value'] for g in gc], '{:.2f}')}")
        row(f"[{tag}] partial UV coverage", cfg, f"{np.mean([r['coverage'] for r in rs]):.1%}")
        row(f"[{tag}] label and input sources", cfg, f"{rs[0]['labels']}; " + ", ".join(f"{k}: {v}" for k, v in rs[0]["sources"].items()))
        if rr:
            row(f"[{tag}] wall time with --refine; of which refine", cfg_r,
                f"{stat([r['wall'] for r in rr], '{:.1f}')} s; {np.mean([r['timings'].get('refine', 0.0) for r in rr]):.1f} s")
            row(f"[{tag}] in-view re-render PSNR before -> after --refine (what --refine optimises)", cfg_r,
                f"{np.mean([r['psnr'] for r in rr]):.2f} -> {np.mean([r['psnr_refined'] for r in rr]):.2f} dB "
                f"(min after {min(r['psnr_refined'] for r in rr):.2f})")
            for dy in CHECK_YAWS[1:]:
                k = f"{dy:g}"
                row(f"[{tag}] vs truth after --refine, unseen view photo + {dy:g}°: silhouette IoU / masked PSNR", cfg_r,
                    f"{np.mean([r['checks']['views'][k]['silhouette_iou'] for r in rr]):.3f} / "
                    f"{np.mean([r['checks']['views'][k]['psnr'] for r in rr]):.2f} dB")
    if shipped_parser_path().is_file():
        meta = GarmentParser.load(shipped_parser_path()).meta
        ho = meta.get("held_out", {})
        row("garment parser mIoU (held-out synthetic renders, its model card)", f"{ho.get('views', '?')} views", f"{ho.get('miou', float('nan')):.3f}")

    photos = ROOT / "tests" / "data"  # the shared real photo, as the repository ships it
    if (photos / "ryota.png").is_file() and not args.quick:
        from diffav.photo.pipeline import PhotoAvatarConfig, run_photo_avatar

        cfg = PhotoAvatarConfig(photo=str(photos / "ryota.png"), out=str(work / "ryota"), refine=True, views=0, progress=False)
        rep = run_photo_avatar(cfg)
        t, m = rep["timings_s"], rep["metrics"]
        src = ", ".join(f"{k}: {v}" for k, v in rep["input"]["sources"].items())
        row("[AS A USER] real photo ryota.png 512² RGBA", f"{src}; labels {rep['input']['labels']}; default focal",
            f"{t['total'] - t.get('refine', 0):.1f} s + refine {t.get('refine', 0):.1f} s")
        row("[AS A USER] real photo: stage times (s)", "in-process, --refine, no turntable",
            ", ".join(f"{k} {t[k]:.1f}" for k in SPEED_STAGES if k in t))
        row("[AS A USER] real photo: fit silhouette IoU, keypoint error", "against MediaPipe's mask",
            f"{m['fit']['silhouette_iou']:.3f}, {m['fit']['keypoint_error_px']:.1f} px")
        row("[AS A USER] real photo: in-view re-render PSNR before -> after --refine", "what --refine optimises, in the mask",
            f"{m['rerender']['psnr']:.2f} -> {m['refined']['psnr']:.2f} dB")

    models_note = "shipped completion models" if (shipped_models_dir() / "texture.safetensors").is_file() else "NO shipped models"
    note = f" {args.note}" if args.note else ""
    import os

    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    # A run of some blocks only is its own benchmark in BENCHMARKS.md's summary: an oracle-only run
    # must not stand in for the latest as-a-user run.
    title = "bench_photo.py" if args.blocks == "user,oracle" else f"bench_photo.py --blocks {args.blocks}"
    append_section(args.out, section_text(title, [
        f"Machine: {machine()}; torch threads {torch.get_num_threads()}; {models_note}; load average at the end {load}.{note}",
        ("Two blocks: **as a user** (the photo alone) and **oracle** (exact mask, true keypoints and focal). "
         "The in-view PSNR is what --refine optimises; the unseen-view IoUs are the check that it did not only fit the photo.")], rows))


if __name__ == "__main__":
    sys.exit(main())
