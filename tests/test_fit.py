"""The fitting core (diffav/fit): the one projection, the robust loss, the terms and the loop
that keeps the best state. Fast: no body, no renders (tests/test_photo.py and
tests/test_registration.py run the fits that use them)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

# Float comparisons: make test runs these again under torch's scalar kernels (ATEN_CPU_CAPABILITY=default).
pytestmark = pytest.mark.float_sensitive


def test_one_projection_for_numpy_and_torch():
    from diffav.render.camera import RigConfig, orbit_camera, project_points

    cam = orbit_camera(0.7, 80, 60, RigConfig(elevation=0.2))
    pts = np.random.default_rng(0).normal(0.0, 0.4, (20, 3))
    px, depth = cam.project(pts)
    # Against x ~ K (R X + t) written out.
    pc = pts @ cam.R.T + cam.t
    uvw = pc @ cam.K.T
    np.testing.assert_allclose(px, uvw[:, :2] / uvw[:, 2:3], rtol=0, atol=1e-9)
    np.testing.assert_allclose(depth, pc[:, 2], rtol=0, atol=1e-12)
    # Torch: the same numbers in float64, differentiable, any leading shape.
    tp = torch.from_numpy(pts).requires_grad_()
    tpx, tdepth = cam.project(tp.reshape(4, 5, 3))
    assert tpx.shape == (4, 5, 2) and tdepth.shape == (4, 5)
    np.testing.assert_allclose(tpx.detach().reshape(20, 2).numpy(), px, rtol=0, atol=1e-9)
    tpx.sum().backward()
    assert torch.isfinite(tp.grad).all() and tp.grad.abs().sum() > 0
    # A fitted camera: R, t tensors with gradients.
    R = torch.from_numpy(cam.R).requires_grad_()
    t = torch.from_numpy(cam.t).requires_grad_()
    p2, _ = project_points(torch.from_numpy(pts), torch.from_numpy(cam.K), R, t)
    p2.sum().backward()
    assert R.grad is not None and t.grad is not None


def test_min_depth_clamps_points_behind_the_camera():
    from diffav.render.camera import project_points

    K, R = np.array([[100.0, 0, 10], [0, 100.0, 20], [0, 0, 1]]), np.eye(3)
    behind = np.array([[0.1, 0.2, -1.0], [0.1, 0.2, 0.0]])
    px, depth = project_points(behind, K, R, np.zeros(3), min_depth=1e-3)
    assert np.isfinite(px).all() and (px[:, 0] > 10).all()  # no sign flip: x > 0 stays right of cx
    np.testing.assert_array_equal(depth, [-1.0, 0.0])  # the depth itself is not clamped
    with np.errstate(divide="ignore"):
        assert not np.isfinite(project_points(behind, K, R, np.zeros(3))[0][1]).all()


def test_gmof_scalings():
    from diffav.fit.robust import gmof

    sq = torch.tensor([0.0, 1e-6, 1.0, 1e6])
    s2 = 0.01
    classic = gmof(sq, s2, s2)  # ~ sq near 0, bounded by sigma^2
    unit = gmof(sq, s2, 1.0)  # ~ sq / sigma^2 near 0, bounded by 1
    assert classic[0] == 0 and unit[0] == 0
    assert classic[1] == pytest.approx(1e-6, rel=1e-3) and unit[1] == pytest.approx(1e-4, rel=1e-3)
    assert classic[-1] <= s2 and classic[-1] == pytest.approx(s2, rel=1e-6)
    assert unit[-1] <= 1.0 and unit[-1] == pytest.approx(1.0, rel=1e-6)
    torch.testing.assert_close(classic, s2 * unit)


def test_keypoint_and_laplacian_terms():
    from diffav.core.geometry import uniform_laplacian
    from diffav.fit.terms import keypoint_energy, laplacian_energy

    px = torch.tensor([[10.0, 10.0], [20.0, 0.0], [0.0, 0.0]])
    target = torch.tensor([[10.0, 12.0], [20.0, 0.0], [500.0, 0.0]])
    conf = torch.tensor([1.0, 1.0, 0.0])
    # Residual 2 px over a norm of 10: 0.04, its GM with sigma^2 = 0.04 and scale 1 is 0.5; the
    # exact joint adds 0 and the unconfident outlier nothing.
    e = keypoint_energy(px, target, conf, 0.04, 1.0, norm=10.0)
    assert float(e) == pytest.approx(0.5)
    assert float(keypoint_energy(px / 10, target / 10, conf, 0.04, 1.0)) == pytest.approx(0.5)
    # A rigid shift has no Laplacian; a bump does.
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]])
    L = uniform_laplacian(faces, 5).to(torch.float64)
    assert float(laplacian_energy(L, torch.ones(5, 3, dtype=torch.float64) * 0.3, 0.01)) == pytest.approx(0.0, abs=1e-9)
    bump = torch.zeros(5, 1, dtype=torch.float64)
    bump[0] = 0.01
    assert float(laplacian_energy(L, bump, 0.01)) > 0.1


def test_minimise_keeps_the_best_state_of_a_noisy_objective():
    from diffav.fit.loop import linear_decay, minimise

    torch.manual_seed(0)
    x = torch.tensor([3.0], requires_grad=True)
    opt = torch.optim.Adam([x], lr=0.3)
    noise = torch.randn(60) * 0.5
    seen = []

    def step(i):
        loss = (x - 1.0).pow(2).sum()
        seen.append(float(x.detach()))
        return loss, float(loss.detach()) + float(noise[i])  # ranked by a noisy reading

    trace = minimise(opt, 60, step, snapshot=lambda: x.detach().clone(), scheduler=linear_decay(opt, 60),
                     after_step=lambda: x.data.clamp_(max=2.5))
    assert len(trace.values) == 60 and trace.first == trace.values[0] and trace.last == trace.values[-1]
    assert trace.best_value == min(trace.values) and trace.values[trace.best_iter] == trace.best_value
    # The snapshot is the state that iteration evaluated (before its step), not the one after.
    assert float(trace.best) == seen[trace.best_iter]
    assert seen[1] <= 2.5  # after_step ran after the first step
    assert opt.param_groups[0]["lr"] == pytest.approx(0.03, rel=1e-6)  # the decay reached a tenth
    # No iterations: nothing was evaluated.
    empty = minimise(opt, 0, step, snapshot=lambda: 1)
    assert empty.values == [] and empty.best is None and empty.first is None


def test_silhouette_view_keeps_square_pixels():
    from diffav.fit.terms import silhouette_view
    from diffav.render.camera import Camera

    mask = np.zeros((300, 200), bool)
    mask[50:250, 60:140] = True
    cam = Camera([[400.0, 0, 99.5], [0, 400.0, 149.5], [0, 0, 1]], np.eye(3), np.zeros(3), 200, 300)
    small, m = silhouette_view(mask, cam, 128)
    assert m.shape == (128, 85) and (small.width, small.height) == (85, 128)
    assert small.K[0, 0] == small.K[1, 1] and m.dtype == np.float32
    assert m.sum() == pytest.approx(mask.sum() * (128 / 300) ** 2, rel=0.03)
    same, m2 = silhouette_view(mask, cam, 1024, upscale=False)
    assert m2.shape == mask.shape and (m2 == mask).all() and same is not cam


def test_torch_threads_restores_the_count():
    """The fits' one-thread block sets torch's thread count inside and restores it after, also
    when the block raises; None leaves it alone."""
    from diffav.fit.loop import torch_threads

    before = torch.get_num_threads()
    with torch_threads(None):
        assert torch.get_num_threads() == before
    with pytest.raises(RuntimeError):
        with torch_threads(1):
            assert torch.get_num_threads() == 1
            raise RuntimeError("inside")
    assert torch.get_num_threads() == before


def test_silhouette_window_sizes_are_few_and_cover_the_box():
    """The fit's silhouette window: grown to a multiple of the quantum (Dr.Jit compiles per
    film size) or the whole side, always inside the image and around the box it was given."""
    from diffav.photo.fit import _quantised

    for lo, hi, n, q in [(33, 125, 160, 20), (0, 7, 160, 20), (150, 160, 160, 20), (3, 157, 160, 20), (10, 90, 100, 30)]:
        a, b = _quantised(lo, hi, n, q)
        assert 0 <= a <= lo and hi <= b <= n
        assert (b - a) % q == 0 or (b - a) == n


def test_photo_parameters_map_through_the_one_pose_space(body):
    """The photo fit's bone groups and hinges are a parameterisation of the fits' one PoseSpace:
    its pose is that space's full pose of its free-bone rotations (round trip exact), and bones
    outside the free set stay at rest."""
    from diffav.photo.prior import FitState, PhotoSpace

    space = PhotoSpace(body)
    torch.manual_seed(0)
    st = FitState.initial(body.shape_dim, 0.4, dtype=body.dtype)
    for t in st.__dict__.values():
        t.data += torch.randn_like(t) * 0.2
    pose = space.pose(st)
    assert pose.shape == (1, body.num_joints, 3)
    free = space.bones.free_from_pose(pose)
    torch.testing.assert_close(space.bones.full_pose(free, pose[0, 0]), pose, rtol=0, atol=1e-7)
    others = torch.ones(body.num_joints, dtype=torch.bool)
    others[space.bones.bone_index] = False
    others[0] = False  # the root carries the global orientation
    assert others.any() and pose[0, others].abs().max() == 0
    # The registration's prior of the same rotations is finite and grows with a broken knee.
    p0 = space.bones.prior(free, space.shape(st)[0]).total
    knee = space.bones.names.index("lowerleg01.L")
    bent = free.clone()
    bent[knee, 0] = -1.0  # bent forwards: against the hinge
    assert torch.isfinite(p0) and space.bones.prior(bent, space.shape(st)[0]).total > p0 + 100


def test_adam_and_cosine_decay_are_torchs_bit_for_bit():
    """diffav.fit.adam (no torch.optim, whose first use imports torch._dynamo) takes the very
    steps torch.optim.Adam and CosineAnnealingLR take, param groups and a grad-less leaf too."""
    from diffav.fit.adam import Adam, CosineDecay

    torch.manual_seed(0)
    target = torch.randn(5, 3, dtype=torch.float64)
    runs = []
    for which in ("torch", "diffav"):
        a = torch.zeros(5, 3, dtype=torch.float64, requires_grad=True)
        b = torch.ones(2, requires_grad=True)  # float32 beside float64
        idle = torch.zeros(1, requires_grad=True)  # never gets a gradient: never moves
        groups = [{"params": [a], "lr": 0.05}, {"params": [b, idle]}]
        if which == "torch":
            opt = torch.optim.Adam(groups, lr=0.2)
            sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, 30, eta_min=0.003)
        else:
            opt = Adam(groups, lr=0.2)
            sched = CosineDecay(opt, 30, eta_min=0.003)
        lrs = []
        for _ in range(45):  # past T_max: the cosine's second half-period too
            opt.zero_grad()
            ((a - target).pow(4).sum() + (b.double() - 0.3).abs().sum()).backward()
            opt.step()
            sched.step()
            lrs.append([g["lr"] for g in opt.param_groups])
        runs.append((a.detach().clone(), b.detach().clone(), idle.detach().clone(), lrs))
    (a0, b0, i0, l0), (a1, b1, i1, l1) = runs
    assert torch.equal(a0, a1) and torch.equal(b0, b1) and torch.equal(i0, i1) and i1.item() == 0.0
    assert l0 == l1
    assert not torch.equal(a1, torch.zeros_like(a1))  # it did move


def test_linear_decay_is_torchs_lambda_lr_bit_for_bit():
    """diffav.fit.loop.linear_decay (the registration's schedule) sets the very rates torch's
    LambdaLR of the same lambda sets, past the end of the decay too, on diffav's Adam."""
    from diffav.fit.adam import Adam
    from diffav.fit.loop import linear_decay

    lam = lambda i: 1.0 - (1.0 - 0.1) * min(i / max(25 - 1, 1), 1.0)  # noqa: E731  (the old schedule's lambda)
    ref_opt = torch.optim.Adam([{"params": [torch.zeros(2, requires_grad=True)], "lr": 0.015},
                                {"params": [torch.zeros(1, requires_grad=True)], "lr": 3e-4}])
    ref = torch.optim.lr_scheduler.LambdaLR(ref_opt, lam)
    opt = Adam([{"params": [torch.zeros(2, requires_grad=True)], "lr": 0.015},
                {"params": [torch.zeros(1, requires_grad=True)], "lr": 3e-4}])
    mine = linear_decay(opt, 25)
    seen, want = [], []
    for _ in range(30):
        want.append([g["lr"] for g in ref_opt.param_groups])
        seen.append([g["lr"] for g in opt.param_groups])
        ref_opt.step()
        ref.step()
        mine.step()
    assert seen == want
    assert seen[0] == [0.015, 3e-4] and seen[-1] == [0.015 * lam(29), 3e-4 * lam(29)] and lam(29) == pytest.approx(0.1)


def _square_points(x0, y0, x1, y1, step=0.5):
    """(N, 2) float64 grid points filling the box [x0, x1] x [y0, y1] (a toy body's projection)."""
    xs, ys = np.meshgrid(np.arange(x0, x1 + 1e-9, step), np.arange(y0, y1 + 1e-9, step))
    return torch.from_numpy(np.stack([xs.ravel(), ys.ravel()], 1))


def test_contour_term_is_least_on_the_mask_and_its_gradient_is_right():
    """ContourTerm (the fit's torch-only silhouette stand-in): a toy body (a filled box of
    points) costs least where it fills the mask exactly, more when it is too small, too big or
    beside it; its gradient matches finite differences; and descending it grows a small box
    out to the mask."""
    from diffav.fit.terms import ContourTerm

    mask = np.zeros((40, 40), np.float32)
    mask[10:30, 12:28] = 1.0  # pixel centres x 12..27, y 10..29
    term = ContourTerm(mask)
    exact = float(term.loss(_square_points(12, 10, 27, 29)))
    small = float(term.loss(_square_points(15, 13, 24, 26)))
    big = float(term.loss(_square_points(8, 6, 31, 33)))
    beside = float(term.loss(_square_points(18, 10, 33, 29)))
    assert exact < 0.05 and min(small, big, beside) > 10 * max(exact, 0.01)
    # The cover term is (nearly) all of "small", the spill term all of "big".
    assert float(term.spill_distance(_square_points(15, 13, 24, 26)).abs().max()) == 0.0
    assert float(term.spill_distance(_square_points(8, 6, 31, 33)).max()) > 3.0
    # Gradient: finite differences of the loss in a scale about the box's centre.
    base = _square_points(14.3, 12.2, 25.6, 27.7, step=0.7)
    c = base.mean(0)

    def f(s):
        return term.loss(c + (base - c) * s)

    s = torch.tensor([1.0], dtype=torch.float64, requires_grad=True)
    torch.autograd.gradcheck(f, (s,), eps=1e-6, atol=1e-6)
    # Descending the scale grows the small box towards the mask, and the loss falls.
    s = torch.tensor([1.0], dtype=torch.float64, requires_grad=True)
    opt = torch.optim.SGD([s], lr=0.002)
    first = float(f(s).detach())
    for _ in range(60):
        opt.zero_grad()
        f(s).backward()
        opt.step()
    assert float(s.detach()) > 1.15 and float(f(s).detach()) < 0.5 * first


def test_silhouette_term_built_in_the_background_renders_the_same(backend):
    """SilhouetteTerm(pool=...) (its renderer built and warmed up on a worker thread
    while the fit iterates on torch-only terms) gives the very image and vertex gradient of one
    built in the foreground, and its first render waits for the build."""
    from concurrent.futures import ThreadPoolExecutor

    from conftest import quad_mesh

    from diffav.core.mesh import split_uv_seams
    from diffav.fit.terms import SilhouetteTerm
    from diffav.render.camera import Camera, intrinsics, look_at

    mesh = quad_mesh(4)
    split = split_uv_seams(mesh.faces, mesh.faces)
    R, t = look_at([0.1, 0.05, 2.0], [0, 0, 0])
    cam = Camera(intrinsics(32, 32, 40), R, t, 32, 32)
    target = np.zeros((32, 32), np.float32)
    target[8:20, 10:24] = 1.0
    out = []
    with ThreadPoolExecutor(max_workers=1) as pool:
        for background in (False, True):
            term = None  # the foreground one is freed before the worker renders (as in the fit)
            term = SilhouetteTerm(mesh, split, cam, target, 4, warm=mesh.vertices * 1.01 if background else None,
                                  pool=pool if background else None)
            v = torch.from_numpy(mesh.vertices.copy()).requires_grad_(True)
            loss = term.loss(term.render(v, seed=3))
            loss.backward()
            out.append((float(loss.detach()), v.grad.clone()))
    assert out[0][0] == out[1][0] and torch.equal(out[0][1], out[1][1]) and out[0][1].abs().sum() > 0
