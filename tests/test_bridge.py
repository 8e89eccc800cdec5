"""Gradients through the torch <-> Dr.Jit bridge, against finite differences of the same render.

The same sampler seed is used on both sides of each difference, so texture derivatives are
exact up to float rounding, and vertex (silhouette-edge) derivatives carry only the projective
integrator's Monte Carlo noise.
"""

import numpy as np
import pytest
import torch

from conftest import quad_mesh
from diffav.errors import InputError
from diffav.render.camera import Camera, intrinsics, look_at
from diffav.render.scene import ScenePreset

RES = 48


@pytest.fixture(scope="module")
def setup(backend):
    from diffav.render.bridge import DiffRenderConfig, DiffRenderer

    rng = np.random.default_rng(0)
    tex = rng.uniform(0.1, 0.3, (8, 8, 3)).astype(np.float32)
    mesh = quad_mesh(4, texture=tex)
    R, t = look_at([0.1, 0.05, 2.0], [0, 0, 0])
    cam = Camera(intrinsics(RES, RES, 40), R, t, RES, RES)
    preset = ScenePreset(name="test", lights=[], ambient=0.5, background=(0.5, 0.5, 0.5))
    weights = torch.from_numpy(rng.uniform(0, 1, (RES, RES, 3)).astype(np.float32))
    rgb = DiffRenderer(mesh, cam, preset, DiffRenderConfig(spp=32))
    sil = DiffRenderer(mesh, cam, preset, DiffRenderConfig(spp=32, mode="silhouette"))
    return mesh, tex, weights, rgb, sil


def _loss(renderer, v, tex, weights, seed=5):
    img = renderer(v, tex, seed=seed)
    return (img * weights[..., : img.shape[-1]]).sum()


def _directional(renderer, v0, t0, weights, dv=None, dt=None, eps=1e-2):
    v = v0.clone().requires_grad_(True)
    t = t0.clone().requires_grad_(True)
    _loss(renderer, v, t, weights).backward()
    ad = 0.0
    if dv is not None:
        ad += float((v.grad * dv).sum())
    if dt is not None:
        ad += float((t.grad * dt).sum())
    dv = torch.zeros_like(v0) if dv is None else dv
    dt = torch.zeros_like(t0) if dt is None else dt
    with torch.no_grad():
        fd = (float(_loss(renderer, v0 + eps * dv, t0 + eps * dt, weights)) - float(_loss(renderer, v0 - eps * dv, t0 - eps * dt, weights))) / (2 * eps)
    return ad, fd


def test_texture_gradient_matches_finite_differences(setup):
    mesh, tex, weights, rgb, _ = setup
    v0, t0 = torch.from_numpy(mesh.vertices.copy()), torch.from_numpy(tex.copy())
    dt = torch.zeros_like(t0)
    dt[2:5, 2:6] = 1.0
    dt[6, 1, 2] = -2.0
    ad, fd = _directional(rgb, v0, t0, weights, dt=dt, eps=0.05)
    assert abs(fd) > 1.0
    assert ad == pytest.approx(fd, rel=0.01)


@pytest.mark.parametrize("direction", ["scale", "right_edge"])
def test_vertex_gradient_matches_finite_differences(setup, direction):
    mesh, tex, weights, rgb, _ = setup
    v0, t0 = torch.from_numpy(mesh.vertices.copy()), torch.from_numpy(tex.copy())
    if direction == "scale":
        dv = v0.clone()
        dv[:, 2] = 0
    else:
        dv = torch.zeros_like(v0)
        dv[v0[:, 0] > 0.49, 0] = 1.0
    ad, fd = _directional(rgb, v0, t0, weights, dv=dv)
    assert abs(fd) > 1.0
    assert ad == pytest.approx(fd, rel=0.1)


