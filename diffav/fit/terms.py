"""Objective terms of the fits: keypoint reprojection, the silhouette through the Dr.Jit bridge,
and the Laplacian of a vertex displacement. The scan-to-surface energy is in
:mod:`diffav.fit.surface`, the pose and shape priors in :mod:`diffav.fit.prior`."""

from __future__ import annotations

import numpy as np
import torch

from diffav.fit.robust import gmof


def keypoint_energy(px: torch.Tensor, target: torch.Tensor, conf: torch.Tensor, sigma2: float, scale: float,
                    norm: float | None = None) -> torch.Tensor:
    """Confidence-weighted robust reprojection error: ``sum_k conf_k gmof(|(px_k - target_k) / norm|^2)``.

    Args:
        px: (K, 2) projected keypoints (:func:`diffav.render.camera.project_points`), pixels or
            already normalised; target: (K, 2) the detected ones, the same units. conf: (K,).
        sigma2, scale: of :func:`~diffav.fit.robust.gmof`, in the normalised units.
        norm: what residuals are divided by (e.g. the person's height in pixels); None: they
            are normalised already.
    """
    r = px - target
    sq = (r if norm is None else r / norm).pow(2).sum(-1)
    return (conf * gmof(sq, sigma2, scale)).sum()


def laplacian_energy(L: torch.Tensor, D: torch.Tensor, scale: float) -> torch.Tensor:
    """Mean squared uniform Laplacian of a per-vertex displacement, in units of ``scale``.

    Args:
        L: (V, V) sparse (:func:`diffav.core.geometry.uniform_laplacian`). D: (V, C).
        scale: the displacement's scale (metres, or the size of a pixel): a bump of that size
            costs about 1.
    """
    return (torch.sparse.mm(L, D) / scale).pow(2).sum(-1).mean()


def silhouette_view(mask: np.ndarray, camera, res: int, upscale: bool = True):
    """The mask and camera at the silhouette renders' size: long side ``res`` (at most the
    mask's when not ``upscale``), area-averaged, square pixels.

    Returns:
        (camera, (h, w) float32 mask).
    """
    import cv2

    H, W = mask.shape
    s = res / max(H, W) if upscale else min(1.0, res / max(H, W))
    sw, sh = max(8, round(W * s)), max(8, round(H * s))
    cam = camera.resized(sw, sh)  # a copy even at the same size: K is adjusted below
    cam.K[1, 1] = cam.K[0, 0]  # rounding the size leaves fx, fy a hair apart
    m = mask.astype(np.float32)
    if (sw, sh) != (W, H):
        m = cv2.resize(m, (sw, sh), interpolation=cv2.INTER_AREA)
    return cam, m


