"""Training one completion stage: WGAN-GP with a conditional patch critic plus the stage's
reconstruction terms, resumable checkpoints, TensorBoard, and data parallelism under torchrun.

Layout of a run folder ``OUT`` (all three stages may share one):

- ``OUT/<stage>.safetensors``: the generator, exported at every checkpoint (what
  :class:`~diffav.completion.model.Completer` loads);
- ``OUT/checkpoints/<stage>/last.pt``: generator, critic, optimisers and RNG states, for resume;
- ``OUT/tb/<stage>/``: TensorBoard scalars and image grids;
- ``OUT/<stage>.train.json``: the config and a summary (steps, wall time, last losses).

Data parallelism: under ``torchrun`` every process draws its own batches and gradients are
averaged with an all-reduce after each backward pass. DistributedDataParallel no longer stands in
the way: with torch 2.13 on gloo, a DDP-wrapped PatchCritic ran one critic step (three critic
forwards, the gradient penalty's double backward) and gave exactly the hand-averaged gradients.
Averaging by hand stays because the generator's loss runs through the critic too: under DDP that
backward would all-reduce the critic's gradients a second time per step unless every generator-step
call went through ``D.module``, and checkpoints would need the same unwrapping.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import torch

from diffav.completion.context import UVContext, body_context
from diffav.completion.model import FORMAT, StageModel, shipped_models_dir
from diffav.completion.prior_generator import (
    PriorGeneratorConfig,
    init_from_generator,
)
from diffav.completion.residual_generator import (
    ResidualGeneratorConfig,
    build_generator,
)
from diffav.completion.stages import (
    SPECS,
    check_stage,
    stage_input,
    stage_target,
    to_unit,
)
from diffav.errors import InputError
from diffav.nn import (
    CriticConfig,
    GeneratorConfig,
    PatchCritic,
    PerceptualLoss,
    dssim,
    gradient_penalty,
    l1_loss,
    wgan_critic_loss,
    wgan_generator_loss,
)
from diffav.nn.colour_loss import delta_e_loss

log = logging.getLogger("diffav.train")
CKPT_FORMAT = "diffav-train-1"


@dataclass(frozen=True)
class LossWeights:
    """lambda_1..4 of the paper: gan, l1, perceptual (texture only), dssim. 0 switches a term off.

    Attributes:
        gan: the WGAN generator loss (0: no critic is trained).
        l1: L1 on the layout's texels.
        perceptual: VGG-19 perceptual loss (texture only).
        dssim: (1 - MS-SSIM) / 2.
        delta_e: mean CIEDE2000 on the layout's texels (:func:`diffav.nn.colour_loss.delta_e_loss`;
            texture stages only), in ΔE00 units.
        gp: the critic's gradient penalty (WGAN-GP's lambda).
        drift: keeps critic scores near 0 (ProGAN's epsilon-drift); WGAN scores are otherwise unbounded.
    """

    gan: float = 1.0
    l1: float = 100.0
    perceptual: float = 0.0
    dssim: float = 0.0
    delta_e: float = 0.0
    gp: float = 10.0
    drift: float = 1e-3


@dataclass(frozen=True)
class TrainConfig:
    """One stage's training run.

    Attributes:
        stage: texture, segmentation or displacement.
        width: generator channels after the stem, doubled per downsampling (see :class:`~diffav.nn.GeneratorConfig`).
        n_down: generator stride-2 stages; the UV side must be divisible by 2**n_down.
        n_res: generator residual blocks at the bottleneck.
        norm: generator normalisation: instance, batch or none.
        critic_width: patch critic channels of its first layer.
        critic_layers: patch critic stride-2 stages.
        steps: generator updates in total (a resumed run continues to this count).
        max_minutes: stop (and checkpoint) after this much wall time in this invocation; 0: no limit.
        batch_size: per process.
        n_critic: critic updates per generator update.
        lr: Adam's learning rate, both networks.
        betas: Adam's betas, both networks (WGAN-GP's usual ones).
        weights: loss weights.
        vgg19: torchvision-format VGG-19 weights for the perceptual term (else DIFFAV_VGG19_WEIGHTS;
            without either the term is left out, with one log line).
        seed: initialisation and batch order.
        log_every: steps between TensorBoard scalars.
        image_every: steps between TensorBoard image grids.
        ckpt_every: steps between checkpoints (one is also written every ckpt_minutes and at the end).
        ckpt_minutes: minutes between checkpoints.
        threads: torch CPU threads (0: torch's default).
        global_block: texture_prior only: the generator's global-context block at the bottleneck
            (none, attention or ffc; :mod:`diffav.completion.prior_generator`).
        res_blocks: texture_residual only: the bottleneck's blocks, ffc (Fast Fourier Convolution
            blocks, a global receptive field) or conv (:mod:`diffav.completion.residual_generator`).
        prior_segmentation: texture_prior and texture_residual only: the labels the training priors are computed with,
            "network" (the shipped segmentation network's completion of the partial labels, as at
            inference) or "gt".
        init_from: a generator file (.safetensors) whose weights seed a new run where names and
            shapes allow (:func:`~diffav.completion.prior_generator.init_from_generator`);
            ``shipped:<stage>`` names a shipped model. Ignored when a checkpoint is resumed.
    """

    stage: str = "texture"
    width: int = 16
    n_down: int = 3
    n_res: int = 6
    norm: str = "instance"
    critic_width: int = 32
    critic_layers: int = 3
    steps: int = 2000
    max_minutes: float = 0.0
    batch_size: int = 8
    n_critic: int = 1
    lr: float = 2e-4
    betas: tuple[float, float] = (0.5, 0.9)
    weights: LossWeights = field(default_factory=LossWeights)
    vgg19: str | None = None
    seed: int = 0
    log_every: int = 10
    image_every: int = 200
    ckpt_every: int = 200
    ckpt_minutes: float = 5.0
    threads: int = 0
    global_block: str = "none"
    res_blocks: str = "ffc"
    prior_segmentation: str = "network"
    init_from: str | None = None

    def generator_config(self) -> GeneratorConfig:
        spec = SPECS[self.stage]
        if self.stage == "texture_residual":
            return ResidualGeneratorConfig(spec.in_channels, spec.out_channels, self.width, self.n_down, self.n_res, self.norm,
                                           global_block=self.global_block, res_blocks=self.res_blocks)
        if self.stage == "texture_prior":
            return PriorGeneratorConfig(spec.in_channels, spec.out_channels, self.width, self.n_down, self.n_res, self.norm,
                                        prior_channel=spec.in_channels - 3, global_block=self.global_block)
        return GeneratorConfig(spec.in_channels, spec.out_channels, self.width, self.n_down, self.n_res, self.norm, spec.out_activation)

    def critic_config(self) -> CriticConfig:
        spec = SPECS[self.stage]
        return CriticConfig(spec.in_channels, spec.out_channels, self.critic_width, self.critic_layers)

    def network_dict(self) -> dict:
        """The settings a checkpoint must share with a run that resumes it."""
        return {"stage": self.stage, "generator": asdict(self.generator_config()), "critic": asdict(self.critic_config())}


# ------------------------------------------------------------------------------ data

def load_stage_data(data: str | Path, stage: str, progress: bool = True, *, prior_cache: Path | None = None,
                    prior_segmentation: str = "network") -> dict[str, torch.Tensor]:
    """Read every sample of a built dataset that ``stage`` needs into memory.

    Returns tensors with a leading sample axis (N): partial_texture, visibility,
    partial_segmentation, gt_* as in :class:`~diffav.data.dataset.CompletionDataset`. The
    displacement stage keeps one sample per subject (its input, the full segmentation, does
    not depend on the view). The texture_prior stage also gets ``prior`` (N, 3, R, R), computed
    once with ``prior_segmentation`` labels and cached in ``prior_cache``
    (:func:`~diffav.completion.prior_texture.dataset_priors`); the texture_residual stage gets
    ``labels`` (N, R, R), ``prior`` (N, 3, R, R) and ``prior_source`` (N, R, R), cached the same
    way (:func:`~diffav.completion.residual.dataset_residual_maps`).
    """
    from tqdm import tqdm

    from diffav.completion.dataset import CompletionDataset

    data = Path(data)
    manifest = data / "manifest.jsonl" if data.is_dir() else data
    if not manifest.is_file():
        raise InputError(f"{manifest}: no dataset manifest (build one with 'diffav dataset build')")
    need = {
        "texture": ("partial_texture", "visibility", "gt_texture"),
        "segmentation": ("partial_segmentation", "visibility", "gt_segmentation"),
        "displacement": ("gt_segmentation", "gt_displacement"),
        "texture_prior": ("partial_texture", "visibility", "gt_texture", "partial_segmentation", "gt_segmentation"),
        "texture_residual": ("partial_texture", "visibility", "gt_texture", "partial_segmentation", "gt_segmentation"),
    }[check_stage(stage).name]
    ds = CompletionDataset(manifest, keys=need)
    index = list(range(len(ds)))
    if stage == "displacement":
        seen, index = set(), []
        for i, s in enumerate(ds.samples):
            if s.get("subject") not in seen:
                seen.add(s.get("subject"))
                index.append(i)
    if not index:
        raise InputError(f"{manifest}: the dataset has no samples")
    cols: dict[str, list] = {k: [] for k in need}
    for i in tqdm(index, desc=f"loading {stage} data", disable=not progress, leave=False):
        item = ds[i]
        for k in need:
            if k not in item:
                raise InputError(f"{manifest}: sample {i} ({ds.samples[i].get('subject')}) has no {k}; the {stage} stage needs ground truth")
            cols[k].append(item[k])
    out = {}
    for k, v in cols.items():
        t = torch.stack(v)
        out[k] = t.half() if t.is_floating_point() else t
    if stage == "texture_prior":
        from diffav.completion.prior_texture import dataset_priors

        ctx = body_context(int(out["partial_texture"].shape[-1]))
        out["prior"] = dataset_priors(out, ctx, manifest, prior_cache, prior_segmentation, progress)
        del out["partial_segmentation"], out["gt_segmentation"]  # only the prior needed them
    if stage == "texture_residual":
        from diffav.completion.residual import dataset_residual_maps

        ctx = body_context(int(out["partial_texture"].shape[-1]))
        out.update(dataset_residual_maps(out, ctx, manifest, prior_cache, prior_segmentation, progress))
        del out["partial_segmentation"], out["gt_segmentation"]  # only the maps needed them
    return out


# ------------------------------------------------------------------------------ distributed

@dataclass
class Dist:
    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed() -> Dist:
    """torchrun sets WORLD_SIZE/RANK; gloo on CPU, nccl on GPUs."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return Dist(dist.get_rank(), dist.get_world_size())


