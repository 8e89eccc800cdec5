"""The learned completion (``--completion learned``, issue 26): the structural prior corrected by a
network with global context (:mod:`diffav.completion.residual_generator`), trained as the
``texture_residual`` stage (preset ``texture-residual``).

What it sees per texel (:func:`diffav.completion.stages.residual_input`): the partial texture and
its visibility, the completed labels (one-hot), the prior's colour and which source the prior
took it from (its own seen colour, the 3D mirror, the nearest seen texel of the label, the label's
median, or grey; :data:`diffav.completion.prior.PRIOR_SOURCES`), and where the texel lies in UV.
The labels are the shipped segmentation network's completion with every seen label kept
(:func:`diffav.completion.prior_texture.seen_labels`), in training as at inference.

A prior costs 0.05-0.3 s per sample on the shared CPU, so a training run computes the maps of its
dataset once (:func:`dataset_residual_maps`) and caches them in the run folder.
"""

from __future__ import annotations

import hashlib
import logging
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from diffav.completion.context import UVContext
from diffav.completion.model import StageModel, shipped_models_dir
from diffav.completion.prior import structural_prior
from diffav.completion.prior_texture import seen_labels
from diffav.completion.stages import (
    decode_output,
    residual_input,
    segmentation_input,
)
from diffav.errors import InputError

log = logging.getLogger("diffav.train")

STAGE = "texture_residual"
RESIDUAL_FILE = f"{STAGE}.safetensors"
# Bumped whenever what residual_maps computes changes, so a cache of older maps is not reused.
MAPS_VERSION = "residual-maps-1"
SEGMENTATIONS = ("network", "gt")


def residual_maps(partial_texture, seen, labels, ctx: UVContext) -> tuple[np.ndarray, np.ndarray]:
    """The prior and its sources: (R, R, 3) sRGB partial in [0, 1], (R, R) bool seen, (R, R)
    completed labels -> ((R, R, 3) float32 prior in [0, 1], grey off the layout; (R, R) int8
    source, an index into :data:`~diffav.completion.prior.PRIOR_SOURCES`)."""
    seen = np.asarray(seen, bool) & ctx.layout
    prior, source = structural_prior(np.clip(np.asarray(partial_texture, np.float32), 0, 1), seen, labels, ctx.mirror, ctx.layout,
                                     return_source=True)
    prior[~ctx.layout] = 0.5
    return np.clip(prior, 0, 1).astype(np.float32), source


@torch.no_grad()
def compute_residual_maps(data: dict[str, torch.Tensor], ctx: UVContext, segmentation: str = "network",
                          segmentation_model: StageModel | None = None, progress: bool = True) -> dict[str, torch.Tensor]:
    """Every sample's labels, prior and prior sources. data holds partial_texture (N, 3, R, R),
    visibility (N, 1, R, R), partial_segmentation (N, R, R) and, for ``segmentation="gt"``,
    gt_segmentation (N, R, R) -> {"labels": (N, R, R) uint8, "prior": (N, 3, R, R) float16,
    "prior_source": (N, R, R) uint8}. "network" labels are the shipped segmentation network's
    completion of the partial labels with the seen labels kept (what inference has); "gt" the
    ground truth with the seen labels kept (the shipped network works at 128² only)."""
    from tqdm import tqdm

    if segmentation not in SEGMENTATIONS:
        raise InputError(f"prior segmentation must be one of {', '.join(SEGMENTATIONS)}, got {segmentation!r}")
    n, r = data["partial_texture"].shape[0], ctx.resolution
    if segmentation == "network" and segmentation_model is None:
        segmentation_model = StageModel.load(shipped_models_dir() / "segmentation.safetensors", "segmentation")
    if segmentation == "network" and segmentation_model.uv_res != r:
        raise InputError(f"the segmentation network works at {segmentation_model.uv_res}² UV but the dataset is at "
                         f"{r}²; compute the maps with the ground-truth labels (prior_segmentation=gt)")
    out = {"labels": torch.empty((n, r, r), dtype=torch.uint8), "prior": torch.empty((n, 3, r, r), dtype=torch.float16),
           "prior_source": torch.empty((n, r, r), dtype=torch.uint8)}
    for i in tqdm(range(n), desc=f"priors ({segmentation} labels)", disable=not progress, leave=False):
        vis = data["visibility"][i:i + 1].float()
        seen = vis[0, 0].numpy() > 0.5
        plab = data["partial_segmentation"][i:i + 1]
        if segmentation == "gt":
            full = data["gt_segmentation"][i].numpy()
        else:
            full = decode_output("segmentation", segmentation_model.run(segmentation_input(plab, vis, ctx)), ctx)["segmentation"][0].numpy()
        labels = seen_labels(full, plab[0].numpy(), seen, ctx.layout)
        prior, source = residual_maps(data["partial_texture"][i].float().permute(1, 2, 0).numpy(), seen, labels, ctx)
        out["labels"][i] = torch.from_numpy(labels.astype(np.uint8))
        out["prior"][i] = torch.from_numpy(prior).permute(2, 0, 1).half()
        out["prior_source"][i] = torch.from_numpy(source.astype(np.uint8))
    return out


