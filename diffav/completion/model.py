"""Trained completion generators on disk, and the three-stage completion they run.

A model folder holds ``texture.safetensors``, ``segmentation.safetensors`` and
``displacement.safetensors``: each the generator's weights (half precision) with metadata that
names its stage, UV resolution and network configuration. safetensors holds tensors only, so
loading one runs no code. The shipped models live in ``diffav/assets/models``.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from diffav.completion.context import UVContext, body_context
from diffav.completion.prior_generator import PriorGeneratorConfig
from diffav.completion.residual_generator import (
    ResidualGeneratorConfig,
    build_generator,
)
from diffav.completion.stages import (
    SPECS,
    STAGES,
    check_labels,
    check_stage,
    check_texture,
    check_visibility,
    decode_output,
    displacement_input,
    labels_to_colors,
    segmentation_input,
    texture_input,
)
from diffav.errors import InputError
from diffav.io.atomic import atomic_path
from diffav.io.weights import read_weights
from diffav.nn.generator import GeneratorConfig, ResnetGenerator

FORMAT = "diffav-completion-1"


def shipped_models_dir() -> Path:
    """The models that ship with diffav (``DIFFAV_MODELS_DIR`` overrides)."""
    return Path(os.environ.get("DIFFAV_MODELS_DIR", Path(__file__).resolve().parents[1] / "assets" / "models"))


@dataclass
class StageModel:
    """One trained generator. ``meta`` holds the training summary (steps, wall time, data)."""

    stage: str
    uv_res: int
    generator: ResnetGenerator  # a PriorResidualGenerator for the texture_prior stage
    meta: dict

    def save(self, path: str | Path, half: bool = True) -> Path:
        """Write the generator to ``path`` (.safetensors) atomically."""
        from safetensors.torch import save_file

        sd = {k: (v.half() if half and v.is_floating_point() else v).contiguous().cpu() for k, v in self.generator.state_dict().items()}
        md = {
            "format": FORMAT,
            "stage": self.stage,
            "uv_res": str(self.uv_res),
            "generator": json.dumps(asdict(self.generator.cfg)),
            "meta": json.dumps(self.meta),
        }
        with atomic_path(path) as tmp:
            save_file(sd, str(tmp), metadata=md)
        return Path(path)

    @classmethod
    def load(cls, path: str | Path, stage: str | None = None) -> StageModel:
        """Read a generator; ``stage`` (when given) must match the file's.

        Raises:
            InputError: missing, truncated or corrupt file; not a diffav completion model; a
                model of another stage; weights that do not fit the stored configuration.
        """
        sd, md = read_weights(path, FORMAT, "completion model", missing="model file")
        path = Path(path)
        got = md.get("stage")
        if stage is not None and got != stage:
            raise InputError(f"{path}: this is a {got} model, but the {stage} stage was asked for")
        check_stage(got)
        try:
            # The prior-correcting texture generator stores its extra fields with the others.
            cfg_type = {"texture_prior": PriorGeneratorConfig, "texture_residual": ResidualGeneratorConfig}.get(got, GeneratorConfig)
            cfg = cfg_type(**json.loads(md["generator"]))
            uv_res = int(md["uv_res"])
            meta = json.loads(md.get("meta", "{}"))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{path}: damaged model metadata ({exc})") from None
        spec = SPECS[got]
        if (cfg.in_channels, cfg.out_channels) != (spec.in_channels, spec.out_channels):
            raise InputError(f"{path}: generator has {cfg.in_channels} -> {cfg.out_channels} channels; the {got} stage needs {spec.in_channels} -> {spec.out_channels}")
        gen = build_generator(cfg)
        try:
            gen.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in sd.items()})
        except RuntimeError as exc:
            raise InputError(f"{path}: weights do not match the stored generator configuration ({' '.join(str(exc).split())[:160]})") from None
        gen.eval()
        return cls(stage=got, uv_res=uv_res, generator=gen, meta=meta)

    @torch.no_grad()
    def run(self, x: torch.Tensor) -> torch.Tensor:
        """Generator input (B, C, R, R) -> raw output (B, 3, R, R)."""
        return self.generator(x)


@dataclass
class Completion:
    """Completed maps of one subject (R = UV resolution).

    texture (3, R, R) float in [0, 1] (sRGB, as stored in textures); segmentation (R, R) int64
    labels; segmentation_colors (3, R, R); displacement (3, R, R) metres in the (tangent,
    bitangent, normal) frame of the average body. photo_gain: (L, 3) linear-RGB gain per garment
    label the completion applied to the photo's colours (``--completion guided``), which the
    photo's colours pasted on the seen texels must get too; None: none.
    """

    texture: torch.Tensor
    segmentation: torch.Tensor
    segmentation_colors: torch.Tensor
    displacement: torch.Tensor
    photo_gain: np.ndarray | None = None


class Completer:
    """The three stages, chained: partial texture -> texture; partial segmentation -> segmentation
    -> displacement. All stages must share one UV resolution."""

    def __init__(self, texture: StageModel, segmentation: StageModel, displacement: StageModel, ctx: UVContext | None = None):
        models = {"texture": texture, "segmentation": segmentation, "displacement": displacement}
        for name, m in models.items():
            if m.stage != name:
                raise InputError(f"the {name} slot holds a {m.stage} model")
        res = {m.uv_res for m in models.values()}
        if len(res) != 1:
            raise InputError(f"the three models were trained at different UV resolutions: {sorted(res)}")
        self.models = models
        self.uv_res = res.pop()
        self.ctx = ctx if ctx is not None else body_context(self.uv_res)
        if self.ctx.resolution != self.uv_res:
            raise InputError(f"UV context is {self.ctx.resolution}² but the models work at {self.uv_res}²")

    @classmethod
    def load(cls, folder: str | Path | None = None, ctx: UVContext | None = None) -> Completer:
        """Read ``<stage>.safetensors`` for every stage from ``folder`` (default: the shipped models)."""
        folder = Path(folder) if folder is not None else shipped_models_dir()
        if not folder.is_dir():
            raise InputError(f"{folder}: model folder not found")
        missing = [s for s in STAGES if not (folder / f"{s}.safetensors").is_file()]
        if missing:
            raise InputError(f"{folder}: no model for stage(s) {', '.join(missing)} (expected {', '.join(f'{s}.safetensors' for s in missing)})")
        return cls(*(StageModel.load(folder / f"{s}.safetensors", s) for s in STAGES), ctx=ctx)

    @torch.no_grad()
    def complete_batch(self, partial_texture, visibility, partial_segmentation, source: str = "",
                       displacement: bool = True) -> dict[str, torch.Tensor]:
        """Batched completion: partial_texture (B, 3, R, R) in [0, 1], visibility (B, 1, R, R),
        partial_segmentation (B, R, R) int64 -> texture (B, 3, R, R), segmentation (B, R, R),
        segmentation_colors (B, 3, R, R), displacement (B, 3, R, R) metres (None when
        ``displacement`` is False: a caller that changes the segmentation runs the displacement
        network itself, through :meth:`with_maps`; it is a quarter of the three networks' time)."""
        ctx = self.ctx
        tex = check_texture(partial_texture, ctx, source)
        vis = check_visibility(visibility, ctx, source)
        seg = check_labels(partial_segmentation, ctx, source)
        out = decode_output("texture", self.models["texture"].run(texture_input(tex, vis, ctx)), ctx)
        out.update(decode_output("segmentation", self.models["segmentation"].run(segmentation_input(seg, vis, ctx)), ctx))
        if not displacement:
            return {**out, "displacement": None}
        out.update(decode_output("displacement", self.models["displacement"].run(displacement_input(out["segmentation"], ctx)), ctx))
        return out

    @torch.no_grad()
    def with_maps(self, texture: torch.Tensor, segmentation: torch.Tensor, photo_gain=None) -> Completion:
        """A :class:`Completion` from a texture (3, R, R) and a segmentation (R, R) completed some
        other way (a baseline): the displacement network predicts the clothing from that
        segmentation, as it does from its own."""
        ctx = self.ctx
        seg = check_labels(segmentation[None], ctx, "segmentation")
        out = {"texture": texture[None].float(), "segmentation": seg,
               "segmentation_colors": labels_to_colors(seg, ctx.palette)}
        out.update(decode_output("displacement", self.models["displacement"].run(displacement_input(seg, ctx)), ctx))
        return Completion(**{k: v[0] for k, v in out.items()}, photo_gain=photo_gain)

    def complete(self, partial_texture, visibility, partial_segmentation, source: str = "", displacement: bool = True) -> Completion:
        """One subject: partial_texture (3, R, R), visibility (R, R) or (1, R, R), labels (R, R);
        ``displacement``: see :meth:`complete_batch`."""
        out = self.complete_batch(partial_texture, visibility, partial_segmentation, source, displacement)
        return Completion(**{k: None if v is None else v[0] for k, v in out.items()})


def numpy_hwc(x: torch.Tensor) -> np.ndarray:
    """(C, H, W) tensor -> (H, W, C) float32 array."""
    return x.detach().cpu().permute(1, 2, 0).numpy().astype(np.float32)
