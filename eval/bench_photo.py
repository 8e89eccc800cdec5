"""Photo -> avatar benchmark: wall time by stage, fit quality against the known body and camera
of synthetic photos, and the re-render error before and after ``--refine``. Appends a dated
section to BENCHMARKS.md.

    .venv/bin/python eval/bench_photo.py [--quick] [--photos 3] [--res 384]

Each synthetic photo (seed 1: subjects the completion models never saw) runs the whole job twice,
as it runs by default and with ``--refine``, with its exact mask and keypoints given (as a user
would with their own annotations); labels come from the shipped garment parser when there is one.
Both avatars are also compared with the true subject from three cameras the photo never saw
(silhouette IoU), so that a refinement that only fits the photo's view would show. The real
photo (ryota.png, when ../shared/data/photos is there) runs with its mask and MediaPipe keypoints if mediapipe is
installed, else with the keypoints kept in tests/test_photo.py.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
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


NOVEL_YAWS = (90.0, 180.0, 270.0)
CHECK_YAWS = (0.0,) + NOVEL_YAWS


def novel_view_ious(sp, out_dir: Path, res: int = 256) -> dict[float, float]:
    """Silhouette IoU of the avatar in ``out_dir`` against the true subject, from the photo's
    direction and from cameras turned about the subject away from it (views the photo never saw). The avatar is taken
    into the truth's frame through the two cameras (fitted and true) and scaled about the photo's
    camera centre to the truth's median depth: that leaves the photo's view as it was, and the
    depth (with the size) that a single photo leaves uncertain would otherwise dominate a side
    view."""
    import trimesh

    from diffav.data.dataset.views import camera_angles, framing
    from diffav.io.mesh import bounds
    from diffav.render.camera import Camera, orbit_camera
    from diffav.render.mesh import RenderMesh
    from diffav.render.passes import render_surface
    from diffav.render.scene import RenderScene, ScenePreset

    fit_cam = Camera.from_dict(json.loads((out_dir / "fit.json").read_text())["camera"])
    av = trimesh.load(out_dir / "avatar.obj", force="mesh", process=False)
    cam_pts = np.asarray(av.vertices, np.float64) @ fit_cam.R.T + fit_cam.t
    truth_cam = sp.camera
    scan = sp.subject.scan
    sv = np.asarray(scan.vertices, np.float64)
    truth_depth = np.median(sv @ truth_cam.R.T[:, 2] + truth_cam.t[2])
    cam_pts *= truth_depth / np.median(cam_pts[:, 2])  # along the photo's rays: its view is unchanged
    pts = (cam_pts - truth_cam.t) @ truth_cam.R
    truth = RenderMesh(np.asarray(scan.vertices, np.float32), np.asarray(scan.faces), name="truth")
    avatar = RenderMesh(pts.astype(np.float32), np.asarray(av.faces), name="avatar")
    rig = framing(*bounds([truth]), fov=40.0)
    yaw0, _ = camera_angles(truth_cam, rig.target)
    out = {}
    for dy in CHECK_YAWS:
        cam = orbit_camera(yaw0 + math.radians(dy), res, res, rig, f"novel_{dy:g}")
        a = render_surface(RenderScene([truth], cam, ScenePreset(lights=[], ambient=1.0))).mask
        b = render_surface(RenderScene([avatar], cam, ScenePreset(lights=[], ambient=1.0))).mask
        out[dy] = float((a & b).sum() / max(1, (a | b).sum()))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="one synthetic photo, fewer frames (smoke run)")
    ap.add_argument("--photos", type=int, default=3)
    ap.add_argument("--res", type=int, default=384)
    ap.add_argument("--out", default=str(ROOT / "BENCHMARKS.md"))
    ap.add_argument("--note", default="", help="added to the machine line (e.g. what else was running)")
    args = ap.parse_args()

    import torch

    import diffav
    from diffav.body import default_body
    from diffav.completion.model import shipped_models_dir
    from diffav.photo.parser import GarmentParser, shipped_parser_path
    from diffav.photo.pipeline import PhotoAvatarConfig, run_photo_avatar
    from diffav.photo.synthetic import synthetic_photo

    torch.set_num_threads(max(1, torch.get_num_threads()))
    diffav.set_backend()
    body = default_body()
    models = shipped_models_dir()
    rows = []

    def row(bench, config, value, target="", ok=""):
        rows.append((bench, config, value, target, ok))
        print(f"{bench:44s} {config:56s} {value:>22s} {target} {ok}", flush=True)

    tmp = Path(tempfile.mkdtemp(prefix="bench_photo_"))
    n = 1 if args.quick else args.photos
    views = 6 if args.quick else 24
    results = []
    for i in range(n):
        sp = synthetic_photo(body, seed=1, index=10 + i, res=args.res, spp=32)
        files = sp.write(tmp / f"in_{i}")
        common = {"photo": str(files["photo"]), "mask": str(files["mask"]), "keypoints": str(files["keypoints"]),
                  "focal_px": float(sp.camera.K[0, 0]), "views": views, "progress": False}
        # The same photo twice: as the job runs by default, and with --refine.
        t0 = time.perf_counter()
        plain = run_photo_avatar(PhotoAvatarConfig(out=str(tmp / f"plain_{i}"), **common))
        wall_plain = time.perf_counter() - t0
        cfg = PhotoAvatarConfig(out=str(tmp / f"out_{i}"), refine=True, **common)
        t0 = time.perf_counter()
        rep = run_photo_avatar(cfg)
        wall = time.perf_counter() - t0
        fit_json = json.loads((Path(cfg.out) / "fit.json").read_text())
        err = truth_errors(body, sp, fit_json)
        novel = {"before": novel_view_ious(sp, tmp / f"plain_{i}"), "after": novel_view_ious(sp, Path(cfg.out))}
        results.append((rep, wall, err, sp, plain, wall_plain, novel))
        print(f"photo {i}: {wall_plain:.1f} s plain, {wall:.1f} s refined, IoU {rep['metrics']['fit']['silhouette_iou']:.3f}, psnr "
              f"{rep['metrics']['rerender']['psnr']:.2f} -> {rep['metrics']['refined']['psnr']:.2f}, {err}, novel IoU {novel}", flush=True)

    cfgtxt = f"{n} synthetic photos {args.res}², seed 1 subjects 10-{9 + n}, user mask + keypoints"
    stages = [k for k in results[0][0]["timings_s"] if k not in ("total",)]
    for k in stages:
        row("stage time", f"{k} ({cfgtxt.split(',')[0]})", f"{np.mean([r[0]['timings_s'].get(k, 0.0) for r in results]):.2f} s")
    no_refine = [r[5] for r in results]
    row("photo -> avatar wall time, without refinement", cfgtxt + f", {views}-frame turntable, 512² texture, whole job in-process",
        f"{np.mean(no_refine):.1f} s (max {max(no_refine):.1f})", "< 60 s", "yes" if max(no_refine) < 60 else "no")
    row("photo -> avatar wall time, with --refine", cfgtxt, f"{np.mean([r[1] for r in results]):.1f} s (max {max(r[1] for r in results):.1f})")
    for k, label in (("geometry_seconds", "pose + surface phases"), ("surface_seconds", "of which the surface phase"),
                     ("texture_seconds", "texture solve")):
        row("refinement time", label, f"{np.mean([r[0]['metrics']['refine'].get(k, 0.0) for r in results]):.1f} s")
    ious = [r[0]["metrics"]["fit"]["silhouette_iou"] for r in results]
    row("silhouette IoU, fitted body (with clothing thickness)", cfgtxt, f"{np.mean(ious):.3f} (min {min(ious):.3f})", ">= 0.95",
        "yes" if min(ious) >= 0.95 else "no")
    before = [r[0]["metrics"]["fit"]["stages"]["silhouette_iou"]["keypoints"] for r in results]
    row("silhouette IoU after keypoints only", cfgtxt, f"{np.mean(before):.3f}")
    bare = [r[0]["metrics"]["fit"]["stages"].get("silhouette_iou_bare_body", float("nan")) for r in results]
    row("silhouette IoU, bare fitted body", cfgtxt, f"{np.mean(bare):.3f}")
    row("silhouette IoU, avatar (completion's displacement)", cfgtxt, f"{np.mean([r[0]['metrics']['avatar_iou'] for r in results]):.3f}")
    row("silhouette IoU, avatar after refinement", cfgtxt, f"{np.mean([r[0]['metrics']['refined_avatar_iou'] for r in results]):.3f}")
    kp0 = [r[0]["metrics"]["fit"]["stages"]["keypoint_error_px"]["keypoints"] for r in results]
    kp1 = [r[0]["metrics"]["fit"]["keypoint_error_px"] for r in results]
    row("keypoint error, keypoint stage -> after silhouette", cfgtxt, f"{np.mean(kp0):.2f} -> {np.mean(kp1):.2f} px")
    for key, label, unit in (("orientation_deg", "body orientation vs camera error", "deg"), ("depth_pct", "body depth error", "%"),
                             ("mpjpe_cm", "joint error after hip alignment", "cm")):
        row(label, cfgtxt + ", focal known", f"{np.mean([r[2][key] for r in results]):.2f} {unit}")
    p0 = [r[0]["metrics"]["rerender"]["psnr"] for r in results]
    p1 = [r[0]["metrics"]["refined"]["psnr"] for r in results]
    s0 = [r[0]["metrics"]["rerender"]["ssim"] for r in results]
    s1 = [r[0]["metrics"]["refined"]["ssim"] for r in results]
    row("masked re-render PSNR before -> after refinement", cfgtxt, f"{np.mean(p0):.2f} -> {np.mean(p1):.2f} dB", ">= 28 dB after",
        "yes" if min(p1) >= 28 else "no")
    row("masked re-render PSNR after refinement, per photo", cfgtxt, ", ".join(f"{p:.2f}" for p in p1) + " dB")
    row("masked re-render SSIM before -> after refinement", cfgtxt, f"{np.mean(s0):.3f} -> {np.mean(s1):.3f}")
    for dy in CHECK_YAWS:
        b = np.mean([r[6]["before"][dy] for r in results])
        a = np.mean([r[6]["after"][dy] for r in results])
        row("silhouette IoU vs truth, " + (f"novel view: photo camera + {dy:g}°" if dy else "the photo's own view (orbit camera)"), cfgtxt + ", scaled to the true depth along the photo rays", f"{b:.3f} -> {a:.3f} (before -> after refinement)")
    row("partial UV coverage", cfgtxt, f"{np.mean([r[0]['metrics']['partial']['coverage'] for r in results]):.1%}")
    labels = results[0][0]["input"]["labels"]
    row("garment labels used", cfgtxt, labels)
    if shipped_parser_path().is_file():
        meta = GarmentParser.load(shipped_parser_path()).meta
        ho = meta.get("held_out", {})
        row("garment parser mIoU (held-out synthetic renders)", f"{ho.get('views', '?')} views, {meta.get('steps', '?')} steps, "
            f"{meta.get('train_minutes', '?')} min training", f"{ho.get('miou', float('nan')):.3f}")

    photos = ROOT.parent / "shared" / "data" / "photos"
    if (photos / "ryota.png").is_file():
        from diffav.photo.detect import mediapipe_available

        kp_file = None
        if not mediapipe_available():
            sys.path.insert(0, str(ROOT / "tests"))
            from test_photo import RYOTA_KEYPOINTS

            kp_file = tmp / "ryota_keypoints.json"
            kp_file.write_text(json.dumps({"keypoints": RYOTA_KEYPOINTS}))
        cfg = PhotoAvatarConfig(photo=str(photos / "ryota.png"), out=str(tmp / "ryota"), mask=str(photos / "ryota_mask.png"),
                                keypoints=str(kp_file) if kp_file else None, refine=True, views=views, progress=False)
        rep = run_photo_avatar(cfg)
        t = rep["timings_s"]
        row("real photo ryota.png 512², user mask", f"keypoints {rep['input']['sources'].get('keypoints')}, labels {rep['input']['labels']}",
            f"{t['total'] - t.get('refine', 0):.1f} s + refine {t.get('refine', 0):.1f} s", "< 60 s", "yes" if t["total"] - t.get("refine", 0) < 60 else "no")
        m = rep["metrics"]
        row("real photo: silhouette IoU, keypoint error", "fitted body with clothing thickness",
            f"{m['fit']['silhouette_iou']:.3f}, {m['fit']['keypoint_error_px']:.1f} px")
        row("real photo: re-render PSNR before -> after refinement", "in the mask", f"{m['rerender']['psnr']:.2f} -> {m['refined']['psnr']:.2f} dB")
        print(f"ryota report: {tmp / 'ryota' / 'report.png'}")

    models_note = "shipped completion models" if (models / "texture.safetensors").is_file() else "NO shipped models"
    note = f" {args.note}" if args.note else ""
    append_section(args.out, section_text("bench_photo.py", [f"Machine: {machine()}; torch threads {torch.get_num_threads()}; {models_note}.{note}"], rows))
    print(f"outputs in {tmp}")


if __name__ == "__main__":
    sys.exit(main())
