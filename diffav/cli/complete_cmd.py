"""``diffav complete``: partial UV maps in, completed texture, segmentation and displacement out."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from diffav.cli.common import run_cli
from diffav.errors import InputError
from diffav.io.atomic import ensure_writable_dir, write_json
from diffav.io.images import read_image, read_label_map, write_exr, write_png

_NAMES = {"texture": "partial_texture.png", "visibility": "visibility.png", "segmentation": "partial_segmentation.png"}


@dataclass
class CompleteConfig:
    """Complete partial UV maps with the three networks: texture, garment segmentation, displacement.

    Attributes:
        inputs: a folder holding partial_texture.png, visibility.png and partial_segmentation.png
            (as written per view by 'diffav dataset build'); the options below override single files.
        out: output folder: texture.png, segmentation.png (labels), segmentation_colors.png,
            displacement.exr (disp.T/B/N, metres), complete.json.
        texture: partial texture PNG (sRGB, the model's UV resolution).
        visibility: visibility PNG (non-zero = seen).
        segmentation: partial label map PNG (0 = unseen/background).
        model: model folder with texture/segmentation/displacement.safetensors (default: the shipped models).
    """

    inputs: str | None = None
    out: str = "complete_out"
    texture: str | None = None
    visibility: str | None = None
    segmentation: str | None = None
    model: str | None = None

    def input_paths(self) -> dict[str, Path]:
        """{texture, visibility, segmentation: file}; InputError when one has no source."""
        paths = {}
        for key, name in _NAMES.items():
            given = getattr(self, key)
            if given is not None:
                paths[key] = Path(given)
            elif self.inputs is not None:
                paths[key] = Path(self.inputs) / name
            else:
                raise InputError(f"no {key} input: give --inputs DIR (with {name}) or --{key} FILE")
        return paths


def _complete(cfg: CompleteConfig) -> int:
    import numpy as np

    from diffav.completion.model import Completer, numpy_hwc

    paths = cfg.input_paths()
    tex = read_image(paths["texture"])
    vis = read_image(paths["visibility"])[..., 0] > 0.5
    seg = read_label_map(paths["segmentation"])
    if tex.shape[-1] not in (3, 4):
        raise InputError(f"{paths['texture']}: a partial texture needs 3 colour channels, got {tex.shape[-1]}")
    t0 = time.perf_counter()
    completer = Completer.load(cfg.model)
    t_load = time.perf_counter() - t0
    import torch

    t1 = time.perf_counter()
    c = completer.complete(torch.from_numpy(np.ascontiguousarray(tex[..., :3])).permute(2, 0, 1), torch.from_numpy(vis), torch.from_numpy(seg.astype(np.int64)), source=str(paths["texture"].parent))
    t_run = time.perf_counter() - t1
    out = ensure_writable_dir(cfg.out)
    write_png(out / "texture.png", numpy_hwc(c.texture))
    write_png(out / "segmentation.png", c.segmentation.numpy().astype(np.uint8))
    write_png(out / "segmentation_colors.png", numpy_hwc(c.segmentation_colors))
    d = numpy_hwc(c.displacement)
    write_exr(out / "displacement.exr", {"disp.T": d[..., 0], "disp.B": d[..., 1], "disp.N": d[..., 2]})
    write_json(out / "complete.json", {
        "inputs": {k: str(v) for k, v in paths.items()}, "model": str(cfg.model or "shipped"), "uv_res": completer.uv_res,
        "labels": list(completer.ctx.labels), "load_s": round(t_load, 3), "inference_s": round(t_run, 3),
    })
    print(json.dumps({"out": str(out), "uv_res": completer.uv_res, "inference_s": round(t_run, 3)}))
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_cli(CompleteConfig, _complete, argv, "diffav complete", "nothing is kept; rerun the command")


if __name__ == "__main__":
    sys.exit(main())
