"""tools/precompile.py: the packages whose bytecode ``make setup`` writes."""

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def precompile():
    spec = importlib.util.spec_from_file_location("precompile", ROOT / "tools" / "precompile.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_skips_test_suites_only(precompile):
    assert precompile._TESTS.search("/x/site-packages/numpy/_core/tests/test_a.py")
    assert precompile._TESTS.search("/x/site-packages/scipy/test/a.py")
    # torch imports torch.testing at start-up: it must be compiled
    assert not precompile._TESTS.search("/x/site-packages/torch/testing/_comparison.py")
    assert not precompile._TESTS.search("/x/site-packages/diffav/photo/fit.py")


def test_targets_cover_what_commands_import(precompile):
    folders, files = precompile.targets()
    names = {f.name for f in folders}
    assert {"torch", "mitsuba", "anny", "diffav"} <= names
    assert "tools" not in names
    # the large packages contribute only their imported modules
    assert not names & precompile.IMPORTED_ONLY
    assert all(f.suffix == ".py" for f in files)
    assert "diffav.cli.edit_cmd" in sys.modules
