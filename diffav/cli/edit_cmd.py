"""``diffav edit texture|swap|length``: edit avatars that ``diffav avatar`` wrote (the paper's
"model editing"): a new texture for one garment, a garment swapped between two avatars, new
sleeve and trouser lengths. Each writes a new avatar folder.

``diffav.cli.main`` runs :func:`main` for the ``edit`` command (its MODULES table).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Annotated, Union

import tyro

from diffav.cli.common import run_cli
from diffav.edit.animate import length_frames
from diffav.edit.folder import check_same_resolution, garment_label, read_avatar
from diffav.edit.length import check_length
from diffav.errors import InputError
from diffav.io.atomic import check_writable_dir
from diffav.io.images import read_image


@dataclass
class _EditOutput:
    """Options every edit shares.

    Attributes:
        out: output folder: the edited avatar (GLB, OBJ, maps, turntable, report.png, edit.json).
        models: folder of the completion models (and length.safetensors); omit for the shipped ones.
        views: turntable frames (0: none).
        res: size of the turntable frames and the report's renders, pixels.
        spp: samples per pixel of every render.
    """

    out: str = "edit_out"
    models: str | None = None
    views: int = 12
    res: int = 192
    spp: int = 4


@dataclass
class EditTexture(_EditOutput):
    """Give one garment a new texture: the sample image tiled over the garment at its size on the body, then completed again by the texture network (folds, shading). Every other texel stays as it was.

    Attributes:
        garment: upper, lower or shoes.
        sample: the texture sample (PNG or JPEG): one tile.
        scale: size of one tile on the body, metres.
    """

    avatar: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="AVATAR", help="avatar folder written by 'diffav avatar'.")] = ""
    garment: str = "upper"
    sample: str = ""
    scale: float = 0.15


@dataclass
class EditSwap(_EditOutput):
    """Dress avatar A in avatar B's garment, with B's cut (sleeve length, shorts or trousers): the garment's partial texture and labels are exchanged, completed again, and a new displacement is predicted.

    Attributes:
        garment: upper or lower.
    """

    avatar_a: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="AVATAR_A", help="the avatar that is dressed.")] = ""
    avatar_b: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="AVATAR_B", help="the avatar whose garment it gets.")] = ""
    garment: str = "upper"


@dataclass
class EditLength(_EditOutput):
    """New sleeve and trouser lengths: the segmentation is cut to the new lengths, the length network repaints the arms and legs (texture and labels), and a new displacement is predicted.

    Attributes:
        sleeve: sleeve length, 0 (none) .. 1 (to the wrist); omit to keep the sleeves.
        legs: trouser length, 0 (none) .. 1 (to the ankle); omit to keep the legs.
        animate: also write length.gif, from the avatar's current lengths (as its segmentation shows them) to the new ones.
        frames: frames of length.gif.
    """

    avatar: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="AVATAR", help="avatar folder written by 'diffav avatar'.")] = ""
    sleeve: float | None = None
    legs: float | None = None
    animate: bool = False
    frames: int = 8


def _check_output(cfg: _EditOutput) -> None:
    for name in ("res", "spp"):
        if getattr(cfg, name) <= 0:
            raise InputError(f"--{name} must be positive, got {getattr(cfg, name)}")
    if cfg.views < 0:
        raise InputError(f"--views must be 0 or more, got {cfg.views}")
    check_writable_dir(cfg.out)


def _read_sample(path: str):
    if not path:
        raise InputError("give the texture sample: --sample IMAGE")
    img = read_image(path)
    if img.shape[-1] == 1:
        img = img.repeat(3, -1)
    return img[..., :3]


def edit_command(cfg) -> int:
    """Check every input, then edit and write. Bad input raises InputError before anything is written."""
    from pathlib import Path

    from diffav.body import default_body
    from diffav.completion.model import Completer, shipped_models_dir
    from diffav.edit import ops
    from diffav.edit.writer import FilmSettings, write_edit
    from diffav.fit.loop import torch_threads

    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    models = Path(cfg.models) if cfg.models else shipped_models_dir()
    extra = None
    if isinstance(cfg, EditTexture):
        av = read_avatar(cfg.avatar)
        garment_label(cfg.garment, ops.TEXTURE_GARMENTS)
        sample = _read_sample(cfg.sample)
        _check_output(cfg)
        before = [("before", av)]
    elif isinstance(cfg, EditSwap):
        av, other = read_avatar(cfg.avatar_a), read_avatar(cfg.avatar_b)
        check_same_resolution(av, other)
        garment_label(cfg.garment, ops.SWAP_GARMENTS)
        _check_output(cfg)
        before = [("A", av), ("B", other)]
    else:
        av = read_avatar(cfg.avatar)
        sleeve = None if cfg.sleeve is None else check_length(cfg.sleeve, "sleeve")
        legs = None if cfg.legs is None else check_length(cfg.legs, "legs")
        if sleeve is None and legs is None:
            raise InputError("give --sleeve and/or --legs (0: none, 1: to the wrist or ankle)")
        if cfg.animate and cfg.frames < 2:
            raise InputError(f"--frames must be at least 2, got {cfg.frames}")
        _check_output(cfg)
        before = [("before", av)]
    # One torch thread: the networks' tensors are small, and on 2 cores torch's second thread
    # spins while Dr.Jit renders (see PhotoAvatarConfig.torch_threads).
    with torch_threads(1):
        t0 = time.perf_counter()
        body = default_body()
        completer = Completer.load(models)
        length_model = ops.load_length_model(models / "length.safetensors") if isinstance(cfg, EditLength) else None
        timings["load"] = round(time.perf_counter() - t0, 3)

        t0 = time.perf_counter()
        if isinstance(cfg, EditTexture):
            result = ops.texture_edit(av, cfg.garment, sample, cfg.scale, completer, body)
        elif isinstance(cfg, EditSwap):
            result = ops.swap_edit(av, other, cfg.garment, completer)
        else:
            result = ops.length_edit(av, sleeve, legs, completer, length_model, body)
        timings["edit"] = round(time.perf_counter() - t0, 3)
        film = FilmSettings(cfg.views, cfg.res, cfg.spp)
        if isinstance(cfg, EditLength) and cfg.animate:
            t0 = time.perf_counter()
            extra = length_frames(av, sleeve, legs, completer, length_model, body, film, cfg.frames)
            timings["animate"] = round(time.perf_counter() - t0, 3)
        paths = write_edit(cfg.out, body, result, before, film, timings, extra)
    timings["total"] = round(time.perf_counter() - t_start, 3)
    print(f"edited avatar: {cfg.out} ({result.info['edit']}, {int(result.changed.sum())} texels changed, {timings['total']:.1f} s)")
    print(f"report: {paths['report']}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Exit 0 when the edited avatar was written, 2 on bad input (one line, nothing written), 1 on a system error."""
    cmds = Union[  # noqa: UP007 -- tyro reads the Union's subcommands
        Annotated[EditTexture, tyro.conf.subcommand("texture")],
        Annotated[EditSwap, tyro.conf.subcommand("swap")],
        Annotated[EditLength, tyro.conf.subcommand("length")],
    ]
    return run_cli(cmds, edit_command, argv, "diffav edit", "rerun the same command to start again")


if __name__ == "__main__":
    sys.exit(main())
