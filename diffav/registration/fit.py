"""Fitting the body to a scan: keypoint initialisation, then non-rigid registration.

1. **Initialisation** (:func:`fit_keypoints`): the body's COCO joints, projected into the orbit
   views, are pulled to the 2D joints found there (Geman-McClure on pixel residuals, annealed
   from a wide to a narrow scale), over the global orientation and translation, the free bones
   (:mod:`diffav.registration.prior`) and the phenotypes, with the pose and shape priors. The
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

from diffav.registration.keypoints import COCO_FLIP
from diffav.registration.prior import SHAPE_MEAN, PoseSpace
from diffav.registration.views import project

# Per-vertex weights of the coupling |A - M|^2 by body part (PART_NAMES), relative to 1.
STIFF_PARTS = {"hand_l": 12.0, "hand_r": 12.0, "foot_l": 4.0, "foot_r": 4.0}
FACE_WEIGHT = 4.0
# Share of the tangential residual in the surface terms. Scan-to-mesh pairs a scan point with
# its nearest mesh *vertex*, so a tangential pull would drag vertices towards even spacing
# (Anny's are denser on the face and hands) and bias pose and shape.
S2M_TANGENTIAL = 0.0
M2S_TANGENTIAL = 0.1


@dataclass
class FitConfig:
    """Iterations and weights of the fits.

    Attributes:
        yaw_starts: global yaws tried by the initialisation (evenly spaced).
        yaw_iters: iterations of each yaw start (orientation and translation only).
        init_iters: iterations of the full keypoint fit.
        body_iters: iterations of pose and shape against the scan's surface.
        free_iters: iterations with free vertices.
        surface_sigma: Geman-McClure scale of surface distances, metres.
        coupling_sigma: how far free vertices may leave the body at weight 1, metres.
        laplacian_sigma: scale of the Laplacian of ``A - M``, metres.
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
class BodyFit:
    """A fitted body: parameters and what they give.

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

    def rotated_about_y(self, yaw: float) -> BodyFit:
        """The same body turned by ``yaw`` about the world's vertical axis through the origin
        (as :meth:`InputScan.rotated_about_y` turns the scan)."""
        import roma

        c, s = math.cos(yaw), math.sin(yaw)
        R = torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=self.orient.dtype)
        # The root sits at the body frame's origin: v = G(x) + t -> R v = (R G)(x) + R t.
        orient = roma.rotmat_to_rotvec(R @ roma.rotvec_to_rotmat(self.orient))
        A = None if self.free_vertices is None else self.free_vertices @ R.T
        return BodyFit(self.free.clone(), orient, R @ self.transl, self.shape.clone(), A, dict(self.history))

    def moved(self, delta: torch.Tensor) -> BodyFit:
        """The same body translated by ``delta`` (3,) metres."""
        A = None if self.free_vertices is None else self.free_vertices + delta.to(self.free_vertices.dtype)
        return BodyFit(self.free.clone(), self.orient.clone(), self.transl + delta, self.shape.clone(), A, dict(self.history))

    def facing_yaw(self) -> float:
        """Yaw (radians) of the direction the body faces (+Z is 0)."""
        import roma

        fwd = roma.rotvec_to_rotmat(self.orient) @ torch.tensor([0.0, 0.0, 1.0], dtype=self.orient.dtype)
        return float(math.atan2(float(fwd[0]), float(fwd[2])))


def _gm(e2: torch.Tensor, sigma2: float) -> torch.Tensor:
    """Geman-McClure of squared residuals, scaled so that it is ~e2/sigma2 for small e."""
    return e2 / (e2 + sigma2)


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
        self.xy = kp[..., :2]
        self.conf = kp[..., 2]
        self.xy_flip = self.xy[:, list(COCO_FLIP)]
        self.conf_flip = self.conf[:, list(COCO_FLIP)]
        self.size = float(max(self.cameras[0].width, self.cameras[0].height))
        self.valid = (self.conf > 0.2).sum(1) >= 6  # views where a person was found

    def __call__(self, joints: torch.Tensor, sigma: float) -> torch.Tensor:
        """Energy of (17, 3) world joints; ``sigma`` is the GM scale in image fractions."""
        total = joints.new_zeros(())
        s2 = sigma**2
        for v, cam in enumerate(self.cameras):
            if not self.valid[v]:
                continue
            uv, _ = project(cam, joints)
            uv = uv / self.size
            e = _gm(((uv - self.xy[v] / self.size) ** 2).sum(-1), s2)
            ef = _gm(((uv - self.xy_flip[v] / self.size) ** 2).sum(-1), s2)
            a = (self.conf[v] * e).sum()
            b = (self.conf_flip[v] * ef).sum()
            total = total + torch.minimum(a, b)
        return total / max(int(self.valid.sum()), 1)


def _yaw_vec(yaw: float) -> torch.Tensor:
    return torch.tensor([0.0, yaw, 0.0])


def fit_keypoints(body, space: PoseSpace, term: KeypointTerm, scan_centre: np.ndarray, cfg: FitConfig, progress=None) -> BodyFit:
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
        opt = torch.optim.Adam([{"params": [orient], "lr": 0.05}, {"params": [transl], "lr": 0.02}])
        for it in range(cfg.yaw_iters):
            opt.zero_grad()
            out = body(pose=space.full_pose(free, orient), shape=shape0[None], transl=transl[None])
            loss = term(out.joints[0, :17], 0.1)
            loss.backward()
            opt.step()
        e = float(loss.detach())
        if best is None or e < best[0]:
            best = (e, orient.detach().clone(), transl.detach().clone())
        if progress:
            progress()
    _, orient, transl = best
    free = torch.zeros(K, 3, requires_grad=True)
    shape = shape0.clone().requires_grad_()
    orient.requires_grad_()
    transl.requires_grad_()
    opt = torch.optim.Adam(
        [
            {"params": [orient], "lr": 0.02},
            {"params": [transl], "lr": 0.01},
            {"params": [free], "lr": 0.03},
            {"params": [shape], "lr": 0.01},
        ]
    )
    energies = []
    for it in range(cfg.init_iters):
        # Anneal the robust scale from 8 % to 1.5 % of the image.
        frac = it / max(cfg.init_iters - 1, 1)
        sigma = 0.08 * (0.015 / 0.08) ** frac
        opt.zero_grad()
        out = body(pose=space.full_pose(free, orient), shape=shape[None], transl=transl[None])
        e_kp = term(out.joints[0, :17], sigma)
        pr = space.prior(free, shape)
        loss = e_kp + 1e-3 * pr.total
        loss.backward()
        opt.step()
        with torch.no_grad():
            shape.clamp_(0.0, 1.0)
        energies.append(float(e_kp))
    fit = BodyFit(free.detach(), orient.detach(), transl.detach(), shape.detach())
    fit.history["keypoints"] = {"start": energies[0], "end": energies[-1], "yaw_start_energy": best[0]}
    return fit


# ------------------------------------------------------------------------------ surface


class SurfaceTarget:
    """The scan as a fitting target: points with normals, a KD-tree, and random samples.

    Args:
        vertices: (V, 3), faces: (F, 3) the scan, metres.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, seed: int = 0):
        from scipy.spatial import cKDTree

        from diffav.uv import vertex_normals

        v = np.asarray(vertices, np.float64)
        f = np.asarray(faces, np.int64)
        fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        area = np.linalg.norm(fn, axis=1) / 2
        centroids = v[f].mean(1)
        n = vertex_normals(v, f)
        fnu = fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-20)
        # Outward normals: flip a scan whose winding points inwards.
        c = v.mean(0)
        if np.mean(np.sum(fnu * (centroids - c), 1) * area) < 0:
            n, fnu = -n, -fnu
        # Targets: vertices and face centroids (denser than the vertices alone).
        self.points = np.concatenate([v, centroids]).astype(np.float32)
        self.normals = np.concatenate([n, fnu]).astype(np.float32)
        self.tree = cKDTree(self.points)
        self.area = area
        self.faces = f
        self.vertices = v
        self.rng = np.random.default_rng(seed)
        self.t_points = torch.from_numpy(self.points)
        self.t_normals = torch.from_numpy(self.normals)

    def sample(self, n: int) -> np.ndarray:
        """(n, 3) points uniformly on the surface (by area)."""
        f = self.rng.choice(len(self.faces), n, p=self.area / self.area.sum())
        r1, r2 = self.rng.random(n), self.rng.random(n)
        s = np.sqrt(r1)
        w = np.stack([1 - s, s * (1 - r2), s * r2], 1)
        return (self.vertices[self.faces[f]] * w[..., None]).sum(1).astype(np.float32)


