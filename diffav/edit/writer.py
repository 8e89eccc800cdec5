"""The edited avatar on disk: an avatar folder of the same kind ``diffav avatar`` writes (so it
can be edited again), plus ``report.png`` (before and after) and ``edit.json``.

Files: avatar.glb, avatar.obj/.mtl/.png, texture.png, segmentation.png, displacement.exr,
partial_texture.png, partial_segmentation.png, visibility.png, fit.json (the input's pose,
shape and camera), turntable.gif (unless views is 0), [length.gif], report.png, edit.json.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from diffav.avatar.assemble import assemble_avatar
from diffav.body.posing import facing_yaw
from diffav.completion.context import body_context
from diffav.completion.model import Completion
from diffav.completion.stages import labels_to_colors
from diffav.edit.folder import AvatarMaps
from diffav.io.atomic import ensure_writable_dir, write_json
from diffav.io.images import to_uint8, write_png
from diffav.photo.animate import AvatarFilm, turntable
from diffav.photo.pipeline import write_outputs
from diffav.photo.report import grid
from diffav.render.backend import set_backend
from diffav.render.camera import orbit_camera


@dataclass(frozen=True)
class FilmSettings:
    """views: turntable frames (0: none). res: frame and report tile size, pixels. spp:
    samples per pixel of every render."""

    views: int = 12
    res: int = 192
    spp: int = 4


def completion_of(maps: AvatarMaps):
    """The maps as a :class:`~diffav.completion.model.Completion` (what assembly and export read)."""
    seg = torch.from_numpy(maps.segmentation.astype(np.int64))
    pal = body_context(maps.uv_res).palette
    return Completion(texture=torch.from_numpy(maps.texture.transpose(2, 0, 1).copy()), segmentation=seg,
                      segmentation_colors=labels_to_colors(seg[None], pal)[0],
                      displacement=torch.from_numpy(maps.displacement.transpose(2, 0, 1).copy()))


def build_avatar(body, maps: AvatarMaps):
    """The :class:`~diffav.avatar.assemble.Avatar` of some maps: the fitted shape and pose, the
    displacement decoded onto them, and the maps' export texture as its texture."""
    from dataclasses import replace

    av = assemble_avatar(body, completion_of(maps), shape=maps.shape_vector(), pose=maps.pose_array(), texture_size=maps.export_texture.shape[0])
    return replace(av, texture=np.clip(maps.export_texture, 0, 1).astype(np.float32))


def views_of(avatar, film: FilmSettings, yaws=(0.0, 180.0)) -> list[np.ndarray]:
    """(res, res, 3) uint8 renders of the avatar from the front-relative yaws (degrees)."""
    from dataclasses import replace

    f = AvatarFilm(avatar, film.res, film.spp)
    yaw0 = facing_yaw(avatar.pose[0])
    rig = replace(f.rig, elevation=0.1)
    return [f.frame(orbit_camera(yaw0 + math.radians(y), film.res, film.res, rig, f"edit_{y:g}"), seed=i) for i, y in enumerate(yaws)]


def report_sheet(before: list[tuple[str, AvatarMaps, object]], after: AvatarMaps, after_avatar, film: FilmSettings, title: str) -> np.ndarray:
    """(H, W, 3) uint8: one row per input avatar (its texture, segmentation, front and back) and
    one for the edited avatar. ``before``: (caption, maps, avatar) of each input."""
    pal = body_context(after.uv_res).palette

    def row(caption, maps, avatar):
        front, back = views_of(avatar, film)
        seg = (np.asarray(pal)[maps.segmentation] * 255 + 0.5).astype(np.uint8)
        return [(to_uint8(maps.export_texture), f"{caption}: texture"), (seg, f"{caption}: segmentation"),
                (front, f"{caption}: front"), (back, f"{caption}: back")]

    rows = [row(c, m, a) for c, m, a in before] + [row(title, after, after_avatar)]
    return grid(rows, tile=max(160, film.res))


def write_edit(out: str | Path, body, result, before: list[tuple[str, AvatarMaps]], film: FilmSettings, timings: dict,
               extra_frames: list[np.ndarray] | None = None) -> dict:
    """Write the edited avatar (``result``: an :class:`~diffav.edit.ops.EditResult`) into ``out``.

    ``before``: (caption, maps) of the input avatars, for the report. ``extra_frames``: frames of
    ``length.gif`` (the length animation), if any. Returns {name: path}.
    """
    import time

    from diffav.render.outputs import write_animation

    set_backend()
    t0 = time.perf_counter()
    maps = result.maps
    avatar = build_avatar(body, maps)
    before_avatars = [(c, m, build_avatar(body, m)) for c, m in before]
    timings["assemble"] = round(time.perf_counter() - t0, 3)

    t0 = time.perf_counter()
    sheet = report_sheet(before_avatars, maps, avatar, film, "edited")
    frames = []
    if film.views > 0:
        frames = turntable(avatar, film.views, film.res, film.spp)
    timings["render"] = round(time.perf_counter() - t0, 3)

    t0 = time.perf_counter()
    out = ensure_writable_dir(out)
    paths = write_outputs(out, avatar, completion_of(maps), partial_of(maps), maps.fit)

    paths["report"] = write_png(out / "report.png", sheet)
    if frames:
        paths["turntable"] = write_animation(out / "turntable.gif", frames, fps=12)
    if extra_frames:
        paths["length_animation"] = write_animation(out / "length.gif", extra_frames, fps=8)
    timings["write"] = round(time.perf_counter() - t0, 3)
    paths["edit"] = write_json(out / "edit.json", {**result.info, "inputs": [m.source for _, m in before],
                                                   "changed_texels": int(result.changed.sum()), "timings_s": timings})
    return {k: str(v) for k, v in paths.items()}


@dataclass
class _Partial:
    """What :func:`~diffav.photo.pipeline.write_outputs` reads of the partial maps."""

    texture: np.ndarray
    visibility: np.ndarray
    segmentation: np.ndarray


def partial_of(maps: AvatarMaps) -> _Partial:
    return _Partial(maps.partial_texture, maps.visibility, maps.partial_segmentation)
