"""The demo job behind ``diffav demo`` / ``make demo``: photo -> avatar on a synthetic person.

A synthetic subject is drawn from its seed; its frontal photo is path traced under random studio
light; the partial texture, segmentation and visibility maps are taken through the exact UV pass
(DensePose-like corruption on by default), exactly as the training data was made; the three
networks complete them; the avatar is assembled, exported and rendered on a turntable; and it is
checked against the photo (re-render) and against the ground truth from other cameras.

The avatar stands in the subject's ground-truth pose and shape: registering a body to a photo is
not part of diffav yet, and the ground truth isolates what the completion itself gets right.

Output folder::

    avatar.glb  avatar.obj avatar.mtl avatar.png   the avatar (GLB seam-split, OBJ body topology)
    texture.png segmentation.png displacement.exr  completed maps at the models' UV resolution
    photo.png partial_texture.png                  the input and what the networks saw of it
    turntable.gif                                  the avatar turning
    report.json report.png                         metrics, timings, models; the visual summary
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from diffav.errors import InputError

STAGES = ("subject", "photo", "partial maps", "completion", "assemble", "export", "turntable", "re-render", "novel views", "report")


@dataclass
class DemoSettings:
    """Everything the demo does; resolutions in pixels, angles in degrees.

    Attributes:
        out: output folder.
        seed, index: the synthetic subject (``diffav synth scans`` draws subject ``index`` of
            ``seed`` the same way).
        models: folder with the three ``<stage>.safetensors``; None for the shipped models.
        res: photo (and re-render) size.
        views: turntable frames.
        spp: path-tracing samples per pixel of every render.
        corrupt: DensePose-like corruption of the photo's IUV before the partial maps are taken.
        turntable_res: size of the turntable frames and novel views.
        texture_size: side of the exported texture, texels.
        yaw: photo camera azimuth, 0 facing the subject.
        novel_yaws: novel-view cameras, relative to the photo's.
        gt_uv_res, scan_texture_res: the synthetic subject's ground-truth maps and scan texture.
        progress: a progress bar over the stages.
    """

    out: str = "demo_out"
    seed: int = 0
    index: int = 0
    models: str | None = None
    res: int = 384
    views: int = 24
    spp: int = 32
    corrupt: bool = True
    turntable_res: int = 256
    texture_size: int = 512
    yaw: float = 0.0
    novel_yaws: tuple[float, ...] = field(default=(90.0, 180.0, 270.0))
    gt_uv_res: int = 256
    scan_texture_res: int = 512
    progress: bool = True

    def validate(self) -> DemoSettings:
        """Raise InputError (one line, naming the option) for a bad value; return self."""
        for name in ("res", "views", "spp", "turntable_res", "texture_size", "gt_uv_res", "scan_texture_res"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
                raise InputError(f"--{name.replace('_', '-')} must be a positive integer, got {v!r}")
        for name in ("seed", "index"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise InputError(f"--{name} must be a non-negative integer, got {v!r}")
        if self.res < 32:
            raise InputError(f"--res must be at least 32 pixels, got {self.res}")
        if not all(math.isfinite(float(a)) for a in (self.yaw, *self.novel_yaws)):
            raise InputError(f"camera angles must be finite, got yaw {self.yaw}, novel yaws {self.novel_yaws}")
        return self


class _Stages:
    """Times the stages and moves the progress bar."""

    def __init__(self, progress: bool):
        from tqdm import tqdm

        self.seconds: dict[str, float] = {}
        self.bar = tqdm(total=len(STAGES), desc="demo", unit="stage", disable=not progress)

    def run(self, name: str, fn, *args, **kwargs):
        self.bar.set_postfix_str(name)
        t0 = time.perf_counter()
        result = fn(*args, **kwargs)
        self.seconds[name] = round(time.perf_counter() - t0, 3)
        self.bar.update(1)
        return result

    def close(self):
        self.bar.close()


def run_demo(cfg: DemoSettings) -> dict:
    """Run the demo (see the module docstring); returns the report (also ``report.json``).

    Raises:
        InputError: a bad setting, an unwritable output folder, a missing or unreadable model
            folder. All are checked before anything is written.
    """
    import diffav
    from diffav.avatar.assemble import assemble_avatar, avatar_render_mesh
    from diffav.body import default_body
    from diffav.completion.model import Completer, shipped_models_dir
    from diffav.io.atomic import check_writable_dir, ensure_writable_dir

    t_start = time.perf_counter()
    cfg.validate()
    check_writable_dir(cfg.out)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    diffav.set_backend()
    folder = Path(cfg.models) if cfg.models is not None else shipped_models_dir()
    if cfg.models is None and not folder.is_dir():
        raise InputError(f"{folder}: the shipped models are not installed; train them (train/README.md) or pass --models FOLDER")
    completer = Completer.load(folder)
    body = default_body()
    timings["load"] = round(time.perf_counter() - t0, 3)
    out = ensure_writable_dir(cfg.out)

    st = _Stages(cfg.progress)
    try:
        subj, scan_mesh = st.run("subject", synthetic_subject, body, cfg)
        photo = st.run("photo", render_photo, scan_mesh, cfg)
        partial = st.run("partial maps", partial_inputs, photo, completer.uv_res, cfg)
        completion = st.run("completion", _complete, completer, partial)
        avatar = st.run("assemble", assemble_avatar, body, completion, shape=subj.shape, pose=subj.pose, texture_size=cfg.texture_size)
        mesh, _ = avatar_render_mesh(avatar)
        outputs = st.run("export", _export, out, avatar, completion, photo, partial)
        outputs["animation"] = st.run("turntable", _turntable, out, mesh, avatar, cfg)
        rerender = st.run("re-render", _rerender, mesh, photo, cfg)
        novel = st.run("novel views", _novel, mesh, scan_mesh, photo, cfg)
        timings.update(st.seconds)

        def report():
            return _report(out, cfg, folder, completer, subj, photo, partial, completion, rerender, novel, outputs, timings, t_start)

        summary = st.run("report", report)
    finally:
        st.close()
    return summary


# ------------------------------------------------------------------------------ stages


def synthetic_subject(body, cfg: DemoSettings):
    """The synthetic subject and its scan as a render mesh (textured, labelled in body UV)."""
    from diffav.data.synth.config import get_preset
    from diffav.data.synth.generate import generate_subject
    from diffav.io.images import srgb_to_linear
    from diffav.render.mesh import body_render_mesh

    subj = generate_subject(body, cfg.seed, cfg.index, get_preset("default"), uv_res=cfg.gt_uv_res, texture_res=cfg.scan_texture_res)
    s = subj.scan
    mesh, _ = body_render_mesh(s.vertices, s.faces, s.uv, s.uv_faces, texture=srgb_to_linear(subj.texture / 255.0).astype(np.float32),
                               label_map=subj.segmentation, name="subject")
    return subj, mesh


@dataclass
class Photo:
    """The input photo. rgb (H, W, 3) linear; srgb8 (H, W, 3) uint8 as a camera would store it;
    surface: the exact surface passes; camera, rig (framing of the subject) and appearance."""

    rgb: np.ndarray
    srgb8: np.ndarray
    surface: object
    camera: object
    rig: object
    appearance: object


def render_photo(scan_mesh, cfg: DemoSettings) -> Photo:
    """The subject's photo: path traced at ``cfg.res`` under random studio light (as the
    dataset's frontal views), from ``cfg.yaw``, framed like the dataset's frontal views."""
    from diffav.avatar.rerender import lit_scene, render_view
    from diffav.data.dataset.appearance import random_appearance
    from diffav.data.dataset.views import (
        FRONTAL_MARGIN,
        ORBIT_ELEVATION,
        framing,
        stable_seed,
    )
    from diffav.io.images import linear_to_srgb8
    from diffav.io.mesh import bounds
    from diffav.render.camera import orbit_camera
    from diffav.render.scene import load_preset

    rig = replace(framing(*bounds([scan_mesh]), fov=40.0), margin=FRONTAL_MARGIN, elevation=ORBIT_ELEVATION)
    cam = orbit_camera(math.radians(cfg.yaw), cfg.res, cfg.res, rig, "photo")
    app = random_appearance(load_preset("studio"), stable_seed(cfg.seed, cfg.index, "demo-photo"))
    view = render_view(lit_scene([scan_mesh], cam, app, cfg.spp), cam, cfg.spp, seed=stable_seed(cfg.seed, cfg.index, "demo-sampler"))
    return Photo(view.rgb, linear_to_srgb8(view.rgb), view.surface, cam, rig, app)


@dataclass
class Partial:
    """What the networks see (R = UV resolution): texture (R, R, 3) sRGB in [0, 1], 0 where
    unseen; segmentation (R, R) int64; visibility (R, R) bool; coverage of the layout;
    corruption drawn (or None)."""

    texture: np.ndarray
    segmentation: np.ndarray
    visibility: np.ndarray
    coverage: float
    pixels: int
    corruption: dict | None


def partial_inputs(photo: Photo, uv_res: int, cfg: DemoSettings) -> Partial:
    """The partial maps of the photo at ``uv_res``, taken from its exact IUV (corrupted when
    ``cfg.corrupt``) the way the dataset builder takes them."""
    from diffav.data.dataset.builder import body_uv_info
    from diffav.data.dataset.corrupt import IUV, corrupt_iuv
    from diffav.data.dataset.partial import (
        coverage,
        partial_maps,
        splat_mask,
        texel_index,
    )
    from diffav.data.dataset.views import stable_seed
    from diffav.io.images import linear_to_srgb

    s = photo.surface
    buv = body_uv_info(uv_res)
    # The IUV's I: the body part under each pixel's uv (the corruption bleeds parts into each other).
    part = np.where(s.mask, 1, 0).astype(np.int32)
    if buv.parts is not None and s.mask.any():
        part[s.mask] = buv.parts.ravel()[texel_index(s.uv[s.mask].astype(np.float64), buv.parts.shape[0])]
    iuv = IUV(s.mask, s.uv, part, s.segmentation.astype(np.int32), s.depth)
    info = None
    if cfg.corrupt:
        iuv, info = corrupt_iuv(iuv, stable_seed(cfg.seed, cfg.index, "demo-corrupt"))
    pm = partial_maps(photo.rgb, iuv.uv, splat_mask(iuv.mask, iuv.depth, erode=1), iuv.labels, uv_res)
    # The networks were trained on sRGB partial textures (as the dataset stores them).
    tex = np.where(pm.visibility[..., None], linear_to_srgb(pm.texture), 0.0).astype(np.float32)
    return Partial(tex, pm.segmentation.astype(np.int64), pm.visibility, coverage(pm.visibility, buv.layout), pm.pixels_used, info)


def _complete(completer, partial: Partial):
    import torch

    return completer.complete(
        torch.from_numpy(partial.texture).permute(2, 0, 1).contiguous(),
        torch.from_numpy(partial.visibility.astype(np.float32)),
        torch.from_numpy(partial.segmentation),
        source="demo photo",
    )


def _export(out: Path, avatar, completion, photo: Photo, partial: Partial) -> dict:
    from diffav.avatar.export import export_glb, export_obj
    from diffav.completion.model import numpy_hwc
    from diffav.io.images import write_exr, write_png

    paths = {"glb": export_glb(avatar, out / "avatar.glb")}
    paths.update({f"obj_{k}" if k != "obj" else "obj": v for k, v in export_obj(avatar, out / "avatar.obj").items()})
    paths["texture"] = write_png(out / "texture.png", numpy_hwc(completion.texture))
    paths["segmentation"] = write_png(out / "segmentation.png", completion.segmentation.cpu().numpy().astype(np.uint8))
    d = numpy_hwc(completion.displacement)
    paths["displacement"] = write_exr(out / "displacement.exr", {"disp.T": d[..., 0], "disp.B": d[..., 1], "disp.N": d[..., 2]})
    paths["photo"] = write_png(out / "photo.png", photo.srgb8)
    paths["partial_texture"] = write_png(out / "partial_texture.png", partial.texture)
    return paths


def _turntable(out: Path, mesh, avatar, cfg: DemoSettings) -> Path:
    from diffav.avatar.rerender import lit_scene, render_view
    from diffav.data.dataset.views import framing
    from diffav.io.images import linear_to_srgb8
    from diffav.render.camera import turntable_rig
    from diffav.render.outputs import write_animation

    rig = replace(framing(avatar.vertices.min(0), avatar.vertices.max(0), fov=40.0), elevation=0.15)
    cams = turntable_rig(cfg.views, cfg.turntable_res, cfg.turntable_res, rig)
    lit = lit_scene([mesh], cams[0], None, cfg.spp)
    frames = [linear_to_srgb8(render_view(lit, cam, cfg.spp, seed=i).rgb) for i, cam in enumerate(cams)]
    return write_animation(out / "turntable.gif", frames, fps=12)


def _rerender(mesh, photo: Photo, cfg: DemoSettings) -> dict:
    from diffav.avatar.rerender import rerender_check
    from diffav.data.dataset.views import stable_seed

    return rerender_check(mesh, photo.camera, photo.srgb8, photo.surface.mask, photo.appearance, cfg.spp,
                          seed=stable_seed(cfg.seed, cfg.index, "demo-sampler"))


def _novel(mesh, scan_mesh, photo: Photo, cfg: DemoSettings) -> list[dict]:
    from diffav.avatar.rerender import novel_views
    from diffav.render.camera import orbit_camera

    cams = [orbit_camera(math.radians(cfg.yaw + dy), cfg.turntable_res, cfg.turntable_res, photo.rig, f"yaw_{dy:g}")
            for dy in cfg.novel_yaws]
    return novel_views(mesh, [scan_mesh], cams, cfg.spp)


# ------------------------------------------------------------------------------ report


def uv_metrics(completion, subj, layout: np.ndarray) -> dict:
    """The completed maps against the subject's ground truth, on the layout's texels at the
    models' resolution R: texture PSNR (sRGB) and SSIM, segmentation accuracy, displacement
    mean absolute error (millimetres)."""
    import cv2

    from diffav.avatar.rerender import compare_images
    from diffav.completion.model import numpy_hwc

    r = layout.shape[0]
    gt_tex = cv2.resize(subj.gt_texture, (r, r), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    gt_seg = cv2.resize(subj.segmentation.astype(np.uint8), (r, r), interpolation=cv2.INTER_NEAREST).astype(np.int64)
    gt_disp = cv2.resize(subj.displacement.astype(np.float32), (r, r), interpolation=cv2.INTER_LINEAR)
    tex = compare_images(numpy_hwc(completion.texture), gt_tex, layout)
    seg = completion.segmentation.cpu().numpy()
    disp = numpy_hwc(completion.displacement)
    return {
        "texture_psnr": tex["psnr"], "texture_ssim": tex["ssim"],
        "segmentation_accuracy": float(np.mean(seg[layout] == gt_seg[layout])),
        "displacement_mae_mm": float(np.mean(np.abs(disp[layout] - gt_disp[layout]))) * 1000.0,
        "texels": int(layout.sum()),
    }


def _mean(rows: list[dict], key: str) -> float:
    vals = [r[key] for r in rows if math.isfinite(r[key])]
    return float(np.mean(vals)) if vals else float("nan")


def _report(out: Path, cfg, folder: Path, completer, subj, photo, partial, completion, rerender, novel, outputs, timings, t_start) -> dict:
    from diffav.io.atomic import write_json
    from diffav.io.images import write_png

    novel_rows = [{"camera": v["camera"], **v["metrics"]} for v in novel]
    models = {name: {"file": str(folder / f"{name}.safetensors"), "uv_res": m.uv_res, "generator": asdict(m.generator.cfg),
                     "parameters": sum(p.numel() for p in m.generator.parameters()), "meta": m.meta}
              for name, m in completer.models.items()}
    report = {
        "subject": {"name": subj.name, "seed": subj.seed, "index": subj.index, "pose_kind": subj.pose_kind,
                    "phenotype": subj.phenotype, "outfit": subj.outfit},
        "settings": asdict(cfg),
        "registration": "ground-truth pose and shape of the synthetic subject (no photo registration yet)",
        "models": models,
        "input": {"res": cfg.res, "camera": photo.camera.to_dict(), "appearance": photo.appearance.info,
                  "corruption": partial.corruption, "uv_res": completer.uv_res, "uv_coverage": partial.coverage,
                  "visible_texels": int(partial.visibility.sum()), "pixels_splatted": partial.pixels},
        "metrics": {
            "rerender": rerender["metrics"],
            "novel_views": novel_rows,
            "novel_views_mean": {"psnr": _mean(novel_rows, "psnr"), "ssim": _mean(novel_rows, "ssim")} if novel_rows else None,
            "uv": uv_metrics(completion, subj, completer.ctx.layout),
            "heatmap_max_error": 0.25,
        },
        "timings_s": timings,
        "outputs": {k: Path(v).name for k, v in outputs.items()},
    }
    write_png(out / "report.png", report_sheet(photo, partial, completion, rerender, novel, completer.ctx.palette))
    report["outputs"]["report_png"] = "report.png"
    report["outputs"]["report_json"] = "report.json"
    report["timings_s"]["total"] = round(time.perf_counter() - t_start, 3)
    from diffav.io.atomic import json_safe

    report = json_safe(report)
    write_json(out / "report.json", report)
    return report


def report_sheet(photo, partial, completion, rerender, novel, palette) -> np.ndarray:
    """(H, W, 3) uint8: input photo, re-render, error heatmap, partial texture, completed texture
    and segmentation on the first row; ground truth and avatar from each novel camera below."""
    from diffav.completion.model import numpy_hwc
    from diffav.io.images import to_uint8
    from diffav.render.outputs import contact_sheet

    def db(x):
        return "inf" if not math.isfinite(x) else f"{x:.1f} dB"

    m = rerender["metrics"]
    seg = (np.asarray(palette)[completion.segmentation.cpu().numpy()] * 255 + 0.5).astype(np.uint8)
    images = [photo.srgb8, to_uint8(rerender["image"]), rerender["heatmap"], to_uint8(partial.texture),
              to_uint8(numpy_hwc(completion.texture)), seg]
    labels = ["input photo", f"re-render {db(m['psnr'])}", f"error, SSIM {m['ssim']:.3f}", "partial texture", "texture", "segmentation"]
    for v in novel:
        images += [to_uint8(v["truth"]), to_uint8(v["avatar"])]
        labels += [f"truth {v['camera']}", f"avatar {db(v['metrics']['psnr'])}"]
    cols = 6
    images += [np.full_like(images[0], 255)] * (-len(images) % cols)
    labels += [""] * (len(images) - len(labels))
    return contact_sheet(images, columns=cols, labels=labels, tile=192)


def format_summary(report: dict, out: str | Path) -> str:
    """A few lines for the terminal."""

    def db(x):
        return "inf dB" if x is None else f"{x:.2f} dB"

    m = report["metrics"]
    r, uv = m["rerender"], m["uv"]
    files = ", ".join(report["outputs"][k] for k in ("glb", "obj", "animation", "report_png"))
    lines = [
        f"avatar of {report['subject']['name']} (seed {report['subject']['seed']}) in {out}/: {files}",
        f"  re-render vs photo: PSNR {db(r['psnr'])}, SSIM {r['ssim']:.3f} ({r['pixels']} person pixels)",
    ]
    for v in m["novel_views"]:
        lines.append(f"  novel view {v['camera']} vs ground truth: PSNR {db(v['psnr'])}, SSIM {v['ssim']:.3f}")
    lines.append(f"  UV maps vs ground truth: texture PSNR {db(uv['texture_psnr'])}, segmentation accuracy "
                 f"{uv['segmentation_accuracy']:.1%}, displacement MAE {uv['displacement_mae_mm']:.1f} mm; "
                 f"the photo covered {report['input']['uv_coverage']:.1%} of the layout")
    t = report["timings_s"]
    lines.append(f"  {t['total']:.1f} s in all (loading {t['load']:.1f} s)")
    return "\n".join(lines)
