"""Fit the body and the camera to a photo: first to the 2D keypoints (camera, then pose and
shape, under the priors of :mod:`diffav.photo.prior`), then to the person mask through Mitsuba's
differentiable silhouette (:class:`~diffav.render.bridge.DiffRenderer`), keypoints and priors
still on.

Focal length: from one photo it trades off against depth and body height; it is the EXIF value or
a stated default (see :func:`diffav.photo.inputs.default_focal_px`). ``fit_body(estimate_focal=True)``
fits it in the keypoint stage under :data:`~diffav.photo.prior.FOCAL_PRIOR`, but one frontal photo
hardly says more than the prior: with exact keypoints of generated photos at 30, 40 and 55 degree
fields of view the residual changed by under 0.05 px over 26-60 mm, and the estimate from 42 mm
landed at -31 %, -9 % and +26 % of the truth (tests/test_fit_depth.py), so it is off by default.

Scale and distance are then set by the body's size: besides the phenotype prior, a Gaussian on
its standing height (:data:`~diffav.photo.prior.HEIGHT_PRIOR`, through
:class:`~diffav.fit.skinning.StandingHeight`). Joints whose keypoints the detector barely saw
are kept inside the person mask (:class:`~diffav.fit.terms.MaskInterior`), not left to the pose
prior's arms-out rest pose.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from diffav.fit.adam import Adam, CosineDecay, LinearWarmup
from diffav.fit.loop import minimise, torch_threads
from diffav.fit.skinning import KeypointModel, StandingHeight, phenotype_coeffs
from diffav.fit.terms import (
    ContourTerm,
    MaskInterior,
    SilhouetteTerm,
    direction_energy,
    keypoint_energy,
    silhouette_view,
)
from diffav.photo.prior import (
    FOCAL_PRIOR,
    FULL_FRAME_DIAGONAL_MM,
    HEIGHT_PRIOR,
    FitState,
    PhotoSpace,
    focal_prior_energy,
)
from diffav.render.camera import Camera, project_points

log = logging.getLogger(__name__)

# Height (metres) and shoulder-to-hip distance of the prior's mean body (an average adult in
# Anny: 1.70 m), for the depth guess.
BODY_HEIGHT = 1.70
TORSO_LENGTH = 0.50


@dataclass
class FitConfig:
    """How hard the fit works.

    Attributes:
        camera_iters: keypoint iterations on the camera and global orientation alone.
        keypoint_iters: keypoint iterations on everything. The keypoint loss is flat after
            about 100 (ryota.png: 0.53 at 100, 0.50 at 200), and at 100 the fit's IoU in the
            photo's view was about the same (ryota.png and two seed-30 photos: 0.9213, 0.9513,
            0.9383 against 0.9205, 0.9489, 0.9388), but the unseen views lost (seed 30, 12
            subjects: silhouette IoU 0.700 against 0.711, see ``exact_iters``), so 200.
        silhouette_iters: iterations against the person mask in all (0: keypoints only): the
            first against the torch-only :class:`~diffav.fit.terms.ContourTerm`, the last
            ``exact_iters`` against Mitsuba's differentiable silhouette (0.05 against 0.25 s an
            iteration on 2 cores), one Adam through both.
        exact_iters: of those, the ones through Mitsuba (at most ``silhouette_iters``); None (the
            default): all of them, whatever ``silhouette_iters`` is: the contour term fits the photo's outline (IoU in the photo's view within
            0.4 %) but not the body's depth; on the tuning seed 30 (12 subjects, as a user) the
            unseen views' silhouette IoU and masked PSNR were 0.687 / 12.19 dB with 20 contour +
            20 exact iterations, 0.711 / 12.65 dB with 40 exact ones (the code before the
            contour term and the warm-up: 0.699 / 12.31 dB). ``keypoint_iters`` 100 with 40
            exact gave 0.700 / 12.38 dB.
        silhouette_warmup: the silhouette stage's step sizes ramp up linearly over this many
            iterations. Adam's first steps move every parameter by about the full step size
            whatever the size of its gradient; from the keypoint fit's optimum that jolted the
            pose (ryota.png: loss 38 -> 91 after one step, 20 iterations to get back).
        silhouette_res: long side of the silhouette renders, pixels.
        spp: samples per pixel of the silhouette renders.
        keypoint_sigma: keypoint noise, as a fraction of the person's height in pixels.
        silhouette_weight: weight of the silhouette term (mean squared mask error over the
            person's area) against the keypoint term.
        prior_weight: weight of the pose, shape and camera priors.
        lr: Adam step size of the keypoint stages.
        silhouette_lr: Adam step size of the silhouette stage (the camera's is a third of it).
        clothing: fit a clothing thickness per body part to the silhouette (the bare body then
            need not grow fat to fill a loose jacket); clothing_lr: its step, relative (metres).
        shape_lr: the phenotypes' step in the silhouette stage, relative: the mask moves the
            weight phenotype a long way from the keypoints' guess (ryota.png: -0.34), which at
            the pose's step took most of the stage.
        silhouette_pad: the silhouette renders cover only the person's window, the bounding
            box of the mask and of the keypoint stage's body, grown by this fraction of the
            render's long side, its sides rounded up to eighths of it (None: the whole photo).
            The render's cost is mostly per pixel and most of a photo is backdrop; pixels
            outside the window would add nothing to the loss unless the body moved out that
            far (it moves a few pixels).
        torch_threads: torch's intra-op threads during the fit (None: leave them); see
            :func:`diffav.fit.loop.torch_threads` (one is faster on 2 cores).
        focal_prior: the prior of a focal length the fit estimates (``fit_body(estimate_focal=True)``),
            as :data:`~diffav.photo.prior.FOCAL_PRIOR`.
        height_prior: (mean, std) of the body's standing height, metres, a Gaussian on
            :class:`~diffav.fit.skinning.StandingHeight` beside the phenotype prior; None: none.
            The fits had come out short (seed 31, 6 photos: -3.7 % on average at 50 mm), the
            phenotypes' gender left at its middle; with it and 42 mm, +0.3 % (BENCHMARKS.md).
        world_weight: weight of MediaPipe's 3D world landmarks (``fit_body(world_landmarks=...)``):
            the directions of the limbs, the shoulders, the hips and the spine in the camera's
            frame against theirs (:func:`~diffav.fit.terms.direction_energy`, scale-free), in
            the keypoint term's units per segment; 0: off. world_sigma: its robust scale (unit
            vector difference). Off: on the validation seed 31 (6 photos as a user, bench_photo
            --geometry) weight 1 moved the unseen views' silhouette IoU at 90/135/180/225/270
            degrees by -0.003/-0.012/+0.003/+0.009/+0.018 and PA-MPJPE 26.3 -> 25.3 mm, the
            photo's own view -0.1 %; weight 3 lost 0.6 % in the photo's own view and nothing gained.
        interior_weight: weight of the joints' distance outside the person mask
            (:class:`~diffav.fit.terms.MaskInterior`), each joint by one minus its keypoint's
            confidence, in the keypoint term's units (0: off); in the body and silhouette stages.
    """

    camera_iters: int = 60
    keypoint_iters: int = 200
    silhouette_iters: int = 40
    exact_iters: int | None = None
    silhouette_warmup: int = 5
    silhouette_res: int = 160
    spp: int = 2
    keypoint_sigma: float = 0.01
    silhouette_weight: float = 3.0
    prior_weight: float = 0.05
    lr: float = 0.03
    silhouette_lr: float = 0.015
    clothing: bool = True
    clothing_lr: float = 0.3
    shape_lr: float = 3.0
    silhouette_pad: float | None = 0.06
    torch_threads: int | None = 1
    focal_prior: tuple = FOCAL_PRIOR
    height_prior: tuple[float, float] | None = HEIGHT_PRIOR
    interior_weight: float = 1.0
    world_weight: float = 0.0
    world_sigma: float = 0.3

    def exact_silhouette_iters(self) -> int:
        """How many of the silhouette iterations go through Mitsuba (the rest, first, through the contour term)."""
        return self.silhouette_iters if self.exact_iters is None else min(self.exact_iters, self.silhouette_iters)


@dataclass
class BodyFit:
    """A fitted body and camera (working resolution of the photo).

    Attributes:
        pose: (J, 3) float32 axis-angle (Anny axes; ``pose[0]`` the world global orientation).
        shape: (S,) float32 phenotypes. camera: the photo's :class:`~diffav.render.camera.Camera`
            (OpenCV; it sees the body posed at the world origin, no translation).
        vertices: (V, 3) float32 the fitted bare body, world frame. joints: (K, 3) its keypoints.
        clothed_vertices: (V, 3) the same with the fitted clothing thickness (what the mask
            shows); the bare body when there was no silhouette stage.
        metrics: keypoint error (pixels, mean over confident keypoints) and silhouette IoU,
            before (after the keypoint stages) and after the silhouette stage.
        seconds: per stage.
    """

    pose: np.ndarray
    shape: np.ndarray
    camera: object
    vertices: np.ndarray
    joints: np.ndarray
    metrics: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    state: FitState | None = None
    clothed_vertices: np.ndarray | None = None


# Segments whose 3D directions the world-landmark term compares, by keypoint name ("mid_hip" and
# "mid_shoulder": the midpoints): the limbs (their depth), the shoulder and hip lines (twist),
# the spine (lean).
WORLD_SEGMENTS = (
    ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"), ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"),
    ("left_hip", "left_knee"), ("left_knee", "left_ankle"), ("right_hip", "right_knee"), ("right_knee", "right_ankle"),
    ("right_shoulder", "left_shoulder"), ("right_hip", "left_hip"), ("mid_hip", "mid_shoulder"),
)
# Depth the projection's division is clamped to while the camera moves, metres.
MIN_DEPTH = 1e-3
# Geman-McClure scale of the keypoint residuals, as a fraction of the person's height; the
# classic scaling (about the squared residual when small), which keypoint_sigma then normalises.
KEYPOINT_GM = 0.1


def project(points: torch.Tensor, K: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """(N, 3) world points -> (N, 2) pixels (OpenCV) of a camera being fitted (R, t tensors)."""
    return project_points(points, K, R, t, MIN_DEPTH)[0]


def person_height_px(mask: np.ndarray | None, keypoints: np.ndarray) -> float:
    """The person's height in pixels: the mask's rows, else the keypoints' box."""
    if mask is not None and mask.any():
        ys = np.nonzero(mask.any(1))[0]
        return float(ys.max() - ys.min() + 1)
    sel = keypoints[:, 2] > 0.1
    return float(np.ptp(keypoints[sel, 1])) * 1.15


def initial_state(body, keypoints: np.ndarray, K: np.ndarray, mask: np.ndarray | None, cut_off: list[str]) -> FitState:
    """Yaw from the shoulders' order (the person's left on the image's right: facing the
    camera), depth from the person's height (or torso, when cut off), position from the hips."""
    names = body.joint_names
    kp = keypoints
    f = float(K[0, 0])

    def seen(*ns):
        return all(kp[names.index(n), 2] > 0.1 for n in ns)

    def xy(n):
        return kp[names.index(n), :2].astype(np.float64)

    yaw = 0.0
    if seen("left_shoulder", "right_shoulder"):
        yaw = 0.0 if xy("left_shoulder")[0] >= xy("right_shoulder")[0] else math.pi
    elif seen("left_hip", "right_hip"):
        yaw = 0.0 if xy("left_hip")[0] >= xy("right_hip")[0] else math.pi
    depth = None
    if mask is not None and not ({"top", "bottom"} & set(cut_off)):
        depth = f * BODY_HEIGHT / max(person_height_px(mask, kp), 1.0)
    elif seen("left_shoulder", "right_shoulder", "left_hip", "right_hip"):
        torso = np.linalg.norm((xy("left_shoulder") + xy("right_shoulder")) / 2 - (xy("left_hip") + xy("right_hip")) / 2)
        depth = f * TORSO_LENGTH / max(torso, 1.0)
    if depth is None:
        depth = f * BODY_HEIGHT / max(person_height_px(None, kp), 1.0)
    if seen("left_hip", "right_hip"):
        centre = (xy("left_hip") + xy("right_hip")) / 2
    else:
        centre = kp[kp[:, 2] > 0.1, :2].mean(0)
    ab = ((centre[0] - K[0, 2]) / f, (centre[1] - K[1, 2]) / K[1, 1])
    return FitState.initial(body.shape_dim, yaw, ab, float(np.clip(depth, 0.3, 100.0)), dtype=body.dtype)


class _Objective:
    """Keypoint, prior and (optionally) silhouette terms of one photo."""

    def __init__(self, body, space: PhotoSpace, keypoints: np.ndarray, K: np.ndarray, height_px: float, cfg: FitConfig,
                 focal_35mm: float | None = None, mask: np.ndarray | None = None):
        """``focal_35mm``: the 35 mm-equivalent focal length of ``K`` when the fit may change it
        (under :func:`~diffav.photo.prior.focal_prior_energy`); None: ``K`` is known. ``mask``:
        (H, W) bool person mask at the keypoints' pixels, for the interior term (None: none)."""
        self.body, self.space, self.cfg = body, space, cfg
        self.keypoint_model = KeypointModel(body)
        dt = body.dtype
        self.kp = torch.as_tensor(keypoints[:, :2], dtype=dt)
        self.conf = torch.as_tensor(keypoints[:, 2], dtype=dt)
        self.height = float(height_px)
        self.focal_35mm = focal_35mm
        self.standing_height = StandingHeight(body) if cfg.height_prior is not None else None
        self.interior = MaskInterior(mask) if mask is not None and mask.any() and cfg.interior_weight > 0 else None
        self.world = None
        self.set_intrinsics(K)

    def set_world_landmarks(self, landmarks: np.ndarray, visibility: np.ndarray | None, mediapipe_index) -> None:
        """MediaPipe's world landmarks (33, 3) (metres, hip-centred, x right, y down, z away from
        the camera: the axes of the camera's frame) and their visibility (33,), as targets of
        :meth:`world_term`; ``mediapipe_index``: the landmark of each keypoint (-1: none)."""
        names = list(self.body.joint_names)
        idx = np.asarray(mediapipe_index)
        have = idx >= 0
        target = np.zeros((len(names), 3))
        target[have] = np.asarray(landmarks, np.float64)[idx[have]]
        vis = np.zeros(len(names))
        vis[have] = 1.0 if visibility is None else np.clip(np.asarray(visibility, np.float64)[idx[have]], 0, 1)
        ends = {"mid_hip": ("left_hip", "right_hip"), "mid_shoulder": ("left_shoulder", "right_shoulder")}
        extra = [np.mean([target[names.index(e)] for e in ends[m]], 0) for m in ends]
        target = np.vstack([target, extra])
        vis = np.concatenate([vis, [min(vis[names.index(e)] for e in ends[m]) for m in ends]])
        order = names + list(ends)
        pairs = np.array([(order.index(a), order.index(b)) for a, b in WORLD_SEGMENTS])
        dt = self.body.dtype
        self.world = (torch.as_tensor(target, dtype=dt), torch.from_numpy(pairs), torch.as_tensor(np.minimum(vis[pairs[:, 0]], vis[pairs[:, 1]]), dtype=dt),
                      [(names.index(a), names.index(b)) for a, b in ends.values()])

    def world_term(self, joints: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
        """The fitted joints' (K, 3) segment directions in the camera's frame against the world
        landmarks' (:func:`~diffav.fit.terms.direction_energy`), ``cfg.world_weight`` per
        segment (0 without landmarks)."""
        if self.world is None or self.cfg.world_weight <= 0:
            return joints.sum() * 0.0
        target, pairs, weight, mids = self.world
        pc = joints @ R.T
        pc = torch.cat([pc, torch.stack([(pc[a] + pc[b]) / 2 for a, b in mids])])
        s2 = self.cfg.world_sigma**2
        return self.cfg.world_weight * len(pairs) * direction_energy(pc, target, pairs, weight, s2)

    def set_intrinsics(self, K: np.ndarray) -> None:
        self.K = torch.as_tensor(K, dtype=self.body.dtype)
        self._focal_diag = torch.diag(torch.stack([self.K[0, 0], self.K[1, 1], torch.zeros_like(self.K[0, 0])]))

    def intrinsics(self, st: FitState) -> torch.Tensor:
        """(3, 3) the state's K: the given one with its focal length times ``exp(st.log_focal)``
        (principal point kept)."""
        if self.focal_35mm is None:
            return self.K
        return self.K + (st.log_focal.exp() - 1) * self._focal_diag

    def forward(self, st: FitState, offsets=None):
        pose, shape = self.space.pose(st), self.space.shape(st)
        out = self.body(pose=pose, shape=shape, offsets=offsets)
        R, t = self.space.camera_rt(st)
        return out, R, t

    def coeffs(self, st: FitState) -> torch.Tensor:
        """(1, C) the state's blend coefficients (:func:`~diffav.fit.skinning.phenotype_coeffs`)."""
        return phenotype_coeffs(self.body, self.space.shape(st))

    def joints(self, st: FitState, local: torch.Tensor | None = None, coeffs: torch.Tensor | None = None) -> torch.Tensor:
        """(K, 3) world keypoints of the state without the mesh (:class:`KeypointModel`);
        ``local`` (1, K, 3): its :meth:`~KeypointModel.local_joints`, when pose and shape are
        held (only the global orientation then moves them); ``coeffs``: :meth:`coeffs`, when computed."""
        pose = self.space.pose(st)
        if local is None:
            return self.keypoint_model(pose, self.space.shape(st), coeffs)[0]
        return self.keypoint_model.orient(local, pose[:, 0])[0]

    def keypoint_term(self, joints: torch.Tensor, R, t, K: torch.Tensor | None = None) -> torch.Tensor:
        """``K``: the state's intrinsics (:meth:`intrinsics`); None: the given ones."""
        s2 = KEYPOINT_GM * KEYPOINT_GM
        e = keypoint_energy(project(joints, self.K if K is None else K, R, t), self.kp, self.conf, s2, s2, norm=self.height)
        return e / self.conf.sum().clamp(min=1e-6) / self.cfg.keypoint_sigma**2

    def interior_term(self, joints: torch.Tensor, R, t, K: torch.Tensor | None = None) -> torch.Tensor:
        """The joints' (K, 3) distance outside the person mask, each by one minus its keypoint's
        confidence, over the person's height, in :meth:`keypoint_term`'s units (0 without a mask)."""
        if self.interior is None:
            return joints.sum() * 0.0
        d = self.interior.outside(project(joints, self.K if K is None else K, R, t)) / self.height
        w = (1.0 - self.conf).clamp(0.0, 1.0)
        return self.cfg.interior_weight * (w * d.pow(2)).sum() / len(w) / self.cfg.keypoint_sigma**2

    def prior_term(self, st: FitState, with_pose: bool = True, coeffs: torch.Tensor | None = None) -> torch.Tensor:
        """``coeffs``: :meth:`coeffs` of the state, when computed (for the height prior)."""
        p = self.space.prior(st)
        total = p["camera"] + p["limits"]
        if with_pose:
            total = total + p["pose"] + p["shape"] + p["clothing"]
            if self.standing_height is not None:
                mean, std = self.cfg.height_prior
                total = total + ((self.standing_height(self.space.shape(st), coeffs) - mean) / std).pow(2).sum()
            if self.focal_35mm is not None:
                total = total + focal_prior_energy(self.focal_35mm * st.log_focal.exp(), self.cfg.focal_prior).sum()
        return self.cfg.prior_weight * total

    def bake_focal(self, st: FitState) -> np.ndarray:
        """Make the state's focal length the given one: K (3, 3) float64 of ``st.log_focal``
        (returned and set), the depth taken into ``cam_logz``, ``log_focal`` 0, no longer fitted."""
        with torch.no_grad():
            K = self.intrinsics(st).double().numpy().copy()
            st.cam_logz += st.log_focal
            st.log_focal.zero_()
        self.focal_35mm = None
        self.set_intrinsics(K)
        return K

    def keypoint_error_px(self, joints: torch.Tensor, R, t) -> float:
        with torch.no_grad():
            err = (project(joints, self.K, R, t) - self.kp).norm(dim=-1)
            sel = self.conf > 0.1
            return float(err[sel].mean()) if sel.any() else float("nan")


def camera_of(space: PhotoSpace, st: FitState, K: np.ndarray, width: int, height: int) -> Camera:
    with torch.no_grad():
        R, t = space.camera_rt(st)
    return Camera(K, R.double().numpy(), t.double().numpy(), width, height, "photo")


def fit_keypoints(obj: _Objective, st: FitState, cfg: FitConfig) -> FitState:
    """The camera and global orientation alone, then everything, to the keypoints. Neither
    stage needs the mesh: the keypoints come from :class:`KeypointModel`, and while only the
    camera moves, from the body's keypoints computed once and turned by the global orientation."""
    st.requires_grad_(False)
    groups = st.groups()
    for p in groups["camera"]:
        p.requires_grad_(True)
    with torch.no_grad():  # pose and shape are held: the keypoints before the global orientation too
        local = obj.keypoint_model.local_joints(obj.space.pose(st), obj.space.shape(st))

    def camera_step(_):
        R, t = obj.space.camera_rt(st)
        return obj.keypoint_term(obj.joints(st, local), R, t) + obj.prior_term(st, with_pose=False)

    minimise(Adam(groups["camera"], lr=cfg.lr), cfg.camera_iters, camera_step)
    st.requires_grad_(True)
    st.thickness.requires_grad_(False)  # the keypoints say nothing about clothing
    free_focal = obj.focal_35mm is not None
    st.log_focal.requires_grad_(free_focal)
    opt = Adam([p for n, g in groups.items() if n not in ("clothing", "focal") or (n == "focal" and free_focal) for p in g], lr=cfg.lr)

    def body_step(_):
        R, t = obj.space.camera_rt(st)
        coeffs = obj.coeffs(st)  # once for the keypoints and the height prior
        joints, K = obj.joints(st, coeffs=coeffs), obj.intrinsics(st)
        return (obj.keypoint_term(joints, R, t, K) + obj.interior_term(joints, R, t, K) + obj.world_term(joints, R)
                + obj.prior_term(st, coeffs=coeffs))

    sched = CosineDecay(opt, max(cfg.keypoint_iters, 1), eta_min=cfg.lr * 0.1)
    minimise(opt, cfg.keypoint_iters, body_step, scheduler=sched)
    return st


def _quantised(lo: int, hi: int, n: int, q: int) -> tuple[int, int]:
    """[lo, hi) grown to a multiple of ``q`` pixels (or all ``n``), kept inside [0, n)."""
    size = min(n, -(-(hi - lo) // q) * q)
    lo = max(0, min(lo - (size - (hi - lo)) // 2, n - size))
    return lo, lo + size


class SilhouetteTarget(SilhouetteTerm):
    """The person mask at the silhouette renders' size, and the body's silhouette there, seen
    by the camera being fitted."""

    def __init__(self, body, mask: np.ndarray, K: np.ndarray, res: int, spp: int, pad: float | None = None,
                 around: np.ndarray | None = None, pool=None):
        """``pad``: render only the window of the mask and of ``around`` (V, 3) points in the
        fitted camera's frame (the body's vertices), grown by ``pad`` of the long side (None:
        everything); ``around`` also warms the renderer up (see
        :class:`~diffav.fit.terms.SilhouetteTerm`, as ``pool``)."""
        from diffav.core.mesh import body_render_mesh
        from diffav.photo.inputs import person_window

        h, w = mask.shape
        # The renderer's camera is fixed (OpenCV R0 at the origin); the fit's camera motion is
        # applied to the vertices instead, so it gets gradients through torch.
        R0 = np.diag([1.0, -1.0, -1.0])
        cam, target = silhouette_view(mask, Camera(K, R0, np.zeros(3), w, h, "photo"), res)
        if pad is not None:
            sh, sw = target.shape
            region = target > 0.5
            if around is not None:  # where the body is now, in case it leaves the mask
                px = np.rint(project_points(around, cam.K, np.eye(3), np.zeros(3), MIN_DEPTH)[0]).astype(np.int64)
                px = px[(px[:, 0] >= 0) & (px[:, 0] < sw) & (px[:, 1] >= 0) & (px[:, 1] < sh) & (around[:, 2] > MIN_DEPTH)]
                region[px[:, 1], px[:, 0]] = True
            box = person_window(region, pad=max(2, round(pad * max(sw, sh))))
            # Dr.Jit compiles the render's kernels per film size (~3.5 s each on 2 cores, then
            # cached on disk): sides in eighths of the long side keep the sizes few, so a new
            # photo finds its kernels compiled.
            q = max(8, -(-max(sw, sh) // 8))
            (x0, x1), (y0, y1) = (_quantised(box[0], box[2], sw, q), _quantised(box[1], box[3], sh, q))
            cam, target = cam.cropped(x0, y0, x1 - x0, y1 - y0), target[y0:y1, x0:x1]
        with torch.no_grad():
            v = body().vertices[0].cpu().numpy()
        mesh, split = body_render_mesh(v, body.faces.cpu().numpy(), body.uv.cpu().numpy(), body.uv_faces.cpu().numpy(), name="fitbody")
        # R0^T p: the renderer's frame (R0 is symmetric); a warm-up only pays where it overlaps
        warm = None if around is None or pool is None else np.asarray(around) @ R0
        super().__init__(mesh, split, cam, target, spp, warm=warm, pool=pool)
        self.R0 = torch.from_numpy(R0)
        self.contour = ContourTerm(target)
        self.K = torch.from_numpy(cam.K)

    def contour_loss(self, vertices: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """:class:`~diffav.fit.terms.ContourTerm` of world vertices (V, 3) seen by camera (R, t),
        in the units of :meth:`loss`."""
        px = project(vertices @ R.T + t, self.K.to(vertices.dtype), torch.eye(3, dtype=vertices.dtype), torch.zeros(3, dtype=vertices.dtype))
        return self.contour.loss(px)

    def render(self, vertices: torch.Tensor, R: torch.Tensor, t: torch.Tensor, seed: int = 0) -> torch.Tensor:
        """(h, w, 1) silhouette of world vertices (V, 3) seen by camera (R, t)."""
        pc = vertices @ R.T + t
        return super().render(pc @ self.R0.to(pc.dtype), seed)  # R0^T p (R0 is symmetric): the fixed camera sees pc


def fit_silhouette(obj: _Objective, st: FitState, target: SilhouetteTarget, cfg: FitConfig) -> tuple[FitState, list[float]]:
    """Everything against silhouette + keypoints + priors (the contour term first, then the
    exact silhouette; see :class:`FitConfig`); returns the state and the loss curve (of the
    exact iterations, or of the contour ones when there are none)."""
    st.requires_grad_(True)
    st.log_focal.requires_grad_(False)  # chosen by the keypoint stage (bake_focal)
    groups = st.groups()
    lr = cfg.silhouette_lr
    opt = Adam([{"params": groups["camera"], "lr": lr / 3}, {"params": groups["pose"], "lr": lr},
                {"params": groups["shape"], "lr": lr * cfg.shape_lr}, {"params": groups["clothing"], "lr": lr * cfg.clothing_lr}])
    exact = cfg.exact_silhouette_iters()
    first_exact = cfg.silhouette_iters - exact
    contour_values: list[float] = []

    def step(i):
        # body(...).vertices and .joints with one skinning (the clothed one; KeypointModel.with_vertices)
        vertices, joints = obj.keypoint_model.with_vertices(obj.space.pose(st), obj.space.shape(st),
                                                           obj.space.offsets(st) if cfg.clothing else None)
        R, t = obj.space.camera_rt(st)
        rest = obj.keypoint_term(joints[0], R, t) + obj.interior_term(joints[0], R, t) + obj.world_term(joints[0], R) + obj.prior_term(st)
        if i < first_exact:
            loss = cfg.silhouette_weight * target.contour_loss(vertices[0], R, t) * 100.0 + rest
            contour_values.append(float(loss.detach()))
            return loss, float("inf")  # ranked out: the best state is one the exact silhouette saw
        sil = target.render(vertices[0], R, t, seed=i - first_exact)
        return cfg.silhouette_weight * target.loss(sil) * 100.0 + rest

    start = st.detached()
    trace = minimise(opt, cfg.silhouette_iters, step, snapshot=st.detached, scheduler=LinearWarmup(opt, cfg.silhouette_warmup))
    if not exact:  # the contour term is deterministic: its last state is its best
        return st.detached(), contour_values
    # The best state rendered: noisy renders make the last one no better.
    return (start if trace.best is None else trace.best), trace.values[first_exact:]


def surface_iou(vertices: np.ndarray, body, camera, mask: np.ndarray) -> float:
    """IoU of the body's exact silhouette (one ray per pixel) with the mask, at the mask's size."""
    m = body_surface(vertices, body, camera).mask
    return float((m & mask).sum()) / max(float((m | mask).sum()), 1.0)


def body_surface(vertices: np.ndarray, body, camera, label_map=None, texture=None):
    """The exact surface passes of the body (vertices (V, 3)) seen by ``camera``."""
    from diffav.core.mesh import body_render_mesh
    from diffav.render.passes import render_surface
    from diffav.render.scene import RenderScene, RenderSettings, load_preset

    mesh, _ = body_render_mesh(vertices, body.faces.cpu().numpy(), body.uv.cpu().numpy(), body.uv_faces.cpu().numpy(),
                               texture=texture, face_parts=body.face_part_labels().cpu().numpy(), label_map=label_map, name="body")
    rs = RenderScene([mesh], camera, load_preset("plain"), RenderSettings(spp=1))
    return render_surface(rs)


def fit_body(body, keypoints: np.ndarray, K: np.ndarray, width: int, height: int, mask: np.ndarray | None = None,
             cut_off: list[str] | None = None, cfg: FitConfig | None = None, estimate_focal: bool = False,
             world_landmarks: np.ndarray | None = None, world_visibility: np.ndarray | None = None) -> BodyFit:
    """Fit pose, shape and camera to the keypoints (and the mask).

    Args:
        body: the Anny body (its keypoints in :data:`diffav.photo.inputs.KEYPOINT_NAMES` order).
        keypoints: (K, 3) x, y (pixels), confidence. K: (3, 3) intrinsics. width, height: pixels.
        mask: (H, W) bool person mask, or None (keypoints only).
        cut_off: image borders the person runs into (the depth guess avoids them).
        estimate_focal: ``K``'s focal length is only a start (the photo has no EXIF one): the
            keypoint stage fits it, under :data:`~diffav.photo.prior.FOCAL_PRIOR`, and the
            returned camera carries the one chosen (``metrics["focal"]``: start and fitted, pixels, and
            the fitted one 35 mm-equivalent).
        world_landmarks: (33, 3) MediaPipe's 3D world landmarks of the same person
            (:attr:`diffav.photo.detect.Detection.world_landmarks`), world_visibility: (33,),
            for the world-landmark term (``cfg.world_weight``); None: none.
    """
    cfg = cfg or FitConfig()
    with torch_threads(cfg.torch_threads):
        return _fit_body(body, keypoints, K, width, height, mask, cut_off, cfg, estimate_focal, world_landmarks, world_visibility)


def focal_35mm_of(focal_px: float, width: int, height: int) -> float:
    """The 35 mm-equivalent focal length (mm, by the diagonal) of ``focal_px`` pixels in a
    ``width`` x ``height`` image."""
    return float(focal_px) * FULL_FRAME_DIAGONAL_MM / math.hypot(width, height)


def _fit_body(body, keypoints, K, width, height, mask, cut_off, cfg: FitConfig, estimate_focal: bool = False, world_landmarks=None,
              world_visibility=None) -> BodyFit:
    from concurrent.futures import ThreadPoolExecutor

    seconds = {}
    t0 = time.perf_counter()
    space = PhotoSpace(body)
    height_px = person_height_px(mask, keypoints)
    obj = _Objective(body, space, keypoints, K, height_px, cfg, focal_35mm_of(K[0, 0], width, height) if estimate_focal else None, mask)
    if world_landmarks is not None and cfg.world_weight > 0:
        from diffav.photo.detect import MEDIAPIPE_TO_KEYPOINTS

        obj.set_world_landmarks(world_landmarks, world_visibility, MEDIAPIPE_TO_KEYPOINTS)
    st = initial_state(body, keypoints, K, mask, cut_off or [])
    st = fit_keypoints(obj, st, cfg)
    metrics: dict = {}
    if estimate_focal:
        start = float(K[0, 0])
        K = obj.bake_focal(st)
        metrics["focal"] = {"start_px": start, "fitted_px": float(K[0, 0]), "fitted_35mm": focal_35mm_of(K[0, 0], width, height)}
    seconds["keypoints"] = round(time.perf_counter() - t0, 3)
    with torch.no_grad():
        out, R, t = obj.forward(st)
    metrics["keypoint_error_px"] = {"keypoints": obj.keypoint_error_px(out.joints[0], R, t)}
    # Mitsuba's work before the exact iterations (the keypoint fit's IoU, the silhouette
    # renderer's set-up and first render) runs on a worker thread, on the other core, while the
    # contour iterations run here; one worker, so in that order.
    exact = cfg.exact_silhouette_iters()
    overlap = mask is not None and 0 < exact < cfg.silhouette_iters
    # No cyclic garbage collection meanwhile: it could free an earlier Mitsuba scene on this
    # thread while the worker renders (a test that freed one there aborted the process, 1 run in 7).
    gc_was_on = gc.isenabled()
    gc.disable()
    with contextlib.ExitStack() as stack:
        stack.callback(lambda: gc.enable() if gc_was_on else None)
        pool = stack.enter_context(ThreadPoolExecutor(max_workers=1, thread_name_prefix="diffav-fit"))
        if mask is not None:
            cam = camera_of(space, st, K, width, height)
            kp_iou = pool.submit(surface_iou, out.vertices[0].numpy(), body, cam, mask)
            if not overlap:  # Dr.Jit from two threads at once can abort the process: the worker first
                kp_iou.result()
        if mask is not None and cfg.silhouette_iters > 0:
            t1 = time.perf_counter()
            pc = out.vertices[0].double().numpy() @ cam.R.T + cam.t
            target = SilhouetteTarget(body, mask, K, cfg.silhouette_res, cfg.spp, cfg.silhouette_pad, pc, pool=pool if overlap else None)
            st, curve = fit_silhouette(obj, st, target, cfg)
            seconds["silhouette"] = round(time.perf_counter() - t1, 3)
            metrics["silhouette_loss"] = {"first": curve[0], "last": curve[-1]}
        if mask is not None:
            metrics["silhouette_iou"] = {"keypoints": kp_iou.result()}
    if mask is not None and cfg.silhouette_iters > 0:
        with torch.no_grad():
            out, R, t = obj.forward(st)
            dressed = obj.forward(st, space.offsets(st) if cfg.clothing else None)[0]
        metrics["keypoint_error_px"]["silhouette"] = obj.keypoint_error_px(out.joints[0], R, t)
        cam = camera_of(space, st, K, width, height)
        metrics["silhouette_iou"]["silhouette"] = surface_iou(dressed.vertices[0].numpy(), body, cam, mask)
        metrics["silhouette_iou_bare_body"] = surface_iou(out.vertices[0].numpy(), body, cam, mask)
    with torch.no_grad():
        out, R, t = obj.forward(st)
        clothed = obj.forward(st, space.offsets(st) if cfg.clothing and cfg.silhouette_iters and mask is not None else None)[0]
        pose = space.pose(st)[0].float().numpy()
        shape = space.shape(st)[0].float().numpy()
    cam = camera_of(space, st, K, width, height)
    return BodyFit(pose, shape, cam, out.vertices[0].float().numpy(), out.joints[0].float().numpy(), metrics, seconds, st.detached(),
                   clothed.vertices[0].float().numpy())
