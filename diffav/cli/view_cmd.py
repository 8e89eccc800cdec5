"""``diffav view AVATAR_DIR``: one self-contained HTML page of an avatar (the rigged GLB, its
clips, the segmentation), written beside it or to ``--out``, and its path printed.

``diffav.cli.main`` runs :func:`main` for the ``view`` command (its MODULES table).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import tyro

from diffav.avatar.viewer import write_viewer
from diffav.cli.common import run_cli
from diffav.errors import InputError


@dataclass
class ViewConfig:
    """Write an avatar's viewer: one HTML page (three.js inlined, nothing fetched) with orbit controls, its animation clips and a texture / segmentation toggle; open it in a browser.

    Attributes:
        out: the page to write; default AVATAR_DIR/viewer.html.
        open: also open it in the default browser.
    """

    avatar: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="AVATAR_DIR", help="avatar folder written by 'diffav avatar' or 'diffav edit'.")] = ""
    out: str | None = None
    open: bool = False


def _view(cfg: ViewConfig) -> int:
    if not cfg.avatar:
        raise InputError("give the avatar folder: diffav view AVATAR_DIR")
    path = write_viewer(cfg.avatar, cfg.out)
    print(path)
    if cfg.open:
        import webbrowser

        webbrowser.open(path.resolve().as_uri())
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_cli(ViewConfig, _view, argv, "diffav view", "rerun the same command")