class SilhouetteTerm:
    """A mesh's differentiable silhouette (Mitsuba through :class:`~diffav.render.bridge.DiffRenderer`,
    edge gradients by projective sampling) against a target mask.

    Args:
        mesh, split: the :class:`~diffav.core.mesh.RenderMesh` and its seam split.
        camera: the renderer's (fixed) camera. target: (h, w) float mask at its size.
        spp: samples per pixel.
        warm: (V, 3) vertices (the original mesh's, the renderer's world frame) to render once,
            forward and backward, as soon as the renderer is built: the first render of a scene
            loads (or compiles) Dr.Jit's kernels and builds its first acceleration structure,
            about 1 s on 2 cores. None: no warm-up.
        pool: a ``concurrent.futures`` executor to build (and warm) the renderer on; the first
            :meth:`render` waits for it. A fit can meanwhile iterate on torch-only terms on the
            other core. None: built now.
    """

    def __init__(self, mesh, split, camera, target: np.ndarray, spp: int, warm: np.ndarray | None = None, pool=None):
        self.index = torch.from_numpy(split.vertex_index)
        self.target = torch.from_numpy(np.ascontiguousarray(target, dtype=np.float32))[..., None]
        self.area = self.target.sum().clamp(min=1.0)
        self._renderer = self._pending = None
        if pool is not None:
            self._pending = pool.submit(self._build, mesh, camera, spp, warm)
        else:
            self._renderer = self._build(mesh, camera, spp, warm)

    def _build(self, mesh, camera, spp: int, warm: np.ndarray | None):
        from diffav.render.bridge import DiffRenderConfig, DiffRenderer

        renderer = DiffRenderer(mesh, camera, config=DiffRenderConfig(spp=spp, mode="silhouette"))
        if warm is not None:
            v = torch.as_tensor(np.asarray(warm, np.float32))[self.index].requires_grad_(True)
            renderer(v, seed=2**31 - 1).sum().backward()
        return renderer

    @property
    def renderer(self):
        """The :class:`~diffav.render.bridge.DiffRenderer` (waits for a background build)."""
        if self._renderer is None:
            self._renderer, self._pending = self._pending.result(), None
        return self._renderer

    def render(self, vertices: torch.Tensor, seed: int = 0) -> torch.Tensor:
        """(h, w, 1) coverage of the mesh's vertices (V, 3) (the renderer camera's world frame)."""
        return self.renderer(vertices[self.index].float(), seed=seed)

    def loss(self, sil: torch.Tensor) -> torch.Tensor:
        """Squared coverage error over the target's area."""
        return (sil - self.target).pow(2).sum() / self.area

    def iou(self, sil: torch.Tensor) -> float:
        a, b = sil.detach() > 0.5, self.target > 0.5
        return float((a & b).sum()) / max(float((a | b).sum()), 1.0)


class ContourTerm:
    """A torch-only stand-in for :class:`SilhouetteTerm`: how far a body's projected vertices
    are from filling a target mask, without rendering. Cheap (no Mitsuba scene, no
    acceleration structure to rebuild), so a fit can do most of its moving against it and keep
    the exact, noisy silhouette for the end.

    Two one-sided terms, each about "pixels of outline mismatch" (a boundary off by ``d`` pixels
    along ``L`` pixels costs about ``L d``, as the exact term's mismatched area does):

    - cover: each pixel on the mask's inner contour, by its distance to the nearest projected
      vertex beyond ``tau`` (a contour pixel the body covers has a vertex within a pixel or so:
      the body's vertices are about a pixel apart at the fits' silhouette sizes);
    - spill: each vertex outside the mask, by ``1 - exp(-d / sigma) + d / far`` of its distance
      ``d`` to the mask (distance transform, bilinear), times the pixels a vertex stands for:
      a band of outside vertices ``d`` deep pulls about as hard as an uncovered one; ``far``
      still pulls limbs that are far out.

    Args:
        target: (h, w) float mask in [0, 1] at the render's size (> 0.5: the person).
        sigma, tau, far: pixels (see above).
    """

    def __init__(self, target: np.ndarray, sigma: float = 1.5, tau: float = 0.0, far: float = 50.0):
        import cv2

        inside = np.asarray(target) > 0.5
        self.shape = inside.shape
        self.sigma, self.tau, self.far = sigma, tau, far
        # distance (pixels) of every outside pixel to the nearest person pixel; 0 on the person
        dist = cv2.distanceTransform((~inside).astype(np.uint8), cv2.DIST_L2, 5)
        self.distance = torch.from_numpy(dist.astype(np.float32))[None, None]
        edge = inside & ~cv2.erode(inside.astype(np.uint8), np.ones((3, 3), np.uint8), borderValue=0).astype(bool)
        ys, xs = np.nonzero(edge)
        self.contour = torch.from_numpy(np.stack([xs, ys], 1).astype(np.float32))  # (C, 2) pixel centres
        self.area = float(max(inside.sum(), 1))

    def spill_distance(self, px: torch.Tensor) -> torch.Tensor:
        """(V,) distance (pixels) of points px (V, 2) to the mask, 0 inside (bilinear; clamped at the border)."""
        h, w = self.shape
        g = torch.stack([(px[:, 0] + 0.5) / w * 2 - 1, (px[:, 1] + 0.5) / h * 2 - 1], -1)
        d = torch.nn.functional.grid_sample(self.distance.to(px.dtype), g[None, None], mode="bilinear", padding_mode="border",
                                            align_corners=False)
        return d[0, 0, 0]

    def loss(self, px: torch.Tensor) -> torch.Tensor:
        """Outline mismatch of projected vertices px (V, 2) (pixels of the target), over the
        target's area (the units of :meth:`SilhouetteTerm.loss`)."""
        from scipy.spatial import cKDTree

        d = self.spill_distance(px)
        per_vertex = self.area / max(px.shape[0] / 2, 1.0)  # front and back both project
        spill = (1 - torch.exp(-d / self.sigma) + d / self.far).sum() * per_vertex
        if len(self.contour):
            _, nearest = cKDTree(px.detach().cpu().numpy()).query(self.contour.numpy())
            gap = (self.contour.to(px.dtype) - px[torch.from_numpy(nearest)]).norm(dim=-1)
            cover = torch.relu(gap - self.tau).sum()
        else:
            cover = px.sum() * 0.0
        return (spill + cover) / self.area


