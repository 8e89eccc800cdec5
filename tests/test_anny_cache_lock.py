"""Two first-use builds of Anny's cache at once must not corrupt it (diffav.body.anny_body): the
build holds a per-folder lock, its entries are written whole or not at all, and an unreadable
entry left by an older build is set aside. The real build takes 45 s or more, so two processes
race here on a small fake build through the same primitives."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from diffav.body import anny_body
from diffav.io.atomic import _umask
from diffav.io.locks import atomic_save, folder_lock

ROOT = Path(__file__).resolve().parents[1]
CHUNKS, CHUNK = 5, b"x" * 4096

# A fake "first use": build the entry if it is not there (slowly, in place, as anny writes), else
# read it; print what was found. The builder writes its first chunk, says so (``started``), and
# goes on only once the second process is about to take the lock (``ready``): however slowly
# the second starts, it comes while the entry is half written.
_RACER = """
import contextlib, sys, time
from pathlib import Path
from diffav.io.locks import folder_lock
folder, role, locking = Path(sys.argv[1]), sys.argv[2], sys.argv[3] == "lock"
chunks, chunk = int(sys.argv[4]), b"x" * int(sys.argv[5])
entry = folder / "entry.safetensors"
if role == "second":
    (folder / "ready").touch()
with (folder_lock(folder) if locking else contextlib.nullcontext()):
    if entry.exists():
        print(role, "read", len(entry.read_bytes()))
    else:
        with open(entry, "wb") as f:
            for k in range(chunks):
                f.write(chunk); f.flush()
                if k == 0:
                    (folder / "started").touch()
                    deadline = time.monotonic() + 120
                    while not (folder / "ready").exists() and time.monotonic() < deadline:
                        time.sleep(0.01)
                time.sleep(0.2)
        print(role, "built", len(entry.read_bytes()))
"""


def _race(folder: Path, locking: bool) -> dict[str, tuple[str, int]]:
    folder.mkdir(parents=True, exist_ok=True)
    mode = "lock" if locking else "nolock"
    args = [str(CHUNKS), str(len(CHUNK))]
    first = subprocess.Popen([sys.executable, "-c", _RACER, str(folder), "first", mode, *args], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    deadline = time.monotonic() + 120
    while not (folder / "started").exists():  # the second starts while the first is mid-build
        assert first.poll() is None and time.monotonic() < deadline, "the first build did not start"
        time.sleep(0.01)
    second = subprocess.run([sys.executable, "-c", _RACER, str(folder), "second", mode, *args], capture_output=True, text=True,
                            cwd=ROOT, timeout=120, check=False)
    out_first, _ = first.communicate(timeout=120)
    assert first.returncode == 0 and second.returncode == 0, second.stderr[-2000:]
    rows = [line.split() for line in (out_first + second.stdout).splitlines()]
    return {r[0]: (r[1], int(r[2])) for r in rows}


def test_a_second_first_use_waits_for_the_build_and_reads_it_whole(tmp_path):
    seen = _race(tmp_path / "cache", locking=True)
    assert seen == {"first": ("built", CHUNKS * len(CHUNK)), "second": ("read", CHUNKS * len(CHUNK))}


def test_without_the_lock_the_second_reads_a_half_written_entry(tmp_path):
    # The race is real (so the test above can fail): unlocked, the second reads a part.
    seen = _race(tmp_path / "cache", locking=False)
    assert seen["second"][0] == "read" and seen["second"][1] < CHUNKS * len(CHUNK), seen


def test_a_read_only_cache_is_used_without_a_lock(tmp_path, monkeypatch):
    def refuse(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr("builtins.open", refuse)
    with folder_lock(tmp_path):
        pass


def test_atomic_save_leaves_the_whole_entry_or_none(tmp_path):
    target = tmp_path / "entry.safetensors"

    def half_then_killed(obj, path):
        Path(path).write_bytes(b"half")
        raise KeyboardInterrupt  # a build stopped midway

    with pytest.raises(KeyboardInterrupt):
        atomic_save(half_then_killed)(None, target)
    assert list(tmp_path.iterdir()) == []  # no entry, no temporary file

    def whole(obj, path):
        assert Path(path).parent == tmp_path and Path(path) != target  # written beside, then renamed
        Path(path).write_bytes(b"whole entry")

    atomic_save(whole)(None, target)
    assert target.stat().st_mode & 0o777 == 0o666 & ~_umask()  # as a plain write leaves it
    assert target.read_bytes() == b"whole entry" and list(tmp_path.iterdir()) == [target]


def test_temporary_entries_do_not_count_as_a_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("ANNY_CACHE_DIR", str(tmp_path))
    (tmp_path / "v14").mkdir()
    (tmp_path / "v14" / ".load_data_abc.safetensors.x1y2.part").write_bytes(b"half")
    assert anny_body._cache_is_empty()


def test_anny_writes_its_entries_through_atomic_save_only_while_building():
    pytest.importorskip("anny")
    from anny.models.model_data import ModelData

    original = ModelData.save_safetensors
    with anny_body._atomic_cache_entries():
        assert ModelData.save_safetensors is not original
        assert ModelData.save_safetensors.__wrapped__ is original
    assert ModelData.save_safetensors is original


def test_an_unreadable_entry_is_set_aside(tmp_path):
    import torch
    from safetensors.torch import save_file

    good, bad = tmp_path / "v14" / "good.safetensors", tmp_path / "v14" / "bad.safetensors"
    good.parent.mkdir()
    save_file({"a": torch.arange(1000.0)}, str(good))
    save_file({"a": torch.arange(1000.0)}, str(bad))
    tail = tmp_path / "v14" / "tail.safetensors"
    save_file({"a": torch.arange(1000.0)}, str(tail))
    bad.write_bytes(bad.read_bytes()[:100])  # truncated, as a killed in-place write leaves it
    tail.write_bytes(tail.read_bytes()[:-8])  # the header whole, the data short
    assert anny_body._set_aside_unreadable_entries(tmp_path) == [bad.with_suffix(".corrupt"), tail.with_suffix(".corrupt")]
    assert good.exists() and not bad.exists() and bad.with_suffix(".corrupt").exists()
