"""The structural prior as the texture generator's input: the same maps in training (precomputed
once per dataset) and at inference (``--completion guided`` with ``GuideConfig.prior_network``).

The prior needs completed labels. At inference they are the completion's (guided's labels); in
training they are, by default, the shipped segmentation network's completion of the sample's
partial labels with the seen texels keeping their own (``segmentation="network"``, what the
network meets at inference), or the ground truth (``"gt"``). A prior costs 0.05-0.3 s on the
shared CPU: a training step must not pay it, so :func:`dataset_priors` computes a dataset's once
and caches them in the run folder.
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
from diffav.completion.stages import (
    decode_output,
    segmentation_input,
    texture_prior_input,
)
from diffav.errors import InputError
from diffav.io.atomic import atomic_path

log = logging.getLogger("diffav.train")

PRIOR_FILE = "texture_prior.safetensors"
SEGMENTATIONS = ("network", "gt")


def seen_labels(network_labels, partial_labels, seen, layout) -> np.ndarray:
    """(R, R) int64: the completed labels with every seen, labelled texel keeping the photo's
    (guided's rule 1), never background on the layout."""
    lab = np.where(layout, np.asarray(network_labels), 0).astype(np.int64)
    plab = np.asarray(partial_labels).astype(np.int64)
    have = np.asarray(seen, bool) & layout & (plab > 0)
    lab[have] = plab[have]
    lab[layout & (lab == 0)] = 1
    return lab


def texture_prior_maps(partial_texture, seen, labels, ctx: UVContext) -> np.ndarray:
    """The prior the generator sees: (R, R, 3) sRGB partial, (R, R) bool seen, (R, R) completed
    labels -> (R, R, 3) float32 in [0, 1], grey off the layout."""
    seen = np.asarray(seen, bool) & ctx.layout
    prior = structural_prior(np.clip(np.asarray(partial_texture, np.float32), 0, 1), seen, labels, ctx.mirror, ctx.layout)
    prior[~ctx.layout] = 0.5
    return np.clip(prior, 0, 1).astype(np.float32)


def _hwc(x: torch.Tensor) -> np.ndarray:
    return x.float().permute(1, 2, 0).numpy()


@torch.no_grad()
def compute_priors(data: dict[str, torch.Tensor], ctx: UVContext, segmentation: str = "network",
                   segmentation_model: StageModel | None = None, progress: bool = True) -> torch.Tensor:
    """Priors of every sample: data holds partial_texture (N, 3, R, R), visibility (N, 1, R, R)
    and partial_segmentation (N, R, R) ("network") or gt_segmentation (N, R, R) ("gt") ->
    (N, 3, R, R) float16."""
    from tqdm import tqdm

    if segmentation not in SEGMENTATIONS:
        raise InputError(f"prior segmentation must be one of {', '.join(SEGMENTATIONS)}, got {segmentation!r}")
    n = data["partial_texture"].shape[0]
    if segmentation == "network" and segmentation_model is None:
        segmentation_model = StageModel.load(shipped_models_dir() / "segmentation.safetensors", "segmentation")
    if segmentation == "network" and segmentation_model.uv_res != ctx.resolution:
        raise InputError(f"the segmentation network works at {segmentation_model.uv_res}² UV but the dataset is at "
                         f"{ctx.resolution}²; compute the priors with the ground-truth labels (prior_segmentation=gt)")
    out = torch.empty((n, 3, ctx.resolution, ctx.resolution), dtype=torch.float16)
    for i in tqdm(range(n), desc=f"priors ({segmentation} labels)", disable=not progress, leave=False):
        vis = data["visibility"][i:i + 1].float()
        if segmentation == "gt":
            labels = data["gt_segmentation"][i].numpy()
        else:
            plab = data["partial_segmentation"][i:i + 1]
            net = decode_output("segmentation", segmentation_model.run(segmentation_input(plab, vis, ctx)), ctx)["segmentation"][0]
            labels = seen_labels(net.numpy(), plab[0].numpy(), vis[0, 0].numpy() > 0.5, ctx.layout)
        prior = texture_prior_maps(_hwc(data["partial_texture"][i]), vis[0, 0].numpy() > 0.5, labels, ctx)
        out[i] = torch.from_numpy(prior).permute(2, 0, 1).half()
    return out


def _manifest_key(manifest: Path, segmentation: str) -> str:
    h = hashlib.sha256(manifest.read_bytes())
    h.update(segmentation.encode())
    if segmentation == "network":
        seg = shipped_models_dir() / "segmentation.safetensors"
        h.update(seg.read_bytes())
    return h.hexdigest()[:16]


def dataset_priors(data: dict[str, torch.Tensor], ctx: UVContext, manifest: Path, cache: Path | None,
                   segmentation: str = "network", progress: bool = True) -> torch.Tensor:
    """:func:`compute_priors`, cached in ``cache`` (a .safetensors keyed by the manifest's bytes,
    the label source and the segmentation network's weights) -> (N, 3, R, R) float16."""
    from safetensors import safe_open
    from safetensors.torch import save_file

    key = _manifest_key(Path(manifest), segmentation)
    if cache is not None and Path(cache).is_file():
        with safe_open(str(cache), "pt") as f:
            if (f.metadata() or {}).get("key") == key:
                log.info("priors from %s", cache)
                return f.get_tensor("prior")
    priors = compute_priors(data, ctx, segmentation, progress=progress)
    if cache is not None:
        Path(cache).parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(cache) as tmp:
            save_file({"prior": priors.contiguous()}, str(tmp), metadata={"key": key, "segmentation": segmentation,
                                                                           "manifest": str(manifest)})
    return priors


def load_prior_model(folder: str | Path | None = None) -> StageModel | None:
    """The prior-correcting texture generator ``texture_prior.safetensors`` of ``folder`` (default:
    the shipped models), or None when there is none. Read once per file version."""
    path = (Path(folder) if folder is not None else shipped_models_dir()) / PRIOR_FILE
    if not path.is_file():
        return None
    st = path.stat()
    return _load_model(str(path.resolve()), st.st_mtime_ns, st.st_size)


@lru_cache(maxsize=2)
def _load_model(path: str, mtime_ns: int, size: int) -> StageModel:
    return StageModel.load(path, "texture_prior")


@torch.no_grad()
def prior_network_texture(model: StageModel, partial_texture, seen, labels, ctx: UVContext) -> tuple[np.ndarray, np.ndarray]:
    """One subject through the generator: (R, R, 3) sRGB partial, (R, R) seen, (R, R) completed
    labels -> (its texture (R, R, 3) float32 in [0, 1], the prior it corrected (R, R, 3))."""
    if model.uv_res != ctx.resolution:
        raise InputError(f"the texture_prior model works at {model.uv_res}² UV, the completion at {ctx.resolution}²")
    seen = np.asarray(seen, bool) & ctx.layout
    prior = texture_prior_maps(partial_texture, seen, labels, ctx)
    chw = lambda a: torch.from_numpy(np.ascontiguousarray(a, np.float32)).permute(2, 0, 1)[None]  # noqa: E731
    x = texture_prior_input(chw(np.clip(partial_texture, 0, 1)), torch.from_numpy(seen.astype(np.float32))[None, None], chw(prior), ctx)
    tex = decode_output("texture_prior", model.run(x), ctx)["texture"][0]
    return _hwc(tex).astype(np.float32), prior

