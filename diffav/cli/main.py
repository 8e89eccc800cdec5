"""``diffav``: the command line. Subcommands are thin: each parses a library config dataclass
(whose field docstrings are the help text; a command subclasses it only to add a positional
argument) with tyro and calls the library, which validates it."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Annotated, Union

import tyro

from diffav.cli.common import parse, run_guarded, setup_logging
from diffav.demo import DemoSettings, format_summary, run_demo
from diffav.render.backend import set_backend
from diffav.render_job import RenderJobConfig

_MESH_HELP = (
    "a mesh file trimesh reads (OBJ/PLY/GLB, textured or with vertex colours); omit it to render "
    "the default body (Anny) in a procedural texture."
)


@dataclass
class RenderCommand(RenderJobConfig):
    """Render a mesh (or the default body) from a camera rig: every pass per view, a contact sheet, a turntable animation. A rerun resumes."""

    # Positional anywhere on the line: `diffav render --res 64 mesh.obj` works too.
    mesh: Annotated[str | None, tyro.conf.Positional, tyro.conf.arg(metavar="[MESH]", help=_MESH_HELP)] = None


@dataclass
class InfoConfig:
    """Print the Mitsuba backend that diffav would use here, and the default body's statistics."""

    body: bool = True


def _render(cfg: RenderJobConfig) -> int:
    from diffav.render_job import format_summary, run_render

    print(format_summary(run_render(cfg)))
    return 0


def _demo(cfg: DemoSettings) -> int:
    print(format_summary(run_demo(cfg), cfg.out))
    return 0


def _info(cfg: InfoConfig) -> int:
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


def _mesh_option_to_positional(args: list[str]) -> list[str]:
    """Accept the older ``--mesh FILE`` / ``--mesh=FILE`` spelling of the positional MESH."""
    out, mesh = [], None
    i = 0
    while i < len(args):
        a = args[i]
        if a == "--mesh" and i + 1 < len(args):
            mesh = args[i + 1]
            i += 2
            continue
        if a.startswith("--mesh="):
            mesh = a.split("=", 1)[1]
            i += 1
            continue
        out.append(a)
        i += 1
    return out if mesh is None else [mesh, *out]


COMMANDS = {
    "render": (_render, RenderCommand),
    "demo": (_demo, DemoSettings),
    "info": (_info, InfoConfig),
}


# Two-word commands, each a module with its own ``main(argv)``; imported only when used.
NESTED = {
    "synth": {"scans": "diffav.cli.synth_cmd"},
    "dataset": {"build": "diffav.cli.dataset_cmd"},
    "eval": {"completion": "diffav.cli.eval_cmd"},
}
# One-word commands, each a module whose main(argv) parses its config with tyro (common.run_cli);
# imported only when used: the train and register configs import torch, which would add seconds
# to every other command if they all sat in one tyro union here.
MODULES = {
    "train": "diffav.cli.train_cmd",
    "complete": "diffav.cli.complete_cmd",
    "avatar": "diffav.cli.avatar_cmd",
    "register": "diffav.cli.register_cmd",
    "edit": "diffav.cli.edit_cmd",
    "view": "diffav.cli.view_cmd",
    "export": "diffav.cli.layout_cmd",
    "import-texture": "diffav.cli.import_texture_cmd",
}
# The one line ``diffav --help`` shows for each command that lives in a module of its own (the
# module is imported only when its command runs, so the listing cannot read its config's
# docstring without the imports; tests/test_cli.py checks every command has its line).
SUMMARIES = {
    "avatar": "A photo of a person -> a textured, animatable avatar (GLB, OBJ, re-render check, animations).",
    "register": "A scan (a mesh file) -> a registered subject folder that 'diffav dataset build' reads.",
    "edit": "An avatar with a new garment texture, another avatar's garment, or new sleeve and trouser lengths.",
    "view": "An avatar's rigged GLB in one self-contained HTML page.",
    "export": "An avatar's texture and segmentation baked into another mesh's UV layout.",
    "import-texture": "A texture in another mesh's UV layout onto an avatar (a new avatar folder).",
    "complete": "Partial UV maps -> completed texture, segmentation and displacement (the networks).",
    "synth": "'synth scans': synthetic clothed subjects with exact ground truth.",
    "dataset": "'dataset build': training views and partial UV maps of subjects.",
    "train": "Train a completion network (a stage, or a preset by name).",
    "eval": "'eval completion': the networks against the baselines on held-out subjects.",
}
DESCRIPTION = (
    "diffav: 360-degree textured avatars in a body model's UV space, rendered with Mitsuba 3. "
    "'diffav COMMAND --help' explains a command and its options."
)


