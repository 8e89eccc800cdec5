"""A structural prior for texture completion: every unseen texel copies a seen texel of its own
garment, chosen by the body's structure rather than learnt.

For each unseen layout texel, in order:

1. its 3D mirror (front/back, then left/right, then both; :mod:`diffav.uv.mirror`) when the
   photo saw that mirror texel and it carries the same label: in Anny's layout the back lies at
   the island's outer edges, far in UV from the front it mirrors;
2. else the nearest seen texel of the same label, within ``max_nearest``: along the body (3D
   rest-pose distance, when texel ``positions`` are given) or in UV (a Euclidean distance
   transform per label);
3. else the label's robust (per-channel median) colour over its seen texels; grey when the
   photo saw none of the label.

Copying, not blending, keeps the photo's colours and its texture statistics (a print's two colours
stay two colours); the labels keep one garment's colours off another. Seen texels keep their
colours exactly.

Measured on subjects 0-11 of seed 0 (``diffav.data.synth``) at 128², from the exact visibility of
a yaw-0 384² view (35 % of the layout seen) and the ground-truth segmentation as the completed
labels: mean L1 on the unseen texels 0.064 (the mirror baseline 0.101, the per-part mean 0.129);
the nearest texel found along the body (``positions``) gave 0.073, so UV is the default; over
``max_nearest`` 0.01 / 0.03 / 0.06 / 0.1 / 0.2 / 2 the L1 was 0.067 / 0.066 / 0.064 / 0.065 /
0.069 / 0.068. With its labels from the mirror label fill instead (``complete_with("prior")``
in :mod:`diffav.completion.baselines`) it gave 0.097, against Telea 0.104, mirror 0.101 and the
per-part mean 0.129. Runtime 0.04-0.11 s at 128² and about 1.0 s at 512² (2 shared cores, load
average about 9).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from diffav.body import default_body
from diffav.uv.mirror import REFLECTIONS, MirrorMaps, texel_positions

# The colour an unseen texel gets when nothing at all was seen (no evidence to spread).
NO_EVIDENCE_GREY = 0.5

# Where each texel's colour came from (``structural_prior(..., return_source=True)``): off the
# layout, seen, its 3D mirror, the nearest seen same-label texel, the label's median, or grey
# (the photo saw none of the label). The learned completion (:mod:`diffav.completion.residual`)
# reads it to learn when a copy is wrong.
PRIOR_SOURCES: tuple[str, ...] = ("off", "seen", "mirror", "nearest", "median", "grey")

# Farthest a nearest-texel copy may come from: along the body (metres) ...
MAX_NEAREST_M = 0.15
# ... or in UV, as a fraction of the map side (so the same at every resolution).
MAX_NEAREST_UV = 0.06


def _check(partial_texture, seen, segmentation, layout, mirror: MirrorMaps):
    tex = np.asarray(partial_texture, np.float32)
    if tex.ndim != 3 or tex.shape[2] != 3:
        raise ValueError(f"partial_texture must be (H, W, 3), got {tex.shape}")
    hw = tex.shape[:2]
    seen, seg, layout = np.asarray(seen, bool), np.asarray(segmentation).astype(np.int64), np.asarray(layout, bool)
    for name, a in (("seen", seen), ("segmentation", seg), ("layout", layout)):
        if a.shape != hw:
            raise ValueError(f"{name} must be {hw}, got {a.shape}")
    if tuple(mirror.resolution) != hw:
        raise ValueError(f"mirror maps are {mirror.resolution[0]}x{mirror.resolution[1]} but the texture is {hw[0]}x{hw[1]}")
    return tex, seen, seg, layout


def mirror_sources(seen, segmentation, mirror: MirrorMaps, max_distance: float = 0.04) -> np.ndarray:
    """(H * W,) int64 flat index of each texel's seen, same-label 3D mirror (the first of
    :data:`diffav.uv.mirror.REFLECTIONS` that qualifies), -1 where none does.

    seen (H, W) bool (seen and on the layout), segmentation (H, W) int; a mirror further than
    ``max_distance`` metres from the reflected point (an asymmetric spot) does not count.
    """
    seen_f = np.asarray(seen, bool).reshape(-1)
    seg_f = np.asarray(segmentation).reshape(-1)
    src = np.full(seen_f.size, -1, np.int64)
    for k in range(len(REFLECTIONS)):
        idx = mirror.index[k]
        m = np.maximum(idx, 0)
        ok = (src < 0) & (idx >= 0) & (mirror.distance[k] <= max_distance) & seen_f[m] & (seg_f[m] == seg_f)
        src[ok] = idx[ok]
    src[seen_f] = -1  # a seen texel is its own source
    return src


def _nearest_uv(have: np.ndarray, todo: np.ndarray, max_texels: float) -> tuple[np.ndarray, np.ndarray]:
    """For the texels of ``todo`` (H, W) bool: (flat index of the nearest ``have`` texel, (N,)
    int64; whether it is within ``max_texels``, (N,) bool)."""
    from scipy.ndimage import distance_transform_edt

    dist, (rows, cols) = distance_transform_edt(~have, return_indices=True)
    w = have.shape[1]
    return (rows * w + cols)[todo], dist[todo] <= max_texels


def _nearest_3d(have: np.ndarray, todo: np.ndarray, positions: np.ndarray, max_m: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_nearest_uv` with distances between the texels' 3D points ``positions`` (H * W, 3)."""
    from scipy.spatial import cKDTree

    src = np.flatnonzero(have)
    d, j = cKDTree(positions[src]).query(positions[np.flatnonzero(todo)], distance_upper_bound=max_m)
    ok = np.isfinite(d)
    return src[np.minimum(j, src.size - 1)], ok