def _average_gradients(params, d: Dist) -> None:
    if d.world <= 1:
        return
    import torch.distributed as dist

    for p in params:
        if p.grad is not None:
            dist.all_reduce(p.grad)
            p.grad /= d.world


def _broadcast(module: torch.nn.Module, d: Dist) -> None:
    if d.world <= 1:
        return
    import torch.distributed as dist

    for t in module.state_dict().values():
        dist.broadcast(t, 0)


# ------------------------------------------------------------------------------ checkpoints

def checkpoint_path(out: Path, stage: str) -> Path:
    return out / "checkpoints" / stage / "last.pt"


def save_checkpoint(path: Path, state: dict) -> None:
    from diffav.io.atomic import atomic_path

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path: Path, cfg: TrainConfig) -> dict:
    """A checkpoint written by this trainer for the same stage and networks (weights_only load).

    Raises:
        InputError: unreadable/corrupt file, another stage, or different network settings.
    """
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 -- torch raises many types (EOFError, UnpicklingError, RuntimeError...) for bad files
        raise InputError(f"{path}: corrupt or unreadable checkpoint ({' '.join(str(exc).split())[:120]}); delete it to start over") from None
    if not isinstance(state, dict) or state.get("format") != CKPT_FORMAT:
        raise InputError(f"{path}: not a diffav training checkpoint")
    net = json.loads(state["network"])
    if net.get("stage") != cfg.stage:
        raise InputError(f"{path}: checkpoint of the {net.get('stage')} stage, but this run trains {cfg.stage}")
    if net != json.loads(json.dumps(cfg.network_dict())):
        raise InputError(f"{path}: checkpoint networks differ from this config ({net} vs {cfg.network_dict()}); use another --out or the same preset")
    return state


