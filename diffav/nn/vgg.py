"""VGG-19 feature stack (torchvision layout, no torchvision needed) and a perceptual loss.

Weights come only from a file the user gives (torchvision-format state dict, ``.pth``/``.pt``
read with torch.load(weights_only=True), or ``.safetensors``): nothing is downloaded, and random
weights are never used in their place.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn

from diffav.errors import InputError

log = logging.getLogger(__name__)

ENV_VAR = "DIFFAV_VGG19_WEIGHTS"
# torchvision's cfg "E": channels per conv, "M" = 2x2 max pool.
VGG19_CFG = (64, 64, "M", 128, 128, "M", 256, 256, 256, 256, "M", 512, 512, 512, 512, "M", 512, 512, 512, 512, "M")
# Index in torchvision's vgg19().features of the ReLU after each named conv.
RELU = {"relu1_1": 1, "relu1_2": 3, "relu2_1": 6, "relu2_2": 8, "relu3_1": 11, "relu4_1": 20, "relu5_1": 29}
DEFAULT_LAYERS = ("relu1_1", "relu2_1", "relu3_1", "relu4_1", "relu5_1")
# pix2pixHD's weights: deeper (more semantic) layers count more; shallow ones have larger values.
DEFAULT_LAYER_WEIGHTS = (1 / 32, 1 / 16, 1 / 8, 1 / 4, 1.0)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def vgg19_layers() -> nn.Sequential:
    """The 37 modules of torchvision's vgg19().features, same indices."""
    layers: list[nn.Module] = []
    c = 3
    for v in VGG19_CFG:
        if v == "M":
            layers.append(nn.MaxPool2d(2, 2))
        else:
            layers += [nn.Conv2d(c, v, 3, padding=1), nn.ReLU(inplace=False)]
            c = v
    return nn.Sequential(*layers)


def conv_shapes() -> dict[str, tuple[int, ...]]:
    """Expected state-dict keys and shapes, {'features.0.weight': (64, 3, 3, 3), ...}."""
    return {k: tuple(v.shape) for k, v in VGG19Features().state_dict().items()}


class VGG19Features(nn.Module):
    """x (B, 3, H, W), already ImageNet-normalised -> {layer name: (B, C_l, H_l, W_l)}.

    State-dict keys are ``features.{i}.weight/bias`` as in torchvision. The forward pass stops at
    the deepest requested layer.
    """

    def __init__(self, layers: Sequence[str] = DEFAULT_LAYERS):
        super().__init__()
        unknown = [n for n in layers if n not in RELU]
        if unknown:
            raise ValueError(f"VGG19Features: unknown layers {unknown}; known: {sorted(RELU)}")
        self.layers = tuple(layers)
        self.features = vgg19_layers()

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        want = {RELU[n]: n for n in self.layers}
        out: dict[str, torch.Tensor] = {}
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i in want:
                out[want[i]] = x
            if i >= max(want, default=-1):
                break
        return out


def _read_state_dict(path: Path) -> dict:
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path))
    sd = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(sd, dict) and isinstance(sd.get("state_dict"), dict):
        sd = sd["state_dict"]
    return sd


def load_vgg19(path: str | os.PathLike, layers: Sequence[str] = DEFAULT_LAYERS) -> VGG19Features:
    """Load a torchvision-format VGG-19 state dict (``classifier.*`` keys are ignored).

    Returns the stack in eval mode with frozen parameters. Raises InputError naming the file when
    it is missing, unreadable, not a state dict, or lacks a conv weight / has a wrong shape.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"VGG-19 weights not found: {p}")
    try:
        sd = _read_state_dict(p)
    except Exception as exc:  # noqa: BLE001 - corrupt pickle/zip/safetensors, or a pickle with disallowed objects
        raise InputError(f"cannot read VGG-19 weights {p}: {type(exc).__name__}: {exc}") from None
    if not isinstance(sd, dict):
        raise InputError(f"VGG-19 weights {p} do not hold a state dict (got {type(sd).__name__})")
    expected = conv_shapes()
    missing = [k for k in expected if k not in sd]
    if missing:
        raise InputError(f"VGG-19 weights {p} are missing {len(missing)} keys, e.g. {missing[:3]}; expected a torchvision vgg19 state dict")
    bad = [f"{k}: {tuple(sd[k].shape) if torch.is_tensor(sd[k]) else type(sd[k]).__name__} (expected {s})"
           for k, s in expected.items() if not torch.is_tensor(sd[k]) or tuple(sd[k].shape) != s]
    if bad:
        raise InputError(f"VGG-19 weights {p} have wrong shapes: {'; '.join(bad[:3])}")
    nonfinite = [k for k in expected if not torch.isfinite(sd[k]).all()]
    if nonfinite:
        raise InputError(f"VGG-19 weights {p} hold NaN/inf values in {nonfinite[:3]}")
    net = VGG19Features(layers)
    net.load_state_dict({k: sd[k].float() for k in expected})
    net.eval().requires_grad_(False)
    return net


class PerceptualLoss(nn.Module):
    """sum_l w_l * mean|phi_l(pred) - phi_l(target)|, phi = VGG-19 ReLU features.

    pred, target (B, 3, H, W) in [0, 1]; ImageNet normalisation is applied here. ``path`` falls
    back to $DIFFAV_VGG19_WEIGHTS; with neither, the term is disabled: one warning is logged (at
    construction) and forward returns 0. Keep this module out of checkpointed models: its VGG
    weights would be saved with them.
    """

    def __init__(self, path: str | os.PathLike | None = None, layers: Sequence[str] = DEFAULT_LAYERS,
                 layer_weights: Sequence[float] | None = None):
        super().__init__()
        if layer_weights is None:
            layer_weights = DEFAULT_LAYER_WEIGHTS if tuple(layers) == DEFAULT_LAYERS else (1.0,) * len(layers)
        if len(layer_weights) != len(layers):
            raise ValueError(f"PerceptualLoss: {len(layers)} layers but {len(layer_weights)} weights")
        self.layer_weights = dict(zip(layers, layer_weights))
        path = path or os.environ.get(ENV_VAR) or None
        self.vgg = load_vgg19(path, layers) if path else None
        if self.vgg is None:
            log.warning("no VGG-19 weights given (path or $%s): the perceptual loss term is left out", ENV_VAR)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).reshape(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).reshape(1, 3, 1, 1), persistent=False)

    @property
    def enabled(self) -> bool:
        return self.vgg is not None

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        if self.vgg is None:
            return pred.new_zeros(())
        if pred.shape[1] != 3:
            raise ValueError(f"PerceptualLoss: expected RGB (B, 3, H, W), got {tuple(pred.shape)}")
        # Features in float32/float64 of the input; the VGG weights follow the module's dtype.
        fp = self.vgg((pred - self.mean) / self.std)
        with torch.no_grad():
            ft = self.vgg((target - self.mean) / self.std)
        loss = pred.new_zeros(())
        for name, w in self.layer_weights.items():
            loss = loss + w * (fp[name] - ft[name]).abs().mean()
        return loss