def structural_prior(
    partial_texture,
    seen,
    segmentation,
    mirror: MirrorMaps,
    layout,
    positions=None,
    max_mirror_distance: float = 0.04,
    max_nearest: float | None = None,
    sources=None,
    return_source: bool = False,
):
    """Complete a partial texture from its own seen texels (see the module docstring).

    Args:
        partial_texture: (H, W, 3) float colours (sRGB in [0, 1] as the networks see them);
            only the seen texels are read.
        seen: (H, W) bool texels the photo saw (texels off the layout are not used as sources).
        segmentation: (H, W) int completed garment labels (every layout texel labelled).
        mirror: the body's mirror maps at (H, W) (``UVContext.mirror``).
        layout: (H, W) bool texels of the body's UV layout.
        positions: optional (H, W, 3) rest-pose surface point of every texel, metres
            (:func:`body_texel_positions`); with it the nearest seen texel is found along the
            body instead of in UV, so island cuts (the spine, the limbs' inner seams) do not
            separate neighbours.
        max_mirror_distance: metres, see :func:`mirror_sources`.
        max_nearest: farthest nearest-texel copy: metres with ``positions``, else a fraction of
            the map side; None for :data:`MAX_NEAREST_M` / :data:`MAX_NEAREST_UV`.
        sources: optional (H, W) bool, the seen texels that may be copied (None: all seen layout
            texels). A seen texel left out keeps its colour but is neither mirrored, nor copied as
            the nearest, nor counted in its label's median: a chest print must not reach the back.
        return_source: also return where each texel's colour came from.

    Returns:
        (H, W, 3) float32: seen layout texels unchanged, every unseen layout texel filled,
        texels off the layout as given; with ``return_source``, the pair (that, (H, W) int8
        index into :data:`PRIOR_SOURCES`).
    """
    tex, seen, seg, layout = _check(partial_texture, seen, segmentation, layout, mirror)
    h, w = seg.shape
    src_ok = seen & layout
    if sources is not None:
        if np.shape(sources) != (h, w):
            raise ValueError(f"sources must be {(h, w)}, got {np.shape(sources)}")
        src_ok &= np.asarray(sources, bool)
    out = tex.copy()
    flat_tex, flat_out = tex.reshape(-1, 3), out.reshape(-1, 3)
    todo = (layout & ~seen).reshape(-1)
    code = np.where((layout & seen).reshape(-1), 1, 0).astype(np.int8)  # PRIOR_SOURCES: off / seen

    msrc = mirror_sources(src_ok, seg, mirror, max_mirror_distance)
    hit = todo & (msrc >= 0)
    flat_out[hit] = flat_tex[msrc[hit]]
    code[hit] = 2
    todo &= ~hit

    pos = None if positions is None else np.asarray(positions, np.float64).reshape(-1, 3)
    if pos is not None and pos.shape[0] != h * w:
        raise ValueError(f"positions must be ({h}, {w}, 3), got {np.shape(positions)}")
    limit = max_nearest if max_nearest is not None else (MAX_NEAREST_M if pos is not None else MAX_NEAREST_UV)
    seg_f = seg.reshape(-1)
    src_f = src_ok.reshape(-1)
    for label in np.unique(seg_f[todo]):
        mine = todo & (seg_f == label)
        have = src_f & (seg_f == label)
        if not have.any():
            flat_out[mine] = NO_EVIDENCE_GREY
            code[mine] = 5
            continue
        if pos is None:
            idx, near = _nearest_uv(have.reshape(h, w), mine.reshape(h, w), limit * max(h, w))
        else:
            idx, near = _nearest_3d(have, mine, pos, limit)
        fill = np.flatnonzero(mine)
        flat_out[fill[near]] = flat_tex[idx[near]]
        flat_out[fill[~near]] = np.median(flat_tex[have], axis=0)
        code[fill] = np.where(near, 3, 4)
    return (out, code.reshape(h, w)) if return_source else out


@lru_cache(maxsize=4)
def body_texel_positions(resolution: int) -> np.ndarray:
    """(R, R, 3) float32 rest-pose surface point of each texel of the default body (Anny),
    metres, zero off the layout; cached. For :func:`structural_prior`'s ``positions``."""
    import torch

    body = default_body()
    with torch.no_grad():
        rest = body().rest_vertices[0]
    pos, _ = texel_positions(rest.cpu().numpy(), body.faces.cpu().numpy(), body.uv.cpu().numpy(), body.uv_faces.cpu().numpy(), resolution)
    pos.setflags(write=False)
    return pos
