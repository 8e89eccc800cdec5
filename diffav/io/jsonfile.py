"""Reading the JSON files users hand over (keypoints, cameras, poses, presets), with the one-line
errors of the rest of diffav: the path first, then what is wrong with it."""

from __future__ import annotations

import json
from pathlib import Path

from diffav.errors import InputError


def read_json(path: str | Path, what: str, not_found: str = ""):
    """The parsed contents of ``path``.

    Args:
        what: what the file should be, for the messages ("keypoint", "camera", ...).
        not_found: appended to the not-found message (e.g. the names one could give instead).

    Raises:
        InputError: the file is missing, a folder, unreadable, not UTF-8 or not JSON.
    """
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: {what} file not found{not_found}") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, not a {what} JSON") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        # JSON errors carry the line and column; one line of them is enough.
        raise InputError(f"{path}: not a readable {what} JSON ({' '.join(str(exc).split())[:120]})") from None
