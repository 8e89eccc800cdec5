"""Train the texture generator that corrects the structural prior (issue 11):
``python train/train_texture_prior.py --data DIR --out RUN [--config texture-prior] [--set NAME=VALUE ...]``.

The dataset is one made by ``diffav dataset build``; each sample's structural prior is computed
once (the shipped segmentation network's labels by default, ``--set prior_segmentation=gt`` for the
ground truth) and cached in ``RUN/texture_prior.priors.safetensors``. The training is the
completion stages' (:func:`~diffav.completion.training.train_stage`): a checkpoint in RUN
(``RUN/checkpoints/texture_prior/last.pt``) is resumed by the same command, and the generator is
exported to ``RUN/texture_prior.safetensors`` (half precision) at every checkpoint. Copy that file
into ``diffav/assets/models/`` for ``GuideConfig(prior_network=True)`` to find it.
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
    p = argparse.ArgumentParser(prog="train_texture_prior.py", description="Train the prior-correcting texture generator.")
    p.add_argument("--data", required=True, help="dataset folder from 'diffav dataset build'")
    p.add_argument("--out", required=True, help="run folder; a checkpoint there is resumed")
    p.add_argument("--config", default="texture-prior", help="preset name (texture-prior, texture-prior-tiny, texture-prior-gpu)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override a TrainConfig field")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    from diffav.cli.common import run_guarded, setup_logging
    from diffav.completion.training import train_stage, with_overrides

    setup_logging()
    args = build_parser().parse_args(argv)

    def run(a) -> int:
        cfg = with_overrides(preset(a.config), **parse_overrides(a.set))
        if cfg.stage != "texture_prior":
            raise InputError(f"preset {a.config!r} trains the {cfg.stage} stage, not texture_prior (use diffav train)")
        summary = train_stage(cfg, a.data, a.out, progress=not a.no_progress)
        print(json.dumps({k: summary[k] for k in ("stage", "steps", "wall_time_s", "losses")}))
        print(f"model: {Path(a.out) / 'texture_prior.safetensors'}")
        return 0

    return run_guarded(run, args, "the last checkpoint is kept; rerun the same command to resume")


if __name__ == "__main__":
    sys.exit(main())
