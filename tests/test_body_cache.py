"""Anny's cache build (diffav.body.anny_body): the vectorised blend-shape parser gives anny's own
numbers bit for bit, stands in for anny's only while pinned to its source, and is put back."""

from __future__ import annotations

import gzip
from pathlib import Path

import pytest
import torch

anny = pytest.importorskip("anny")

from diffav.body import anny_body

TARGETS = Path(anny.__file__).parent / "data" / "mpfb2" / "targets"
# A macrodetail (the bulk of the build), an empty one, a height, a proportion, a breast and a local change.
SAMPLES = [
    "macrodetails/universal-female-young-maxmuscle-minweight.target.gz",
    "macrodetails/universal-male-young-averagemuscle-averageweight.target.gz",
    "macrodetails/height/male-old-minmuscle-maxweight-maxheight.target.gz",
    "macrodetails/proportions/female-young-averagemuscle-averageweight-idealproportions.target.gz",
    "breast/female-young-maxmuscle-maxweight-maxcup-minfirmness.target.gz",
    "torso/torso-muscle-dorsi-decr.target.gz",
]
V = 19158  # vertices of anny's base.obj


def _world():
    import roma

    # load_data's world transformation (decimetres, Y up -> metres, Z up)
    return roma.Linear(0.1 * roma.euler_to_rotmat("X", [90], degrees=True, dtype=torch.float64))[None]


def _bits_equal(a: torch.Tensor, b: torch.Tensor) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and torch.equal(a.view(torch.int64), b.view(torch.int64))


@pytest.mark.parametrize("name", SAMPLES)
def test_fast_parser_gives_anny_bits(name):
    from anny.models.full_model import load_blend_shape

    path = TARGETS / name
    assert path.exists(), f"{name} is not in this anny release"
    fast = anny_body._fast_load_blend_shape(path, V, _world(), torch.float64)
    slow = load_blend_shape(path, V, _world(), torch.float64)
    assert _bits_equal(fast, slow)


def test_repeated_vertex_keeps_the_last_line_as_anny_does(tmp_path):
    from anny.models.full_model import load_blend_shape

    path = tmp_path / "dup.target.gz"
    with gzip.open(path, "wt") as f:
        f.write("3 .1 0 -.2\n7 1e-3 2 3\n3 .25 -.5 .125\n0 0 0 .001\n")
    fast = anny_body._fast_load_blend_shape(path, 10, _world(), torch.float64)
    assert _bits_equal(fast, load_blend_shape(path, 10, _world(), torch.float64))
    with gzip.open(path, "wt") as f:
        f.write("10 0 0 1\n")  # out of range, as anny's assert refuses
    with pytest.raises(ValueError):
        anny_body._fast_load_blend_shape(path, 10, _world(), torch.float64)


def test_parser_stands_in_only_while_building_and_only_when_pinned(monkeypatch):
    from anny.models import full_model

    original = full_model.load_blend_shape
    monkeypatch.delenv("DIFFAV_ANNY_SLOW_BUILD", raising=False)
    with anny_body._fast_blend_shape_parser() as fast:
        assert fast, "anny's load_blend_shape changed: re-check _fast_load_blend_shape and its pin"
        assert full_model.load_blend_shape is anny_body._fast_load_blend_shape
    assert full_model.load_blend_shape is original
    monkeypatch.setenv("DIFFAV_ANNY_SLOW_BUILD", "1")
    with anny_body._fast_blend_shape_parser() as fast:
        assert not fast and full_model.load_blend_shape is original
    assert full_model.load_blend_shape is original


def test_cache_dir_follows_anny_cache_dir(monkeypatch, tmp_path):
    monkeypatch.setenv("ANNY_CACHE_DIR", str(tmp_path))
    assert anny_body.cache_dir() == tmp_path
    assert anny_body._cache_is_empty()
    (tmp_path / "v14").mkdir()
    (tmp_path / "v14" / "x.safetensors").write_bytes(b"")
    assert not anny_body._cache_is_empty()


def test_loading_the_body_keeps_torch_dynamo_out_and_roma_working():
    # roma's import wraps two functions in torch._dynamo.disable; diffav hands it torch's lazy
    # twin, so a cold start that loads the body (diffav edit) does not import all of dynamo.
    import subprocess
    import sys

    code = (
        "import sys, torch; from diffav.body import default_body; b = default_body(); "
        "assert 'torch._dynamo' not in sys.modules, 'torch._dynamo was imported'; "
        "import roma; R = roma.rotvec_to_rotmat(torch.tensor([[0.1, 0.2, 0.3]])); "
        "U = roma.special_procrustes(R + 0.01); assert torch.allclose(U, R, atol=0.05); print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]


def test_loading_the_body_defers_trimesh_and_the_stand_in_still_works():
    # anny's model transforms import trimesh at the top but call it only while building the cache:
    # a load from the cache leaves the stand-ins unloaded, and the first attribute access imports
    # the real trimesh (what a cache build needs). Fails if the stand-in is loaded on import.
    import subprocess
    import sys

    code = (
        "import sys, torch; from diffav.body import default_body; b = default_body(); "
        "t = sys.modules['trimesh']; assert type(t).__name__ == '_Deferred', type(t); "
        "assert 'trimesh.creation' not in sys.modules, 'trimesh was imported'; "
        "import anny.models.model_transforms as mt; "
        "c = mt.trimesh.graph.connected_components(edges=[[0, 1], [2, 3]]); "
        "assert sorted(len(x) for x in c) == [2, 2], c; "
        "assert type(sys.modules['trimesh']).__name__ == 'module' and 'trimesh.creation' in sys.modules; print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]
