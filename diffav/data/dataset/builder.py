"""Build the completion dataset: per subject, render the frontal, orbit and segmentation views
of its scan, take the partial UV maps of every frontal view, and write one sample line per
frontal view. Output layout (all paths in sample lines are relative to OUT)::

    OUT/manifest.jsonl                 one line per frontal sample, sorted by subject, view
    OUT/build.json                     settings and the last run's summary (timings)
    OUT/samples/<subject>.jsonl        a subject's lines; written last, it marks the subject done
    OUT/contact/<subject>.png          contact sheet
    OUT/subjects/<subject>/views.json  every camera of the subject, by kind
    OUT/subjects/<subject>/gt/         texture.png, segmentation.png, displacement.exr, ...
    OUT/subjects/<subject>/frontal/NNN/ rgb.png mask.png iuv.exr segmentation.png camera.json
                                        partial_texture.png partial_segmentation.png visibility.png
                                        [iuv_corrupt.exr]
    OUT/subjects/<subject>/{orbit,seg}/NNN/ rgb.png mask.png iuv.exr segmentation.png camera.json

A subject is one task (:func:`build_subject`) that any executor runs; it returns a
:class:`SubjectResult` and never raises, so one bad scan doesn't stop a run. The run over all
subjects is :func:`diffav.data.dataset.run.build_dataset`.
"""

from __future__ import annotations

import copy
import logging
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from diffav.core.seeds import stable_seed
from diffav.data.dataset import inputs
from diffav.data.dataset.config import BuildConfig
from diffav.data.dataset.corrupt import IUV, corrupt_iuv
from diffav.data.dataset.files import (
    PARTIAL_FILES,
    VIEW_FILES,
    colorize,
    copy_gt,
    copy_metadata,
    write_partial,
    write_sheet,
    write_view,
)
from diffav.data.dataset.partial import coverage, partial_maps, splat_mask, texel_index
from diffav.data.dataset.views import ViewPlan, view_plans
from diffav.errors import DiffavError, MissingDependencyError
from diffav.io.atomic import remove_temporaries, write_json
from diffav.io.manifest import (
    samples_path,
    subject_done,
    write_subject_samples,
)
from diffav.io.mesh import bounds
from diffav.render.framing import framing
from diffav.render.lighting import (
    apply_appearance,
    background_image,
    neutral_appearance,
    random_appearance,
)
from diffav.render.passes import render_film, render_surface
from diffav.render.scene import RenderScene, RenderSettings, load_preset
from diffav.uv import dilate_map, part_map, rasterize_uv

log = logging.getLogger(__name__)

VIEW_EXR_PASSES = ("uv", "mask", "depth", "segmentation")
# The segmentation pass looks labels up at the pixel centre's uv; the body part map (the I of
# the IUV) is looked up the same way, at this resolution or uv_res when larger.
PART_MAP_RES = 512


@dataclass
class BodyUV:
    """The body's UV layout, shared by every subject (scans carry the body's texcoords).

    Attributes:
        parts: (P, P) int32 body part per texel (:data:`diffav.body.PART_NAMES`), gutters
            filled with the nearest part; None when no body model is available (I is then 1).
        layout: (R, R) bool texels of the layout at uv_res, or None (coverage counts all texels).
    """

    parts: np.ndarray | None
    layout: np.ndarray | None


def body_uv_info(uv_res: int) -> BodyUV:
    """The default body's part map and layout mask. Falls back to none when Anny is missing."""
    try:
        from diffav.body import default_body

        body = default_body()
    except (MissingDependencyError, ImportError) as exc:
        log.warning("no body model (%s): the IUV's part channel is 1 and coverage counts every texel", exc)
        return BodyUV(None, None)
    uv, uvf = body.uv.cpu().numpy(), body.uv_faces.cpu().numpy()
    raster = rasterize_uv(uv, uvf, max(PART_MAP_RES, uv_res))
    parts = dilate_map(part_map(raster, body.face_part_labels().cpu().numpy()), raster.mask, 8).astype(np.int32)
    return BodyUV(parts, np.array(rasterize_uv(uv, uvf, uv_res).mask))


