"""What the photo fit optimises, and what it believes before seeing the photo.

The body's pose is reduced to the bones a standing person moves (spine, neck, head, clavicles,
upper arms, elbows, hips, knees, feet): ball joints as world-axis rotation vectors (Anny's
"local-ref" deltas: world-aligned axes carried along by the parents, the same parameters the
synthetic poses are drawn in), elbows and knees as hinges about their rest-pose axis with a
small off-axis residual. These are a smaller parameterisation of the fits' one pose space,
:class:`diffav.fit.prior.PoseSpace` (the world-axis rotations of the free bones), which turns
them into the body's full pose. The prior is a Gaussian around Anny's rest pose per bone, one-sided
limits on the hinges (no hyper-extended knee or elbow), and a Gaussian on the phenotypes around
the average body.

The camera: a pinhole with fixed intrinsics, pitched and rolled (yaw is the body's), placed by
``t = z (a, b, 1)``: (a, b) is where the body's origin projects in normalised image
coordinates and ``z = exp(s)`` its depth, which keeps the depth's gradient in scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from diffav.body.anny_body import PHENOTYPES
from diffav.body.base import PART_NAMES
from diffav.data.synth.config import SynthConfig
from diffav.fit.prior import SHAPE_MEAN as _REGISTRATION_SHAPE_MEAN
from diffav.fit.prior import PoseSpace, elbow_hinge_axis, range_walls

# (name, bones it drives, split across them, prior std in radians)
BALL = (
    ("spine", ("spine01", "spine02", "spine03"), 0.25),
    ("neck", ("neck01",), 0.3),
    ("head", ("head",), 0.35),
    ("clavicle.L", ("clavicle.L",), 0.12),
    ("clavicle.R", ("clavicle.R",), 0.12),
    ("upperarm.L", ("upperarm01.L",), 0.9),
    ("upperarm.R", ("upperarm01.R",), 0.9),
    ("upperleg.L", ("upperleg01.L",), 0.35),
    ("upperleg.R", ("upperleg01.R",), 0.35),
    ("foot.L", ("foot.L",), 0.25),
    ("foot.R", ("foot.R",), 0.25),
)
# (name, bone, range in radians, prior std, residual std)
HINGE = (
    ("elbow.L", "lowerarm01.L", (0.0, 2.6), 1.0, 0.1),
    ("elbow.R", "lowerarm01.R", (0.0, 2.6), 1.0, 0.1),
    ("knee.L", "lowerleg01.L", (0.0, 2.4), 0.6, 0.08),
    ("knee.R", "lowerleg01.R", (0.0, 2.4), 0.6, 0.08),
)
# The phenotype prior: the registration's average adult (Anny's age 0.5 is a teenager), with the
# height phenotype at the middle of the realistic adult range the synthetic subjects are drawn
# from (0.5 would make that adult 1.83 m tall); narrower than the registration's, since one
# photo says less about the body than a scan (its height trades off against its distance).
SHAPE_MEAN = tuple(float(np.mean(SynthConfig.height)) if n == "height" else m for n, m in zip(PHENOTYPES, _REGISTRATION_SHAPE_MEAN))
SHAPE_STD = 0.2
# Clothing thickness per body part (metres along the rest normals), fitted to the silhouette only.
THICKNESS_MEAN = 0.01
THICKNESS_STD = 0.02
# Focal lengths of photos of people without EXIF, 35 mm equivalent (by the diagonal): a mixture
# of log-normals, (median mm, std of the log, weight): phones' main cameras (24-28 mm), their
# 2-3x cameras and the standard lenses (35-70 mm), portrait lenses (85 mm).
FOCAL_PRIOR = ((26.0, 0.12, 0.35), (50.0, 0.3, 0.45), (85.0, 0.15, 0.2))
FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)
# Standing height of adults (metres): mean and standard deviation, men and women together
# (about 1.76 and 1.63 m, each about 0.07 m wide); the prior's mean phenotypes give 1.70 m.
HEIGHT_PRIOR = (1.70, 0.09)
LEAN_STD = 0.08  # radians: people stand upright; the camera's pitch explains the rest
ROLL_STD = 0.1
PITCH_STD = 0.6


def hinge_axes(body) -> dict[str, np.ndarray]:
    """World-frame rest axes of the elbows and knees of the average body: an elbow flexes about
    the axis perpendicular to its upper arm and the body's forward axis (+Z), as the synthetic
    poses do; a knee about +X."""
    with torch.no_grad():
        j = body().joints[0].cpu().numpy().astype(np.float64)
    names = body.joint_names
    axes = {}
    for side, name in (("L", "left"), ("R", "right")):
        s = 1.0 if side == "L" else -1.0
        axes[f"elbow.{side}"] = elbow_hinge_axis(j[names.index(f"{name}_shoulder")], j[names.index(f"{name}_elbow")], s)[0]
        axes[f"knee.{side}"] = np.array([1.0, 0.0, 0.0])
    return axes


@dataclass
class FitState:
    """The optimised variables (all torch leaves, float32 or the body's dtype).

    Attributes:
        ball: (NB, 3) world-axis rotation vectors of :data:`BALL`.
        hinge: (NH,) hinge angles of :data:`HINGE`, radians; hinge_residual: (NH, 3).
        yaw: (1,) body rotation about the vertical; lean: (2,) about X and Z, radians.
        shape_delta: (S,) phenotypes minus the prior's mean (:data:`SHAPE_MEAN`).
        cam_rot: (2,) camera pitch and roll, radians. cam_ab: (2,) where the body's origin
            projects (normalised coordinates). cam_logz: (1,) log depth of the origin, metres,
            at the reference focal length: the depth is ``exp(cam_logz + log_focal)``, so that
            a change of focal length alone keeps the body's size in the image.
        log_focal: (1,) log of the focal length over the reference one (the intrinsics the fit
            was given); fitted only when the photo says nothing of its focal length.
        thickness: (P,) clothing thickness per body part (:data:`diffav.body.PART_NAMES`),
            metres, along the rest body's normals: what the mask shows beyond the bare body.
    """

    ball: torch.Tensor
    hinge: torch.Tensor
    hinge_residual: torch.Tensor
    yaw: torch.Tensor
    lean: torch.Tensor
    shape_delta: torch.Tensor
    cam_rot: torch.Tensor
    cam_ab: torch.Tensor
    cam_logz: torch.Tensor
    thickness: torch.Tensor
    log_focal: torch.Tensor

    @classmethod
    def initial(cls, shape_dim: int, yaw: float, ab=(0.0, 0.0), depth: float = 3.0, dtype=torch.float32) -> FitState:
        def z(*s):
            return torch.zeros(*s, dtype=dtype)

        return cls(z(len(BALL), 3), torch.full((len(HINGE),), 0.1, dtype=dtype), z(len(HINGE), 3), torch.tensor([yaw], dtype=dtype),
                   z(2), z(shape_dim), z(2), torch.tensor(ab, dtype=dtype), torch.tensor([math.log(depth)], dtype=dtype),
                   torch.full((len(PART_NAMES),), THICKNESS_MEAN, dtype=dtype), z(1))

    def groups(self) -> dict[str, list[torch.Tensor]]:
        return {"camera": [self.yaw, self.cam_ab, self.cam_logz, self.cam_rot, self.lean],
                "pose": [self.ball, self.hinge, self.hinge_residual], "shape": [self.shape_delta], "clothing": [self.thickness],
                "focal": [self.log_focal]}

    def requires_grad_(self, on: bool = True) -> FitState:
        for t in self.__dict__.values():
            t.requires_grad_(on)
        return self

    def detached(self) -> FitState:
        return FitState(**{k: v.detach().clone() for k, v in self.__dict__.items()})


class PhotoSpace:
    """Maps a :class:`FitState` to the body's full pose (through the fits' one
    :class:`~diffav.fit.prior.PoseSpace`), shape and the camera.

    Args:
        body: the :class:`~diffav.body.anny_body.AnnyBody`.
    """

    def __init__(self, body):
        self.body = body
        self.dtype = body.dtype
        with torch.no_grad():
            rest_joints = body().joints[0].cpu().numpy()
        self.bones = PoseSpace(body, rest_joints)
        index = {n: i for i, n in enumerate(body.bone_names)}
        rows, cols, weights = [], [], []
        for k, (_, bones, _) in enumerate(BALL):
            for b in bones:
                rows.append(index[b])
                cols.append(k)
                weights.append(1.0 / len(bones))
        # (J, NB) spreads each ball parameter over its bones (all of them free bones of
        # self.bones). Over all J, not the free bones' rows: the same sums in the same order.
        spread = torch.zeros(body.num_joints, len(BALL), dtype=self.dtype)
        spread[rows, cols] = torch.tensor(weights, dtype=self.dtype)
        self.spread = spread
        self.hinge_index = torch.tensor([index[b] for _, b, *_ in HINGE])
        axes = hinge_axes(body)
        self.hinge_axes = torch.tensor(np.stack([axes[n] for n, *_ in HINGE]), dtype=self.dtype)
        self.ball_std = torch.tensor([s for *_, s in BALL], dtype=self.dtype)
        self.hinge_lo = torch.tensor([r[0] for _, _, r, _, _ in HINGE], dtype=self.dtype)
        self.hinge_hi = torch.tensor([r[1] for _, _, r, _, _ in HINGE], dtype=self.dtype)
        self.hinge_std = torch.tensor([s for *_, s, _ in HINGE], dtype=self.dtype)
        self.residual_std = torch.tensor([r for *_, r in HINGE], dtype=self.dtype)
        from diffav.uv.displacement import vertex_normals

        with torch.no_grad():
            rest = body().rest_vertices[0]
        self.rest_normals = vertex_normals(rest, body.faces).to(self.dtype)
        self.part_labels = body.part_labels.long()
        self.shape_mean = torch.tensor(SHAPE_MEAN, dtype=self.dtype)

    def offsets(self, st: FitState) -> torch.Tensor:
        """(1, V, 3) rest-pose offsets: each part's clothing thickness along the normals."""
        return (st.thickness.clamp(min=0.0)[self.part_labels][:, None] * self.rest_normals)[None]

    def global_orient(self, st: FitState) -> torch.Tensor:
        """(3,) world rotation vector: yaw about Y after a small lean."""
        import roma

        yaw = torch.cat([torch.zeros_like(st.yaw), st.yaw, torch.zeros_like(st.yaw)])
        lean = torch.stack([st.lean[0], torch.zeros_like(st.lean[0]), st.lean[1]])
        return roma.rotmat_to_rotvec(roma.rotvec_to_rotmat(yaw) @ roma.rotvec_to_rotmat(lean))

    def pose(self, st: FitState) -> torch.Tensor:
        """(1, J, 3) the body's pose (Anny axes; ``pose[:, 0]`` the world global orientation)."""
        world = self.spread @ st.ball  # (J, 3) world-axis rotation vectors
        hinge = st.hinge[:, None] * self.hinge_axes + st.hinge_residual
        world = world.index_add(0, self.hinge_index, hinge)
        return self.bones.full_pose(world[self.bones.bone_index], self.global_orient(st))

    def shape(self, st: FitState) -> torch.Tensor:
        """(1, S) phenotypes, clamped to [0, 1]."""
        return (self.shape_mean + st.shape_delta).clamp(0.0, 1.0)[None]

    def camera_rt(self, st: FitState) -> tuple[torch.Tensor, torch.Tensor]:
        """World-to-camera (R (3, 3), t (3,)) in OpenCV axes: facing the body's front (-Z),
        pitched and rolled."""
        import roma

        R0 = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=self.dtype))
        tilt = torch.stack([st.cam_rot[0], torch.zeros_like(st.cam_rot[0]), st.cam_rot[1]])
        R = roma.rotvec_to_rotmat(tilt) @ R0
        z = (st.cam_logz + st.log_focal).exp()
        t = torch.cat([st.cam_ab * z, z])
        return R, t

    def prior(self, st: FitState) -> dict[str, torch.Tensor]:
        """Negative log prior terms (each a sum of squared standardised values)."""
        shape = self.shape_mean + st.shape_delta
        return {
            "pose": ((st.ball / self.ball_std[:, None]) ** 2).sum()
            + ((st.hinge / self.hinge_std) ** 2).sum()
            + ((st.hinge_residual / self.residual_std[:, None]) ** 2).sum(),
            "limits": range_walls(st.hinge, self.hinge_lo, self.hinge_hi, 0.05) + range_walls(shape, 0.0, 1.0, 0.02),
            "shape": ((st.shape_delta / SHAPE_STD) ** 2).sum(),
            "camera": (st.lean / LEAN_STD).pow(2).sum() + (st.cam_rot[1] / ROLL_STD) ** 2 + (st.cam_rot[0] / PITCH_STD) ** 2,
            "clothing": (((st.thickness - THICKNESS_MEAN) / THICKNESS_STD) ** 2).sum() + (torch.relu(-st.thickness) / 0.002).pow(2).sum(),
        }


def focal_prior_energy(focal_35mm: torch.Tensor, prior=FOCAL_PRIOR) -> torch.Tensor:
    """Negative log density (up to a constant, times 2: the units of a squared standardised
    value) of 35 mm-equivalent focal lengths ``focal_35mm`` (any shape, mm) under ``prior``
    (see :data:`FOCAL_PRIOR`), in log focal length. Same shape as the input."""
    x = torch.log(focal_35mm)[..., None]
    mu = torch.tensor([math.log(m) for m, _, _ in prior], dtype=x.dtype)
    sd = torch.tensor([s for _, s, _ in prior], dtype=x.dtype)
    w = torch.tensor([w for *_, w in prior], dtype=x.dtype)
    # each mode's peak is as high as its weight: a narrow mode is not favoured for its width
    logp = torch.log(w) - 0.5 * ((x - mu) / sd) ** 2
    return -2.0 * (torch.logsumexp(logp, -1) - math.log(float(w.max())))
