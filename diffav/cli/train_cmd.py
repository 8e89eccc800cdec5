"""``diffav train STAGE|PRESET --data DIR --out RUN [--config PRESET] [--set NAME=VALUE]``: train
one completion stage.

The presets are package code (:mod:`diffav.completion.presets`), so this works from an
installed wheel; ``train/train.py`` is the same entry point for torchrun, e.g.
``torchrun --nproc_per_node 2 train/train.py texture --data DIR --out RUN``. Any TrainConfig
field can be overridden: ``--set steps=500 --set batch_size=4``.
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from pathlib import Path


def parse_overrides(items: list[str]) -> dict:
    """["NAME=VALUE", ...] -> {NAME: value}; values are Python literals, else plain strings (paths)."""
    from diffav.errors import InputError

    out = {}
    for item in items:
        if "=" not in item:
            raise InputError(f"--set wants NAME=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            out[k.strip()] = v  # a bare string, e.g. a path
    return out


def build_parser() -> argparse.ArgumentParser:
    from diffav.completion.presets import PRESETS
    from diffav.completion.stages import STAGES

    p = argparse.ArgumentParser(prog="diffav train", description="Train one completion stage (texture, segmentation or displacement).")
    names = set(STAGES) | {k for k, v in PRESETS.items() if v.stage in STAGES}  # `length` has its own script
    p.add_argument("stage", metavar="STAGE|PRESET", choices=sorted(names),
                   help=f"a stage ({', '.join(STAGES)}) or a preset name, which picks its stage")
    p.add_argument("--data", required=True, help="dataset folder from 'diffav dataset build'")
    p.add_argument("--out", required=True, help="run folder (all stages may share one); a checkpoint there is resumed")
    p.add_argument("--config", default=None, help=f"preset name (default: the stage's); one of {', '.join(sorted(PRESETS))}")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override a TrainConfig field")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    from diffav.cli.common import run_guarded, setup_logging

    setup_logging()
    args = build_parser().parse_args(argv)

    def run(a) -> int:
        from diffav.completion.presets import preset
        from diffav.completion.training import train_stage, with_overrides
        from diffav.errors import InputError

        stage = preset(a.stage).stage  # a stage name is also the name of its default preset
        name = a.config or a.stage
        cfg = preset(name)
        if cfg.stage != stage:
            raise InputError(f"preset {name!r} trains the {cfg.stage} stage, not {stage}")
        cfg = with_overrides(cfg, **parse_overrides(a.set))
        summary = train_stage(cfg, a.data, a.out, progress=not a.no_progress)
        print(json.dumps({k: summary[k] for k in ("stage", "steps", "wall_time_s", "losses")}))
        print(f"model: {Path(a.out) / (cfg.stage + '.safetensors')}")
        return 0

    return run_guarded(run, args, "the last checkpoint is kept; rerun the same command to resume")


if __name__ == "__main__":
    sys.exit(main())