def test_silhouette_gradient(setup):
    mesh, tex, weights, _, sil = setup
    v0, t0 = torch.from_numpy(mesh.vertices.copy()), torch.from_numpy(tex.copy())
    with torch.no_grad():
        img = sil(v0)
    assert img.shape == (RES, RES, 1)
    assert float(img.max()) == pytest.approx(1.0, abs=1e-4) and float(img.min()) == pytest.approx(0.0, abs=1e-4)
    dv = v0.clone()
    dv[:, 2] = 0
    ad, fd = _directional(sil, v0, t0, weights, dv=dv)
    assert ad == pytest.approx(fd, rel=0.1)
    # Growing the quad grows the silhouette: the plain sum must increase.
    v = v0.clone().requires_grad_(True)
    sil(v).sum().backward()
    assert float((v.grad * dv).sum()) > 0


def test_optimisation_recovers_texture_and_scale(setup):
    """A few Adam steps of the bridge pull a wrong texture and size towards the target."""
    mesh, tex, _, rgb, _ = setup
    v0, t0 = torch.from_numpy(mesh.vertices.copy()), torch.from_numpy(tex.copy())
    with torch.no_grad():
        target = rgb(v0, t0, seed=100)
    scale = torch.tensor(0.85, requires_grad=True)
    texp = torch.full_like(t0, 0.5).requires_grad_(True)
    opt = torch.optim.Adam([scale, texp], lr=0.03)
    losses = []
    for it in range(12):
        opt.zero_grad()
        v = v0 * torch.stack([scale, scale, torch.tensor(1.0)])
        loss = ((rgb(v, texp, seed=it) - target) ** 2).mean()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]
    assert abs(scale.item() - 1.0) < abs(0.85 - 1.0)


def test_bad_inputs(setup):
    mesh, tex, _, rgb, _ = setup
    with pytest.raises(InputError, match="vertices"):
        rgb(torch.zeros(3, 3))
    with pytest.raises(InputError, match="texture"):
        rgb(torch.from_numpy(mesh.vertices), torch.zeros(4, 4, 3))


def test_set_camera_moves_the_differentiable_view(backend):
    """set_camera on a DiffRenderer renders from the new view (its scene parameters keep the
    sensor), gradients still flow, and a new field of view (a scene rebuild) is picked up."""
    from diffav.render.bridge import DiffRenderConfig, DiffRenderer

    mesh = quad_mesh(4, size=0.5)
    preset = ScenePreset(name="test", lights=[], ambient=0.5, background=(0.5, 0.5, 0.5))

    def cam(eye, fov=40):
        R, t = look_at(eye, [0, 0, 0])
        return Camera(intrinsics(RES, RES, fov), R, t, RES, RES)

    r = DiffRenderer(mesh, cam([0.0, 0.0, 2.0]), preset, DiffRenderConfig(spp=4, mode="silhouette"))
    v = torch.from_numpy(np.asarray(mesh.vertices, np.float32)).requires_grad_(True)
    front = r(v).detach()
    r.set_camera(cam([1.6, 0.0, 1.2]))  # oblique: the quad's silhouette narrows
    oblique = r(v)
    oblique.sum().backward()
    assert float(oblique.detach().mean()) < float(front.mean()) - 0.01
    assert v.grad is not None and float(v.grad.abs().sum()) > 0
    r.set_camera(cam([0.0, 0.0, 2.0], fov=70))  # rebuilds the scene
    assert float(r(v.detach()).mean()) < float(front.mean()) - 0.01  # wider lens, smaller quad


def test_backward_is_deterministic_and_restores_threads(backend):
    """The same seed gives bit-identical vertex gradients with several Dr.Jit threads (the
    backward runs on one), and the thread count is back afterwards. The image is large enough
    (160², 16 spp) that several threads share the work."""
    import drjit as dr

    from diffav.render.bridge import DiffRenderConfig, DiffRenderer

    mesh = quad_mesh(8)
    R, t = look_at([0.1, 0.05, 2.0], [0, 0, 0])
    cam = Camera(intrinsics(160, 160, 40), R, t, 160, 160)
    sil = DiffRenderer(mesh, cam, config=DiffRenderConfig(spp=16, mode="silhouette"))
    weights = torch.from_numpy(np.random.default_rng(1).uniform(0, 1, (160, 160, 1)).astype(np.float32))
    before = dr.thread_count()
    dr.set_thread_count(max(4, before))
    try:
        grads = []
        for _ in range(4):
            v = torch.from_numpy(mesh.vertices.copy()).requires_grad_(True)
            (sil(v, seed=11) * weights).sum().backward()
            grads.append(v.grad.clone())
            assert dr.thread_count() == max(4, before)
        assert float(grads[0].abs().max()) > 0
        for g in grads[1:]:
            assert torch.equal(g, grads[0])
    finally:
        dr.set_thread_count(before)