def _cache_key(manifest: Path, segmentation: str) -> str:
    h = hashlib.sha256(Path(manifest).read_bytes())
    h.update(f"{MAPS_VERSION}/{segmentation}".encode())
    if segmentation == "network":
        h.update((shipped_models_dir() / "segmentation.safetensors").read_bytes())
    return h.hexdigest()[:16]


def dataset_residual_maps(data: dict[str, torch.Tensor], ctx: UVContext, manifest: Path, cache: Path | None,
                          segmentation: str = "network", progress: bool = True) -> dict[str, torch.Tensor]:
    """:func:`compute_residual_maps`, cached in ``cache`` (a .safetensors keyed by the manifest's
    bytes, :data:`MAPS_VERSION`, the label source and the segmentation network's weights)."""
    from safetensors import safe_open
    from safetensors.torch import save_file

    from diffav.io.atomic import atomic_path

    key = _cache_key(Path(manifest), segmentation)
    if cache is not None and Path(cache).is_file():
        with safe_open(str(cache), "pt") as f:
            if (f.metadata() or {}).get("key") == key:
                log.info("prior maps from %s", cache)
                return {k: f.get_tensor(k) for k in ("labels", "prior", "prior_source")}
    maps = compute_residual_maps(data, ctx, segmentation, progress=progress)
    if cache is not None:
        Path(cache).parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(cache) as tmp:
            save_file({k: v.contiguous() for k, v in maps.items()}, str(tmp),
                      metadata={"key": key, "segmentation": segmentation, "manifest": str(manifest)})
    return maps


# ------------------------------------------------------------------------------ inference

def load_residual_model(folder: str | Path | None = None) -> StageModel | None:
    """``texture_residual.safetensors`` of ``folder`` (default: the shipped models), or None when
    there is none. Read once per file version."""
    path = (Path(folder) if folder is not None else shipped_models_dir()) / RESIDUAL_FILE
    if not path.is_file():
        return None
    st = path.stat()
    return _load(str(path.resolve()), st.st_mtime_ns, st.st_size)


@lru_cache(maxsize=2)
def _load(path: str, mtime_ns: int, size: int) -> StageModel:
    return StageModel.load(path, STAGE)


@torch.no_grad()
def learned_texture(model: StageModel, partial_texture, seen, labels, ctx: UVContext) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One subject: (R, R, 3) sRGB partial in [0, 1], (R, R) seen, (R, R) completed labels ->
    (texture (R, R, 3) float32 in [0, 1], gutter filled; the prior it corrected (R, R, 3); the
    prior's sources (R, R) int8)."""
    if model.uv_res != ctx.resolution:
        raise InputError(f"the {STAGE} model works at {model.uv_res}² UV, the completion at {ctx.resolution}²")
    seen = np.asarray(seen, bool) & ctx.layout
    prior, source = residual_maps(partial_texture, seen, labels, ctx)
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a))  # noqa: E731
    x = residual_input(t(np.asarray(partial_texture, np.float32)).permute(2, 0, 1)[None].clamp(0, 1), t(seen.astype(np.float32))[None, None],
                       t(prior).permute(2, 0, 1)[None], t(np.asarray(labels, np.int64))[None], t(source.astype(np.int64))[None], ctx)
    tex = decode_output(STAGE, model.run(x), ctx)["texture"][0]
    return tex.permute(1, 2, 0).numpy().astype(np.float32), prior, source


@torch.no_grad()
def learned_completion(completer, model: StageModel, partial_texture: torch.Tensor, visibility: torch.Tensor,
                       partial_segmentation: torch.Tensor, source: str = ""):
    """``--completion learned``: partial_texture (3, R, R) in [0, 1], visibility (R, R) or
    (1, R, R), partial labels (R, R) -> a :class:`~diffav.completion.model.Completion` whose
    labels are the segmentation network's with the seen labels kept, its texture the model's
    correction of the prior on them on the unseen texels and the photo's colours times a grey
    per-label gain on the seen ones, its ``photo_gain`` that gain (L, 3), its displacement the
    displacement network's on those labels.

    The model is trained against albedo, so on the seen texels its output is the photo without
    the photo's light; the photo's own colours, pasted there later at full resolution, get the
    gain that takes them to that level (guided's :func:`~diffav.completion.guided.label_gains`,
    target "seen"), so the seen and the invented texels of a garment meet without a seam."""
    from diffav.completion.guided import GuideConfig, apply_gain, label_gains

    net = completer.complete(partial_texture, visibility, partial_segmentation, source=source, displacement=False)
    ctx = completer.ctx
    part = partial_texture.detach().float().permute(1, 2, 0).numpy()
    seen = (visibility.detach().float().reshape(ctx.resolution, ctx.resolution).numpy() > 0.5) & ctx.layout
    labels = seen_labels(net.segmentation.numpy(), partial_segmentation.numpy(), seen, ctx.layout)
    tex, _, _ = learned_texture(model, part, seen, labels, ctx)
    gcfg = GuideConfig(prior_network=False)
    table = label_gains(tex, part, seen, labels, ctx.layout, ctx.num_labels, gcfg.min_seen, target="seen", pooled=gcfg.pooled_gains)
    tex[seen] = apply_gain(part, table[labels])[seen]
    return completer.with_maps(torch.from_numpy(tex).permute(2, 0, 1).contiguous(), torch.from_numpy(labels), photo_gain=table)
