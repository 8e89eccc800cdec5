"""What every ``diffav`` entry point shares: logging set-up, parsing a config with tyro, and
turning errors the user can fix into one line on stderr instead of a traceback.

The checks themselves live with the configs (their ``validate()``, which the library's entry
points call before any work), not in the commands: a script that builds the config gets them too.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Callable
from typing import Any

from diffav.errors import DiffavError


def setup_logging() -> None:
    level = os.environ.get("DIFFAV_LOG", "WARNING").upper()
    if not isinstance(logging.getLevelName(level), int):
        level = "WARNING"  # a typo in DIFFAV_LOG must not turn into a traceback
    logging.basicConfig(level=level, format="diffav: %(message)s")


def one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or exc.__class__.__name__


def tyro_error_line(text: str, prog: str) -> str:
    """tyro's boxed parse error (an invalid choice, an unknown option, a bad value) as one line:
    the box's message without its frame and title, then where the help is (tyro's own pointer,
    else ``prog --help``)."""
    import re

    frame = "╭╮╰╯│─"
    lines = [line.strip().strip(frame).strip() for line in text.splitlines()]
    if any(ch in text for ch in "╭│"):
        lines = lines[1:]  # the title ("Invalid choice"), which the message says again
    body, rest = [], []
    for i, line in enumerate(lines):
        if line and not line.strip("─ "):  # the separator before the option's help and the pointer
            rest = lines[i + 1:]
            break
        body.append(line)
    pointer = next((m.group(1) for m in map(re.compile(r"For full helptext, (?:run|see) (.+)").search, rest) if m), f"{prog} --help")
    message = " ".join(" ".join(body).split()) or " ".join(text.split())
    return f"{message} (see {pointer.strip()})"


def parse(config_type: Any, argv: list[str], prog: str, **tyro_kwargs):
    """The parsed config, or the exit code when tyro exits (``--help``, bad options). A bad
    option is one line on stderr, ``diffav: error: ...``, as every other bad input."""
    import contextlib
    import io

    import tyro

    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            cfg = tyro.cli(config_type, args=argv, prog=prog, **tyro_kwargs)
    except SystemExit as exc:
        code = exc.code
        code = code if isinstance(code, int) else (0 if code is None else 2)
        text = err.getvalue()
        if code == 2 and text.strip():
            print(f"diffav: error: {tyro_error_line(text, prog)}", file=sys.stderr)
        elif text:
            sys.stderr.write(text)
        return code
    sys.stderr.write(err.getvalue())  # warnings while parsing, as they came
    return cfg


def run_guarded(command: Callable[[Any], int], cfg: Any, resume_hint: str) -> int:
    """Run ``command(cfg)``. Exit codes: its own; 2 for a DiffavError (bad input); 1 for an
    OSError such as a full disk; 130 when interrupted, with ``resume_hint`` printed."""
    try:
        return command(cfg)
    except DiffavError as exc:
        print(f"diffav: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:  # disk full, folder removed mid-job, ...: not a bug, no traceback
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"diffav: error: {where}{exc.strerror or one_line(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"diffav: interrupted; {resume_hint}", file=sys.stderr)
        return 130


def run_cli(config_type: Any, command: Callable[[Any], int], argv: list[str] | None, prog: str, resume_hint: str) -> int:
    """Parse ``argv`` into ``config_type`` and run ``command`` on it, errors as one line."""
    setup_logging()
    cfg = parse(config_type, list(sys.argv[1:] if argv is None else argv), prog)
    if isinstance(cfg, int):
        return cfg
    return run_guarded(command, cfg, resume_hint)
