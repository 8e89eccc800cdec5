"""JSON output: json_safe turns numpy values, paths and non-finite floats into valid JSON."""

import json
import math
from pathlib import Path

import numpy as np

from diffav.io.atomic import json_safe, remove_temporaries, write_json


def test_json_safe_and_write_json(tmp_path):
    obj = {"psnr": math.inf, "nan": np.float32("nan"), "n": np.int64(3), "a": np.arange(3, dtype=np.float32),
           "p": Path("x/y"), 1: (np.float64(0.5), [np.inf])}
    safe = json_safe(obj)
    assert safe == {"psnr": None, "nan": None, "n": 3, "a": [0.0, 1.0, 2.0], "p": "x/y", "1": [0.5, [None]]}
    out = write_json(tmp_path / "r.json", safe)
    assert json.loads(out.read_text()) == safe
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]  # no temporary file left


def test_remove_temporaries(tmp_path):
    """Only atomic_path's temporary files and write_obj's temporary folders go (their exact
    names), and only the given target's when a stem is given; a user's own dotfiles stay."""
    from diffav.io.atomic import atomic_path

    with atomic_path(tmp_path / "a.png") as t:
        killed = t.name  # what a write killed at this point would leave
    names = (killed, ".a.x1y2z3w4.tmp.json", ".ab.x1y2z3w4.tmp.png", ".b.x1y2z3w4.tmp.exr", ".hidden", "c.tmp", ".config.tmp",
             ".a.short.tmp.png")
    for name in names:
        (tmp_path / name).write_text("x")
    # write_obj's folders, as mkdtemp names them, with a file in one; and a user's dotfolder.
    for name in (".a.obj.k3x9ab_c", ".scan.obj.q1w2e3r4", ".b.obj"):
        (tmp_path / name).mkdir()
    (tmp_path / ".scan.obj.q1w2e3r4" / "scan.png").write_text("x")
    assert remove_temporaries(tmp_path, "a.") == 3
    left = [".a.short.tmp.png", ".ab.x1y2z3w4.tmp.png", ".b.obj", ".b.x1y2z3w4.tmp.exr", ".config.tmp", ".hidden", ".scan.obj.q1w2e3r4",
            "a.png", "c.tmp"]
    assert sorted(p.name for p in tmp_path.iterdir()) == left
    assert remove_temporaries(tmp_path) == 3
    gone = (".ab.x1y2z3w4.tmp.png", ".b.x1y2z3w4.tmp.exr", ".scan.obj.q1w2e3r4")
    assert sorted(p.name for p in tmp_path.iterdir()) == [n for n in left if n not in gone]
    assert remove_temporaries(tmp_path / "missing") == 0
