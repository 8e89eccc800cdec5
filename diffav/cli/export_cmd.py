"""``diffav export AVATAR_DIR --layout TARGET.obj --out DIR``: the avatar's texture and
segmentation baked into another mesh's UV layout (:mod:`diffav.registration.layout`).

``diffav.cli.main`` runs :func:`main` for the ``export`` command (its MODULES table).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import tyro

from diffav.cli.common import run_cli


@dataclass
class ExportConfig:
    """Bake an avatar's texture and segmentation into the UV layout of another mesh that lies on the avatar's surface (an SMPL template you hold a licence for, a re-UV'd copy of avatar.obj, ...), by closest-surface correspondence. Texels the avatar does not cover stay empty and are counted.

    Attributes:
        layout: the target mesh with texture coordinates (OBJ, GLB, ...), metres, Y up, lying
            on the avatar's surface in the pose given by --pose.
        out: output folder: texture.png (sRGB), segmentation.png (garment labels),
            covered.png (255 where the avatar covers the texel), layout.json.
        size: side of the output maps, texels.
        pose: the avatar surface the target lies on: 'fitted' (avatar.obj's) or 'rest' (Anny's
            rest pose, the clothing kept).
    """

    avatar: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="AVATAR_DIR", help="avatar folder written by 'diffav avatar' or 'diffav edit'.")] = ""
    layout: str = ""
    out: str = "export_out"
    size: int = 1024
    pose: str = "fitted"


def _export(cfg: ExportConfig) -> int:
    import json
    from pathlib import Path

    import numpy as np

    from diffav.edit.folder import read_avatar
    from diffav.errors import InputError
    from diffav.io.atomic import check_writable_dir, ensure_writable_dir, write_bytes
    from diffav.io.images import write_png
    from diffav.registration.layout import mesh_with_uv, transfer_maps

    if not cfg.avatar:
        raise InputError("give the avatar folder: diffav export AVATAR_DIR --layout TARGET.obj")
    if not cfg.layout:
        raise InputError("--layout: give the target mesh (with texture coordinates)")
    if cfg.size <= 0 or cfg.size > 8192:
        raise InputError(f"--size must be in 1..8192, got {cfg.size}")
    if cfg.pose not in ("fitted", "rest"):
        raise InputError(f"--pose must be fitted or rest, got {cfg.pose!r}")
    check_writable_dir(cfg.out)
    maps = read_avatar(cfg.avatar)
    target = mesh_with_uv(cfg.layout)
    from diffav.body import default_body
    from diffav.edit.writer import build_avatar

    avatar = build_avatar(default_body(), maps)
    surface = avatar.vertices if cfg.pose == "fitted" else avatar.rest_vertices
    got = transfer_maps(surface, avatar.faces, avatar.uv, avatar.uv_faces, avatar.texture, avatar.segmentation,
                        *target, cfg.size, what=f"{cfg.layout} (--layout)")
    out = ensure_writable_dir(cfg.out)
    write_png(out / "texture.png", got.texture)
    write_png(out / "segmentation.png", got.labels.astype(np.uint8))
    write_png(out / "covered.png", got.covered.astype(np.uint8) * 255)
    record = {"format": "diffav-layout-export-1", "avatar": str(Path(cfg.avatar)), "layout": str(Path(cfg.layout)),
              "pose": cfg.pose, "size": cfg.size, **got.summary()}
    write_bytes(out / "layout.json", (json.dumps(record, indent=1) + "\n").encode())
    s = got.summary()
    print(f"{out}: texture.png, segmentation.png in {Path(cfg.layout).name}'s layout; the avatar covers "
          f"{100 * s['coverage']:.2f} % of its {s['layout_texels']} layout texels ({s['uncovered_texels']} left empty, see covered.png)")
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_cli(ExportConfig, _export, argv, "diffav export", "rerun the same command")
