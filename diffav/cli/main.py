"""``diffav``: the command line. Subcommands are thin: each builds a config dataclass (whose field
docstrings are the help text) and calls the library."""

from __future__ import annotations

import logging
import os
import sys
from dataclasses import dataclass
from typing import Annotated

import tyro

from diffav.errors import DiffavError
from diffav.render.job import RenderJobConfig


@dataclass
class DemoConfig:
    """Render the default body in a procedural outfit on a turntable (the embedded default job).

    Attributes:
        out: output folder.
        views: turntable frames.
        res: image size, pixels.
        spp: samples per pixel.
    """

    out: str = "demo_out"
    views: int = 24
    res: int = 384
    spp: int = 32


@dataclass
class InfoConfig:
    """Print the Mitsuba backend that diffav would use here, and the default body's statistics."""

    body: bool = True


def _render(cfg: RenderJobConfig) -> int:
    from diffav.render.job import format_summary, run_render

    print(format_summary(run_render(cfg)))
    return 0


def _demo(cfg: DemoConfig) -> int:
    from diffav.render.job import format_summary, run_render

    job = RenderJobConfig(
        mesh=None,
        out=cfg.out,
        rig="turntable",
        views=cfg.views,
        res=cfg.res,
        spp=cfg.spp,
        passes="rgb,uv,part,mask,depth,normal,segmentation",
    )
    summary = run_render(job)
    print(format_summary(summary))
    print(f"demo done: open {summary['outputs'].get('animation', cfg.out)} and {summary['outputs']['contact_sheet']}")
    return 0


def _info(cfg: InfoConfig) -> int:
    from diffav.render.backend import set_backend

    b = set_backend(allow_scalar=True)
    print(f"mitsuba variant: {b.variant} (device {b.device}, differentiable {b.differentiable})")
    if b.llvm_path:
        print(f"libLLVM: {b.llvm_path}")
    if cfg.body:
        from diffav.body import default_body

        body = default_body()
        print(
            f"default body: Anny, {body.num_vertices} vertices, {len(body.faces)} faces, {len(body.uv)} uv, "
            f"{body.num_joints} joints, shape {body.shape_dim} phenotypes"
        )
    return 0


COMMANDS = {
    "render": (_render, RenderJobConfig),
    "demo": (_demo, DemoConfig),
    "info": (_info, InfoConfig),
}


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``diffav`` command. Errors the user can fix print one line, exit 2."""
    logging.basicConfig(level=os.environ.get("DIFFAV_LOG", "WARNING"), format="diffav: %(message)s")
    argv = sys.argv[1:] if argv is None else argv
    # MESH is positional for `render`; tyro wants it as --mesh.
    if argv and argv[0] == "render" and len(argv) > 1 and not argv[1].startswith("-"):
        argv = ["render", "--mesh", argv[1], *argv[2:]]
    subcommands = {name: Annotated[cls, tyro.conf.subcommand(name, description=cls.__doc__)] for name, (_, cls) in COMMANDS.items()}
    from typing import Union

    try:
        cfg = tyro.cli(Union[tuple(subcommands.values())], args=argv, prog="diffav")  # type: ignore[arg-type]
    except SystemExit as exc:
        return int(exc.code or 0)
    fn = next(f for f, cls in COMMANDS.values() if isinstance(cfg, cls))
    try:
        return fn(cfg)
    except DiffavError as exc:
        print(f"diffav: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("diffav: interrupted; finished views are kept, rerun the same command to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
