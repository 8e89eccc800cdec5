"""The demo job behind ``diffav demo`` / ``make demo``: photo -> avatar on a synthetic person,
then the avatar against the person's ground truth.

A synthetic subject is drawn from its seed and its photo path traced under random studio light
(as the dataset's frontal views); the photo is written to ``photo.png``, and that file goes
through :func:`diffav.photo.pipeline.photo_avatar`, the one photo -> avatar code path, exactly as
a user's photo would: MediaPipe's person mask and keypoints, the shipped garment parser, the
default focal length. Nothing the job sees comes from the ground truth.

Only then is the truth used, to grade the result:

- the photo's own view (fit IoU, keypoint error, re-render PSNR/SSIM) is what the fit and
  ``--refine`` optimise, so it says how well the avatar explains its photo, not how good it is
  where the photo never looked;
- novel views: the ground-truth scan and the avatar, both under the same even light (the
  avatar's texture carries the photo's shading, see :mod:`diffav.photo.flat`), from the photo
  camera turned by each of ``novel_yaws`` about the vertical. One photo cannot tell a person's
  size from their distance, and the fit's focal length is only a default, so the two are not
  put in one frame. Each camera turns about its own body instead: the true camera about the true
  body's hip centre, the fitted camera about the fitted body's, both about the true vertical as
  seen from the photo camera (the same rotation in camera coordinates). A body that is right up
  to the depth-size ambiguity (scaled about the camera centre) then gives the same image from
  every yaw, since the pivot scales with it. Compared inside the truth's mask (PSNR, SSIM; a
  pixel the avatar misses counts) and by silhouette IoU;
- UV space: the completed texture, segmentation and displacement against the subject's maps on
  the layout's texels (:func:`uv_metrics`), and the avatar's own texture (completion plus the
  photo's colours) on the same texels.

``--oracle`` (``DemoSettings.oracle``) instead gives the job the ground truth's person mask,
keypoints (the true body's joints projected through the true camera), per-pixel garment labels
and focal length, as a user with perfect annotations would give ``--mask``, ``--keypoints``,
``--labels`` and ``--focal-px``; pose, shape and camera are still fitted. Its report says
``"mode": "oracle"`` everywhere it is shown.

Output folder: the photo job's files (avatar.glb, avatar.obj/.mtl/.png, texture.png,
segmentation.png, displacement.exr, partial_texture.png, fit.json, turntable.gif), and::

    photo.png                                          the input photo
    oracle_mask.png oracle_keypoints.json oracle_labels.png   the ground truth given (--oracle only)
    report.json report.png                             the photo job's report and the truth comparison
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from diffav.avatar.rerender import lit_scene, render_view
from diffav.core.mesh import body_render_mesh
from diffav.core.seeds import stable_seed
from diffav.data.synth.config import get_preset
from diffav.errors import InputError, MissingDependencyError
from diffav.io.atomic import (
    check_writable_dir,
    ensure_writable_dir,
    json_safe,
    write_json,
)
from diffav.io.images import linear_to_srgb8, srgb_to_linear, to_uint8, write_png
from diffav.io.mesh import bounds
from diffav.photo.inputs import BODY25_TO_KEYPOINTS
from diffav.photo.pipeline import PhotoAvatarConfig, Stages, photo_avatar
from diffav.photo.report import grid, sheet_rows

# The novel-view protocol lives in the library (diffav.photo.views), where the benchmarks share it.
from diffav.photo.views import (  # noqa: F401
    HIPS,
    NOVEL_BACKGROUND,
    axis_rotation,
    turned_camera,
    turned_views,
    uv_metrics,
)
from diffav.render.backend import set_backend
from diffav.render.camera import orbit_camera
from diffav.render.framing import FRONTAL_MARGIN, ORBIT_ELEVATION, framing
from diffav.render.lighting import random_appearance
from diffav.render.scene import load_preset

STAGES = ("subject", "photo", "inputs", "avatar", "truth views", "report")
MODES = {False: "as a user", True: "oracle"}
# What each metric group measures, written into report.json next to the numbers.
PHOTO_VIEW_NOTE = ("the avatar against its own photo, from its fitted camera: the quantity the fit and --refine optimise; "
                   "it says how well the avatar explains the photo, not how right it is where the photo never looked")
TRUTH_NOTE = ("the avatar against the ground-truth subject from the photo camera turned by each yaw about the true vertical: "
              "the true camera about the true body's hip centre, the fitted camera about the fitted body's (so the size-depth "
              "ambiguity of one photo does not count); both under the same even light, compared inside the truth's mask")


@dataclass
class DemoSettings:
    """Photo -> avatar on a synthetic person: render its photo, run it through the photo job as a user's photo (MediaPipe, garment parser, default focal length), and check the avatar against the photo and the ground truth.

    Attributes:
        out: output folder.
        seed: seed of the synthetic subject (and of its photo's lighting). The default, 29, is
            held out: no model was trained on it and nothing was tuned on it (the shipped
            networks saw seed 0; see eval/bench_novel_views.py for every seed's one use).
        index: subject number within the seed ('diffav synth scans' draws subject INDEX of SEED
            the same way). The default, 2, wears a front-only chest print: what a completion
            must not copy onto the back.
        models: folder holding texture/segmentation/displacement.safetensors; omit for the shipped models.
        oracle: give the photo job the ground truth's mask, keypoints, garment labels and focal length instead of MediaPipe, the garment parser and the default focal length (an upper bound; the report says "oracle").
        refine: refine the avatar against its photo (the photo job's --refine; about 30 s more).
        res: photo size, pixels.
        views: turntable frames.
        spp: path-tracing samples per pixel of the photo and of the novel views (truth and avatar alike); the photo job renders its re-render and turntable at its own default, as it would for a user.
        turntable_res: size of the turntable frames and novel views, pixels.
        texture_size: side of the exported texture, texels.
        yaw: photo camera azimuth, degrees; 0 faces the subject.
        novel_yaws: novel-view cameras, degrees, relative to the photo's.
        keypoint_iters: the photo job's keypoint-fit iterations (its default).
        silhouette_iters: the photo job's silhouette-fit iterations (its default).
        silhouette_res: the photo job's silhouette-fit resolution, pixels (its default).
        gt_uv_res: size of the synthetic subject's ground-truth UV maps.
        scan_texture_res: size of the synthetic subject's scan texture.
        progress: show a progress bar over the stages.
    """

    out: str = "demo_out"
    seed: int = 29
    index: int = 2
    models: str | None = None
    oracle: bool = False
    refine: bool = False
    res: int = 384
    views: int = 24
    spp: int = 32
    turntable_res: int = 256
    texture_size: int = 512
    yaw: float = 0.0
    novel_yaws: tuple[float, ...] = field(default=(90.0, 180.0, 270.0))
    keypoint_iters: int = 200
    silhouette_iters: int = 40
    silhouette_res: int = 160
    gt_uv_res: int = 256
    scan_texture_res: int = 512
    progress: bool = True

    def validate(self) -> DemoSettings:
        """Raise InputError (one line, naming the option) for a bad value; return self."""
        for name in ("res", "views", "spp", "turntable_res", "texture_size", "gt_uv_res", "scan_texture_res", "silhouette_res"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
                raise InputError(f"--{name.replace('_', '-')} must be a positive integer, got {v!r}")
        for name in ("seed", "index", "keypoint_iters", "silhouette_iters"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise InputError(f"--{name.replace('_', '-')} must be a non-negative integer, got {v!r}")
        # The photo job wants a person at least 96 pixels tall (diffav.photo.inputs), and the
        # demo's framing leaves about 70 % of the height to the person.
        if self.res < 160:
            raise InputError(f"--res must be at least 160 pixels (the photo job needs a person 96 pixels tall), got {self.res}")
        if not all(math.isfinite(float(a)) for a in (self.yaw, *self.novel_yaws)):
            raise InputError(f"camera angles must be finite, got yaw {self.yaw}, novel yaws {self.novel_yaws}")
        return self


def run_demo(cfg: DemoSettings) -> dict:
    """Run the demo (see the module docstring); returns the report (also ``report.json``).

    Raises:
        InputError: a bad setting, an unwritable output folder, a missing or unreadable model
            folder. All are checked before anything is written.
        MissingDependencyError: MediaPipe is not installed (needed unless ``cfg.oracle``).
    """
    from diffav.body import default_body
    from diffav.completion.model import Completer, shipped_models_dir

    t_start = time.perf_counter()
    cfg.validate()
    check_writable_dir(cfg.out)
    if not cfg.oracle:
        from diffav.photo.detect import mediapipe_available

        if not mediapipe_available():
            raise MissingDependencyError("the demo finds the person in its photo with MediaPipe: pip install 'diffav[photo]' "
                                         "(mediapipe==0.10.14), or run 'diffav demo --oracle' to give it the ground truth")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    set_backend()
    folder = Path(cfg.models) if cfg.models is not None else shipped_models_dir()
    if cfg.models is None and not folder.is_dir():
        raise InputError(f"{folder}: the shipped models are not installed; train them (train/README.md) or pass --models FOLDER")
    completer = Completer.load(folder)
    body = default_body()
    timings["load"] = round(time.perf_counter() - t0, 3)
    # The photo job's options, checked before the demo writes anything; the oracle's annotation
    # files are added once written.
    job = PhotoAvatarConfig(photo=str(Path(cfg.out) / "photo.png"), out=cfg.out, models=str(folder), refine=cfg.refine,
                            keypoint_iters=cfg.keypoint_iters, silhouette_iters=cfg.silhouette_iters,
                            silhouette_res=cfg.silhouette_res, texture_size=cfg.texture_size, views=cfg.views,
                            turntable_res=cfg.turntable_res, progress=cfg.progress).validate()
    out = ensure_writable_dir(cfg.out)

    st = Stages(cfg.progress, len(STAGES), desc="demo")
    try:
        subj, scan_mesh = st.run("subject", synthetic_subject, body, cfg)
        photo = st.run("photo", render_photo, scan_mesh, cfg)
        given, files = st.run("inputs", write_inputs, out, body, subj, photo, cfg)
        result = st.run("avatar", photo_avatar, replace(job, **given), completer=completer, report=False)
        novel, alignment = st.run("truth views", truth_views, body, subj, scan_mesh, photo, result, cfg)
        uv = uv_metrics(result.completion, subj, completer.ctx.layout, result.avatar.texture)
        timings.update(st.seconds)

        def report():
            return _report(out, cfg, subj, photo, result, novel, alignment, uv, files, timings, t_start)

        summary = st.run("report", report)
    finally:
        st.close()
    return summary


# ------------------------------------------------------------------------------ stages


def synthetic_subject(body, cfg: DemoSettings):
    """The synthetic subject and its scan as a render mesh (textured, labelled in body UV)."""
    from diffav.data.synth.generate import generate_subject

    subj = generate_subject(body, cfg.seed, cfg.index, get_preset("default"), uv_res=cfg.gt_uv_res, texture_res=cfg.scan_texture_res)
    s = subj.scan
    mesh, _ = body_render_mesh(s.vertices, s.faces, s.uv, s.uv_faces, texture=srgb_to_linear(subj.texture / 255.0).astype(np.float32),
                               label_map=subj.segmentation, name="subject")
    return subj, mesh


@dataclass
class DemoPhoto:
    """The input photo. rgb (H, W, 3) linear; srgb8 (H, W, 3) uint8 as a camera would store it;
    surface: the exact surface passes; camera, rig (framing of the subject) and appearance."""

    rgb: np.ndarray
    srgb8: np.ndarray
    surface: object
    camera: object
    rig: object
    appearance: object


def render_photo(scan_mesh, cfg: DemoSettings) -> DemoPhoto:
    """The subject's photo: path traced at ``cfg.res`` under random studio light (as the
    dataset's frontal views), from ``cfg.yaw``, framed like the dataset's frontal views."""
    rig = replace(framing(*bounds([scan_mesh]), fov=40.0), margin=FRONTAL_MARGIN, elevation=ORBIT_ELEVATION)
    cam = orbit_camera(math.radians(cfg.yaw), cfg.res, cfg.res, rig, "photo")
    app = random_appearance(load_preset("studio"), stable_seed(cfg.seed, cfg.index, "demo-photo"))
    view = render_view(lit_scene([scan_mesh], cam, app, cfg.spp), cam, cfg.spp, seed=stable_seed(cfg.seed, cfg.index, "demo-sampler"))
    return DemoPhoto(view.rgb, linear_to_srgb8(view.rgb), view.surface, cam, rig, app)


def true_joints(body, subj) -> np.ndarray:
    """(K, 3) the subject's keypoints (:data:`diffav.photo.inputs.KEYPOINT_NAMES`), world frame."""
    import torch

    with torch.no_grad():
        out = body(pose=torch.from_numpy(subj.pose)[None].to(body.dtype), shape=torch.from_numpy(subj.shape)[None].to(body.dtype))
    return out.joints[0].cpu().numpy().astype(np.float64)


def body25_json(keypoints: np.ndarray) -> dict:
    """(23, 3) keypoints as an OpenPose BODY_25 person (the one layout ``--keypoints`` reads that
    holds the feet too); BODY_25's neck and mid-hip, which the body has not, stay 0."""
    rows = np.zeros((25, 3))
    rows[list(BODY25_TO_KEYPOINTS)] = keypoints
    return {"people": [{"pose_keypoints_2d": np.round(rows, 3).ravel().tolist()}]}


def write_inputs(out: Path, body, subj, photo: DemoPhoto, cfg: DemoSettings) -> tuple[dict, dict]:
    """Write ``photo.png`` and, with ``cfg.oracle``, the ground truth as a user's annotation
    files. Returns the photo job's options for them (none as a user) and the files by kind."""
    files = {"photo": write_png(out / "photo.png", photo.srgb8)}
    if not cfg.oracle:
        return {}, files
    px, _ = photo.camera.project(true_joints(body, subj))
    kp = np.concatenate([px, np.ones((len(px), 1))], 1)
    files["oracle_mask"] = write_png(out / "oracle_mask.png", (photo.surface.mask * 255).astype(np.uint8))
    files["oracle_keypoints"] = write_json(out / "oracle_keypoints.json", body25_json(kp))
    files["oracle_labels"] = write_png(out / "oracle_labels.png", np.where(photo.surface.mask, photo.surface.segmentation, 0).astype(np.uint8))
    given = {"mask": str(files["oracle_mask"]), "keypoints": str(files["oracle_keypoints"]), "labels": str(files["oracle_labels"]),
             "focal_px": float(photo.camera.K[0, 0])}
    return given, files


def truth_views(body, subj, scan_mesh, photo: DemoPhoto, result, cfg: DemoSettings) -> tuple[list[dict], dict]:
    """The demo's :func:`turned_views`: the subject's scan from its photo camera, the avatar from
    its fitted camera, turned by each of ``cfg.novel_yaws``."""
    return turned_views(scan_mesh, photo.camera, true_joints(body, subj), result.fit, result.avatar, cfg.novel_yaws,
                        cfg.turntable_res, cfg.spp)


# ------------------------------------------------------------------------------ report


def _mean(rows: list[dict], key: str) -> float:
    vals = [r[key] for r in rows if math.isfinite(r[key])]
    return float(np.mean(vals)) if vals else float("nan")


def _inputs(job: dict) -> dict:
    """Where the job's mask, keypoints, labels and focal length came from, one line each."""
    src = job["input"]["sources"]
    return {"mask": src.get("mask"), "keypoints": src.get("keypoints"), "labels": job["input"]["labels"],
            "focal": job["input"]["focal"]["source"]}


def _report(out: Path, cfg: DemoSettings, subj, photo: DemoPhoto, result, novel, alignment, uv, files, timings, t_start) -> dict:
    job = result.report
    jm = job["metrics"]
    mode = MODES[cfg.oracle]
    novel_rows = [{"camera": v["camera"], **v["metrics"]} for v in novel]
    report = {
        "mode": mode,
        "ground_truth_inputs": ["mask", "keypoints", "labels", "focal"] if cfg.oracle else [],
        "inputs": _inputs(job),
        "subject": {"name": subj.name, "seed": subj.seed, "index": subj.index, "pose_kind": subj.pose_kind,
                    "phenotype": subj.phenotype, "outfit": subj.outfit},
        "settings": asdict(cfg),
        "photo": {"file": Path(files["photo"]).name, "res": cfg.res, "camera": photo.camera.to_dict(), "appearance": photo.appearance.info},
        "metrics": {
            "photo_view": {
                "what": PHOTO_VIEW_NOTE,
                "fit_silhouette_iou": jm["fit"]["silhouette_iou"], "fit_keypoint_error_px": jm["fit"]["keypoint_error_px"],
                "rerender": jm["rerender"], "avatar_iou": jm["avatar_iou"],
                "refined": jm["refined"], "refined_avatar_iou": jm["refined_avatar_iou"],
                "uv_coverage": jm["partial"]["coverage"],
            },
            "truth": {
                "what": TRUTH_NOTE,
                "novel_views": novel_rows,
                "novel_views_mean": {k: _mean(novel_rows, k) for k in ("psnr", "ssim", "silhouette_iou")} if novel_rows else None,
                "uv": uv,
                # The depth the fit chose against the truth's and the focal length it assumed:
                # one photo cannot tell them apart, and the novel views do not count them.
                "alignment": {**alignment, "focal_px": {"used": result.focal["focal_px"], "true": float(photo.camera.K[0, 0])}},
            },
            "heatmap_max_error": 0.25,
        },
        "avatar_job": job,
        "warnings": job["warnings"],
        "timings_s": timings,
        "outputs": {**job["outputs"], **{k: Path(v).name for k, v in files.items()}},
    }
    write_png(out / "report.png", report_sheet(report, result, novel))
    report["outputs"]["report_png"] = "report.png"
    report["outputs"]["report_json"] = "report.json"
    report["timings_s"]["total"] = round(time.perf_counter() - t_start, 3)
    report = json_safe(report)
    write_json(out / "report.json", report)
    return report


def _title(sheet: np.ndarray, lines: list[str]) -> np.ndarray:
    """The sheet under a white band with ``lines`` of text."""
    import cv2

    band = np.full((10 + 22 * len(lines), sheet.shape[1], 3), 255, np.uint8)
    for i, line in enumerate(lines):
        cv2.putText(band, line, (8, 24 + 22 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.55 if i == 0 else 0.45, (20, 20, 20),
                    2 if i == 0 else 1, cv2.LINE_AA)
    return np.concatenate([band, sheet], 0)


def report_sheet(report: dict, result, novel: list[dict]) -> np.ndarray:
    """(H, W, 3) uint8: a title naming the mode and where the inputs came from; the photo job's
    rows (photo with keypoints and mask, re-render, error; partial texture, avatar texture,
    segmentation); then the ground truth and the avatar from each novel camera."""
    def db(x):
        return "inf" if not math.isfinite(x) else f"{x:.1f} dB"

    rows = sheet_rows(result.photo, result.evidence, result.fit, result.partial, result.completion, result.rerender,
                      result.refined, result.avatar, result.completer.ctx.palette)
    truth = []
    for v in novel:
        m = v["metrics"]
        truth += [(to_uint8(v["truth"]), f"truth {v['camera']}"), (to_uint8(v["avatar"]), f"avatar {db(m['psnr'])} IoU {m['silhouette_iou']:.2f}")]
    sheet = grid(rows + ([truth] if truth else []))
    src = report["inputs"]
    head = (f"diffav demo, ORACLE: the job was given the ground truth's {', '.join(report['ground_truth_inputs'])}"
            if report["mode"] == "oracle" else "diffav demo, as a user: the job saw only photo.png")
    return _title(sheet, [
        f"{head} ({report['subject']['name']}, seed {report['subject']['seed']})",
        f"mask {src['mask']}, keypoints {src['keypoints']}, labels {src['labels']}, focal {src['focal']}",
        ("rows 1-2: the photo's own view (what the fit and --refine optimise); row 3: the ground truth and the avatar "
         "from cameras the photo never had"),
    ])


def format_summary(report: dict, out: str | Path) -> str:
    """A few lines for the terminal."""

    def db(x):
        return "inf dB" if x is None else f"{x:.2f} dB"

    m = report["metrics"]
    pv, tr = m["photo_view"], m["truth"]
    r, uv = pv["rerender"], tr["uv"]
    src = report["inputs"]
    files = ", ".join(report["outputs"][k] for k in ("glb", "obj", "turntable", "report_png") if k in report["outputs"])
    head = ("ORACLE (given the ground truth's " + ", ".join(report["ground_truth_inputs"]) + ")") if report["mode"] == "oracle" else "as a user"
    lines = [
        f"demo ({head}): avatar of {report['subject']['name']} (seed {report['subject']['seed']}) in {out}/: {files}",
        f"  inputs: mask {src['mask']}, keypoints {src['keypoints']}, labels {src['labels']}, focal {src['focal']}",
        (f"  photo's own view (what the fit and --refine optimise): silhouette IoU {pv['fit_silhouette_iou']:.3f}, "
         f"keypoint error {pv['fit_keypoint_error_px']:.1f} px, re-render PSNR {db(r['psnr'])}, SSIM {r['ssim']:.3f}"),
    ]
    if pv.get("refined"):
        lines.append(f"    refined: PSNR {db(pv['refined']['psnr'])}, SSIM {pv['refined']['ssim']:.3f}")
    for v in tr["novel_views"]:
        lines.append(f"  novel view {v['camera']} vs ground truth: PSNR {db(v['psnr'])}, SSIM {v['ssim']:.3f}, "
                     f"silhouette IoU {v['silhouette_iou']:.3f}")
    lines.append(f"  UV maps vs ground truth: texture PSNR {db(uv['texture_psnr'])}, segmentation accuracy "
                 f"{uv['segmentation_accuracy']:.1%}, displacement MAE {uv['displacement_mae_mm']:.1f} mm; "
                 f"the photo covered {pv['uv_coverage']:.1%} of the layout")
    t = report["timings_s"]
    lines.append(f"  {t['total']:.1f} s in all (loading {t['load']:.1f} s, photo -> avatar {t['avatar']:.1f} s)")
    for w in report.get("warnings", []):
        lines.append(f"warning: {w}")
    return "\n".join(lines)