def surface_energy(verts: torch.Tensor, normals: torch.Tensor, target: SurfaceTarget, samples: np.ndarray, sigma: float,
                   vertex_mask: torch.Tensor | None = None, inside_weight: float = 1.0) -> tuple[torch.Tensor, dict]:
    """Both-ways surface energy between a mesh's vertices and the scan.

    Args:
        verts: (V, 3) mesh vertices (with gradients). normals: (V, 3) their unit normals.
        samples: (S, 3) scan points for the scan-to-mesh direction.
        vertex_mask: (V,) bool, vertices that take part in the mesh-to-scan direction.
        prior_weight: weight of the pose and shape priors against the surface energies.
        inside_weight: weight of residuals that put the mesh inside the scan (clothing over a
            naked body: the body may lie under the scan's surface, not over it); 1 is symmetric.

    Returns:
        energy, and {"scan_to_mesh", "mesh_to_scan"} mean distances in metres (diagnostics).
    """
    from scipy.spatial import cKDTree

    vd = verts.detach().numpy()
    s2 = sigma**2
    # Scan -> mesh: nearest mesh vertex, point-to-plane with a little point-to-point (so
    # points cannot slide freely along the surface).
    # Pairs farther apart than this carry no weight under GM; bounding the search keeps far
    # queries (a poor start) cheap.
    bound = max(8 * sigma, 0.05)
    d1, idx = cKDTree(vd).query(samples, distance_upper_bound=bound)
    near1 = torch.from_numpy(np.isfinite(d1))
    idx = np.minimum(idx, len(vd) - 1)
    idx_t = torch.from_numpy(idx)
    p = torch.from_numpy(samples)
    r = p - verts[idx_t]
    n = normals[idx_t].detach()
    along = (r * n).sum(-1)
    e_s2m = along**2 + S2M_TANGENTIAL * ((r**2).sum(-1) - along**2)
    # Scan point outside the mesh (along > 0): the mesh is inside the scan there.
    w_s2m = torch.where(along > 0, inside_weight, 1.0)
    # A pair beyond the bound costs what GM saturates to (1).
    s2m = torch.where(near1, _gm(e_s2m, s2) * w_s2m, torch.ones_like(e_s2m)).mean()
    # Mesh -> scan: nearest scan point; only where the normals agree (no body vertex is pulled
    # onto a surface it does not face: mouth interior, hands against hips).
    d, j = target.tree.query(vd, distance_upper_bound=bound)
    near2 = torch.from_numpy(np.isfinite(d))
    j_t = torch.from_numpy(np.minimum(j, len(target.points) - 1))
    q = target.t_points[j_t]
    m = target.t_normals[j_t]
    r2 = verts - q
    along2 = (r2 * m).sum(-1)
    e_m2s = along2**2 + M2S_TANGENTIAL * ((r2**2).sum(-1) - along2**2)
    agree = ((normals.detach() * m).sum(-1) > 0.3) & near2
    if vertex_mask is not None:
        agree = agree & vertex_mask
    w = agree.float() * torch.where(along2 < 0, inside_weight, 1.0)
    m2s = (_gm(e_m2s, s2) * w).sum() / w.sum().clamp_min(1.0)
    with torch.no_grad():
        stats = {"scan_to_mesh": float(e_s2m.clamp_min(0).sqrt()[near1].mean()) if bool(near1.any()) else float("nan"),
                 "mesh_to_scan": float(e_m2s.clamp_min(0).sqrt()[agree].mean()) if bool(agree.any()) else float("nan")}
    return s2m + m2s, stats