def _gradients(renderer, mesh, tex, weights, threads, runs=3, seed=11):
    """Vertex (and texture) gradients of ``runs`` identical backward passes on ``threads``."""
    import drjit as dr

    before = dr.thread_count()
    dr.set_thread_count(threads)
    try:
        out = []
        for _ in range(runs):
            v = torch.from_numpy(mesh.vertices.copy()).requires_grad_(True)
            t = None if tex is None else torch.from_numpy(tex.copy()).requires_grad_(True)
            (renderer(v, t, seed=seed) * weights).sum().backward()
            assert dr.thread_count() == threads
            out.append([v.grad.clone()] + ([] if t is None else [t.grad.clone()]))
        return out
    finally:
        dr.set_thread_count(before)


@pytest.mark.parametrize("integrator", ["direct_projective", "prb"])
def test_rgb_backward_is_deterministic_on_several_threads(backend, integrator):
    """The lit, textured render too: vertex and texel gradients are bit-identical run to run
    with four Dr.Jit threads (projective: the sampling of the backward runs on all of them, the
    traversal that scatters on one; prb: its whole backward on one)."""
    from diffav.render.bridge import DiffRenderConfig, DiffRenderer

    rng = np.random.default_rng(2)
    tex = rng.uniform(0.1, 0.9, (16, 16, 3)).astype(np.float32)
    mesh = quad_mesh(8, texture=tex)
    R, t = look_at([0.3, 0.2, 2.0], [0, 0, 0])
    cam = Camera(intrinsics(128, 128, 40), R, t, 128, 128)
    preset = ScenePreset(name="test", lights=[], ambient=0.7, background=(0.5, 0.5, 0.5))
    rgb = DiffRenderer(mesh, cam, preset, DiffRenderConfig(spp=8, integrator=integrator))
    weights = torch.from_numpy(rng.uniform(0, 1, (128, 128, 3)).astype(np.float32))
    runs = _gradients(rgb, mesh, tex, weights, threads=4)
    assert float(runs[0][-1].abs().max()) > 0  # texels (prb gives no visibility gradients to vertices)
    for r in runs[1:]:
        assert all(torch.equal(a, b) for a, b in zip(r, runs[0]))


def test_silhouette_gradients_equal_the_full_estimator(backend):
    """The silhouette mode samples only the primarily visible outline (sppc = sppi = 0): the
    other two terms of the projective estimator are exactly zero on a black subject under an
    even sky, so the full estimator gives the very same gradients."""
    from diffav.render.bridge import DiffRenderConfig, DiffRenderer

    mesh = quad_mesh(8)
    R, t = look_at([0.2, 0.1, 2.0], [0, 0, 0])
    cam = Camera(intrinsics(96, 96, 40), R, t, 96, 96)
    sil = DiffRenderer(mesh, cam, config=DiffRenderConfig(spp=4, mode="silhouette"))
    full = DiffRenderer(mesh, cam, config=DiffRenderConfig(spp=4, mode="silhouette"))
    integrator = full.rs.scene.integrator()
    assert sil.rs.scene.integrator().sppc == 0 and sil.rs.scene.integrator().sppi == 0
    integrator.sppc = integrator.sppi = None  # back to Mitsuba's default: every term sampled
    weights = torch.from_numpy(np.random.default_rng(3).uniform(0, 1, (96, 96, 1)).astype(np.float32))
    a = _gradients(sil, mesh, None, weights, threads=1, runs=1)[0][0]
    b = _gradients(full, mesh, None, weights, threads=1, runs=1)[0][0]
    assert float(a.abs().max()) > 0
    assert torch.equal(a, b)