def _nested(argv: list[str]) -> int:
    import importlib

    group, rest = argv[0], argv[1:]
    choices = NESTED[group]
    if not rest or rest[0] not in choices:
        if rest and rest[0] in ("-h", "--help"):
            print(f"usage: diffav {group} {{{','.join(choices)}}} [OPTIONS]   (diffav {group} {next(iter(choices))} --help)")
            return 0
        got = f"'{rest[0]}'" if rest else "nothing"
        print(f"diffav: error: 'diffav {group}' needs one of: {', '.join(choices)} (got {got})", file=sys.stderr)
        return 2
    return importlib.import_module(choices[rest[0]]).main(rest[1:])


def _listed(name: str) -> type:
    """An empty config that only lists ``name`` in ``diffav --help``: :func:`main` hands a
    command of :data:`MODULES` or :data:`NESTED` its own argv before tyro parses anything."""
    import dataclasses

    return dataclasses.make_dataclass(f"Listed_{name.replace('-', '_')}", [])


def _run_module(argv: list[str]) -> int:
    """Run a command of :data:`NESTED` or :data:`MODULES` (``argv[0]``) on the rest of ``argv``."""
    import importlib

    if argv[0] in NESTED:
        return _nested(argv)
    return importlib.import_module(MODULES[argv[0]]).main(argv[1:])


def _summary(doc: str | None) -> str:
    """A config's docstring up to its first blank line: the options list their own fields, so
    the "Attributes:" block would only say it all twice."""
    return " ".join((doc or "").strip().split("\n\n")[0].split())


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``diffav`` command. Errors the user can fix print one line, exit 2."""
    setup_logging()
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and (argv[0] in NESTED or argv[0] in MODULES):
        return _run_module(argv)
    if argv and argv[0] == "render":
        argv = ["render", *_mesh_option_to_positional(argv[1:])]
    # Every command in one union, so 'diffav --help' lists them all with their summaries; only
    # COMMANDS' are parsed here, the others' entries are never reached (dispatched above).
    listed = {name: _listed(name) for name in SUMMARIES}
    subcommands = [Annotated[cls, tyro.conf.subcommand(name, description=_summary(cls.__doc__))] for name, (_, cls) in COMMANDS.items()]
    subcommands += [Annotated[cls, tyro.conf.subcommand(name, description=SUMMARIES[name])] for name, cls in listed.items()]
    cfg = parse(Union[tuple(subcommands)], argv, "diffav", description=DESCRIPTION)  # noqa: UP007 -- built at run time
    if isinstance(cfg, int):
        return cfg
    for name, cls in listed.items():
        if type(cfg) is cls:  # not reached from a command line (see above); its own usage if it were
            return _run_module([name])
    fn = next(f for f, cls in COMMANDS.values() if type(cfg) is cls)
    hint = "rerun to start again" if fn is _demo else "finished views are kept, rerun the same command to resume"
    return run_guarded(fn, cfg, hint)


def entry() -> None:
    """The ``diffav`` console script: :func:`main`, then an exit without the interpreter's teardown.

    Tearing down torch, Dr.Jit and warp takes 0.5-1.3 s on 2 cores (measured on ``diffav edit``)
    and does nothing for a finished command: every output is written, closed and renamed into
    place before ``main`` returns. So Python's own buffers and log handlers are flushed and the
    process ends with ``os._exit``. An exception ``main`` did not handle (a bug) leaves the normal
    way, with its traceback. In-process callers (tests, scripts) call ``main`` and keep a normal exit.
    """
    import logging
    import os

    rc = main()
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(int(rc or 0))


if __name__ == "__main__":
    entry()
