"""Fitting the body to a scan: keypoint initialisation, then non-rigid registration.

1. **Initialisation** (:func:`fit_keypoints`): the body's COCO joints, projected into the orbit
   views, are pulled to the 2D joints found there (Geman-McClure on pixel residuals, annealed
   from a wide to a narrow scale), over the global orientation and translation, the free bones
   (:mod:`diffav.fit.prior`) and the phenotypes, with the pose and shape priors. The
   global yaw is searched first from several starts. Each view's joints may come left/right
   swapped (a detector cannot tell a back from a front): each view takes the better of the two.
2. **Body to surface** (:func:`fit_nonrigid`, first phase): pose and shape alone fit the scan's
   surface, both ways (scan to body, body to scan; point-to-plane, Geman-McClure).
3. **Free vertices**: vertices A, free of the model, fit the scan the same way, tied to the
   body by ``sum_i w_i |A_i - M_i(pose, shape)|^2`` (w larger on hands, feet and face, where
   scans are noisy and the body knows better) and a Laplacian on ``A - M``; pose and shape
   keep following A.

Units: metres and radians; pixel residuals are normalised by the image size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from diffav.core.geometry import uniform_laplacian
from diffav.fit.adam import Adam
from diffav.fit.loop import linear_decay, minimise
from diffav.fit.prior import SHAPE_MEAN, PoseSpace
from diffav.fit.surface import SurfaceTarget, surface_energy
from diffav.fit.terms import keypoint_energy, laplacian_energy
from diffav.registration.keypoints import COCO_FLIP
from diffav.uv import vertex_normals

# Per-vertex weights of the coupling |A - M|^2 by body part (PART_NAMES), relative to 1.
STIFF_PARTS = {"hand_l": 12.0, "hand_r": 12.0, "foot_l": 4.0, "foot_r": 4.0}
FACE_WEIGHT = 4.0


@dataclass
class ScanFitConfig:
    """Iterations and weights of the fits to a scan (the photo fit's are
    :class:`diffav.photo.fit.FitConfig`).

    Attributes:
        yaw_starts: global yaws tried by the initialisation (evenly spaced).
        yaw_iters: iterations of each yaw start (orientation and translation only).
        init_iters: iterations of the full keypoint fit.
        body_iters: iterations of pose and shape against the scan's surface.
        free_iters: iterations with free vertices.
        surface_sigma: Geman-McClure scale of surface distances, metres.
        coupling_sigma: how far free vertices may leave the body at weight 1, metres.
        laplacian_sigma: scale of the Laplacian of A - M, metres.
        samples: scan points sampled per iteration.
        prior_weight: weight of the pose and shape priors against the surface energies.
        inside_weight: weight of the body lying inside the scan in the pose-and-shape phase
            (clothes are over the body, so the naked body may sit under the surface).
        seed: sampling seed.
    """

    yaw_starts: int = 4
    yaw_iters: int = 40
    init_iters: int = 200
    body_iters: int = 120
    free_iters: int = 150
    surface_sigma: float = 0.01
    coupling_sigma: float = 0.03
    laplacian_sigma: float = 0.002
    samples: int = 8000
    inside_weight: float = 0.1
    prior_weight: float = 4e-3
    seed: int = 0


@dataclass
class ScanFit:
    """A body fitted to a scan: parameters and what they give (the photo fit's is
    :class:`diffav.photo.fit.BodyFit`).

    Attributes:
        free: (K, 3) world-axis rotations of the free bones (see :class:`PoseSpace`).
        orient: (3,) global axis-angle, world. transl: (3,) metres. shape: (6,) phenotypes.
        free_vertices: (V, 3) the free vertices A, or None before the non-rigid stage.
        history: energies per stage, for the report.
    """

    free: torch.Tensor
    orient: torch.Tensor
    transl: torch.Tensor
    shape: torch.Tensor
    free_vertices: torch.Tensor | None = None
    history: dict = field(default_factory=dict)

    def pose(self, space: PoseSpace) -> torch.Tensor:
        return space.full_pose(self.free, self.orient)

    def body_output(self, body, space: PoseSpace):
        with torch.no_grad():
            return body(pose=self.pose(space), shape=self.shape[None], transl=self.transl[None])

    def rotated_about_y(self, yaw: float) -> ScanFit:
        """The same body turned by ``yaw`` about the world's vertical axis through the origin
        (as :meth:`InputScan.rotated_about_y` turns the scan)."""
        import roma

        c, s = math.cos(yaw), math.sin(yaw)
        R = torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=self.orient.dtype)
        # The root sits at the body frame's origin: v = G(x) + t -> R v = (R G)(x) + R t.
        orient = roma.rotmat_to_rotvec(R @ roma.rotvec_to_rotmat(self.orient))
        A = None if self.free_vertices is None else self.free_vertices @ R.T
        return ScanFit(self.free.clone(), orient, R @ self.transl, self.shape.clone(), A, dict(self.history))

    def moved(self, delta: torch.Tensor) -> ScanFit:
        """The same body translated by ``delta`` (3,) metres."""
        A = None if self.free_vertices is None else self.free_vertices + delta.to(self.free_vertices.dtype)
        return ScanFit(self.free.clone(), self.orient.clone(), self.transl + delta, self.shape.clone(), A, dict(self.history))

    def facing_yaw(self) -> float:
        """Yaw (radians) of the direction the body faces (+Z is 0)."""
        import roma

        fwd = roma.rotvec_to_rotmat(self.orient) @ torch.tensor([0.0, 0.0, 1.0], dtype=self.orient.dtype)
        return float(math.atan2(float(fwd[0]), float(fwd[2])))


def rest_keypoints(body, shape: torch.Tensor | None = None) -> np.ndarray:
    with torch.no_grad():
        return body(shape=None if shape is None else shape[None]).joints[0].cpu().numpy()


class KeypointTerm:
    """Reprojection energy of the body's COCO joints in several views.

    Args:
        cameras: the views (all one size).
        keypoints: (N, 17, 3) pixels and confidences (0 = not found).
    """

    def __init__(self, cameras, keypoints: np.ndarray):
        self.cameras = list(cameras)
        kp = torch.as_tensor(np.asarray(keypoints, np.float32))
        self.size = float(max(self.cameras[0].width, self.cameras[0].height))
        self.xy = kp[..., :2] / self.size  # image fractions
        self.conf = kp[..., 2]
        self.xy_flip = self.xy[:, list(COCO_FLIP)]
        self.conf_flip = self.conf[:, list(COCO_FLIP)]
        self.valid = (self.conf > 0.2).sum(1) >= 6  # views where a person was found

    def __call__(self, joints: torch.Tensor, sigma: float) -> torch.Tensor:
        """Energy of (17, 3) world joints; ``sigma`` is the GM scale in image fractions."""
        total = joints.new_zeros(())
        s2 = sigma**2
        for v, cam in enumerate(self.cameras):
            if not self.valid[v]:
                continue
            uv = cam.project(joints, min_depth=1e-6)[0] / self.size
            # Dimensionless robust cost (saturating at 1 per joint), as the surface terms'.
            a = keypoint_energy(uv, self.xy[v], self.conf[v], s2, 1.0)
            b = keypoint_energy(uv, self.xy_flip[v], self.conf_flip[v], s2, 1.0)
            total = total + torch.minimum(a, b)
        return total / max(int(self.valid.sum()), 1)


def _adam(groups) -> Adam:
    """Adam with one step size per tensor: ``groups`` ((tensor, lr), ...); metres for
    translations and vertices, radians for rotations. diffav's own (torch.optim's first step
    imports torch._dynamo, about 3 s; the same bits, see :mod:`diffav.fit.adam`)."""
    return Adam([{"params": [p], "lr": lr} for p, lr in groups])


def _yaw_vec(yaw: float) -> torch.Tensor:
    return torch.tensor([0.0, yaw, 0.0])


def fit_keypoints(body, space: PoseSpace, term: KeypointTerm, scan_centre: np.ndarray, cfg: ScanFitConfig, progress=None) -> ScanFit:
    """Initialise the body from 2D joints (see the module docstring, step 1)."""
    K = space.num_free
    shape0 = torch.tensor(SHAPE_MEAN, dtype=body.dtype)
    with torch.no_grad():
        rest = body(shape=shape0[None])
    lo, hi = rest.vertices[0].min(0).values, rest.vertices[0].max(0).values
    body_centre = (lo + hi) / 2

    def start(yaw):
        orient = _yaw_vec(yaw)
        import roma

        c = roma.rotvec_to_rotmat(orient) @ body_centre
        return orient, torch.as_tensor(scan_centre, dtype=torch.float32) - c

    best = None
    for i in range(max(cfg.yaw_starts, 1)):
        yaw = 2 * math.pi * i / max(cfg.yaw_starts, 1)
        orient, transl = start(yaw)
        orient, transl = orient.requires_grad_(), transl.requires_grad_()
        free = torch.zeros(K, 3)
        opt = _adam(((orient, 0.05), (transl, 0.02)))

        def yaw_step(_, free=free, orient=orient, transl=transl):
            out = body(pose=space.full_pose(free, orient), shape=shape0[None], transl=transl[None])
            return term(out.joints[0, :17], 0.1)

        e = minimise(opt, cfg.yaw_iters, yaw_step).last
        if best is None or e < best[0]:
            best = (e, orient.detach().clone(), transl.detach().clone())
        if progress:
            progress()
    _, orient, transl = best
    free = torch.zeros(K, 3, requires_grad=True)
    shape = shape0.clone().requires_grad_()
    orient.requires_grad_()
    transl.requires_grad_()
    opt = _adam(((orient, 0.02), (transl, 0.01), (free, 0.03), (shape, 0.01)))

    def init_step(it):
        # Anneal the robust scale from 8 % to 1.5 % of the image.
        frac = it / max(cfg.init_iters - 1, 1)
        sigma = 0.08 * (0.015 / 0.08) ** frac
        out = body(pose=space.full_pose(free, orient), shape=shape[None], transl=transl[None])
        e_kp = term(out.joints[0, :17], sigma)
        return e_kp + 1e-3 * space.prior(free, shape).total, e_kp.detach()

    energies = minimise(opt, cfg.init_iters, init_step, after_step=_clamp_phenotypes(shape)).values
    fit = ScanFit(free.detach(), orient.detach(), transl.detach(), shape.detach())
    fit.history["keypoints"] = {"start": energies[0], "end": energies[-1], "yaw_start_energy": best[0]}
    return fit


def coupling_weights(body) -> torch.Tensor:
    """(V,) weights of |A_i - M_i|^2: :data:`STIFF_PARTS` on hands and feet, :data:`FACE_WEIGHT`
    on the face (the front of the head below the eyes), 1 elsewhere."""
    names = list(body.part_names)
    labels = body.part_labels.cpu().numpy()
    w = np.ones(len(labels), np.float32)
    for part, weight in STIFF_PARTS.items():
        w[labels == names.index(part)] = weight
    with torch.no_grad():
        out = body()
    v = out.vertices[0].cpu().numpy()
    j = out.joints[0].cpu().numpy()
    nose, ears = j[0], (j[3] + j[4]) / 2
    head = labels == names.index("head")
    face = head & (v[:, 2] > ears[2] + 0.02) & (v[:, 1] < nose[1] + 0.03)
    w[face] = FACE_WEIGHT
    return torch.from_numpy(w)


def _clamp_phenotypes(shape: torch.Tensor):
    def clamp():
        with torch.no_grad():
            shape.clamp_(0.0, 1.0)

    return clamp


def _optimise(opt, iters: int, step, shape: torch.Tensor, hist: dict, key: str, progress=None) -> None:
    """``iters`` steps of ``step(it) -> (loss, stats)`` under :func:`~diffav.fit.loop.linear_decay`,
    phenotypes kept in [0, 1]; ``hist[key]`` gets the surface statistics of the first and last steps."""
    stats = []

    def ranked(it):
        loss, st = step(it)
        stats.append(st)
        return loss

    minimise(opt, iters, ranked, scheduler=linear_decay(opt, iters), after_step=_clamp_phenotypes(shape), progress=progress)
    if stats:
        hist[key] = {"start": stats[0]}
    hist.setdefault(key, {})["end"] = stats[-1] if stats else {}


def fit_nonrigid(body, space: PoseSpace, fit: ScanFit, target: SurfaceTarget, cfg: ScanFitConfig,
                 keypoints: KeypointTerm | None = None, progress=None) -> ScanFit:
    """Steps 2 and 3 of the module docstring: pose and shape to the surface, then free vertices."""
    faces = body.faces
    free = fit.free.clone().requires_grad_()
    orient = fit.orient.clone().requires_grad_()
    transl = fit.transl.clone().requires_grad_()
    shape = fit.shape.clone().requires_grad_()
    hist = dict(fit.history)

    def model():
        return body(pose=space.full_pose(free, orient), shape=shape[None], transl=transl[None])

    opt = _adam(((orient, 0.01), (transl, 0.005), (free, 0.015), (shape, 0.01)))

    def body_step(it):
        frac = it / max(cfg.body_iters - 1, 1)
        sigma = cfg.surface_sigma * (4.0 * (1 - frac) + frac)  # 4 sigma -> sigma
        out = model()
        v = out.vertices[0]
        n = vertex_normals(v.detach(), faces)
        e, stats = surface_energy(v, n, target, target.sample(cfg.samples), sigma, inside_weight=cfg.inside_weight)
        loss = e + cfg.prior_weight * space.prior(free, shape).total
        if keypoints is not None:
            loss = loss + 0.05 * keypoints(out.joints[0, :17], 0.015)
        return loss, stats

    _optimise(opt, cfg.body_iters, body_step, shape, hist, "body_surface", progress)

    # Free vertices.
    with torch.no_grad():
        A = model().vertices[0].clone()
    A.requires_grad_()
    w = coupling_weights(body)
    L = uniform_laplacian(faces.cpu().numpy(), body.num_vertices)
    opt = _adam(((A, 0.001), (orient, 0.003), (transl, 0.002), (free, 0.005), (shape, 0.003)))

    def free_step(it):
        M = model().vertices[0]
        n = vertex_normals(A.detach(), faces)
        e, stats = surface_energy(A, n, target, target.sample(cfg.samples), cfg.surface_sigma)
        D = A - M
        couple = (w * (D**2).sum(-1)).mean() / cfg.coupling_sigma**2
        lap = laplacian_energy(L, D, cfg.laplacian_sigma)
        return e + 0.05 * couple + 0.05 * lap + cfg.prior_weight * space.prior(free, shape).total, stats

    _optimise(opt, cfg.free_iters, free_step, shape, hist, "free_vertices", progress)
    return ScanFit(free.detach(), orient.detach(), transl.detach(), shape.detach(), A.detach(), hist)


def rest_offsets(body, space: PoseSpace, fit: ScanFit) -> np.ndarray:
    """(V, 3) rest-pose offsets D with ``body(pose, shape, D).vertices == A``.

    Skinning is linear in the offsets: posed(D) = posed(0) + G_i D_i with G_i each vertex's
    blended rotation (times the global one); G is read off three unit offsets and inverted.
    """
    pose = fit.pose(space)
    V = body.num_vertices
    with torch.no_grad():
        base = body(pose=pose, shape=fit.shape[None], transl=fit.transl[None]).vertices[0].double()
        cols = []
        for k in range(3):
            unit = torch.zeros(1, V, 3, dtype=body.dtype)
            unit[..., k] = 0.01
            moved = body(pose=pose, shape=fit.shape[None], offsets=unit, transl=fit.transl[None]).vertices[0].double()
            cols.append((moved - base) / 0.01)
        G = torch.stack(cols, dim=-1)  # (V, 3, 3)
        r = fit.free_vertices.double() - base
        D = torch.linalg.solve(G, r[..., None])[..., 0]
    return D.float().numpy()
