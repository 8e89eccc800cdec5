"""Small golden renders, one comparison per pass, with tolerances set per pass. On failure the
actual, expected and diff images go to tests/_failures/."""

import numpy as np
import pytest

from conftest import assert_images_close
from golden_scene import GOLDEN, render_golden_scene
from diffav.io.images import read_exr


@pytest.fixture(scope="module")
def renders(backend):
    return render_golden_scene(), read_exr(GOLDEN)


def _stack(ch, names):
    return np.stack([ch[n] for n in names], -1)


# (pass, channels, RMSE limit, fraction of pixels allowed off, per-pixel tolerance)
CASES = [
    # Path tracing at 256 spp: Monte Carlo noise is deterministic in the seed, but allow for a
    # different CPU's rounding.
    ("rgb", ("R", "G", "B"), 0.01, 0.02, 0.05),
    ("alpha", ("A",), 0.02, 0.02, 0.1),
    # Surface passes are exact per pixel centre; an edge pixel may flip on another CPU.
    ("uv", ("uv.U", "uv.V"), 0.01, 0.005, 1e-3),
    ("part", ("uv.I",), 0.2, 0.005, 0.5),
    ("mask", ("mask",), 0.1, 0.005, 0.5),
    ("depth", ("Z",), 0.05, 0.005, 1e-3),
    ("normal", ("N.X", "N.Y", "N.Z"), 0.02, 0.005, 1e-3),
    ("segmentation", ("segmentation",), 0.2, 0.005, 0.5),
]


@pytest.mark.parametrize("name,channels,rmse,bad,atol", CASES, ids=[c[0] for c in CASES])
def test_golden_pass(renders, name, channels, rmse, bad, atol):
    actual, expected = renders
    assert set(channels) <= set(actual), f"pass {name} missing channels"
    assert_images_close(f"golden_{name}", _stack(actual, channels), _stack(expected, channels), rmse=rmse, max_bad_fraction=bad, atol=atol)


def test_golden_is_not_trivial(renders):
    _, expected = renders
    m = expected["mask"] > 0
    assert 0.05 < m.mean() < 0.6
    assert len(np.unique(expected["uv.I"][m])) >= 8
    assert len(np.unique(expected["segmentation"][m])) >= 4
