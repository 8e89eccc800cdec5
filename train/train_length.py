"""Train the length network of ``diffav edit length``:
``python train/train_length.py --out RUN [--subjects 160] [--config length]``.

The training pairs are made in UV space from generated subjects (:mod:`diffav.edit.length_pairs`,
no rendering) and cached in ``RUN/length_pairs.safetensors``; the training itself is the
completion stages' (:func:`~diffav.completion.training.train_stage`), so a checkpoint in RUN is
resumed and the generator is exported to ``RUN/length.safetensors`` (half precision).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from diffav.cli.train_cmd import parse_overrides
from diffav.completion.presets import preset
from diffav.errors import InputError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="train_length.py", description="Train the length network of 'diffav edit length'.")
    p.add_argument("--out", required=True, help="run folder; a checkpoint there is resumed")
    p.add_argument("--subjects", type=int, default=160, help="generated subjects the pairs are made of")
    p.add_argument("--seed", type=int, default=14, help="synth seed of those subjects (keep it apart from evaluation seeds)")
    p.add_argument("--uv-res", type=int, default=128)
    p.add_argument("--config", default="length", help="preset name (length or length-tiny)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override a TrainConfig field")
    p.add_argument("--no-progress", action="store_true")
    return p


def load_or_make_pairs(out: Path, subjects: int, seed: int, uv_res: int, progress: bool):
    """The cached pairs of RUN if they were made with these settings, else new ones (cached)."""
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    from diffav.body import default_body
    from diffav.edit.length_pairs import length_pairs
    from diffav.io.atomic import atomic_path

    path = out / "length_pairs.safetensors"
    want = {"subjects": str(subjects), "seed": str(seed), "uv_res": str(uv_res)}
    if path.is_file():
        with safe_open(str(path), "pt") as f:
            if (f.metadata() or {}) == want:
                return load_file(str(path)), path
    pairs = length_pairs(default_body(), seed, range(subjects), uv_res, progress=progress)
    with atomic_path(path) as tmp:
        save_file({k: v.contiguous() for k, v in pairs.items()}, str(tmp), metadata=want)
    return pairs, path


def main(argv: list[str] | None = None) -> int:
    from diffav.cli.common import run_guarded, setup_logging
    from diffav.completion.training import train_stage, with_overrides

    setup_logging()
    args = build_parser().parse_args(argv)

    def run(a) -> int:
        cfg = with_overrides(preset(a.config), **parse_overrides(a.set))
        if cfg.stage != "length":
            raise InputError(f"preset {a.config!r} trains the {cfg.stage} stage, not the length network")
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        pairs, path = load_or_make_pairs(out, a.subjects, a.seed, a.uv_res, not a.no_progress)
        summary = train_stage(cfg, path, out, dataset=pairs, progress=not a.no_progress)
        print(json.dumps({k: summary[k] for k in ("stage", "steps", "wall_time_s", "losses")}))
        print(f"model: {out / 'length.safetensors'}")
        return 0

    return run_guarded(run, args, "the last checkpoint is kept; rerun the same command to resume")


if __name__ == "__main__":
    sys.exit(main())
