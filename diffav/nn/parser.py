"""The garment parser: a small U-Net that labels each person pixel of a photo with a garment
class (:data:`diffav.core.labels.GARMENT_LABELS`: skin, face, hair, upper, lower, shoes).

It sees a square crop around the person mask at :data:`CROP` pixels (RGB and the mask), so it
works on photos of any size. It is trained on synthetic renders, whose labels are exact, with
strong appearance augmentation (``train/train_parser.py``); weights are safetensors (no code
runs on load) in ``diffav/assets/models/parser.safetensors``.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from diffav.errors import InputError
from diffav.io.atomic import atomic_path
from diffav.io.weights import read_weights

FORMAT = "diffav-garment-parser-1"
CROP = 128
# Margin around the person's box, as a fraction of its larger side.
MARGIN = 0.08
MEAN = torch.tensor([0.5, 0.5, 0.5]).view(1, 3, 1, 1)


def shipped_parser_path() -> Path:
    """The parser that ships with diffav (``DIFFAV_MODELS_DIR`` overrides the folder)."""
    folder = os.environ.get("DIFFAV_MODELS_DIR", Path(__file__).resolve().parents[1] / "assets" / "models")
    return Path(folder) / "parser.safetensors"


@dataclass
class ParserConfig:
    """Network size. width: channels of the first level, doubled per level; levels: down-samplings."""

    classes: int = 7
    width: int = 16
    levels: int = 3
    crop: int = CROP


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.GroupNorm(4, cout), nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.GroupNorm(4, cout), nn.ReLU(inplace=True),
    )


class ParserNet(nn.Module):
    """U-Net: (B, 4, S, S) RGB in [0, 1] and mask -> (B, classes, S, S) logits."""

    def __init__(self, cfg: ParserConfig):
        super().__init__()
        self.cfg = cfg
        w = [cfg.width * 2**i for i in range(cfg.levels + 1)]
        self.down = nn.ModuleList([_block(4, w[0])] + [_block(w[i], w[i + 1]) for i in range(cfg.levels)])
        self.up = nn.ModuleList([nn.ConvTranspose2d(w[i + 1], w[i], 2, stride=2) for i in reversed(range(cfg.levels))])
        self.merge = nn.ModuleList([_block(2 * w[i], w[i]) for i in reversed(range(cfg.levels))])
        self.head = nn.Conv2d(w[0], cfg.classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = torch.cat([x[:, :3] - MEAN.to(x), x[:, 3:4]], 1)
        skips = []
        for i, block in enumerate(self.down):
            x = block(x if i == 0 else nn.functional.max_pool2d(x, 2))
            skips.append(x)
        for up, merge, skip in zip(self.up, self.merge, reversed(skips[:-1])):
            x = merge(torch.cat([up(x), skip], 1))
        return self.head(x)


def crop_box(mask: np.ndarray, margin: float = MARGIN) -> tuple[int, int, int]:
    """(x0, y0, side) of a square around the mask's box, with ``margin`` (may leave the image)."""
    ys, xs = np.nonzero(mask)
    if not len(ys):
        h, w = mask.shape
        return 0, 0, max(h, w)
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    side = int(round(max(x1 - x0, y1 - y0) * (1 + 2 * margin)))
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return int(round(cx - side / 2)), int(round(cy - side / 2)), max(side, 8)


def crop_matrix(box, size: int) -> np.ndarray:
    """(2, 3) affine map from photo pixels to crop pixels (OpenCV pixel centres)."""
    x0, y0, side = box
    s = size / side
    return np.array([[s, 0, (0.5 - x0) * s - 0.5], [0, s, (0.5 - y0) * s - 0.5]], np.float32)


