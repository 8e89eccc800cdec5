"""``diffav train PRESET --data DIR --out RUN [--steps N ...]``: train one completion stage.

PRESET names a :mod:`diffav.completion.presets` entry (a stage name is that stage's default
preset, ``texture-tiny`` a smoke test, ``texture-gpu`` a wide one), and every
:class:`~diffav.completion.training.TrainConfig` field is an option whose default is the
preset's value: ``diffav train texture --data D --out R --steps 500 --weights.dssim 0``.
The presets are package code, so this works from an installed wheel; ``train/train.py`` is the
same entry point for torchrun: ``torchrun --nproc_per_node 2 train/train.py texture --data D --out R``.

The older ``STAGE --config PRESET`` and ``--set NAME=VALUE`` spellings still work for one
release, with a line on stderr.
"""

from __future__ import annotations

import ast
import json
import sys
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Annotated

import tyro

from diffav.cli.common import parse, run_guarded, setup_logging
from diffav.completion.presets import PRESETS, preset
from diffav.completion.stages import STAGES
from diffav.completion.training import TrainConfig
from diffav.errors import InputError

RESUME_HINT = "the last checkpoint is kept; rerun the same command to resume"


@dataclass(frozen=True, kw_only=True)
class TrainCommand(TrainConfig):
    """Train one completion stage.

    Attributes:
        data: dataset folder from 'diffav dataset build'.
        out: run folder (all stages may share one); a checkpoint there is resumed.
        progress: show a progress bar.
    """

    # The preset's stage, not an option: another stage under this preset's loss weights is a
    # different preset.
    stage: Annotated[str, tyro.conf.Suppress] = "texture"
    data: str
    out: str
    progress: bool = True

    def config(self) -> TrainConfig:
        """The library config, without the command's own fields."""
        return TrainConfig(**{f.name: getattr(self, f.name) for f in fields(TrainConfig)})


def _describe(name: str, cfg: TrainConfig) -> str:
    return (f"the {cfg.stage} stage: {cfg.steps} steps of batch {cfg.batch_size}, generator width {cfg.width}, "
            f"n_res {cfg.n_res}" + ("" if name in STAGES else f" (preset {name})"))


def stage_presets() -> list[str]:
    """The presets ``diffav train`` takes: the three stages' and the learned completion's
    (``texture-residual``); ``length`` trains with train/train_length.py, on data of its own."""
    return [n for n, p in PRESETS.items() if p.stage in (*STAGES, "texture_residual")]


def command_type():
    """One tyro subcommand per preset of :func:`stage_presets`, its fields defaulting to the preset's."""
    names = stage_presets()
    defaults = {n: TrainCommand(**{f.name: getattr(PRESETS[n], f.name) for f in fields(TrainConfig)},
                                data=tyro.MISSING, out=tyro.MISSING) for n in names}
    return tyro.extras.subcommand_type_from_defaults(defaults, {n: _describe(n, PRESETS[n]) for n in names})


def parse_overrides(items: list[str]) -> dict:
    """["NAME=VALUE", ...] -> {NAME: value}; values are Python literals, else plain strings (paths).
    What the deprecated ``--set`` takes (train/train_length.py still does)."""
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


def _take(argv: list[str], flag: str) -> tuple[list[str], list[str]]:
    """argv without ``flag VALUE`` / ``flag=VALUE``, and the values taken."""
    rest, values = [], []
    it = iter(argv)
    for a in it:
        if a == flag:
            values.append(next(it, ""))
        elif a.startswith(flag + "="):
            values.append(a.split("=", 1)[1])
        else:
            rest.append(a)
    return rest, values


def legacy_options(argv: list[str]) -> tuple[list[str], dict]:
    """Rewrite ``STAGE --config PRESET`` as ``PRESET`` and take out ``--set NAME=VALUE``
    (returned as overrides), each with a deprecation line on stderr."""
    argv, configs = _take(argv, "--config")
    argv, sets = _take(argv, "--set")
    if configs:
        print("diffav: --config is deprecated: name the preset in place of the stage (diffav train texture-tiny ...)", file=sys.stderr)
        name = configs[-1]
        pos = next((i for i, a in enumerate(argv) if not a.startswith("-")), None)
        if pos is None:
            argv = [name, *argv]
        else:
            stage = preset(argv[pos]).stage  # a stage name is also the name of its default preset
            if preset(name).stage != stage:
                raise InputError(f"preset {name!r} trains the {preset(name).stage} stage, not {stage}")
            argv = [*argv[:pos], name, *argv[pos + 1:]]
    overrides = parse_overrides(sets)
    if overrides:
        flags = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in overrides.items())
        print(f"diffav: --set is deprecated: pass the fields as options ({flags})", file=sys.stderr)
    return argv, overrides


def _train(argv: list[str]) -> int:
    from diffav.completion.training import train_stage, with_overrides

    argv, overrides = legacy_options(argv)
    if argv and not argv[0].startswith("-") and argv[0] not in stage_presets():
        # One line instead of tyro's box of near misses.
        if argv[0] in PRESETS:
            script = "train_texture_prior.py" if argv[0].startswith("texture-prior") else "train_length.py"
            raise InputError(f"preset {argv[0]!r} is trained by train/{script}, not diffav train")
        raise InputError(f"unknown training preset {argv[0]!r}; diffav train takes {', '.join(stage_presets())}")
    cmd = parse(command_type(), argv, "diffav train", description="Train one completion stage from a preset; every option defaults to the preset's value.")
    if isinstance(cmd, int):
        return cmd
    cfg = with_overrides(cmd.config(), **overrides)
    summary = train_stage(cfg, cmd.data, cmd.out, progress=cmd.progress)
    print(json.dumps({k: summary[k] for k in ("stage", "steps", "wall_time_s", "losses")}))
    print(f"model: {Path(cmd.out) / (cfg.stage + '.safetensors')}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Exit 0 when trained, 2 on bad input (one line), 130 when interrupted."""
    setup_logging()
    return run_guarded(_train, list(sys.argv[1:] if argv is None else argv), RESUME_HINT)


if __name__ == "__main__":
    sys.exit(main())