@dataclass
class SubjectTask:
    """One subject to build. Paths are absolute (they never reach the manifest)."""

    subject: str
    scans: str
    out: str
    cfg: BuildConfig
    resume: bool = True


@dataclass
class SubjectResult:
    """What became of a subject: ``done``, ``skipped`` (already built) or ``failed``."""

    subject: str
    status: str
    samples: int = 0
    message: str = ""
    seconds: float = 0.0
    coverage: list[float] = field(default_factory=list)


def build_subject(task: SubjectTask, body_uv: BodyUV) -> SubjectResult:
    """Build one subject; errors become a ``failed`` result whose message names the subject."""
    t0 = time.perf_counter()
    try:
        return _build_subject(task, body_uv, t0)
    except Exception as exc:  # noqa: BLE001 - one subject's failure must not stop the run
        text = " ".join(str(exc).split()) or type(exc).__name__
        if not isinstance(exc, (DiffavError, OSError)):
            text = f"{type(exc).__name__}: {text}"
        log.warning("subject %s failed: %s", task.subject, text)
        return SubjectResult(task.subject, "failed", message=f"{task.subject}: {text}", seconds=time.perf_counter() - t0)


def _build_subject(task: SubjectTask, body_uv: BodyUV, t0: float) -> SubjectResult:
    cfg, subject = task.cfg, task.subject
    folder, out = Path(task.scans) / subject, Path(task.out)
    cfg_hash, in_hash = cfg.hash(), inputs.input_hash(folder)
    if task.resume:
        n = subject_done(out, subject, cfg_hash, in_hash)
        if n is not None:
            return SubjectResult(subject, "skipped", samples=n, seconds=time.perf_counter() - t0)
    subj_dir = out / "subjects" / subject
    # Whatever is there is from an unfinished or outdated build: start clean, so no stale file
    # (or temporary file of a killed run) survives into the new one.
    done_file = samples_path(out, subject)
    done_file.unlink(missing_ok=True)
    # A run killed while writing that file leaves its temporary twin (diffav.io.atomic names it
    # ".<subject>.<random>.tmp.jsonl"); only this subject's, since other shards may be writing.
    remove_temporaries(done_file.parent, f"{subject}.")
    if subj_dir.exists():
        shutil.rmtree(subj_dir)
    scan = inputs.load_scan(folder)
    inputs.check_gt(scan.gt)
    rig = framing(*bounds(scan.meshes), cfg.fov)
    plans = view_plans(cfg, subject, rig)
    base = load_preset("studio")
    integrator = None
    if cfg.shading == "albedo":
        # The aov integrator's own channels carry no alpha; the nested one adds RGBA.
        integrator = {"type": "aov", "aovs": "albedo:albedo", "integrator": {"type": "direct", "hide_emitters": True}}
    rs = RenderScene(scan.meshes, plans[0].camera, copy.deepcopy(base), RenderSettings(spp=cfg.spp), integrator)
    neutral = neutral_appearance(base)
    gt_rel = copy_gt(scan.gt, folder, subj_dir / "gt", cfg.uv_res, out)
    meta = copy_metadata(folder, subj_dir, out)
    common = {"subject": subject, "seed": cfg.seed, "res": cfg.res, "uv_res": cfg.uv_res, "corrupt": bool(cfg.corrupt),
              "config_hash": cfg_hash, "input_hash": in_hash, "gt": gt_rel or None,
              "params": meta.get("params"), "registration": meta.get("registration"),
              "label_source": "gt_segmentation" if scan.label_map is not None else "face_labels" if scan.face_labels else "none"}
    samples, views, sheet = [], [], {"frontal": [], "partial": [], "orbit": [], "seg": []}
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="diffav-dataset-writer") as writer:
        pending = []
        for plan in plans:
            lit = plan.kind == "frontal" and cfg.shading == "lit"
            app = random_appearance(base, plan.seed) if lit else neutral
            apply_appearance(rs, app, update=False)
            rs.set_camera(plan.camera)  # updates the scene parameters, lights included
            rgb, iuv = _render(rs, plan, cfg.shading, app, scan, body_uv)
            vdir = subj_dir / plan.folder
            rel = f"subjects/{subject}/{plan.folder}"
            pending.append(writer.submit(write_view, vdir, plan, rgb, iuv))
            files = {k: f"{rel}/{name}" for k, name in VIEW_FILES.items()}
            views.append({"kind": plan.kind, "index": plan.index, "folder": rel, "yaw": plan.yaw,
                          "elevation": plan.elevation, "spp": plan.spp, "files": files, "camera": plan.camera.to_dict()})
            if plan.kind != "frontal":
                sheet[plan.kind].append(rgb if plan.kind == "orbit" else colorize(iuv.labels))
                continue
            src, info = (corrupt_iuv(iuv, stable_seed(plan.seed, "corrupt")) if cfg.corrupt else (iuv, None))
            pm = partial_maps(rgb, src.uv, splat_mask(src.mask, src.depth, erode=1), src.labels, cfg.uv_res)
            pending.append(writer.submit(write_partial, vdir, pm, src if cfg.corrupt else None))
            files.update({k: f"{rel}/{name}" for k, name in PARTIAL_FILES.items()})
            if cfg.corrupt:
                files["iuv_corrupt"] = f"{rel}/iuv_corrupt.exr"
            files["views"] = f"subjects/{subject}/views.json"
            samples.append({**common, "view": plan.index, "view_seed": plan.seed, "yaw": plan.yaw,
                            "elevation": plan.elevation, "camera": plan.camera.to_dict(), "appearance": app.info,
                            "corruption": info, "files": files, "coverage": coverage(pm.visibility, body_uv.layout),
                            "texels": int(pm.visibility.sum()), "pixels": pm.pixels_used})
            sheet["frontal"].append(rgb)
            sheet["partial"].append(pm.texture)
        for f in pending:
            f.result()  # re-raises a write error (disk full, ...) here
    write_json(subj_dir / "views.json", views)
    if cfg.contact_sheets:
        write_sheet(out / "contact" / f"{subject}.png", sheet, scan, cfg.uv_res)
    write_subject_samples(out, subject, samples)
    return SubjectResult(subject, "done", samples=len(samples), seconds=time.perf_counter() - t0,
                         coverage=[s["coverage"] for s in samples])


