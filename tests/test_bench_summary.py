"""BENCHMARKS.md's summary (eval/bench_summary.py): generated from the dated sections, the
latest run of each benchmark, idempotent, the record below left as it was."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("bench_summary", ROOT / "eval" / "bench_summary.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("bench_summary", mod)  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


RECORD = """# diffav benchmarks

Rows are appended by the scripts in `eval/`.

## bench_photo.py --speed, 2026-12-16 19:47

Machine: 2 cores, Old CPU, Linux; load average 1.0.

| benchmark | configuration | result | target | met |
|---|---|---|---|---|
| default job wall time | ryota.png | 24.7 s | < 20 s | no |

## bench_render.py, 2026-12-17 10:00

Machine: 2 cores, Some CPU, Linux; Mitsuba llvm_ad_rgb.

Code: commit 1234567.

| benchmark | configuration | result | target | met |
|---|---|---|---|---|
| path traced RGB | 512² 64 spp \\| multijitter | 0.63 s |  |  |

## bench_photo.py --speed, 2026-12-18 18:49

Machine: 2 cores, AMD EPYC, Linux; code of 148d50e (several photos per process)

| benchmark | configuration | result | target | met |
|---|---|---|---|---|
| default job wall time | ryota.png | 15.0 s | < 20 s | yes |
| stage times | ryota.png | load 1.7 |  |  |
"""


def test_summary_holds_each_benchmarks_latest_run_and_leaves_the_record_alone():
    bs = _module()
    text = bs.with_summary(RECORD)
    head, rest = text.split(bs.END)
    assert RECORD.split("\n## ", 1)[1] in rest  # the dated sections, unchanged
    assert "### bench_photo.py --speed" in head and "### bench_render.py" in head
    photo = head.split("### bench_photo.py --speed")[1].split("###")[0]
    assert "2026-12-18 18:49, commit 148d50e, 2 cores, AMD EPYC, Linux" in photo
    assert "15.0 s" in photo and "24.7 s" not in photo  # the latest run only
    assert "stage times" not in photo  # rows with a target are the headline
    render = head.split("### bench_render.py")[1]
    assert "commit 1234567" in render and "512² 64 spp \\| multijitter | 0.63 s" in render  # an escaped pipe stays in its cell
    assert bs.with_summary(text) == text  # regenerating changes nothing
    assert [s.title for s in bs.parse_sections(text)] == ["bench_photo.py --speed", "bench_render.py", "bench_photo.py --speed"]


def test_the_shipped_benchmarks_file_has_a_current_summary():
    """BENCHMARKS.md's summary is the one its sections give (a hand edit, or a section appended
    without regenerating it, fails here)."""
    bs = _module()
    text = (ROOT / "BENCHMARKS.md").read_text()
    assert bs.START in text and bs.with_summary(text) == text
