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
    """

    def __init__(self, mesh, split, camera, target: np.ndarray, spp: int):
        from diffav.render.bridge import DiffRenderConfig, DiffRenderer

        self.renderer = DiffRenderer(mesh, camera, config=DiffRenderConfig(spp=spp, mode="silhouette"))
        self.index = torch.from_numpy(split.vertex_index)
        self.target = torch.from_numpy(np.ascontiguousarray(target, dtype=np.float32))[..., None]
        self.area = self.target.sum().clamp(min=1.0)

    def render(self, vertices: torch.Tensor, seed: int = 0) -> torch.Tensor:
        """(h, w, 1) coverage of the mesh's vertices (V, 3) (the renderer camera's world frame)."""
        return self.renderer(vertices[self.index].float(), seed=seed)

    def loss(self, sil: torch.Tensor) -> torch.Tensor:
        """Squared coverage error over the target's area."""
        return (sil - self.target).pow(2).sum() / self.area

    def iou(self, sil: torch.Tensor) -> float:
        a, b = sil.detach() > 0.5, self.target > 0.5
        return float((a & b).sum()) / max(float((a | b).sum()), 1.0)
