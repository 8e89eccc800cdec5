"""Sample lines: one JSON object per frontal view, per subject in ``samples/<subject>.jsonl``
(written atomically when the subject finishes: its presence marks the subject done), assembled
into ``manifest.jsonl`` sorted by subject, then view.

Lines hold only values that are the same in every run with the same seed (relative paths, no
timestamps, no host names), with sorted keys and compact separators, so the same seed gives a
byte-identical manifest whatever executor, worker count or shard order built it.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from diffav.errors import InputError
from diffav.io.atomic import write_bytes

log = logging.getLogger(__name__)

MANIFEST = "manifest.jsonl"
REQUIRED_KEYS = ("subject", "view", "files", "config_hash")
SAMPLE_FILES = ("partial_texture", "partial_segmentation", "visibility")


def dumps(obj: dict) -> str:
    """The canonical one-line JSON of a sample."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def samples_path(out_dir: Path, subject: str) -> Path:
    return Path(out_dir) / "samples" / f"{subject}.jsonl"


def write_subject_samples(out_dir: Path, subject: str, samples: list[dict]) -> Path:
    """Write a subject's sample lines (sorted by view) atomically; this marks the subject done."""
    path = samples_path(out_dir, subject)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [dumps(s) for s in sorted(samples, key=lambda s: s["view"])]
    return write_bytes(path, ("\n".join(lines) + "\n").encode() if lines else b"")


def parse_lines(path: Path, text: str) -> list[dict]:
    """Parse JSON lines; a bad line -> InputError naming the file and the line number."""
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}:{n}: not a JSON line ({exc.msg})") from None
        if not isinstance(obj, dict):
            raise InputError(f"{path}:{n}: a sample must be a JSON object, got {type(obj).__name__}")
        missing = [k for k in REQUIRED_KEYS if k not in obj]
        if missing:
            raise InputError(f"{path}:{n}: sample lacks {', '.join(missing)}")
        if not isinstance(obj["files"], dict) or not all(k in obj["files"] for k in SAMPLE_FILES):
            raise InputError(f"{path}:{n}: sample 'files' must name {', '.join(SAMPLE_FILES)}")
        out.append(obj)
    return out


def read_lines(path: str | Path) -> list[dict]:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(f"{path}: manifest not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a readable manifest ({exc})") from None
    return parse_lines(path, text)


def subject_done(out_dir: Path, subject: str, config_hash: str, input_hash: str) -> int | None:
    """Number of samples of a finished subject built with this config from these inputs, or None
    when it must be built (no samples file, another config or input, or an unreadable file)."""
    path = samples_path(out_dir, subject)
    if not path.is_file():
        return None
    try:
        lines = read_lines(path)
    except InputError as exc:
        log.warning("%s; building the subject again", exc)
        return None
    if not lines or any(s.get("config_hash") != config_hash or s.get("input_hash") != input_hash for s in lines):
        return None
    return len(lines)


def assemble_manifest(out_dir: Path, subjects: list[str], config_hash: str) -> tuple[int, list[str]]:
    """Write ``manifest.jsonl`` from the samples of every finished subject in ``subjects`` built
    with ``config_hash`` (other shards' subjects included), sorted by subject then view.

    Returns:
        (number of sample lines, subjects with no current samples).
    """
    out_dir = Path(out_dir)
    lines: list[str] = []
    missing = []
    for subject in sorted(subjects):
        path = samples_path(out_dir, subject)
        if not path.is_file():
            missing.append(subject)
            continue
        try:
            samples = read_lines(path)
        except InputError as exc:
            log.warning("%s; left out of the manifest", exc)
            missing.append(subject)
            continue
        if not samples or any(s.get("config_hash") != config_hash for s in samples):
            missing.append(subject)
            continue
        lines += [dumps(s) for s in sorted(samples, key=lambda s: s["view"])]
    write_bytes(out_dir / MANIFEST, ("\n".join(lines) + "\n").encode() if lines else b"")
    return len(lines), missing