def uniform_laplacian(faces: np.ndarray, num_vertices: int) -> torch.Tensor:
    """(V, V) sparse L with (L x)_i = x_i - mean of x over i's neighbours."""
    f = np.asarray(faces, np.int64)
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    pairs = np.unique(np.stack([i, j], 1), axis=0)
    deg = np.bincount(pairs[:, 0], minlength=num_vertices).astype(np.float64)
    vals = -1.0 / np.maximum(deg[pairs[:, 0]], 1)
    rows = np.concatenate([pairs[:, 0], np.arange(num_vertices)])
    cols = np.concatenate([pairs[:, 1], np.arange(num_vertices)])
    data = np.concatenate([vals, np.ones(num_vertices)])
    return torch.sparse_coo_tensor(np.stack([rows, cols]), torch.tensor(data, dtype=torch.float32), (num_vertices, num_vertices)).coalesce()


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


def _decay(opt, steps: int, final: float = 0.1):
    """Linear decay of every learning rate to ``final`` of its start over ``steps``: Adam at a
    constant rate keeps wandering in the noise of the sampled correspondences."""
    return torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 1.0 - (1.0 - final) * min(i / max(steps - 1, 1), 1.0))


def fit_nonrigid(body, space: PoseSpace, fit: BodyFit, target: SurfaceTarget, cfg: FitConfig,
                 keypoints: KeypointTerm | None = None, progress=None) -> BodyFit:
    """Steps 2 and 3 of the module docstring: pose and shape to the surface, then free vertices."""
    from diffav.uv import vertex_normals

    faces = body.faces
    free = fit.free.clone().requires_grad_()
    orient = fit.orient.clone().requires_grad_()
    transl = fit.transl.clone().requires_grad_()
    shape = fit.shape.clone().requires_grad_()
    hist = dict(fit.history)

    def model():
        return body(pose=space.full_pose(free, orient), shape=shape[None], transl=transl[None])

    opt = torch.optim.Adam(
        [
            {"params": [orient], "lr": 0.01},
            {"params": [transl], "lr": 0.005},
            {"params": [free], "lr": 0.015},
            {"params": [shape], "lr": 0.01},
        ]
    )
    sched = _decay(opt, cfg.body_iters)
    stats = {}
    for it in range(cfg.body_iters):
        frac = it / max(cfg.body_iters - 1, 1)
        sigma = cfg.surface_sigma * (4.0 * (1 - frac) + frac)  # 4 sigma -> sigma
        opt.zero_grad()
        out = model()
        v = out.vertices[0]
        n = vertex_normals(v.detach(), faces)
        e, stats = surface_energy(v, n, target, target.sample(cfg.samples), sigma, inside_weight=cfg.inside_weight)
        pr = space.prior(free, shape)
        loss = e + cfg.prior_weight * pr.total
        if keypoints is not None:
            loss = loss + 0.05 * keypoints(out.joints[0, :17], 0.015)
        loss.backward()
        opt.step()
        sched.step()
        with torch.no_grad():
            shape.clamp_(0.0, 1.0)
        if progress:
            progress()
        if it == 0:
            hist["body_surface"] = {"start": stats}
    hist.setdefault("body_surface", {})["end"] = stats

    # Free vertices.
    with torch.no_grad():
        A = model().vertices[0].clone()
    A.requires_grad_()
    w = coupling_weights(body)
    L = uniform_laplacian(faces.cpu().numpy(), body.num_vertices)
    opt = torch.optim.Adam(
        [
            {"params": [A], "lr": 0.001},
            {"params": [orient], "lr": 0.003},
            {"params": [transl], "lr": 0.002},
            {"params": [free], "lr": 0.005},
            {"params": [shape], "lr": 0.003},
        ]
    )
    sched = _decay(opt, cfg.free_iters)
    for it in range(cfg.free_iters):
        opt.zero_grad()
        out = model()
        M = out.vertices[0]
        n = vertex_normals(A.detach(), faces)
        e, stats = surface_energy(A, n, target, target.sample(cfg.samples), cfg.surface_sigma)
        D = A - M
        couple = (w * (D**2).sum(-1)).mean() / cfg.coupling_sigma**2
        lap = (torch.sparse.mm(L, D) ** 2).sum(-1).mean() / cfg.laplacian_sigma**2
        pr = space.prior(free, shape)
        loss = e + 0.05 * couple + 0.05 * lap + cfg.prior_weight * pr.total
        loss.backward()
        opt.step()
        sched.step()
        with torch.no_grad():
            shape.clamp_(0.0, 1.0)
        if progress:
            progress()
        if it == 0:
            hist["free_vertices"] = {"start": stats}
    hist.setdefault("free_vertices", {})["end"] = stats
    return BodyFit(free.detach(), orient.detach(), transl.detach(), shape.detach(), A.detach(), hist)


def rest_offsets(body, space: PoseSpace, fit: BodyFit) -> np.ndarray:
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
