"""The real keypoint and person-mask model, MediaPipe 0.10.14, in the test run.

MediaPipe pins protobuf < 5 and the dev environment's TensorBoard needs >= 6.31, so it cannot sit
in the venv. ``make test`` installs it into ``.mediapipe_site/`` instead (see the Makefile), and
this test runs the MediaPipe tests of test_photo.py and test_registration.py in a subprocess with
that folder on PYTHONPATH; in this process they skip. Where mediapipe is importable here (an
environment with ``diffav[photo]``), they have run in-process and this test skips.
"""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SITE = ROOT / ".mediapipe_site"
TESTS = ["tests/test_photo.py::test_mediapipe_finds_synthetic_person",
         "tests/test_registration.py::test_mediapipe_finds_the_joints_of_a_rendered_scan"]


def test_mediapipe_tests_pass_in_the_side_environment():
    if importlib.util.find_spec("mediapipe") is not None:
        pytest.skip("mediapipe is importable here: its tests ran in this process")
    if not (SITE / ".installed").is_file():
        pytest.skip(f"no {SITE.name}/ (make test builds it; its download failed or was not run)")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SITE), *filter(None, [os.environ.get("PYTHONPATH")])])}
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *TESTS], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=900)
    tail = (p.stdout[-3000:] + p.stderr[-2000:]).strip()
    assert p.returncode == 0, tail
    assert f"{len(TESTS)} passed" in p.stdout, tail  # ran, not skipped
