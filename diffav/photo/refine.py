"""``--refine``: make the avatar match its photo through the differentiable renderer.

The texels the photo sees are optimised freely; the others are anchored to the completion (the
photo says nothing about them, and the gradient that leaks into them through texture filtering
must not drag them away). A small correction of the camera (rotation and translation in the
camera frame) and of the pose (the fit's parameters, kept near the fitted values) absorbs what
the silhouette fit left. The render is lit the way the re-render check lights it: an even white
dome (:mod:`diffav.photo.flat`), since the texture carries the photo's
shading.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
import torch


@dataclass
class RefineConfig:
    """Attributes:
    iters: optimisation steps. res: long side of the renders, pixels. spp: samples per pixel.
    lr_texture: Adam step of the texture (linear RGB). lr_camera, lr_pose: of the corrections.
    anchor: weight holding unseen texels to the completion. correction_std: prior std of the
        camera rotation (radians) and translation (metres) and of the pose parameters.
    """

    iters: int = 40
    res: int = 256
    spp: int = 4
    lr_texture: float = 0.03
    lr_camera: float = 0.002
    lr_pose: float = 0.005
    anchor: float = 10.0
    correction_std: float = 0.02


@dataclass
class Refined:
    """The refined avatar and fit, the re-render check after, and what changed (``info``)."""

    avatar: object
    fit: object
    rerender: dict
    info: dict


def _srgb(x: torch.Tensor) -> torch.Tensor:
    x = x.clamp(0.0, 1.0)
    return torch.where(x <= 0.0031308, 12.92 * x, 1.055 * x.clamp(min=0.0031308).pow(1 / 2.4) - 0.055)


def refine_avatar(avatar, partial, photo, mask: np.ndarray, fit, body, cfg: RefineConfig | None = None,
                  check_spp: int = 16) -> Refined:
    """Refine texture, camera and pose against the photo (see the module docstring).

    Args:
        avatar: the assembled :class:`~diffav.avatar.assemble.Avatar` (its texture is refined).
        partial: the :class:`~diffav.photo.partial.PhotoPartial` at any resolution (which texels are seen).
        photo: the :class:`~diffav.photo.inputs.Photo`; mask: its (H, W) person mask.
        fit: the :class:`~diffav.photo.fit.BodyFit`. check_spp: samples per pixel of the check after.
    """
    import cv2
    import roma

    from diffav.avatar.assemble import avatar_render_mesh
    from diffav.io.images import linear_to_srgb, srgb_to_linear
    from diffav.photo.prior import PoseSpace
    from diffav.render.bridge import DiffRenderConfig, DiffRenderer
    from diffav.render.camera import Camera
    from diffav.photo.flat import flat_preset, photo_background, rerender_flat

    cfg = cfg or RefineConfig()
    t0 = time.perf_counter()
    H, W = mask.shape
    s = cfg.res / max(H, W)
    sw, sh = max(8, round(W * s)), max(8, round(H * s))
    cam = fit.camera.resized(sw, sh)
    cam.K[1, 1] = cam.K[0, 0]
    target = torch.from_numpy(cv2.resize(photo.srgb, (sw, sh), interpolation=cv2.INTER_AREA))
    m = torch.from_numpy(cv2.resize(mask.astype(np.float32), (sw, sh), interpolation=cv2.INTER_AREA))[..., None]

    mesh, split = avatar_render_mesh(avatar)
    # The background shows where the avatar misses a person pixel: the photo's, as in the check.
    preset = flat_preset(photo_background(photo.srgb, mask))
    renderer = DiffRenderer(mesh, cam, preset, DiffRenderConfig(spp=cfg.spp, mode="rgb"))
    index = torch.from_numpy(split.vertex_index)
    T = avatar.texture.shape[0]
    vis = cv2.resize(partial.visibility.astype(np.float32), (T, T), interpolation=cv2.INTER_LINEAR)
    free = torch.from_numpy(np.clip(vis, 0.0, 1.0))[..., None]
    tex0 = torch.from_numpy(srgb_to_linear(avatar.texture).astype(np.float32))
    tex = tex0.clone().requires_grad_(True)

    space = PoseSpace(body)
    st = fit.state.detached()
    pose0 = [p.detach().clone() for p in st.groups()["pose"]]
    st.requires_grad_(False)
    for p in st.groups()["pose"]:
        p.requires_grad_(True)
    d_rot = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    d_t = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    R = torch.from_numpy(cam.R)
    t = torch.from_numpy(cam.t)
    offsets = torch.from_numpy(avatar.offsets)[None].to(body.dtype)
    shape = torch.from_numpy(avatar.shape)[None].to(body.dtype)
    opt = torch.optim.Adam([{"params": [tex], "lr": cfg.lr_texture}, {"params": [d_rot, d_t], "lr": cfg.lr_camera},
                            {"params": st.groups()["pose"], "lr": cfg.lr_pose}])
    curve = []
    for i in range(cfg.iters):
        opt.zero_grad()
        v = body(pose=space.pose(st), shape=shape, offsets=offsets).vertices[0].double()
        pc = v @ R.T + t
        pc = pc @ roma.rotvec_to_rotmat(d_rot).T + d_t
        world = (pc - t) @ R  # the renderer's camera is `cam`: R^T (p - t)
        img = renderer(world[index].float(), tex.clamp(0.0, 1.0), seed=i)
        photo_loss = (m * (_srgb(img) - target).pow(2)).sum() / m.sum().clamp(min=1.0)
        anchor = cfg.anchor * ((1.0 - free) * (tex - tex0).pow(2)).mean()
        prior = sum(((p - p0) / cfg.correction_std).pow(2).sum() for p, p0 in zip(st.groups()["pose"], pose0)) * 1e-4
        prior = prior + ((d_rot / cfg.correction_std).pow(2).sum() + (d_t / cfg.correction_std).pow(2).sum()) * 1e-4
        loss = photo_loss + anchor + prior
        loss.backward()
        opt.step()
        curve.append(float(photo_loss.detach()))

    with torch.no_grad():
        Rd = roma.rotvec_to_rotmat(d_rot).numpy()
        new_R = Rd @ fit.camera.R
        new_t = Rd @ fit.camera.t + d_t.numpy()
        new_cam = Camera(fit.camera.K, new_R, new_t, fit.camera.width, fit.camera.height, fit.camera.name)
        pose = space.pose(st)[0].float().numpy()
        out = body(pose=space.pose(st), shape=shape, offsets=offsets)
        bare = body(pose=space.pose(st), shape=shape)
        texture = np.clip(linear_to_srgb(tex.clamp(0.0, 1.0).numpy()), 0.0, 1.0).astype(np.float32)
    new_avatar = replace(avatar, vertices=out.vertices[0].cpu().numpy().astype(np.float32), pose=pose, texture=texture)
    new_fit = replace(fit, pose=pose, camera=new_cam, vertices=bare.vertices[0].float().numpy(), joints=bare.joints[0].float().numpy(),
                      state=st.detached())
    seconds = round(time.perf_counter() - t0, 3)
    new_mesh, _ = avatar_render_mesh(new_avatar)
    check = rerender_flat(new_mesh, new_cam, photo.srgb, mask, check_spp)
    info = {"iters": cfg.iters, "photo_loss_first": curve[0] if curve else None, "photo_loss_last": curve[-1] if curve else None,
            "camera_rotation_deg": float(np.degrees(np.linalg.norm(d_rot.detach().numpy()))),
            "camera_translation_m": float(np.linalg.norm(d_t.detach().numpy())), "seconds": seconds}
    return Refined(new_avatar, new_fit, check, info)