# ------------------------------------------------------------------------------ training

def _grid(stage: str, cond: torch.Tensor, fake: torch.Tensor, real: torch.Tensor, n: int = 4) -> torch.Tensor:
    """(3, 3 * R, n * R) image grid: input colours / output / target, for TensorBoard."""
    k = min(n, fake.shape[0])
    rows = [to_unit("texture", cond[:k, :3]), to_unit(stage, fake[:k]), to_unit(stage, real[:k])]
    return torch.cat([torch.cat(list(r.clamp(0, 1)), -1) for r in rows], -2)


def train_stage(cfg: TrainConfig, data: str | Path, out: str | Path, *, ctx: UVContext | None = None,
                progress: bool = True, dataset: dict[str, torch.Tensor] | None = None) -> dict:
    """Train (or resume) one stage. Returns the summary also written to ``OUT/<stage>.train.json``.

    Args:
        cfg: settings (see :class:`TrainConfig` and the presets in ``train/configs.py``).
        data: a folder made by ``diffav dataset build`` (or its manifest.jsonl).
        out: run folder; a checkpoint there for this stage is resumed.
        ctx: UV context (default: the default body's at the dataset's resolution).
        dataset: preloaded :func:`load_stage_data` output (tests).
    """
    from tqdm import tqdm

    check_stage(cfg.stage)
    d = init_distributed()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data_t = dataset if dataset is not None else load_stage_data(
        data, cfg.stage, progress and d.main, prior_cache=out / f"{cfg.stage}.priors.safetensors", prior_segmentation=cfg.prior_segmentation)
    n = next(iter(data_t.values())).shape[0]
    res = int(next(iter(data_t.values())).shape[-1])
    ctx = ctx if ctx is not None else body_context(res)
    if ctx.resolution != res:
        raise InputError(f"{data}: dataset is at {res}² UV but the context is {ctx.resolution}²")

    torch.manual_seed(cfg.seed)
    G, D = build_generator(cfg.generator_config()), PatchCritic(cfg.critic_config())
    G.check_size(res, res)
    opt_g = torch.optim.Adam(G.parameters(), cfg.lr, betas=cfg.betas)
    opt_d = torch.optim.Adam(D.parameters(), cfg.lr, betas=cfg.betas)
    # init_steps: the steps a same-stage generator given by init_from had (a committed fp16
    # export continued in a later session): exported as total_steps, so training adds up.
    step, elapsed_before, init_steps = 0, 0.0, 0
    ckpt = checkpoint_path(out, cfg.stage)
    if ckpt.is_file():
        state = load_checkpoint(ckpt, cfg)
        G.load_state_dict(state["G"])
        D.load_state_dict(state["D"])
        opt_g.load_state_dict(state["opt_g"])
        opt_d.load_state_dict(state["opt_d"])
        step, elapsed_before = int(state["step"]), float(state["elapsed"])
        init_steps = int(state.get("init_steps", 0))
        if d.main:
            log.warning("resuming %s from step %d (%s)", cfg.stage, step, ckpt)
    elif cfg.init_from:
        init_steps = _initialise(G, cfg.init_from, cfg.stage, d)
    _broadcast(G, d)
    _broadcast(D, d)

    w = cfg.weights
    textured = cfg.stage in ("texture", "texture_prior", "texture_residual")
    perceptual = PerceptualLoss(cfg.vgg19) if (textured and w.perceptual > 0) else None
    if perceptual is not None and not perceptual.enabled:
        perceptual = None
    layout = ctx.layout_tensor()[None]
    writer = _tensorboard(out / "tb" / cfg.stage) if d.main else None
    if step:
        # Restored only now, after everything above that draws from torch's generator (building
        # the VGG-19 of the perceptual term initialises its layers at random before loading its
        # weights): the gradient penalty's draws then continue exactly where the checkpoint left
        # them, and a resumed run is bit for bit the uninterrupted one.
        torch.set_rng_state(state["torch_rng"])

    t0 = time.perf_counter()
    last_ckpt = t0
    losses: dict[str, float] = {}
    bar = tqdm(total=cfg.steps, initial=step, desc=f"train {cfg.stage}", disable=not (progress and d.main), dynamic_ncols=True)

    def batch(k: int):
        # Seeded by (seed, step, critic iteration, rank) alone: a resumed run draws the same
        # batches as an uninterrupted one, and every process draws different ones.
        g = torch.Generator().manual_seed(((cfg.seed * 1_000_003 + step) * 16 + k) * 4096 + d.rank)
        idx = torch.randint(0, n, (cfg.batch_size,), generator=g)
        b = {k: (v[idx].float() if v.is_floating_point() else v[idx]) for k, v in data_t.items()}
        return stage_input(cfg.stage, b, ctx), stage_target(cfg.stage, b, ctx)

    def checkpoint():
        nonlocal last_ckpt
        if not d.main:
            return
        save_checkpoint(ckpt, {
            "format": CKPT_FORMAT, "network": json.dumps(cfg.network_dict()), "config": json.dumps(asdict(cfg)),
            "step": step, "elapsed": elapsed_before + time.perf_counter() - t0, "init_steps": init_steps,
            "G": G.state_dict(), "D": D.state_dict(), "opt_g": opt_g.state_dict(), "opt_d": opt_d.state_dict(),
            "torch_rng": torch.get_rng_state(),
        })
        export(step)
        last_ckpt = time.perf_counter()

    def export(at: int):
        meta = {"steps": at, "total_steps": init_steps + at, "wall_time_s": round(elapsed_before + time.perf_counter() - t0, 1), "data": str(data),
                "samples": n, "uv_res": res, "processes": d.world, "config": asdict(cfg), "last_losses": losses}
        StageModel(cfg.stage, res, G, meta).save(out / f"{cfg.stage}.safetensors")

    stopped_early = False
    try:
        while step < cfg.steps:
            if cfg.max_minutes and time.perf_counter() - t0 > cfg.max_minutes * 60:
                stopped_early = True
                break
            G.train()
            D.train()
            for k in range(max(1, cfg.n_critic)):
                cond, real = batch(k)
                with torch.no_grad():
                    fake = G(cond)
                fake = layout * fake + (1 - layout) * real  # the critic judges the layout only
                if w.gan > 0:
                    rs, fs = D(cond, real), D(cond, fake)
                    loss_d = wgan_critic_loss(rs, fs) + gradient_penalty(D, cond, real, fake, w.gp) + w.drift * (rs**2).mean()
                    opt_d.zero_grad(set_to_none=True)
                    loss_d.backward()
                    _average_gradients(D.parameters(), d)
                    opt_d.step()
                    losses["critic"] = float(loss_d.detach())
            fake_raw = G(cond)
            fake = layout * fake_raw + (1 - layout) * real
            terms = {"l1": l1_loss(fake_raw, real, layout)}
            if w.gan > 0:
                terms["gan"] = wgan_generator_loss(D(cond, fake))
            if w.dssim > 0:
                terms["dssim"] = dssim(to_unit(cfg.stage, fake), to_unit(cfg.stage, real))
            if perceptual is not None:
                terms["perceptual"] = perceptual(fake, real)
            if w.delta_e > 0 and textured:
                terms["delta_e"] = delta_e_loss(fake_raw, real, layout)
            loss_g = sum(getattr(w, k) * v for k, v in terms.items())
            opt_g.zero_grad(set_to_none=True)
            loss_g.backward()
            _average_gradients(G.parameters(), d)
            opt_g.step()
            step += 1
            losses.update({k: float(v.detach()) for k, v in terms.items()})
            losses["generator"] = float(loss_g.detach())
            if not all(math.isfinite(v) for v in losses.values()):
                raise RuntimeError(f"training diverged at step {step}: {losses}")
            bar.update(1)
            if d.main:
                bar.set_postfix({k: f"{v:.3g}" for k, v in losses.items()}, refresh=False)
                if writer is not None and step % cfg.log_every == 0:
                    for k, v in losses.items():
                        writer.add_scalar(f"{cfg.stage}/{k}", v, step)
                if writer is not None and step % cfg.image_every == 0:
                    writer.add_image(f"{cfg.stage}/input_output_target", _grid(cfg.stage, cond, fake.detach(), real), step)
            if step % cfg.ckpt_every == 0 or time.perf_counter() - last_ckpt > cfg.ckpt_minutes * 60:
                checkpoint()
    finally:
        bar.close()
        if writer is not None:
            writer.close()  # flushed and its writer thread stopped: the CLI leaves through os._exit
    checkpoint()
    summary = {"stage": cfg.stage, "data": str(data), "steps": step, "target_steps": cfg.steps, "stopped_by_time": stopped_early,
               "wall_time_s": round(elapsed_before + time.perf_counter() - t0, 1), "samples": n, "uv_res": res,
               "processes": d.world, "losses": losses, "config": asdict(cfg),
               "perceptual": "on" if perceptual is not None else "off (no VGG-19 weights)" if textured and w.perceptual > 0 else "not used"}
    if d.main:
        from diffav.io.atomic import write_json

        write_json(out / f"{cfg.stage}.train.json", summary)
    return summary


