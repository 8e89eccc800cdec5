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

from diffav.core.mesh import body_render_mesh
from diffav.errors import InputError, require
from diffav.io.atomic import (
    check_writable_dir,
    ensure_writable_dir,
    remove_temporaries,
    write_json,
)
from diffav.io.images import read_image, read_label_map, write_png
from diffav.io.mesh import bounds, load_meshes, read_texture
from diffav.render.camera import RIGS, RigConfig, load_user_cameras, make_rig
from diffav.render.passes import (
    SURFACE_PASSES,
    parse_passes,
    render_rgb,
    render_surface,
)
from diffav.render.scene import RenderScene, RenderSettings, load_preset

log = logging.getLogger(__name__)


@dataclass
class RenderJobConfig:
    """Render a mesh from a rig of cameras.

    Attributes:
        mesh: a mesh file trimesh reads (OBJ/PLY/GLB, textured or with vertex colours); omit it to
            render the default body (Anny) in a procedural texture.
        texture: an image that replaces the mesh's texture (the mesh needs uv coordinates).
        out: output folder.
        rig: camera rig: 'orbit' (N views around the vertical axis), 'frontal' (K random,
            roughly frontal views, yaw in [-pi/2, pi/2]), 'turntable', or 'camera' (--camera).
        views: number of views (rig 'camera' renders every camera of the file instead).
        res: image width and height, pixels (rig 'camera': the width; the height keeps the
            camera's aspect ratio).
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
        resume: skip views already written (same camera, same passes).
        progress: show a progress bar.
        labels: a label image in the mesh's UV space (paletted or grey PNG: one integer label per
            texel) for the segmentation pass; the mesh needs uv coordinates.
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
    """None, an RGB triple, ``"gradient"`` or an image path (checked to be readable)."""
    if bg is None:
        return None
    if bg == "gradient":
        return bg
    parts = [x.strip() for x in bg.split(",")]
    if len(parts) > 1:
        try:
            rgb = tuple(float(x) for x in parts)
        except ValueError:
            raise InputError(f"background '{bg}': give 'r,g,b' in [0, 1], 'gradient' or an image path") from None
        if len(rgb) != 3:
            raise InputError(f"background '{bg}': give three comma-separated values")
        if not all(math.isfinite(c) and c >= 0 for c in rgb):
            raise InputError(f"background '{bg}': values must be finite and non-negative")
        return rgb
    if Path(bg).suffix:
        read_image(bg)  # fail now, not after the mesh is loaded
        return bg
    raise InputError(f"background '{bg}': give 'r,g,b' in [0, 1], 'gradient' or an image path")


def _validate(cfg: RenderJobConfig) -> tuple[str, ...]:
    """Cheap checks of every option, before any mesh is loaded. Returns the passes."""
    passes = parse_passes(cfg.passes)
    for name in ("res", "spp", "views", "fps"):
        value = getattr(cfg, name)
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
            raise InputError(f"--{name} must be a positive integer, got {value!r}")
    if cfg.seed < 0:
        raise InputError(f"--seed must be non-negative, got {cfg.seed}")
    if not (math.isfinite(cfg.fov) and 0 < cfg.fov < 180):
        raise InputError(f"--fov must be in (0, 180) degrees, got {cfg.fov}")
    if not (math.isfinite(cfg.elevation) and -90 < cfg.elevation < 90):
        raise InputError(f"--elevation must be in (-90, 90) degrees, got {cfg.elevation}")
    if cfg.rig not in RIGS:
        raise InputError(f"unknown rig '{cfg.rig}'; choose one of {', '.join(RIGS)}")
    if cfg.up not in ("y", "z"):
        raise InputError(f"--up must be 'y' or 'z', got {cfg.up!r}")
    if cfg.animation not in ("gif", "mp4", "none"):
        raise InputError(f"--animation must be gif, mp4 or none, got {cfg.animation!r}")
    if cfg.rig == "camera" and cfg.camera is None:
        raise InputError("rig 'camera' needs a camera JSON (--camera FILE)")
    if cfg.camera is not None and cfg.rig != "camera":
        raise InputError(f"--camera is only used by --rig camera (the rig is '{cfg.rig}')")
    if cfg.texture is not None and cfg.mesh is None:
        raise InputError("--texture needs a MESH; the default body already has its own texture")
    if cfg.mesh is not None:
        mp = Path(cfg.mesh)
        if not mp.exists():
            raise InputError(f"{mp}: mesh file not found")
        if not mp.is_file():
            raise InputError(f"{mp}: is a folder, not a mesh file")
    if cfg.animation == "mp4":
        require("imageio_ffmpeg", "video", "MP4 output", "imageio-ffmpeg")
    return passes




def default_body_meshes(texture_res: int = 1024, seed: int = 0):
    """The default body in a procedural outfit texture, with its part and label maps.

    Returns:
        ([RenderMesh], info dict).
    """
    from diffav.body import default_body
    from diffav.uv.textures import procedural_body_texture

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
    """Run the job; returns a summary (also written to ``OUT/render.json``).

    Every option is checked, and the camera, texture and label files read, before the mesh is
    loaded; the output folder is created only once the inputs are known to be good.

    Raises:
        InputError: a bad option or input file (nothing is written then).
        MissingDependencyError: ``animation="mp4"`` without ``imageio-ffmpeg``.
    """
    from diffav.render.outputs import (
        as_rgb8,
        contact_sheet,
        preview_key,
        preview_path,
        view_done,
        write_animation,
        write_view,
    )

    t_start = time.perf_counter()
    passes = _validate(cfg)
    preset = load_preset(cfg.preset)
    bg = _parse_background(cfg.background)
    if bg is not None:
        preset.background = bg

    user_cams = load_user_cameras(cfg.camera, cfg.res) if cfg.rig == "camera" else None
    texture = read_texture(cfg.texture) if cfg.texture is not None else None
    label_map = read_label_map(cfg.labels) if cfg.labels is not None else None
    check_writable_dir(cfg.out)

    if cfg.mesh is None:
        meshes, info = default_body_meshes(seed=cfg.seed)
    else:
        meshes = load_meshes(cfg.mesh, texture)
        info = {"subject": str(cfg.mesh)}
        if cfg.up == "z":
            # z-up (x, y, z) -> y-up (x, z, -y): a proper rotation, the front (-Y) turns to +Z.
            rot = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], np.float32)
            for m in meshes:
                m.vertices = np.ascontiguousarray(m.vertices @ rot.T)
    if label_map is not None:
        for m in meshes:
            if m.uv is None:
                raise InputError(f"{cfg.labels}: --labels needs a mesh with uv coordinates, and '{m.name}' has none")
            m.label_map = label_map
    lo, hi = bounds(meshes)
    centre = (lo + hi) / 2
    height = float(max(hi[1] - lo[1], 0.6 * np.linalg.norm(hi - lo), 1e-6))
    if user_cams is not None:
        cams = user_cams
    else:
        # A user's mesh: frame its bounding sphere, so it stays in view from every side whatever
        # its depth (framing the height alone cuts off the near side of deep objects). The
        # default body (shallow, upright) keeps the rig's person framing.
        margin = 0.1
        distance = None
        if cfg.mesh is not None:
            radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-6)
            distance = radius * (1 + margin) / math.sin(math.radians(cfg.fov) / 2)
        rig = RigConfig(
            target=tuple(centre.tolist()),
            distance=distance,
            subject_height=height,
            fov_x_deg=cfg.fov,
            elevation=math.radians(cfg.elevation),
            margin=margin,
        )
        cams = [_named(c, i) for i, c in enumerate(make_rig(cfg.rig, cfg.views, cfg.res, cfg.res, rig, seed=cfg.seed))]

    rs = RenderScene(meshes, cams[0], preset, RenderSettings(spp=cfg.spp))
    out_dir = ensure_writable_dir(cfg.out)
    for sub in (out_dir, out_dir / "views", out_dir / "cameras"):
        remove_temporaries(sub)  # a killed run's half-written files; their views are redone or kept
    t_setup = time.perf_counter() - t_start
    want_rgb = "rgb" in passes or "alpha" in passes
    want_surf = any(p in passes for p in SURFACE_PASSES)
    key = preview_key(passes)
    t_render = t_io = 0.0
    rendered = skipped = 0
    frames: list[np.ndarray] = []
    names: list[str] = []
    # Files of view i are written on a worker thread while view i + 1 renders: Dr.Jit releases
    # the GIL while its kernels run, and EXR/PNG compression is most of diffav's own overhead.
    from concurrent.futures import ThreadPoolExecutor

    from tqdm import tqdm

    pending = None  # (future, frame index) of the view being written

    def collect():
        nonlocal t_io
        if pending is None:
            return
        fut, idx = pending
        tw = time.perf_counter()
        prev = fut.result()  # re-raises a write error (e.g. disk full) here
        t_io += time.perf_counter() - tw
        frames[idx] = as_rgb8(prev[key])

    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="diffav-writer") as writer:
        for i, cam in enumerate(tqdm(cams, desc="render", unit="view", disable=not cfg.progress)):
            if cfg.resume and view_done(out_dir, cam, passes):
                try:
                    img = as_rgb8(read_image(preview_path(out_dir, cam.name, key)))
                except InputError:
                    img = None  # an unreadable preview: render the view again
                if img is not None and img.shape[:2] == (cam.height, cam.width):
                    skipped += 1
                    frames.append(img)
                    names.append(cam.name)
                    continue
            t0 = time.perf_counter()
            rs.set_camera(cam)
            seed = (cfg.seed * 100003 + i) & 0xFFFFFFFF
            rgb = render_rgb(rs, seed=seed) if want_rgb else None
            surf = render_surface(rs) if want_surf else None
            t_render += time.perf_counter() - t0
            collect()
            pending = (writer.submit(write_view, out_dir, cam, rgb, surf, passes), len(frames))
            frames.append(None)
            names.append(cam.name)
            rendered += 1
        collect()
        pending = None

    t2 = time.perf_counter()
    outputs = {"views": str(out_dir / "views"), "cameras": str(out_dir / "cameras")}
    write_json(out_dir / "cameras.json", [c.to_dict() for c in cams])
    if frames:
        sheet = contact_sheet(frames[:48], labels=names[:48])
        write_png(out_dir / "contact_sheet.png", sheet)
        outputs["contact_sheet"] = str(out_dir / "contact_sheet.png")
        if cfg.animation != "none" and len(frames) > 1:
            anim = out_dir / f"turntable.{cfg.animation}"
            write_animation(anim, frames, cfg.fps)
            outputs["animation"] = str(anim)
    t_io += time.perf_counter() - t2
    total = time.perf_counter() - t_start
    summary = {
        "config": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(cfg).items()},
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
