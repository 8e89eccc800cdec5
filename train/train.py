"""Train one completion stage: ``python train/train.py STAGE --data DIR --out RUN [--config PRESET]``.

Also reachable as ``diffav train STAGE ...``. For several processes (GPUs or nodes) start it with
torchrun, e.g. ``torchrun --nproc_per_node 2 train/train.py texture --data DIR --out RUN``.
Any TrainConfig field can be overridden: ``--set steps=500 --set batch_size=4``.
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # configs.py, when run as a script

from configs import PRESETS, preset

from diffav.completion.stages import STAGES
from diffav.completion.training import train_stage, with_overrides
from diffav.errors import InputError


def parse_overrides(items: list[str]) -> dict:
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
    p = argparse.ArgumentParser(prog="diffav train", description="Train one completion stage (texture, segmentation or displacement).")
    p.add_argument("stage", choices=STAGES)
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
        cfg = preset(a.config or a.stage)
        if cfg.stage != a.stage:
            raise InputError(f"preset {a.config!r} trains the {cfg.stage} stage, not {a.stage}")
        cfg = with_overrides(cfg, **parse_overrides(a.set))
        summary = train_stage(cfg, a.data, a.out, progress=not a.no_progress)
        print(json.dumps({k: summary[k] for k in ("stage", "steps", "wall_time_s", "losses")}))
        print(f"model: {Path(a.out) / (a.stage + '.safetensors')}")
        return 0

    return run_guarded(run, args, "the last checkpoint is kept; rerun the same command to resume")


if __name__ == "__main__":
    sys.exit(main())
