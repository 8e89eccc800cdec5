"""The render job behind ``diffav render``: a mesh (or the default body) seen by a camera rig,
every pass written per view, plus a turntable animation and a contact sheet.

A killed job resumes: views whose EXR and camera JSON exist are skipped.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from diffav.errors import InputError
from diffav.io.atomic import ensure_writable_dir, write_json
from diffav.io.images import write_png

log = logging.getLogger(__name__)


@dataclass
class RenderJobConfig:
    """Render a mesh from a rig of cameras.

    Attributes:
        mesh: a mesh file trimesh reads (OBJ/PLY/GLB, textured or with vertex colours); omit it to
            render the default body (Anny) in a procedural texture.
        texture: an image that replaces the mesh's texture (the mesh needs uv coordinates).
        out: output folder.
        rig: camera rig: ``orbit`` (N views around the vertical axis), ``frontal`` (K random,
            roughly frontal views, yaw in [-pi/2, pi/2]), ``turntable``, or ``camera`` (--camera).
        views: number of views.
        res: image width and height, pixels.
        spp: path-tracing samples per pixel.
        passes: comma-separated passes: rgb, alpha, uv, part, mask, depth, normal, segmentation.
        preset: scene preset name in scenes/ (studio, plain, image_bg) or a JSON path.
        background: background RGB 'r,g,b', 'gradient' or an image path; overrides the preset.
        camera: camera JSON (OpenCV convention) for rig 'camera': one camera or a list.
        fov: horizontal field of view, degrees.
        elevation: camera elevation for orbit/turntable rigs, degrees.
        up: the mesh's up axis (y or z); z-up meshes are rotated to diffav's y-up frame.
        seed: seed for random rigs and the sampler.
        animation: turntable animation format (gif, mp4 or none).
        fps: animation frame rate.
        resume: skip views already written.
    """

    mesh: str | None = None
    texture: str | None = None
    out: str = "out/render"
    rig: Literal["orbit", "frontal", "turntable", "camera"] = "turntable"
    views: int = 36
    res: int = 512
    spp: int = 64
    passes: str = "rgb,uv,mask,depth,normal"
    preset: str = "studio"
    background: str | None = None
    camera: str | None = None
    fov: float = 40.0
    elevation: float = 5.0
    up: Literal["y", "z"] = "y"
    seed: int = 0
    animation: Literal["gif", "mp4", "none"] = "gif"
    fps: int = 12
    resume: bool = True
    progress: bool = True
    labels: str | None = field(default=None)


def _parse_background(bg: str | None):
    if bg is None:
        return None
    if bg == "gradient" or Path(bg).suffix:
        return bg
    try:
        rgb = tuple(float(x) for x in bg.split(","))
    except ValueError:
        raise InputError(f"background '{bg}': give 'r,g,b' in [0, 1], 'gradient' or an image path") from None
    if len(rgb) != 3:
        raise InputError(f"background '{bg}': give three comma-separated values")
    return rgb


def default_body_meshes(texture_res: int = 1024, seed: int = 0):
    """The default body in a procedural outfit texture, with its part and label maps.

    Returns:
        ([RenderMesh], info dict).
    """
    from diffav.body import default_body
    from diffav.data.textures import procedural_body_texture
    from diffav.render.mesh import body_render_mesh

    body = default_body()
    out = body()
    tex, labels = procedural_body_texture(body, texture_res, seed=seed)
    mesh, split = body_render_mesh(
        out.vertices[0].detach().cpu().numpy(),
        body.faces.cpu().numpy(),
        body.uv.cpu().numpy(),
        body.uv_faces.cpu().numpy(),
        texture=tex,
        face_parts=body.face_part_labels().cpu().numpy(),
        label_map=labels,
        name="body",
    )
    return [mesh], {"subject": "anny default body", "vertices": int(body.num_vertices)}


def run_render(cfg: RenderJobConfig) -> dict:
    """Run the job; returns a summary (also written to ``OUT/render.json``)."""
    from diffav.io.mesh import bounds, load_meshes
    from diffav.render.camera import RigConfig, make_rig
    from diffav.render.outputs import contact_sheet, view_done, write_animation, write_view
    from diffav.render.passes import SURFACE_PASSES, parse_passes, render_rgb, render_surface
    from diffav.render.scene import RenderScene, RenderSettings, load_preset

    t_start = time.perf_counter()
    passes = parse_passes(cfg.passes)
    if cfg.res <= 0:
        raise InputError(f"--res must be positive, got {cfg.res}")
    if cfg.spp <= 0:
        raise InputError(f"--spp must be positive, got {cfg.spp}")
    if cfg.views <= 0:
        raise InputError(f"--views must be positive, got {cfg.views}")
    preset = load_preset(cfg.preset)
    bg = _parse_background(cfg.background)
    if bg is not None:
        preset.background = bg
    if cfg.texture is not None and cfg.mesh is None:
        raise InputError("--texture needs a MESH; the default body already has its own texture")
    out_dir = ensure_writable_dir(cfg.out)

    if cfg.mesh is None:
        meshes, info = default_body_meshes(seed=cfg.seed)
    else:
        meshes = load_meshes(cfg.mesh, cfg.texture)
        info = {"subject": str(cfg.mesh)}
        if cfg.up == "z":
            rot = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], np.float32)
            for m in meshes:
                m.vertices = np.ascontiguousarray(m.vertices @ rot.T)
    if cfg.labels is not None:
        from diffav.io.images import read_image

        lab = read_image(cfg.labels)
        for m in meshes:
            m.label_map = np.rint(lab[..., 0] * 255).astype(np.int32)
    lo, hi = bounds(meshes)
    centre = (lo + hi) / 2
    height = float(max(hi[1] - lo[1], 0.6 * np.linalg.norm(hi - lo), 1e-6))
    rig = RigConfig(
        target=tuple(centre.tolist()), subject_height=height, fov_x_deg=cfg.fov, elevation=math.radians(cfg.elevation)
    )
    cams = make_rig(cfg.rig, cfg.views, cfg.res, cfg.res, rig, seed=cfg.seed, camera_file=cfg.camera)
    if cfg.rig == "camera":
        cams = [c if c.name else _named(c, i) for i, c in enumerate(cams)]
    else:
        cams = [_named(c, i) for i, c in enumerate(cams)]

    rs = RenderScene(meshes, cams[0], preset, RenderSettings(spp=cfg.spp))
    t_setup = time.perf_counter() - t_start
    want_rgb = "rgb" in passes or "alpha" in passes
    want_surf = any(p in passes for p in SURFACE_PASSES)
    t_render = t_io = 0.0
    rendered = skipped = 0
    frames, sheet_imgs = [], []
    from tqdm import tqdm

    for i, cam in enumerate(tqdm(cams, desc="render", unit="view", disable=not cfg.progress)):
        key = "rgb" if "rgb" in passes else None
        if cfg.resume and view_done(out_dir, cam):
            skipped += 1
            prev_path = out_dir / "views" / f"{cam.name}_{key or passes[0]}.png"
            if prev_path.is_file():
                from diffav.io.images import read_image

                img = (read_image(prev_path)[..., :3] * 255 + 0.5).astype(np.uint8)
                frames.append(img)
                sheet_imgs.append(img)
            continue
        t0 = time.perf_counter()
        rs.set_camera(cam)
        rgb = render_rgb(rs, seed=cfg.seed * 100003 + i) if want_rgb else None
        surf = render_surface(rs) if want_surf else None
        t1 = time.perf_counter()
        prev = write_view(out_dir, cam, rgb, surf, passes)
        t_io += time.perf_counter() - t1
        t_render += t1 - t0
        rendered += 1
        img = prev.get("rgb", next(iter(prev.values())))
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, 2)
        frames.append(img)
        sheet_imgs.append(img)

    t2 = time.perf_counter()
    outputs = {"views": str(out_dir / "views"), "cameras": str(out_dir / "cameras")}
    write_json(out_dir / "cameras.json", [c.to_dict() for c in cams])
    if frames:
        sheet = contact_sheet(sheet_imgs[:48], labels=[c.name for c in cams[:48]])
        write_png(out_dir / "contact_sheet.png", sheet)
        outputs["contact_sheet"] = str(out_dir / "contact_sheet.png")
        if cfg.animation != "none" and len(frames) > 1:
            anim = out_dir / f"turntable.{cfg.animation}"
            write_animation(anim, frames, cfg.fps)
            outputs["animation"] = str(anim)
    t_io += time.perf_counter() - t2
    total = time.perf_counter() - t_start
    summary = {
        "config": asdict(cfg),
        "backend": rs.backend.variant,
        "views": len(cams),
        "rendered": rendered,
        "skipped": skipped,
        "seconds": {"total": total, "setup": t_setup, "render": t_render, "io": t_io},
        "outputs": outputs,
        **info,
    }
    write_json(out_dir / "render.json", summary)
    return summary


def _named(cam, i: int):
    cam.name = f"view_{i:03d}"
    return cam


def format_summary(summary: dict) -> str:
    s = summary["seconds"]
    lines = [
        f"rendered {summary['rendered']} view(s), skipped {summary['skipped']} already done, "
        f"{s['total']:.1f} s ({s['render']:.1f} s rendering, {s['io']:.1f} s writing) on {summary['backend']}",
    ]
    for k, v in summary["outputs"].items():
        lines.append(f"  {k:14s} {v}")
    return "\n".join(lines)


def read_summary(out_dir: str | Path) -> dict:
    return json.loads((Path(out_dir) / "render.json").read_text())
