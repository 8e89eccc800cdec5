"""``diffav avatar PHOTO --out DIR``: one photo of a person in, a textured, animatable avatar out.

``diffav.cli.main`` runs :func:`main` for the ``avatar`` command (its MODULES table); it also
runs on its own as ``python -m diffav.cli.avatar_cmd``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Annotated

import tyro

from diffav.photo.pipeline import PhotoAvatarConfig


@dataclass
class AvatarCommand(PhotoAvatarConfig):
    """Build a textured, animatable avatar from one photo: fit body and camera, complete the 360-degree texture, segmentation and clothing displacement, export GLB/OBJ, check the re-render, animate."""

    photo: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="PHOTO", help="the photo (JPEG or PNG, RGBA too).")] = ""


def avatar_command(cfg: PhotoAvatarConfig) -> int:
    from diffav.photo.pipeline import format_summary, run_photo_avatar

    print(format_summary(run_photo_avatar(cfg)))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Exit 0 when the avatar was written, 2 on bad input (one line), 1 on a system error."""
    from diffav.cli.common import run_cli

    return run_cli(AvatarCommand, avatar_command, argv, "diffav avatar", "rerun the same command to start again")


if __name__ == "__main__":
    sys.exit(main())
