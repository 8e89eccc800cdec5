"""The avatar in motion: a turntable, reposing (into a pose file, one of Anny's shipped poses, or
Anny's shipped walk cycle through :mod:`diffav.anim.walkcycle`) and reshaping (phenotype
changes), each a short GIF or MP4.

Reposing and reshaping go through the body model: the avatar's clothing offsets live in the rest
pose, so ``body(pose, shape, offsets)`` carries them along like skin. A new shape re-decodes the
displacement map in that shape's own surface frames (the map is local, the offsets are not).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from diffav.anim.pose import (  # noqa: F401  (re-exports: the pose files are the body's, see diffav.anim)
    REPOSE_FRAMES,
    blender_euler_xyz,
    load_pose_frames,
    mpfb_pose,
    shipped_poses,
    walk_cycle,
)
from diffav.avatar.assemble import avatar_render_mesh
from diffav.body.anny_body import PHENOTYPES
from diffav.body.posing import facing_yaw
from diffav.errors import InputError
from diffav.fit.skinning import posed_vertices
from diffav.io.images import to_uint8
from diffav.photo.flat import FlatView
from diffav.render.camera import orbit_camera
from diffav.render.framing import framing
from diffav.uv.displacement import decode_displacement

RESHAPE_FRAMES = 16


def parse_reshape(spec: str) -> dict[str, float]:
    """``'weight=0.9,height=0.3'`` -> {phenotype: target in [0, 1]}."""
    out = {}
    for item in spec.split(","):
        if not item.strip():
            continue
        name, _, value = item.partition("=")
        name = name.strip()
        if name not in PHENOTYPES:
            raise InputError(f"--reshape: unknown phenotype {name!r}; choose from {', '.join(PHENOTYPES)}")
        try:
            v = float(value)
        except ValueError:
            raise InputError(f"--reshape: {item.strip()!r} needs a number in [0, 1] (NAME=VALUE)") from None
        if not 0.0 <= v <= 1.0:
            raise InputError(f"--reshape: {name} must be in [0, 1], got {v}")
        out[name] = v
    if not out:
        raise InputError("--reshape: give at least one NAME=VALUE, e.g. weight=0.8")
    return out


def _blend(a: np.ndarray, b: np.ndarray, frames: int) -> np.ndarray:
    """There and back: (frames, ...) from a to b and back to a, eased."""
    w = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(frames) / frames)
    return np.stack([(1 - x) * a + x * b for x in w])


class AvatarFilm:
    """Renders the avatar mesh, its vertices changing, under even light on grey."""

    def __init__(self, avatar, res: int, spp: int):
        self.mesh, self.split = avatar_render_mesh(avatar)
        lo, hi = avatar.vertices.min(0), avatar.vertices.max(0)
        self.rig = replace(framing(lo - 0.03, hi + 0.03, fov=40.0), elevation=0.1)
        self.view = FlatView([self.mesh], orbit_camera(0.0, res, res, self.rig, "front"), (0.6, 0.6, 0.6), spp)

    def set_vertices(self, vertices: np.ndarray) -> None:
        self.view.set_vertices(self.mesh.name, vertices[self.split.vertex_index])

    def frame(self, camera, seed: int = 0) -> np.ndarray:
        return to_uint8(self.view.render(camera, seed))


def turntable(avatar, views: int, res: int, spp: int, film: AvatarFilm | None = None) -> list[np.ndarray]:
    """``views`` frames of a full turn, starting at the avatar's front, slightly from above.

    Args:
        film: the avatar's :class:`AvatarFilm` at ``res`` and ``spp`` when one is built already
            (its vertices the avatar's); None: built here.
    """
    film = film or AvatarFilm(avatar, res, spp)
    yaw0 = facing_yaw(avatar.pose[0])
    cams = [orbit_camera(yaw0 + 2 * math.pi * i / views, res, res, replace(film.rig, elevation=0.15), f"turntable_{i:03d}") for i in range(views)]
    return [film.frame(c, seed=i) for i, c in enumerate(cams)]


@torch.no_grad()
def avatar_vertices(body, avatar, poses: np.ndarray, shapes: np.ndarray | None = None) -> list[np.ndarray]:
    """(V, 3) float32 world vertices of the avatar, clothing offsets included, for each pose
    (N, J, 3) (and shape (N, S); the avatar's when None): ``body(pose, shape, offsets).vertices``
    through :func:`diffav.fit.skinning.posed_vertices` (one skinning instead of forward's two)."""
    faces, uv, uvf = body.faces.cpu().numpy(), body.uv.cpu().numpy(), body.uv_faces.cpu().numpy()
    out = []
    disp = torch.from_numpy(avatar.displacement)
    for i, pose in enumerate(poses):
        shape = torch.from_numpy((shapes[i] if shapes is not None else avatar.shape).astype(np.float32))[None].to(body.dtype)
        offsets = torch.from_numpy(avatar.offsets)[None].to(body.dtype)
        if shapes is not None:
            bare = body(shape=shape).rest_vertices[0]
            offsets = decode_displacement(disp.to(bare.dtype), bare, faces, uv, uvf)[None]
        v = posed_vertices(body, torch.from_numpy(pose)[None].to(body.dtype), shape, offsets)[0]
        out.append(v.cpu().numpy().astype(np.float32))
    return out


def film_frames(avatar, vertex_list: list[np.ndarray], res: int, spp: int) -> list[np.ndarray]:
    film = AvatarFilm(avatar, res, spp)
    yaw0 = facing_yaw(avatar.pose[0])
    cam = orbit_camera(yaw0 + math.radians(25.0), res, res, film.rig, "film")
    frames = []
    for i, v in enumerate(vertex_list):
        film.set_vertices(v)
        frames.append(film.frame(cam, seed=i))
    return frames


def animations(out: Path, body, avatar, cfg, film: AvatarFilm | None = None) -> dict[str, Path]:
    """Write the turntable and, when asked for, the reposing and reshaping animations.

    Args:
        film: the avatar's :class:`AvatarFilm` (``cfg.turntable_res``, ``cfg.spp``) for the
            turntable, when the caller renders more views of it (the report does); None: built here.
    """
    from diffav.render.outputs import write_animation

    ext = f".{cfg.animation}"
    paths = {}
    if cfg.views > 0:
        frames = turntable(avatar, cfg.views, cfg.turntable_res, cfg.spp, film)
        paths["turntable"] = write_animation(out / f"turntable{ext}", frames, fps=12)
    if cfg.repose:
        if cfg.repose == "walk":
            from diffav.anim.walkcycle import shipped_walk_cycles, walk_poses

            # Anny's own MPFB2 walk cycle when it ships one; the procedural walk otherwise.
            if shipped_walk_cycles():
                poses = walk_poses(body, avatar.pose, REPOSE_FRAMES, shape=avatar.shape)
            else:
                poses = walk_cycle(body, avatar.pose)
        else:
            target = load_pose_frames(cfg.repose, body, avatar.shape)
            if len(target) == 1:
                target = target.copy()
                target[0, 0] = avatar.pose[0]  # a pose file's global orientation would turn the avatar away
                poses = _blend(avatar.pose, target[0], REPOSE_FRAMES)
            else:
                poses = target
        verts = avatar_vertices(body, avatar, poses)
        paths["repose"] = write_animation(out / f"repose{ext}", film_frames(avatar, verts, cfg.turntable_res, cfg.spp), fps=8)
    if cfg.reshape:
        target = avatar.shape.copy()
        for k, v in parse_reshape(cfg.reshape).items():
            target[PHENOTYPES.index(k)] = v
        shapes = _blend(avatar.shape, target, RESHAPE_FRAMES)
        verts = avatar_vertices(body, avatar, np.repeat(avatar.pose[None], RESHAPE_FRAMES, 0), shapes)
        paths["reshape"] = write_animation(out / f"reshape{ext}", film_frames(avatar, verts, cfg.turntable_res, cfg.spp), fps=8)
    return paths
