"""Refinement of the free vertices by differentiable rendering (Mitsuba through
:mod:`diffav.render.bridge`, the one place where Dr.Jit meets torch).

The registration, textured with the colour baked from the scan, is rendered from orbit views
and compared with renders of the scan itself from the same cameras: a silhouette loss (L2 on
coverage, ``direct_projective``) and a colour loss (L1, ``prb``), under the even white dome of
the ``plain`` preset, paths of up to 3 vertices on both sides. The scan-surface energy of the non-rigid stage, a pull to where the
vertices started and a Laplacian on their displacement keep the update small and smooth.
The fit before and after is measured over all views; an update that makes the silhouettes
worse is not kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from diffav.core.geometry import uniform_laplacian
from diffav.core.mesh import body_render_mesh
from diffav.fit.adam import Adam
from diffav.fit.loop import minimise
from diffav.fit.surface import SurfaceTarget, surface_energy
from diffav.fit.terms import laplacian_energy
from diffav.registration.bake import bake_texture
from diffav.registration.closest import MeshQuery
from diffav.registration.fit import ScanFit
from diffav.registration.metrics import silhouette_iou
from diffav.registration.views import framing
from diffav.render.bridge import DiffRenderConfig, DiffRenderer
from diffav.render.camera import orbit_camera
from diffav.render.passes import render_rgb
from diffav.render.scene import RenderScene, RenderSettings, load_preset
from diffav.uv import vertex_normals


@dataclass
class ScanRefineConfig:
    """Settings of the scan registration's Mitsuba refinement (the photo job's are
    :class:`diffav.photo.refine.RefineConfig`).

    Attributes:
        iters: optimisation steps.
        views: orbit views compared (evenly around the vertical axis, slightly from above).
        views_per_step: views rendered per step (taken in turn).
        res: render size, pixels.
        spp: samples per pixel of the differentiable renders.
        texture_res: size of the texture baked for the colour loss.
        lr: Adam step on the vertices, metres.
        colour_weight: weight of the colour loss relative to the silhouette loss.
        surface_weight: weight of the scan-surface energy.
    """

    iters: int = 10
    views: int = 4
    views_per_step: int = 2
    res: int = 128
    spp: int = 2
    texture_res: int = 256
    lr: float = 3e-4
    colour_weight: float = 0.5
    surface_weight: float = 0.05


def _targets(scan, cameras, spp: int = 32):
    """Scan renders under the refinement's lighting: (alpha (H, W), rgb (H, W, 3)) per view."""
    rs = RenderScene(scan.render_meshes(), cameras[0], load_preset("plain"), RenderSettings(spp=spp),
                     {"type": "path", "max_depth": 3, "hide_emitters": True})  # as the bridge's prb
    out = []
    for i, cam in enumerate(cameras):
        rs.set_camera(cam)
        p = render_rgb(rs, seed=i)
        out.append((torch.from_numpy(p.alpha.astype(np.float32)), torch.from_numpy(p.rgb.astype(np.float32))))
    return out


def refine_registration(body, space, fit: ScanFit, scan, target: SurfaceTarget, cfg: ScanRefineConfig, progress=None):
    """Refine ``fit.free_vertices`` (see the module docstring).

    Returns:
        (the refined fit, a report: silhouette IoU and colour L1 over all views before and
        after, steps, seconds per step, whether the update was kept).
    """
    import time

    faces = body.faces.cpu().numpy()
    uv = body.uv.cpu().numpy().astype(np.float64)
    uv_faces = body.uv_faces.cpu().numpy()
    A0 = fit.free_vertices.detach().clone()
    rig = framing(scan.vertices, margin=0.08)
    rig.elevation = 0.1
    cams = [orbit_camera(2 * math.pi * (i + 0.5) / cfg.views, cfg.res, cfg.res, rig, f"refine_{i:03d}") for i in range(cfg.views)]
    targets = _targets(scan, cams)
    tex = bake_texture(scan, MeshQuery(scan.vertices, scan.faces, k=6), A0.numpy().astype(np.float64), faces, uv, uv_faces, cfg.texture_res)
    mesh, split = body_render_mesh(A0.numpy(), faces, uv, uv_faces, texture=tex.texture, name="registration")
    vidx = torch.from_numpy(split.vertex_index)
    # One renderer per view: DiffRenderer.set_camera fails in this version (its parameter map
    # keeps only the mesh's keys, so the sensor's transform is gone).
    plain = load_preset("plain")
    sils = [DiffRenderer(mesh, c, config=DiffRenderConfig(spp=cfg.spp, mode="silhouette")) for c in cams]
    # Colour through prb (no visibility gradients; about 2x faster): the silhouettes carry the
    # edges, the colour the shift of texture inside them.
    rgbs = [DiffRenderer(mesh, c, preset=plain, config=DiffRenderConfig(spp=cfg.spp, mode="rgb", integrator="prb")) for c in cams]

    def evaluate(A: torch.Tensor) -> dict:
        ious, l1 = [], []
        with torch.no_grad():
            v = A[vidx].float()
            for k in range(len(cams)):
                s = sils[k](v, seed=10_000 + k)[..., 0]
                c = rgbs[k](v, seed=20_000 + k)
                ious.append(silhouette_iou(s.numpy(), targets[k][0].numpy()))
                l1.append(float((c - targets[k][1]).abs().mean()))
        return {"silhouette_iou": round(float(np.mean(ious)), 4), "colour_l1": round(float(np.mean(l1)), 5)}

    before = evaluate(A0)
    A = A0.clone().requires_grad_()
    L = uniform_laplacian(faces, body.num_vertices)
    opt = Adam([A], lr=cfg.lr)  # diffav's: torch.optim's first step imports torch._dynamo
    t0 = time.perf_counter()

    def step(it):
        v = A[vidx].float()
        loss_img = A.new_zeros(())
        for j in range(cfg.views_per_step):
            k = (it * cfg.views_per_step + j) % cfg.views
            s = sils[k](v, seed=it * 97 + j)[..., 0]
            loss_img = loss_img + ((s - targets[k][0]) ** 2).mean()
            if cfg.colour_weight > 0:
                c = rgbs[k](v, seed=it * 97 + j + 50)
                loss_img = loss_img + cfg.colour_weight * (c - targets[k][1]).abs().mean()
        loss_img = loss_img / cfg.views_per_step
        n = vertex_normals(A.detach(), body.faces)
        e_surf, _ = surface_energy(A, n, target, target.sample(4000), 0.01)
        D = A - A0
        reg = ((D**2).sum(-1).mean() / 0.005**2 + laplacian_energy(L, D, 0.001)) * 1e-3
        return loss_img + cfg.surface_weight * e_surf + reg, loss_img.detach()

    step_losses = [round(v, 6) for v in minimise(opt, cfg.iters, step, progress=progress).values]
    seconds = time.perf_counter() - t0
    A1 = A.detach()
    after = evaluate(A1)
    kept = after["silhouette_iou"] >= before["silhouette_iou"] - 1e-4
    report = {
        "before": before,
        "after": after,
        "kept": bool(kept),
        "steps": cfg.iters,
        "image_loss": step_losses,
        "seconds_per_step": round(seconds / max(cfg.iters, 1), 3),
        "moved_mm_mean": round(float((A1 - A0).norm(dim=-1).mean()) * 1000, 3),
    }
    new = ScanFit(fit.free, fit.orient, fit.transl, fit.shape, A1 if kept else A0, dict(fit.history))
    return new, report
