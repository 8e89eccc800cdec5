"""Shared fixtures: the backend (chosen once, explicitly), the default body, small meshes, and an
image comparison that writes diff images when it fails."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

FAILURES = Path(__file__).parent / "_failures"


@pytest.fixture(scope="module")
def one_torch_thread():
    """Torch on one thread for a module: fits and registrations are many small ops, faster on
    one thread of a shared 2-core machine than on two. Use with ``pytest.mark.usefixtures``."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def backend():
    import diffav

    return diffav.set_backend()


@pytest.fixture(scope="session")
def body():
    from diffav.body import default_body

    return default_body()


@pytest.fixture(scope="session")
def body64():
    import torch

    from diffav.body import AnnyBody

    return AnnyBody(torch.float64)


def quad_mesh(n: int = 4, size: float = 1.0, texture: np.ndarray | None = None, name: str = "quad"):
    """A textured n x n grid quad in the z = 0 plane, facing +Z."""
    from diffav.core.mesh import RenderMesh

    xs = np.linspace(-size / 2, size / 2, n + 1)
    X, Y = np.meshgrid(xs, xs)
    V = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    UV = np.stack([X.ravel() / size + 0.5, Y.ravel() / size + 0.5], 1)
    F = []
    for i in range(n):
        for j in range(n):
            a = i * (n + 1) + j
            F += [[a, a + 1, a + n + 2], [a, a + n + 2, a + n + 1]]
    return RenderMesh(V, np.array(F), uv=UV, texture=texture, name=name)


def assert_images_close(name: str, actual: np.ndarray, expected: np.ndarray, *, rmse: float, max_bad_fraction: float = 0.0, atol: float = 0.0):
    """Compare two images; on failure write actual, expected and |diff| PNGs to tests/_failures.

    Passes when the RMSE is at most ``rmse`` and at most ``max_bad_fraction`` of the pixels
    differ by more than ``atol`` in any channel.
    """
    a = np.asarray(actual, np.float64)
    e = np.asarray(expected, np.float64)
    assert a.shape == e.shape, f"{name}: shape {a.shape} != {e.shape}"
    diff = np.abs(a - e)
    err = float(np.sqrt(np.mean(diff**2)))
    per_px = diff.reshape(diff.shape[0], diff.shape[1], -1).max(-1)
    bad = float(np.mean(per_px > atol))
    if err > rmse or bad > max_bad_fraction:
        FAILURES.mkdir(exist_ok=True)
        from diffav.io.images import write_png

        def norm(x):
            x = x.reshape(x.shape[0], x.shape[1], -1)
            x = x[..., :3] if x.shape[-1] >= 3 else x[..., :1]
            lo, hi = float(np.min([a.min(), e.min()])), float(np.max([a.max(), e.max()]))
            return np.clip((x - lo) / max(hi - lo, 1e-9), 0, 1)

        write_png(FAILURES / f"{name}_actual.png", norm(a))
        write_png(FAILURES / f"{name}_expected.png", norm(e))
        write_png(FAILURES / f"{name}_diff.png", np.clip(per_px / max(per_px.max(), 1e-9), 0, 1))
        pytest.fail(f"{name}: RMSE {err:.4g} (limit {rmse}), {bad:.3%} pixels off by > {atol} (limit {max_bad_fraction:.3%}); diff images in {FAILURES}")


@pytest.fixture
def tmp_out(tmp_path):
    return tmp_path / "out"


def pytest_configure(config):
    # Keep warp's banner and Dr.Jit's thread count predictable in CI logs.
    os.environ.setdefault("DIFFAV_LOG", "WARNING")


@pytest.fixture(scope="session")
def ctx64(body):
    """The default body's UV context at 64² (the tiny models' resolution)."""
    from diffav.completion.context import body_context

    return body_context(64)


def write_tiny_models(folder, uv_res: int = 64, seed: int = 0):
    """Untrained, tiny generators for all three stages at ``uv_res``: for pipeline tests that
    need a model folder, not good outputs."""
    import torch

    from diffav.completion.model import StageModel
    from diffav.completion.stages import SPECS
    from diffav.nn import GeneratorConfig, ResnetGenerator

    torch.manual_seed(seed)
    for name, spec in SPECS.items():
        if name in ("texture_prior", "texture_residual"):  # their own generator classes; a pipeline test loads them only by name
            continue
        cfg = GeneratorConfig(spec.in_channels, spec.out_channels, width=4, n_down=2, n_res=1, out_activation=spec.out_activation)
        StageModel(name, uv_res, ResnetGenerator(cfg), {"note": "untrained test model"}).save(folder / f"{name}.safetensors")
    return folder


@pytest.fixture(scope="session")
def tiny_models(tmp_path_factory):
    """Folder with untrained 64² models for all three stages (see :func:`write_tiny_models`)."""
    return write_tiny_models(tmp_path_factory.mktemp("tiny_models"))


@pytest.fixture(scope="session")
def completion_data(tmp_path_factory, backend):
    """A tiny built dataset at 64² UV: 2 generated subjects x 2 corrupted frontal views."""
    from diffav.cli.dataset_cmd import DatasetBuildConfig, run_dataset_build
    from diffav.data.synth.generate import generate_scans

    root = tmp_path_factory.mktemp("completion_data")
    generate_scans(root / "scans", 2, seed=3, uv_res=64, texture_res=128, progress=False, preview=False)
    run_dataset_build(DatasetBuildConfig(scans=str(root / "scans"), out=str(root / "ds"), res=64, uv_res=64, spp=4,
                                         frontal=2, orbit=0, seg_views=0, corrupt=True, progress=False, contact_sheets=False))
    return root / "ds"
