"""Avatars of generated subjects, with their ground truth: what the edit tests, the edit
benchmark and the README pictures run on (a photo job per subject would take minutes).

The subject is painted in UV space (:func:`~diffav.edit.length_pairs.subject_variants`); the
partial maps are what a frontal camera would see (texels whose rest-pose normal faces +Z); the
completed maps are the ground truth (``oracle``) or the networks' completion of the partial maps.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from diffav.avatar.assemble import upsample_texture
from diffav.body.anny_body import PHENOTYPES
from diffav.edit.folder import AvatarMaps
from diffav.edit.length_pairs import subject_variants
from diffav.edit.texels import texel_surface
from diffav.edit.writer import build_avatar, completion_of, partial_of
from diffav.io.atomic import ensure_writable_dir
from diffav.photo.pipeline import write_outputs

# Texels whose rest normal has at least this +Z component count as seen by the frontal camera.
FRONT_COSINE = 0.25


@dataclass
class SyntheticAvatar:
    """maps: the avatar's maps. lengths: (sleeve, legs) of its outfit. truth_texture (R, R, 3)
    uint8 and truth_segmentation (R, R) uint8: its ground-truth maps. folder: where it was
    written (None: in memory only)."""

    maps: AvatarMaps
    lengths: tuple[float, float]
    truth_texture: np.ndarray
    truth_segmentation: np.ndarray
    folder: Path | None = None


def synthetic_avatar(body, completer, seed: int, index: int, oracle: bool = True, texture_size: int = 256,
                     lengths: tuple[float, float] | None = None) -> SyntheticAvatar:
    """Subject ``index`` of ``seed`` (at ``lengths`` (sleeve, legs) when given) as avatar maps at
    the completer's UV resolution, in the rest pose; its export texture is the completed texture upsampled."""
    r = completer.uv_res
    variants, shape = subject_variants(body, seed, index, r, [lengths] if lengths else [])
    ln, tex8, seg8 = variants[-1]
    ts = texel_surface(body, r, shape)
    vis = np.zeros((r, r), bool)
    vis[ts.mask] = ts.points.normals[:, 2] > FRONT_COSINE
    tex = tex8.astype(np.float32) / 255
    seg = seg8.astype(np.int64)
    ptex, pseg = tex * vis[..., None], seg * vis
    if oracle:
        c = completer.with_maps(torch.from_numpy(tex.transpose(2, 0, 1).copy()), torch.from_numpy(seg))
        ctex = tex
    else:
        c = completer.complete(torch.from_numpy(ptex.transpose(2, 0, 1).copy()), torch.from_numpy(vis.astype(np.float32)),
                               torch.from_numpy(pseg))
        # As texture.png stores it: 8 bits.
        ctex = np.round(c.texture.permute(1, 2, 0).numpy() * 255).astype(np.float32) / 255
    fit = {"format": "diffav-synthetic-fit-1", "subject": {"seed": int(seed), "index": int(index)},
           "pose": body.rest_pose(1)[0].cpu().numpy().astype(np.float64).round(6).tolist(),
           "shape": {k: float(v) for k, v in zip(PHENOTYPES, shape)}}
    maps = AvatarMaps(texture=ctex, segmentation=c.segmentation.numpy().astype(np.int64),
                      displacement=c.displacement.permute(1, 2, 0).numpy().astype(np.float32),
                      partial_texture=ptex, partial_segmentation=pseg, visibility=vis,
                      export_texture=np.round(upsample_texture(ctex, texture_size, ts.mask) * 255).astype(np.float32) / 255,
                      fit=fit, source=f"synthetic subject {index} of seed {seed}")
    return SyntheticAvatar(maps, tuple(float(x) for x in ln), tex8, seg8)


def write_synthetic_avatar(out: str | Path, body, completer, seed: int, index: int, oracle: bool = True,
                           texture_size: int = 256, lengths: tuple[float, float] | None = None) -> SyntheticAvatar:
    """:func:`synthetic_avatar`, written as the avatar folder ``out`` (what ``diffav avatar`` writes)."""
    from dataclasses import replace

    s = synthetic_avatar(body, completer, seed, index, oracle, texture_size, lengths)
    folder = ensure_writable_dir(out)
    write_outputs(folder, build_avatar(body, s.maps), completion_of(s.maps), partial_of(s.maps), s.maps.fit)
    return replace(s, maps=replace(s.maps, source=str(folder)), folder=folder)