def _initialise(G: torch.nn.Module, source: str, stage: str, d: Dist) -> int:
    """Seed a new run's generator from a trained one (``shipped:<stage>`` or a .safetensors path).
    Returns the steps that generator had been trained for when it is of the same stage (its
    ``total_steps``), else 0."""
    from diffav.io.weights import read_weights

    path = shipped_models_dir() / f"{source.split(':', 1)[1]}.safetensors" if source.startswith("shipped:") else Path(source)
    sd, md = read_weights(path, FORMAT, "completion model", missing="model file")
    # A generator of another stage outputs something else through its head (a texture, not a
    # residual): that is left as initialised. One of the same stage (an exported run) is copied
    # whole, so a committed fp16 generator continues training (without its Adam state).
    skip = () if md.get("stage") == stage else ("head.",)
    counts = init_from_generator(G, {k: v.float() if v.is_floating_point() else v for k, v in sd.items()}, skip=skip)
    if d.main:
        log.warning("generator initialised from %s: %d tensors copied, %d widened, %d left as initialised", path, counts["copied"], counts["padded"], counts["kept"])
    if md.get("stage") != stage:
        return 0
    try:
        meta = json.loads(md.get("meta", "{}"))
        return int(meta.get("total_steps", meta.get("steps", 0)))
    except (TypeError, ValueError):
        return 0


def _tensorboard(folder: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        log.warning("TensorBoard logging is off: pip install tensorboard (or diffav[train])")
        return None
    return SummaryWriter(str(folder))


def with_overrides(cfg: TrainConfig, **kw) -> TrainConfig:
    """cfg with the given fields replaced; unknown names raise InputError."""
    bad = [k for k in kw if k not in TrainConfig.__dataclass_fields__]
    if bad:
        raise InputError(f"unknown training setting(s): {', '.join(bad)}")
    return replace(cfg, **kw)
