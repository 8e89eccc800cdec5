"""JSON output: json_safe turns numpy values, paths and non-finite floats into valid JSON."""

import json
import math
from pathlib import Path

import numpy as np

from diffav.io.atomic import json_safe, write_json


def test_json_safe_and_write_json(tmp_path):
    obj = {"psnr": math.inf, "nan": np.float32("nan"), "n": np.int64(3), "a": np.arange(3, dtype=np.float32),
           "p": Path("x/y"), 1: (np.float64(0.5), [np.inf])}
    safe = json_safe(obj)
    assert safe == {"psnr": None, "nan": None, "n": 3, "a": [0.0, 1.0, 2.0], "p": "x/y", "1": [0.5, [None]]}
    out = write_json(tmp_path / "r.json", safe)
    assert json.loads(out.read_text()) == safe
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]  # no temporary file left
