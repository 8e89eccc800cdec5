"""Per-view files: one multichannel EXR, PNG previews and the camera JSON; plus contact sheets and
turntable animations. Everything is written atomically (temporary file, then rename)."""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from diffav.errors import require
from diffav.io.atomic import atomic_path, write_json
from diffav.io.images import linear_to_srgb8, to_half, to_uint8, write_exr, write_png
from diffav.render.camera import Camera
from diffav.render.passes import PASSES, RGBPass, SurfacePasses


@functools.lru_cache(maxsize=1)
def _preview_palette() -> np.ndarray:
    """The UV toolkit's label palette, so render previews, synthetic-subject previews and
    dataset images colour a label alike; cached because previews are drawn every view."""
    from diffav.uv import label_colors

    pal = label_colors(256)
    pal.setflags(write=False)
    return pal


def exr_channels(rgb: RGBPass | None, surf: SurfacePasses | None, passes: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Named (H, W) channels for the view's EXR. Names follow EXR habits (R, G, B, A, N.X, ...).

    Colour, alpha, normals and the integer passes are half floats (exact for labels below 2048,
    and the usual precision for rendered colour); uv and depth stay float32, since half would
    quantise uv to about half a texel of a 1024² map. Half channels make the EXR 5x smaller and
    twice as fast to write.
    """
    ch: dict[str, np.ndarray] = {}
    out = _exr_channels(rgb, surf, passes)
    for name, c in out.items():
        ch[name] = np.ascontiguousarray(c, np.float32) if name in ("uv.U", "uv.V", "Z") else to_half(c)
    return ch


def _exr_channels(rgb, surf, passes) -> dict[str, np.ndarray]:
    ch: dict[str, np.ndarray] = {}
    if rgb is not None and "rgb" in passes:
        ch.update(R=rgb.rgb[..., 0], G=rgb.rgb[..., 1], B=rgb.rgb[..., 2])
    if rgb is not None and ("alpha" in passes or "rgb" in passes):
        ch["A"] = rgb.alpha
    if surf is not None:
        if "uv" in passes:
            ch.update({"uv.U": surf.uv[..., 0], "uv.V": surf.uv[..., 1], "uv.I": surf.part.astype(np.float32)})
        if "part" in passes and "uv.I" not in ch:
            ch["part"] = surf.part.astype(np.float32)
        if "mask" in passes:
            ch["mask"] = surf.mask.astype(np.float32)
        if "depth" in passes:
            ch["Z"] = surf.depth
        if "normal" in passes:
            ch.update({"N.X": surf.normal[..., 0], "N.Y": surf.normal[..., 1], "N.Z": surf.normal[..., 2]})
        if "segmentation" in passes:
            ch["segmentation"] = surf.segmentation.astype(np.float32)
    return ch


def previews(rgb: RGBPass | None, surf: SurfacePasses | None, passes: tuple[str, ...]) -> dict[str, np.ndarray]:
    """uint8 preview images by pass name."""
    out: dict[str, np.ndarray] = {}
    pal = _preview_palette()
    if rgb is not None and "rgb" in passes:
        out["rgb"] = linear_to_srgb8(rgb.rgb)
    if rgb is not None and "alpha" in passes:
        out["alpha"] = to_uint8(rgb.alpha)
    if surf is not None:
        m = surf.mask
        if "uv" in passes:
            iuv = np.zeros(surf.uv.shape[:2] + (3,), np.float32)
            iuv[..., 0], iuv[..., 1] = surf.uv[..., 0], surf.uv[..., 1]
            iuv[..., 2] = np.where(m, surf.part / max(1, surf.part.max()), 0)
            out["uv"] = to_uint8(iuv)
        if "part" in passes:
            out["part"] = pal[surf.part % len(pal)]
        if "mask" in passes:
            out["mask"] = to_uint8(m.astype(np.float32))
        if "depth" in passes:
            d = surf.depth
            if m.any():
                lo, hi = d[m].min(), d[m].max()
                vis = np.where(m, 1.0 - 0.8 * (d - lo) / max(hi - lo, 1e-6), 0.0)
            else:
                vis = np.zeros_like(d)
            out["depth"] = to_uint8(vis)
        if "normal" in passes:
            out["normal"] = to_uint8(np.where(m[..., None], surf.normal * 0.5 + 0.5, 0.0))
        if "segmentation" in passes:
            out["segmentation"] = pal[surf.segmentation % len(pal)]
    return out


def view_paths(out_dir: Path, name: str) -> dict[str, Path]:
    return {"exr": out_dir / "views" / f"{name}.exr", "camera": out_dir / "cameras" / f"{name}.json"}


def preview_key(passes: tuple[str, ...]) -> str:
    """The pass whose preview stands for the view in contact sheets and animations: rgb when
    rendered, else the first requested pass in :data:`PASSES` order (as :func:`previews` does)."""
    return next(p for p in PASSES if p in passes)


def preview_path(out_dir: Path, name: str, key: str) -> Path:
    return out_dir / "views" / f"{name}_{key}.png"


def as_rgb8(img: np.ndarray) -> np.ndarray:
    """(H, W), (H, W, 1), (H, W, 3) or (H, W, 4) image -> (H, W, 3) uint8."""
    img = np.asarray(img)
    if img.dtype != np.uint8:
        img = to_uint8(img)
    if img.ndim == 2:
        img = img[..., None]
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    return np.ascontiguousarray(img[..., :3])


def write_view(
    out_dir: Path, cam: Camera, rgb: RGBPass | None, surf: SurfacePasses | None, passes: tuple[str, ...], png_level: int = 3
) -> dict[str, np.ndarray]:
    """Write one view's EXR, previews and camera. The camera JSON is written last: it marks the
    view as complete for resumed runs (it also records the passes). Returns the previews."""
    p = view_paths(out_dir, cam.name)
    (out_dir / "views").mkdir(parents=True, exist_ok=True)
    (out_dir / "cameras").mkdir(parents=True, exist_ok=True)
    write_exr(p["exr"], exr_channels(rgb, surf, passes), compression="rle")
    prev = previews(rgb, surf, passes)
    for pname, img in prev.items():
        write_png(preview_path(out_dir, cam.name, pname), img, level=png_level, rle=True)
    write_json(p["camera"], {**cam.to_dict(), "passes": list(passes)})
    return prev


def view_done(out_dir: Path, cam: Camera, passes: tuple[str, ...] | None = None) -> bool:
    """Whether a view was already written completely for this camera (and these passes): its
    EXR, its preview and its camera JSON exist, and the JSON holds the same camera."""
    import json

    p = view_paths(out_dir, cam.name)
    if not (p["exr"].is_file() and p["camera"].is_file()):
        return False
    try:
        d = json.loads(p["camera"].read_text())
        same = (
            int(d["width"]) == cam.width
            and int(d["height"]) == cam.height
            and np.allclose(np.asarray(d["K"], np.float64), cam.K, rtol=1e-9, atol=1e-9)
            and np.allclose(np.asarray(d["R"], np.float64), cam.R, rtol=1e-9, atol=1e-9)
            and np.allclose(np.asarray(d["t"], np.float64), cam.t, rtol=1e-9, atol=1e-9)
        )
    except (OSError, ValueError, KeyError, TypeError):
        return False
    if not same:
        return False
    if passes is not None:
        if "passes" in d and tuple(d["passes"]) != tuple(passes):
            return False
        if not preview_path(out_dir, cam.name, preview_key(passes)).is_file():
            return False
    return True


def contact_sheet(images: list[np.ndarray], columns: int | None = None, labels: list[str] | None = None, tile: int = 192) -> np.ndarray:
    """(H, W, 3) uint8 grid of the images, each scaled to ``tile`` pixels high."""
    import cv2

    if not images:
        raise ValueError("contact_sheet: no images")
    n = len(images)
    columns = columns or int(np.ceil(np.sqrt(n * 1.5)))
    rows = int(np.ceil(n / columns))
    h0, w0 = images[0].shape[:2]
    tw = max(1, int(round(tile * w0 / h0)))
    sheet = np.full((rows * tile, columns * tw, 3), 255, np.uint8)
    for i, img in enumerate(images):
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, 2)
        small = cv2.resize(img[..., :3], (tw, tile), interpolation=cv2.INTER_AREA)
        if labels:
            # Light text with a dark outline reads on both white renders and black passes. The
            # outline is the thin text shifted by a pixel each way: thick Hershey text advances
            # wider per glyph, so a thickness-3 copy drifts off the light one along the line.
            for dx, dy in ((-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)):
                cv2.putText(small, labels[i], (4 + dx, 14 + dy), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (20, 20, 20), 1, cv2.LINE_AA)
            cv2.putText(small, labels[i], (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (245, 245, 245), 1, cv2.LINE_AA)
        r, c = divmod(i, columns)
        sheet[r * tile : (r + 1) * tile, c * tw : (c + 1) * tw] = small
    return sheet


def write_animation(path: Path, frames: list[np.ndarray], fps: int = 12, gif_max_size: int = 384) -> Path:
    """Write frames (H, W, 3) uint8 as an animated GIF, or MP4 when the suffix is .mp4
    (needs ``imageio-ffmpeg``: ``pip install 'diffav[video]'``).

    GIF frames are scaled down to at most ``gif_max_size`` pixels on their long side: a GIF is a
    preview (256 colours), and palette quantisation of full-size frames cost a 36-view 512²
    turntable about 1 s. The per-view PNGs and the MP4 keep full resolution.

    Raises:
        MissingDependencyError: MP4 asked for without ``imageio-ffmpeg``.
    """
    path = Path(path)
    if not frames:
        raise ValueError("write_animation: no frames")
    if fps <= 0:
        raise ValueError(f"write_animation: fps must be positive, got {fps}")
    frames = [as_rgb8(f) for f in frames]
    if len({f.shape for f in frames}) != 1:
        raise ValueError(f"write_animation: frames differ in size: {sorted({f.shape for f in frames})}")
    suffix = path.suffix.lower()
    if suffix == ".mp4":
        require("imageio_ffmpeg", "video", "MP4 output", "imageio-ffmpeg")
        import imageio.v2 as iio2

        # libx264 with yuv420p needs even sizes: pad by repeating the last row/column.
        h, w = frames[0].shape[:2]
        stack = np.stack(frames)
        stack = np.pad(stack, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)), mode="edge")
        with atomic_path(path) as tmp:
            iio2.mimwrite(
                tmp, list(stack), format="FFMPEG", fps=fps, codec="libx264", pixelformat="yuv420p", macro_block_size=1
            )
        return path
    if suffix != ".gif":
        raise ValueError(f"write_animation: unknown animation format '{path.suffix}' (use .gif or .mp4)")
    from concurrent.futures import ThreadPoolExecutor

    # Palettising is most of a GIF's cost and Pillow's quantiser releases the GIL: the frames are
    # scaled and palettised on every core, then written by Pillow's own GIF writer, which keeps
    # frames that already have a palette as they are (the file is the same bytes as when Pillow
    # palettises them itself, as imageio's writer had it do).
    with ThreadPoolExecutor(max_workers=min(len(frames), os.cpu_count() or 1), thread_name_prefix="diffav-gif") as pool:
        images = list(pool.map(functools.partial(gif_frame, max_size=gif_max_size), frames))
    extra = {"save_all": True, "append_images": images[1:]} if len(images) > 1 else {}
    with atomic_path(path) as tmp:
        images[0].save(tmp, format="GIF", duration=max(10, int(round(1000 / fps))), loop=0, **extra)
    return path


def gif_frame(frame: np.ndarray, max_size: int = 384):
    """(H, W, 3) uint8 -> the palettised PIL image a GIF frame holds: scaled down (area
    averaging) to at most ``max_size`` pixels on its long side, then Pillow's adaptive
    (median-cut) palette, exactly what Pillow's GIF writer would do to an RGB frame."""
    from PIL import Image

    h, w = frame.shape[:2]
    if max(h, w) > max_size:
        import cv2

        size = (max(1, round(w * max_size / max(h, w))), max(1, round(h * max_size / max(h, w))))
        frame = cv2.resize(frame, size, interpolation=cv2.INTER_AREA)
    return Image.fromarray(frame).convert("P", palette=Image.Palette.ADAPTIVE)
