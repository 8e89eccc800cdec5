"""Reading diffav's weight files (safetensors with a ``format`` tag in their metadata): one
place that turns a missing, truncated or foreign file into one line naming it."""

from __future__ import annotations

from pathlib import Path

from diffav.errors import InputError


def read_weights(path: str | Path, fmt: str, kind: str, missing: str | None = None) -> tuple[dict, dict]:
    """The state dict and metadata of a safetensors file whose metadata ``format`` is ``fmt``.

    Args:
        kind: what the file should be, for the messages ("completion model").
        missing: the message's noun when the file is absent (default: ``kind``).

    Raises:
        InputError: the file is missing, unreadable (truncated, corrupt) or not ``fmt``.
    """
    from safetensors import SafetensorError, safe_open
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: {missing or kind} not found")
    try:
        with safe_open(str(path), "pt") as f:
            md = f.metadata() or {}
        sd = load_file(str(path))
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise InputError(f"{path}: not a readable safetensors file ({' '.join(str(exc).split())[:120]}); is it truncated or corrupt?") from None
    if md.get("format") != fmt:
        raise InputError(f"{path}: not a diffav {kind} (format {md.get('format')!r}, expected {fmt!r})")
    return sd, md