class MaskInterior:
    """How far points project outside a person mask: the body's joints lie inside the person's
    silhouette, wherever in it they are. A keypoint the detector barely sees (an arm across the
    body, hands in pockets) carries little weight in the reprojection, and the mask's interior
    says nothing of where it is; without this term the pose prior takes such an arm to Anny's
    rest pose, out from the body, where the mask says there is no arm.

    Args:
        mask: (H, W) bool person mask, at the keypoints' pixels.
    """

    def __init__(self, mask: np.ndarray):
        import cv2

        inside = np.asarray(mask, bool)
        self.shape = inside.shape
        # distance (pixels) of every outside pixel to the nearest person pixel; 0 on the person
        dist = cv2.distanceTransform((~inside).astype(np.uint8), cv2.DIST_L2, 5)
        self.distance = torch.from_numpy(dist.astype(np.float32))[None, None]

    def outside(self, px: torch.Tensor) -> torch.Tensor:
        """(N,) distance (pixels) of points px (N, 2) to the mask, 0 inside (bilinear; beyond
        the image, the border's)."""
        h, w = self.shape
        g = torch.stack([(px[:, 0] + 0.5) / w * 2 - 1, (px[:, 1] + 0.5) / h * 2 - 1], -1)
        d = torch.nn.functional.grid_sample(self.distance.to(px.dtype), g[None, None], mode="bilinear", padding_mode="border",
                                            align_corners=False)
        return d[0, 0, 0]


def direction_energy(points: torch.Tensor, target: torch.Tensor, pairs: torch.Tensor, weight: torch.Tensor, sigma2: float) -> torch.Tensor:
    """Scale-free agreement of segment directions between two sets of the same 3D points, in
    frames with the same axes (e.g. the fitted joints in the camera's frame and a detector's
    metric 3D landmarks): ``sum_p w_p gmof(|u_p - v_p|^2, sigma2, 1) / sum_p w_p`` over the
    segments ``pairs``, u and v their unit directions. Neither the scale nor the position of
    either set counts; each segment's cost is about ``|u - v|^2 / sigma2`` when small and
    saturates at 1 (a wrong landmark costs at most that).

    Args:
        points, target: (N, 3). pairs: (P, 2) int64 indices (from, to). weight: (P,) >= 0.
        sigma2: the squared robust scale of the unit-vector difference (0.09: about 17 degrees).
    """
    a = points[pairs[:, 1]] - points[pairs[:, 0]]
    b = target[pairs[:, 1]] - target[pairs[:, 0]]
    u = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    v = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    return (weight * gmof((u - v).pow(2).sum(-1), sigma2, 1.0)).sum() / weight.sum().clamp_min(1e-6)