def crop_person(image: np.ndarray, mask: np.ndarray, box, size: int, interp=None) -> np.ndarray:
    """The ``box`` square of (H, W[, C]) ``image`` (zero outside the image) resized to ``size``."""
    import cv2

    M = crop_matrix(box, size)
    flags = interp if interp is not None else cv2.INTER_AREA if box[2] > size else cv2.INTER_LINEAR
    return cv2.warpAffine(np.asarray(image), M, (size, size), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def network_input(srgb: np.ndarray, mask: np.ndarray, box, size: int) -> torch.Tensor:
    """(4, S, S) float tensor: the crop's RGB (background zeroed) and mask."""
    import cv2

    rgb = crop_person(np.asarray(srgb, np.float32), mask, box, size)
    m = crop_person(mask.astype(np.float32), mask, box, size, cv2.INTER_LINEAR)
    rgb = rgb * (m[..., None] > 0.5)
    return torch.from_numpy(np.concatenate([rgb, m[..., None]], -1)).permute(2, 0, 1).float()


class GarmentParser:
    """A trained :class:`ParserNet` with its crop logic."""

    def __init__(self, net: ParserNet, meta: dict | None = None):
        self.net = net.eval()
        self.meta = meta or {}

    @classmethod
    def load(cls, path: str | Path) -> GarmentParser:
        """Read parser weights.

        Raises:
            InputError: missing, truncated or corrupt file, or not a diffav garment parser.
        """
        sd, md = read_weights(path, FORMAT, "garment parser", missing="garment parser weights")
        path = Path(path)
        try:
            cfg = ParserConfig(**json.loads(md["config"]))
            meta = json.loads(md.get("meta", "{}"))
            net = ParserNet(cfg)
            net.load_state_dict({k: v.float() for k, v in sd.items()})
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise InputError(f"{path}: damaged garment parser ({' '.join(str(exc).split())[:160]})") from None
        return cls(net, meta)

    def save(self, path: str | Path, meta: dict | None = None) -> Path:
        """Write the weights (half precision) and configuration atomically."""
        from safetensors.torch import save_file

        sd = {k: v.detach().half().contiguous().cpu() if v.is_floating_point() else v.contiguous().cpu()
              for k, v in self.net.state_dict().items()}
        md = {"format": FORMAT, "config": json.dumps(asdict(self.net.cfg)), "meta": json.dumps(meta if meta is not None else self.meta)}
        with atomic_path(path) as tmp:
            save_file(sd, str(tmp), metadata=md)
        return Path(path)

    @torch.no_grad()
    def parse(self, srgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(H, W) int32 garment labels: 0 outside the mask, never background inside it.

        Args:
            srgb: (H, W, 3) float sRGB in [0, 1]. mask: (H, W) bool person mask.
        """
        import cv2

        mask = np.asarray(mask, bool)
        if not mask.any():
            return np.zeros(mask.shape, np.int32)
        size = self.net.cfg.crop
        box = crop_box(mask)
        logits = self.net(network_input(srgb, mask, box, size)[None])[0].numpy()  # (C, S, S)
        # Back to the photo: the crop's own affine map, applied as the inverse (photo -> crop).
        h, w = mask.shape
        M = crop_matrix(box, size)
        full = np.stack([cv2.warpAffine(c, M, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
                         for c in logits])
        full[0] = -np.inf  # a person pixel is never background
        return np.where(mask, full.argmax(0), 0).astype(np.int32)


def miou(pred: np.ndarray, truth: np.ndarray, classes: int, ignore_background: bool = True) -> tuple[float, list[float]]:
    """Mean intersection over union over the classes present in ``truth`` or ``pred``
    (background left out by default), and the per-class IoU (nan where absent)."""
    ious = []
    for c in range(classes):
        if ignore_background and c == 0:
            ious.append(float("nan"))
            continue
        a, b = pred == c, truth == c
        union = (a | b).sum()
        ious.append(float((a & b).sum()) / float(union) if union else float("nan"))
    vals = [v for v in ious if not math.isnan(v)]
    return (float(np.mean(vals)) if vals else float("nan")), ious
