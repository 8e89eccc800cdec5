"""``--refine``: make the avatar match its photo.

Three phases, each where its gradient is clean:

1. Pose. Mitsuba's differentiable silhouette of the avatar (its clothed surface, through
   :class:`~diffav.render.bridge.DiffRenderer`, edge gradients by projective sampling) against the
   person mask moves a small camera correction (rotation and translation in the camera frame),
   the fit's pose parameters and a per-part clothing thickness on top of the completion's
   offsets, each held near where it started.
2. Surface. The same silhouette, first coarse (``surface_coarse_res``), then at the photo's own
   resolution (up to ``surface_res``), moves each vertex along its rest normal, with a Laplacian
   that keeps the change smooth at the scale of a pixel. Phase 1 leaves the outline a pixel or
   two off, and most of the re-render error lay in that ring; the offsets live in the rest pose,
   so reposing keeps them.
3. Texture, by deferred shading through the renderer's exact passes: the refined avatar's UV pass
   says which texel every photo pixel sees, and a path-traced render of the avatar in white under
   the even light of the check (:mod:`diffav.photo.flat`) gives each pixel's shading S. The seen
   texels are then solved so that S x texture, averaged over each pixel's area, reproduces the
   photo, while unseen texels are anchored to the completion. Optimising the texture through
   noisy Monte Carlo gradients instead left the noise in the texture (SSIM fell) at the sample
   counts a CPU affords; with S fixed this is exact and takes a second or two. Silhouette pixels
   are part of the solve: their colour is S x texture plus the uncovered fraction of the photo's
   backdrop (:func:`~diffav.photo.flat.background_plate`), as the check composites them.

The renders cover only the person's window of the photo (:func:`~diffav.photo.inputs.person_window`), and the
backward passes run on one Dr.Jit thread, so the same input gives the same avatar.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
import torch

from diffav.avatar.assemble import avatar_render_mesh
from diffav.core.geometry import uniform_laplacian
from diffav.core.labels import GARMENT_LABELS

# Not torch.optim: its first step imports all of torch._dynamo (about 3 s), see diffav.fit.adam.
from diffav.fit.adam import Adam, LinearWarmup
from diffav.fit.loop import minimise, torch_threads
from diffav.fit.skinning import offset_directions, posed_vertices
from diffav.fit.terms import SilhouetteTerm, laplacian_energy, silhouette_view
from diffav.io.images import linear_to_srgb, srgb_to_linear
from diffav.photo.flat import FlatView, background_plate, rerender_flat
from diffav.photo.inputs import person_window
from diffav.photo.prior import PhotoSpace
from diffav.render.camera import Camera
from diffav.render.passes import render_rgb, render_surface


@dataclass
class RefineConfig:
    """Attributes:
    iters: pose steps (phase 1). warmup: their step sizes ramp up linearly over this many steps
        (1: none): Adam's first full-size step jolted the pose (a tuning photo's silhouette IoU
        0.927 -> 0.732 after it). On two seed-30 tuning photos, 25 steps with a warm-up of 5 gave
        refined PSNR 30.22 / 31.68 dB against 30.06 / 31.56 dB for 40 without one.
        res: long side of their silhouette renders, pixels. spp: samples.
    lr_camera, lr_pose, lr_thickness: Adam steps of the camera (radians, metres), pose and
        per-part clothing thickness (metres) corrections. correction_std: their prior std.
    surface_iters: per-vertex steps (phase 2; 0 skips it). surface_res: long side of their renders
        (at most the photo's). lr_surface: their Adam step, metres. surface_smooth: weight of the
        Laplacian, per pixel of size. surface_std: prior std of the offsets, metres.
    surface_coarse_iters, surface_coarse_res: the first of those steps (at most three quarters
        of them) render at this long side instead (the Laplacian at its pixel size; only
        full-resolution steps can be the best one), since most of the silhouette's cost is per
        pixel. On two 512² seed-30 tuning photos, 30 of the 40 at 256 gave refined PSNR 31.29 /
        30.69 dB against 31.30 / 30.64 dB all at 512, with the phase in 7.6 / 6.7 s instead of
        14.1 / 12.1 s; all 40 at 384 lost 0.9 % (31.03), at 256 3.6 %; 20 at 256 or 25 at 320
        were slower and no better, 35 at 256 lost 0.3 %.
    texture_iters: texture solver steps. shading_spp: samples per pixel of the white shading
        render. texture_supersample: sub-pixel samples per side in the texture solve.
    anchor: weight holding unseen texels to the completion. seen_weight: the pixel-area footprint
        at which a texel counts as fully seen. carry_exposure: first give each garment the
        exposure the photo asks of it (:func:`exposure_gains`), unseen texels included.
    torch_threads: torch's intra-op threads in every phase (None: leave them); see
        :func:`diffav.fit.loop.torch_threads` (small ops: one is faster on 2 cores).
    """

    iters: int = 25
    warmup: int = 5
    res: int = 192
    spp: int = 2
    lr_camera: float = 0.004
    lr_pose: float = 0.01
    lr_thickness: float = 0.002
    correction_std: float = 0.02
    surface_iters: int = 40
    surface_res: int = 512
    surface_coarse_iters: int = 30
    surface_coarse_res: int = 256
    lr_surface: float = 0.001
    surface_smooth: float = 1.0
    surface_std: float = 0.02
    texture_iters: int = 60
    shading_spp: int = 16
    anchor: float = 1.0
    seen_weight: float = 0.25
    texture_supersample: int = 3
    carry_exposure: bool = True
    torch_threads: int | None = 1


@dataclass
class Refined:
    """The refined avatar and fit, the re-render check after, and what changed (``info``)."""

    avatar: object
    fit: object
    rerender: dict
    info: dict


def silhouette_setup(avatar, mask: np.ndarray, camera, res: int, pad: float, spp: int) -> tuple[object, SilhouetteTerm]:
    """The silhouette term of both geometry phases: the view scaled to a long side of at most
    ``res`` and cropped to the person's window (grown by ``pad`` of that side), since the
    backward's cost is per pixel and most pixels are backdrop. Returns (camera, term)."""
    cam, m = silhouette_view(mask, camera, res, upscale=False)
    sh, sw = m.shape
    x0, y0, x1, y1 = person_window(m > 0.5, pad=max(8, round(pad * max(sw, sh))))
    cam = cam.cropped(x0, y0, x1 - x0, y1 - y0)
    mesh, split = avatar_render_mesh(avatar)
    return cam, SilhouetteTerm(mesh, split, cam, m[y0:y1, x0:x1], spp)


def refine_geometry(avatar, mask: np.ndarray, fit, body, cfg: RefineConfig):
    """Phase 1 (see the module docstring). Returns (vertices (V, 3), offsets (V, 3), rest
    vertices, pose (J, 3), camera, state, info)."""
    import roma

    cam, term = silhouette_setup(avatar, mask, fit.camera, cfg.res, 0.06, cfg.spp)

    space = PhotoSpace(body)
    st = fit.state.detached()
    pose0 = [p.detach().clone() for p in st.groups()["pose"]]
    st.requires_grad_(False)
    for p in st.groups()["pose"]:
        p.requires_grad_(True)
    d_rot = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    d_t = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    d_thick = torch.zeros_like(st.thickness).requires_grad_(True)
    R, t = torch.from_numpy(cam.R), torch.from_numpy(cam.t)
    offsets0 = torch.from_numpy(avatar.offsets)[None].to(body.dtype)
    shape = torch.from_numpy(avatar.shape)[None].to(body.dtype)
    opt = Adam([{"params": [d_rot, d_t], "lr": cfg.lr_camera}, {"params": st.groups()["pose"], "lr": cfg.lr_pose},
                            {"params": [d_thick], "lr": cfg.lr_thickness}])
    std = cfg.correction_std

    def offsets():
        return offsets0 + (d_thick[space.part_labels][:, None] * space.rest_normals)[None]

    ious = []

    def step(i):
        v = posed_vertices(body, space.pose(st), shape, offsets())[0].double()  # body(...).vertices, one skinning
        pc = (v @ R.T + t) @ roma.rotvec_to_rotmat(d_rot).T + d_t
        sil = term.render((pc - t) @ R, seed=i)  # the renderer's camera is `cam`: R^T (p - t)
        sil_loss = term.loss(sil)
        ious.append(term.iou(sil))
        prior = sum(((p - p0) / std).pow(2).sum() for p, p0 in zip(st.groups()["pose"], pose0))
        prior = (prior + (d_rot / std).pow(2).sum() + (d_t / std).pow(2).sum() + (d_thick / std).pow(2).sum()) * 1e-4
        return sil_loss + prior, sil_loss.detach()

    # The state this render saw; the last step need not be the best.
    sched = LinearWarmup(opt, cfg.warmup) if cfg.warmup > 1 else None
    trace = minimise(opt, cfg.iters, step, scheduler=sched,
                     snapshot=lambda: (d_rot.detach().clone(), d_t.detach().clone(), d_thick.detach().clone(), st.detached()))
    losses = trace.values
    best = (trace.best_value, trace.best)
    if best[1] is not None:
        d_rot.data, d_t.data, d_thick.data, st = best[1]
    with torch.no_grad():
        Rd = roma.rotvec_to_rotmat(d_rot).numpy()
        new_cam = Camera(fit.camera.K, Rd @ fit.camera.R, Rd @ fit.camera.t + d_t.detach().numpy(), fit.camera.width, fit.camera.height, fit.camera.name)
        off = offsets()
        out = body(pose=space.pose(st), shape=shape, offsets=off)
        pose = space.pose(st)[0].float().numpy()
    info = {"silhouette_loss_first": losses[0] if losses else None, "silhouette_loss_best": best[0] if losses else None,
            "silhouette_iou_first": ious[0] if ious else None, "silhouette_iou_last": ious[-1] if ious else None,
            "camera_rotation_deg": float(np.degrees(np.linalg.norm(d_rot.detach().numpy()))), "camera_translation_m": float(np.linalg.norm(d_t.detach().numpy())),
            "thickness_change_mm": float(d_thick.detach().abs().max()) * 1000.0}
    return (out.vertices[0].cpu().numpy().astype(np.float32), off[0].cpu().numpy().astype(np.float32),
            out.rest_vertices[0].cpu().numpy().astype(np.float32), pose, new_cam, st, info)


def refine_surface(avatar, mask: np.ndarray, camera, body, cfg: RefineConfig):
    """Phase 2: a per-vertex offset along the rest normals, on top of phase 1's clothing, moved
    by the differentiable silhouette at (up to) the photo's own resolution. Returns (vertices
    (V, 3), offsets (V, 3), rest vertices, info)."""
    cam, term = silhouette_setup(avatar, mask, camera, cfg.surface_res, 0.04, cfg.spp)
    coarse = min(cfg.surface_coarse_iters, cfg.surface_iters * 3 // 4)  # a quarter at full resolution at least
    if coarse:
        ccam, cterm = silhouette_setup(avatar, mask, camera, cfg.surface_coarse_res, 0.04, cfg.spp)
    space = PhotoSpace(body)
    normals = space.rest_normals
    L = uniform_laplacian(avatar.faces, len(avatar.offsets)).to(body.dtype)
    offsets0 = torch.from_numpy(avatar.offsets)[None].to(body.dtype)
    shape = torch.from_numpy(avatar.shape)[None].to(body.dtype)
    pose = torch.from_numpy(avatar.pose)[None].to(body.dtype)
    d = torch.zeros(len(avatar.offsets), dtype=body.dtype, requires_grad=True)
    opt = Adam([d], lr=cfg.lr_surface)
    # The Laplacian is scaled to the pixel size: a bump one pixel wide costs as much as it gains.
    px = abs(float(cam.t[2])) / float(cam.K[0, 0])
    ious = []
    with torch.no_grad():  # pose and shape are held: each vertex moves along one direction
        base = body(pose=pose, shape=shape, offsets=offsets0).vertices[0]
        along = offset_directions(body, pose, shape, normals)

    cpx = abs(float(ccam.t[2])) / float(ccam.K[0, 0]) if coarse else px

    def step(i):
        v = base + d[:, None] * along  # = body(pose, shape, offsets0 + d n).vertices[0]
        t, size = (cterm, cpx) if i < coarse else (term, px)
        sil = t.render(v, seed=1000 + i)
        sil_loss = t.loss(sil)
        reg = cfg.surface_smooth * laplacian_energy(L, d[:, None], size) + (d / cfg.surface_std).pow(2).mean() * 1e-3
        ious.append(t.iou(sil))  # the coarse steps' at their own resolution
        if i < coarse:  # ranked out: the best state is one the full resolution saw
            return sil_loss + reg, float("inf")
        return sil_loss + reg, sil_loss.detach()

    trace = minimise(opt, cfg.surface_iters, step, snapshot=lambda: d.detach().clone())
    losses = trace.values[coarse:]
    best = (trace.best_value, trace.best)
    if best[1] is not None:
        d.data = best[1]
    with torch.no_grad():
        off = offsets0 + (d[:, None] * normals)[None]
        out = body(pose=pose, shape=shape, offsets=off)
    info = {"surface_loss_first": losses[0] if losses else None, "surface_loss_best": best[0] if losses else None,
            "surface_iou_first": ious[0] if ious else None, "surface_iou_last": ious[-1] if ious else None,
            "surface_offset_max_mm": float(d.detach().abs().max()) * 1000.0, "surface_window": [cam.width, cam.height],
            "surface_coarse_iters": coarse, "surface_coarse_window": [ccam.width, ccam.height] if coarse else None,
            "surface_best_iter": trace.best_iter}
    return (out.vertices[0].cpu().numpy().astype(np.float32), off[0].cpu().numpy().astype(np.float32),
            out.rest_vertices[0].cpu().numpy().astype(np.float32), info)


def texel_footprint(uv: np.ndarray, weight: np.ndarray, size: int) -> np.ndarray:
    """(size, size) float64: the bilinear weights that samples at ``uv`` ((N, 2), v up) with
    ``weight`` ((N,)) put on each texel (row 0 at v = 1): the adjoint of the solve's own
    ``grid_sample``, so that "seen" means exactly what the solve can move."""
    u = torch.from_numpy(np.asarray(uv, np.float32))
    grid = torch.stack([u[:, 0] * 2 - 1, (1 - u[:, 1]) * 2 - 1], -1)[None, None]
    ones = torch.zeros(1, 1, size, size, requires_grad=True)
    sampled = torch.nn.functional.grid_sample(ones, grid, mode="bilinear", align_corners=False)[0, 0, 0]
    (sampled * torch.from_numpy(np.asarray(weight, np.float32))).sum().backward()
    return ones.grad[0, 0].double().numpy()


def refine_texture(avatar, photo_srgb: np.ndarray, mask: np.ndarray, camera, visible: np.ndarray, cfg: RefineConfig) -> tuple[np.ndarray, dict]:
    """Phase 3 (see the module docstring): the (T, T, 3) sRGB texture, and what the solve did.

    A photo pixel is the box-filtered mean over its area (the renderer's ``box`` filter), and on
    a 512² texture a face pixel covers several texels: a solve through the pixel centres alone
    moves a quarter of them and leaves the rest to show through in the check. So each pixel is
    predicted from ``texture_supersample``² sub-pixel samples of the UV pass and the shading."""
    import cv2

    k = max(1, int(cfg.texture_supersample))
    x0, y0, x1, y1 = person_window(mask, pad=2)
    window = camera.cropped(x0, y0, x1 - x0, y1 - y0)
    H, W = y1 - y0, x1 - x0
    fine = window.resized(W * k, H * k) if k > 1 else window
    mesh, _ = avatar_render_mesh(avatar)
    white = replace(mesh, texture=np.ones((4, 4, 3), np.float32))
    spp = max(1, -(-cfg.shading_spp // (k * k)))
    view = FlatView([white], fine, (0.0, 0.0, 0.0), spp)
    view.rs.set_camera(fine)
    lit = render_rgb(view.rs, spp, 0)  # over black: what a white avatar sends, times coverage
    surf = render_surface(view.rs)
    # A pixel of the re-render is  mean over its area of (white shading x texture) + (1 - coverage)
    # x backdrop; the silhouette's pixels (most of the error) are solved too, against the photo's
    # own backdrop.
    alpha = lit.alpha.reshape(H, k, W, k).mean((1, 3))
    plate = background_plate(photo_srgb, mask)[y0:y1, x0:x1]
    photo_srgb, mask = photo_srgb[y0:y1, x0:x1], mask[y0:y1, x0:x1]
    use_px = mask & (alpha > 0.02)
    pix = np.full((H, W), -1, np.int64)
    pix[use_px] = np.arange(int(use_px.sum()))
    sub_pix = np.repeat(np.repeat(pix, k, 0), k, 1)
    sub = surf.mask & (sub_pix >= 0)
    T = avatar.texture.shape[0]
    uv_np = surf.uv[sub]
    uv = torch.from_numpy(uv_np).float()
    grid = torch.stack([uv[:, 0] * 2 - 1, (1 - uv[:, 1]) * 2 - 1], -1)[None, None]  # row 0 is v = 1
    owner = torch.from_numpy(sub_pix[sub])
    S = torch.from_numpy(lit.rgb[sub]).float() / (k * k)
    photo_lin = srgb_to_linear(np.asarray(photo_srgb, np.float32))
    target = torch.from_numpy((photo_lin - (1.0 - alpha)[..., None] * plate)[use_px]).float()
    tex0 = torch.from_numpy(srgb_to_linear(avatar.texture).astype(np.float32)).permute(2, 0, 1)[None]
    # Free: the texels this render's pixels see (their bilinear footprint), or the partial map saw.
    # The partial map's visibility alone is too strict here: it was taken through an eroded mask
    # and without grazing texels, and exactly those texels make the silhouette and the eyes.
    seen = texel_footprint(uv_np, np.full(len(uv_np), 1.0 / (k * k)), T)
    partial_seen = cv2.resize(visible.astype(np.float32), (T, T), interpolation=cv2.INTER_LINEAR)
    free = torch.from_numpy(np.maximum(np.clip(seen / cfg.seen_weight, 0, 1), partial_seen).clip(0, 1).astype(np.float32))[None, None]
    n = int(use_px.sum())
    gains = None
    if cfg.carry_exposure:
        tex0, gains = _carry_exposure(tex0, grid, owner, S, target, alpha[use_px], avatar.segmentation, n)
    tex = tex0.clone().requires_grad_(True)

    def step(_):
        col = torch.nn.functional.grid_sample(tex, grid, mode="bilinear", align_corners=False)[0, :, 0].T  # (N, 3)
        pred = torch.zeros(n, 3).index_add_(0, owner, S * col)
        fit_loss = ((pred - target).pow(2) + 1e-4).sqrt().mean()  # Charbonnier: where pixels disagree on a texel, most of them win
        return fit_loss + cfg.anchor * ((1 - free) * (tex - tex0).pow(2)).mean(), fit_loss.detach()

    def clamp():
        with torch.no_grad():
            tex.clamp_(0.0, 1.0)

    trace = minimise(Adam([tex], lr=0.05), cfg.texture_iters, step, after_step=clamp)
    first, last = (trace.first, trace.last) if trace.values else (float("nan"), float("nan"))
    out = np.clip(linear_to_srgb(tex.detach()[0].permute(1, 2, 0).numpy()), 0.0, 1.0).astype(np.float32)
    info = {"pixels": n, "texture_loss_first": first, "texture_loss_last": last, "texture_supersample": k}
    if gains is not None:
        info["exposure_gains"] = {GARMENT_LABELS[i]: [round(float(x), 4) for x in g] for i, g in enumerate(gains) if (g != 1).any()}
    return out, info


def _carry_exposure(tex0, grid, owner, S, target, alpha, labels, n: int):
    """The completion's texture (1, 3, T, T) linear, each garment label times its
    :func:`exposure_gains`, measured on the pixels the avatar covers whole (``alpha`` (n,) > 0.9).

    Why: the solve gives the seen texels the albedo that re-renders the photo under the check's
    even light, while the completion gave every texel its own exposure (the guided completion's
    gain per label, the networks' albedo). Anchoring the unseen texels to that texture left a seam
    between the two: on a tuning photo (seed 30, subject 1) the refined skin's seen and unseen
    medians lay 19.7 ΔE apart (upper 10.2, lower 11.8). So the exposure the photo asks of each
    garment is carried to all of its texels first, and the solve starts (and anchors) there."""
    import cv2

    with torch.no_grad():
        col = torch.nn.functional.grid_sample(tex0, grid, mode="bilinear", align_corners=False)[0, :, 0].T
        pred = torch.zeros(n, 3).index_add_(0, owner, S * col)
    whole = torch.from_numpy(alpha > 0.9)
    ok = whole[owner] & (pred[owner] > 0.01).all(1)
    ratio = (target[owner] / pred[owner].clamp_min(1e-4))[ok].numpy()
    R = labels.shape[0]
    g = grid[0, 0][ok]  # texel of each sample at the labels' resolution (nearest)
    cols = ((g[:, 0] + 1) / 2 * R).long().clamp(0, R - 1).numpy()
    rows = ((g[:, 1] + 1) / 2 * R).long().clamp(0, R - 1).numpy()
    gains = exposure_gains(ratio, np.asarray(labels)[rows, cols], len(GARMENT_LABELS))
    T = tex0.shape[-1]
    big = cv2.resize(np.asarray(labels).astype(np.uint8), (T, T), interpolation=cv2.INTER_NEAREST)
    per_texel = torch.from_numpy(gains[big]).permute(2, 0, 1)[None]
    return (tex0 * per_texel).clamp(0.0, 1.0), gains


def exposure_gains(ratio, sample_labels, num_labels: int, min_samples: int = 200, limits=(0.5, 2.0)) -> np.ndarray:
    """(L, 3) linear-RGB gain per garment label: the median, over the label's samples, of how much
    brighter the photo is than the completion's texture predicts there (``ratio`` (N, 3), one row
    per sample, ``sample_labels`` (N,)); 1 for labels with fewer than ``min_samples`` samples and
    for label 0 (background); clipped to ``limits``."""
    gains = np.ones((num_labels, 3), np.float32)
    for label in range(1, num_labels):
        on = sample_labels == label
        if on.sum() >= min_samples:
            gains[label] = np.clip(np.median(ratio[on], 0), *limits)
    return gains


def refine_avatar(avatar, partial, photo, mask: np.ndarray, fit, body, cfg: RefineConfig | None = None, check_spp: int = 16) -> Refined:
    """Refine camera, pose, clothing and texture against the photo (see the module docstring).

    Args:
        avatar: the assembled :class:`~diffav.avatar.assemble.Avatar`.
        partial: the :class:`~diffav.photo.partial.PhotoPartial` (which texels the photo sees).
        photo: the :class:`~diffav.photo.inputs.Photo`; mask: its (H, W) person mask.
        fit: the :class:`~diffav.photo.fit.BodyFit`. check_spp: samples per pixel of the check after.
    """
    cfg = cfg or RefineConfig()
    t0 = time.perf_counter()
    info: dict = {"iters": cfg.iters}
    if cfg.iters > 0:
        with torch_threads(cfg.torch_threads):
            vertices, offsets, rest, pose, cam, st, ginfo = refine_geometry(avatar, mask, fit, body, cfg)
        info.update(ginfo)
        avatar = replace(avatar, vertices=vertices, offsets=offsets, rest_vertices=rest, pose=pose)
        with torch.no_grad():
            bare = body(pose=torch.from_numpy(pose)[None].to(body.dtype), shape=torch.from_numpy(avatar.shape)[None].to(body.dtype))
        fit = replace(fit, pose=pose, camera=cam, vertices=bare.vertices[0].float().numpy(), joints=bare.joints[0].float().numpy(),
                      state=st.detached(), clothed_vertices=vertices)
    if cfg.surface_iters > 0:
        ts = time.perf_counter()
        with torch_threads(cfg.torch_threads):
            vertices, offsets, rest, sinfo = refine_surface(avatar, mask, fit.camera, body, cfg)
        sinfo["surface_seconds"] = round(time.perf_counter() - ts, 3)
        info.update(sinfo)
        avatar = replace(avatar, vertices=vertices, offsets=offsets, rest_vertices=rest)
        fit = replace(fit, clothed_vertices=vertices)
    info["geometry_seconds"] = round(time.perf_counter() - t0, 3)
    t1 = time.perf_counter()
    # One torch thread here too: the solve's gather and scatter are small, and two threads that
    # wait on each other took 20-27 s instead of 6-15 s when the machine's two cores were busy
    # (the same texture bit for bit).
    with torch_threads(cfg.torch_threads):
        texture, tinfo = refine_texture(avatar, photo.srgb, mask, fit.camera, partial.visibility, cfg)
    info.update(tinfo)
    info["texture_seconds"] = round(time.perf_counter() - t1, 3)
    avatar = replace(avatar, texture=texture)
    info["seconds"] = round(time.perf_counter() - t0, 3)
    mesh, _ = avatar_render_mesh(avatar)
    return Refined(avatar, fit, rerender_flat(mesh, fit.camera, photo.srgb, mask, check_spp), info)
