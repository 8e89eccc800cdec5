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
    """Only atomic_path's temporaries go, and only the given target's when a stem is given."""
    for name in (".a.x1.tmp.png", ".a.x2.tmp.json", ".ab.x3.tmp.png", ".b.x4.tmp.exr", "a.png", ".hidden", "c.tmp"):
        (tmp_path / name).write_text("x")
    assert remove_temporaries(tmp_path, "a.") == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == [".ab.x3.tmp.png", ".b.x4.tmp.exr", ".hidden", "a.png", "c.tmp"]
    assert remove_temporaries(tmp_path) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == [".hidden", "a.png", "c.tmp"]
    assert remove_temporaries(tmp_path / "missing") == 0
