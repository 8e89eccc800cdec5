"""``diffav export AVATAR_DIR --layout TARGET.obj --out DIR`` and ``diffav import-texture TEXTURE
--layout SOURCE.obj AVATAR_DIR --out DIR``: an avatar's maps in another mesh's UV layout, and a
texture from another layout on an avatar (the library: :mod:`diffav.edit.layout`).

``diffav.cli.main`` runs :func:`main` for ``export`` and :func:`import_main` (through
``diffav.cli.import_texture_cmd``) for ``import-texture`` (its MODULES table).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import tyro

from diffav.cli.common import run_cli
from diffav.edit.layout import (
    export_layout,
    import_texture,
    write_imported_avatar,
    write_layout_export,
)
from diffav.errors import InputError

_AVATAR = "avatar folder written by 'diffav avatar' or 'diffav edit'."


@dataclass
class _Correspondence:
    """Options of the closest-surface correspondence.

    Attributes:
        layout: the other mesh (OBJ with texture coordinates; PLY/GLB through trimesh), lying on the avatar's surface.
        max_distance: texels farther than this from the other surface take nothing from it, metres.
        min_coverage: refuse a mesh with a smaller fraction of its texels within --max-distance (it does not lie on the body).
        pose: the avatar surface the mesh lies on: fitted (avatar.obj as written) or rest (Anny's rest pose, clothed).
    """

    layout: str = ""
    max_distance: float = 0.03
    min_coverage: float = 0.5
    pose: str = "fitted"


@dataclass
class ExportLayoutConfig(_Correspondence):
    """Bake an avatar's texture and segmentation into another mesh's UV layout (an SMPL template, the DensePose atlas, ...) by closest-surface correspondence; texels it cannot cover are marked in coverage.png and counted in layout.json.

    Attributes:
        out: output folder: texture.png, segmentation.png, coverage.png, layout.json, layout.obj/.mtl.
        size: side of the maps written, texels.
    """

    avatar: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="AVATAR_DIR", help=_AVATAR)] = ""
    out: str = "layout_out"
    size: int = 1024


@dataclass
class ImportTextureConfig(_Correspondence):
    """Bring a texture made in another mesh's UV layout (a SMPL-UV texture, ...) onto an avatar: a new avatar folder with that texture; texels the other mesh does not reach keep the avatar's own (counted in import.json).

    Attributes:
        out: output folder: a new avatar folder (what 'diffav avatar' writes) plus import.json and coverage.png.
    """

    texture: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="TEXTURE", help="the texture (PNG/JPEG, square) in --layout's UV layout.")] = ""
    avatar: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="AVATAR_DIR", help=_AVATAR)] = ""
    out: str = "import_out"


def _need(value: str, what: str) -> None:
    if not value:
        raise InputError(f"give {what}")


def _export(cfg: ExportLayoutConfig) -> int:
    _need(cfg.avatar, "the avatar folder: diffav export AVATAR_DIR --layout TARGET.obj --out DIR")
    _need(cfg.layout, "the target mesh: --layout TARGET.obj")
    res = export_layout(cfg.avatar, cfg.layout, cfg.size, cfg.max_distance, cfg.min_coverage, cfg.pose)
    paths = write_layout_export(cfg.out, res)
    t, d = res.report["texels"], res.report["distance_mm"]
    print(f"{cfg.out}: {t['baked']} of {t['layout']} layout texels baked ({res.report['covered_fraction']:.1%}), "
          f"{t['too_far']} farther than {res.report['max_distance_mm']:g} mm (marked in coverage.png); "
          f"distance median {d['median']} mm, max {d['max']} mm")
    print(f"report: {paths['report']}")
    return 0


def _import(cfg: ImportTextureConfig) -> int:
    from diffav.fit.loop import torch_threads

    _need(cfg.texture, "the texture: diffav import-texture TEXTURE --layout SOURCE.obj AVATAR_DIR --out DIR")
    _need(cfg.avatar, "the avatar folder: diffav import-texture TEXTURE --layout SOURCE.obj AVATAR_DIR --out DIR")
    _need(cfg.layout, "the texture's mesh: --layout SOURCE.obj")
    with torch_threads(1):
        res = import_texture(cfg.texture, cfg.layout, cfg.avatar, cfg.max_distance, cfg.min_coverage, cfg.pose)
        paths = write_imported_avatar(cfg.out, res)
    t = res.report["texels"]
    print(f"{cfg.out}: {t['imported']} of {t['layout']} avatar texels took the new texture ({res.report['covered_fraction']:.1%}), "
          f"{t['kept']} kept the avatar's own (marked in coverage.png)")
    print(f"report: {paths['report']}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``diffav export``: exit 0 when written, 2 on bad input (one line, nothing written), 1 on a system error."""
    return run_cli(ExportLayoutConfig, _export, argv, "diffav export", "rerun the same command")


def import_main(argv: list[str] | None = None) -> int:
    """``diffav import-texture``: exit codes as :func:`main`."""
    return run_cli(ImportTextureConfig, _import, argv, "diffav import-texture", "rerun the same command")