def _render(rs, plan: ViewPlan, shading: str, app, scan, body_uv: BodyUV) -> tuple[np.ndarray, IUV]:
    """(rgb (H, W, 3) linear, composited over the view's background; the view's exact IUV)."""
    img = render_film(rs, plan.spp, plan.seed)
    alpha = np.clip(img[..., 3], 0.0, 1.0)
    # Emitters are hidden, so colour is premultiplied by coverage: composite with the alpha.
    colour = img[..., 4:7] if shading == "albedo" else img[..., :3]
    rgb = colour + (1.0 - alpha)[..., None] * background_image(app.background, rs.width, rs.height)
    surf = render_surface(rs)
    m = surf.mask
    labels = np.zeros(m.shape, np.int32)
    if scan.label_map is not None:
        labels = surf.segmentation.astype(np.int32)
    elif scan.face_labels:
        for i, fl in enumerate(scan.face_labels):
            sel = surf.shape == i
            labels[sel] = fl[surf.face[sel]]
    part = np.where(m, 1, 0).astype(np.int32)
    if body_uv.parts is not None and m.any():
        p = body_uv.parts
        part[m] = p.ravel()[texel_index(surf.uv[m].astype(np.float64), p.shape[0])]
    return rgb.astype(np.float32), IUV(m, surf.uv, part, labels, surf.depth)
