"""Anny's shipped MPFB2 walk cycle, played in place on any Anny shape.

The cycle is a Blender action exported by MPFB2 (``AnimationService.get_key_frames_as_dict``):
per bone and key frame, the pose bone's ``rotation_euler`` (Blender's XYZ mode, radians: see
:func:`diffav.anim.pose.blender_euler_xyz`) and ``location``, both in the bone's own rest frame.
The spine, neck, head, clavicles and toes are keyed directly (FK); the limbs are driven by MPFB2's
rig helpers (``LegHelpers`` / ``ArmHelpers``, type ``LOWERUPPER``):

- ``left_foot_ik`` is a copy of ``foot.L`` (same head, tail, roll); an IK constraint on
  ``lowerleg02.L`` (chain of 4) pulls the ankle to its head, and a copy-rotation constraint gives
  the foot its world rotation. ``left_knee_ik`` starts at the knee, along ``upperleg02.L`` with
  roll 0, and is the target of a second IK constraint on ``upperleg02.L`` (chain of 2): being about
  0.4 m in front of the knee, it decides the plane the knee bends in, like a pole target.
- The feet and knee targets are not parented (MPFB2's default leg parenting ``NONE``): their
  locations are in the armature's frame, and they walk forward with the root.
- ``left_hand_ik`` is a copy of ``wrist.L`` and ``left_elbow_ik`` starts at the elbow along
  ``upperarm02.L``. Their keys repeat exactly over the cycle while the root walks 0.78 m, so they
  are parented to the body; MPFB2's ``SPINE`` parenting (to ``spine01``) is assumed (``ROOT`` is
  the other choice that fits; see :func:`walk_cycle_frames`).
- ``metadata.leg_length`` / ``arm_length`` are the summed lengths of the four bones of the right
  leg / arm of the character the cycle was recorded on. MPFB2 itself only records them; here they
  scale the IK offsets and the root's motion to Anny's own limbs.

Anny poses in "local-ref": each bone's delta is a world-axis rotation, composed after its parent's
(the global rotation of a bone is ``G_c = G_p D_c``), and a joint sits at
``w_c = w_p + G_p (z_c - z_p)`` with ``z`` the joints of the zero pose. The limbs are solved in
that form with a two-bone IK, so Anny's own forward kinematics puts the ankles and wrists on
their targets.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from diffav.anim.pose import anny_mpfb_dir, blender_euler_xyz, mpfb_pose
from diffav.errors import InputError
from diffav.io.jsonfile import read_json

# Keyed bones that MPFB2 poses by rotation alone (the root is handled on its own).
FK_BONES = ("spine01", "spine02", "spine03", "spine04", "spine05", "neck01", "head", "clavicle.L", "clavicle.R",
            "toe1-1.L", "toe1-1.R")
# IK helper bones whose location travels with the walker (MPFB2's walk_cycle_from_dict offsets
# the same ones, and the root, per repetition); every other channel repeats over the cycle.
TRAVELLING = ("root", "left_foot_ik", "right_foot_ik", "left_knee_ik", "right_knee_ik")
_REQUIRED = ("root", "left_foot_ik", "right_foot_ik", "left_knee_ik", "right_knee_ik",
             "left_hand_ik", "right_hand_ik", "left_elbow_ik", "right_elbow_ik")
# (upper, upper2, lower, lower2, end): joints hip/shoulder = head of upper, knee/elbow = head of
# lower, ankle/wrist = head of end. upper2 and lower2 are twist bones MPFB2's IK leaves unbent.
LEG = {s: (f"upperleg01.{s}", f"upperleg02.{s}", f"lowerleg01.{s}", f"lowerleg02.{s}", f"foot.{s}") for s in "LR"}
ARM = {s: (f"upperarm01.{s}", f"upperarm02.{s}", f"lowerarm01.{s}", f"lowerarm02.{s}", f"wrist.{s}") for s in "LR"}
SIDE = {"L": "left", "R": "right"}
# The legs stretch to at most this fraction of their length: a straight knee has no bend plane.
REACH = 0.998


def shipped_walk_cycles() -> dict[str, Path]:
    """Anny's shipped MPFB2 walk cycles by name (``crappy_experimental_female``, ...); {} when
    anny ships none."""
    data = anny_mpfb_dir()
    if data is None:
        return {}
    return {p.stem: p for p in sorted((data / "walkcycles").glob("*.json"))}


@dataclass
class WalkCycle:
    """One MPFB2 action, its keys per channel.

    ``keys[(bone, kind)]`` is ``(frames (K,), values (K, 3))`` for kind ``rotation_euler`` or
    ``location``; ``period`` is the cycle's length in Blender frames (its last key frame).
    """

    path: Path
    keys: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]
    period: float
    leg_length: float | None
    arm_length: float | None
    rig: str


def read_walk_cycle(path: str | Path) -> WalkCycle:
    """Read an MPFB2 walk cycle JSON, or one of :func:`shipped_walk_cycles` by name."""
    shipped = shipped_walk_cycles()
    path = shipped.get(str(path), Path(path))

    d = read_json(path, "walk cycle", f" (shipped: {', '.join(shipped) or 'none'})")
    anim = d.get("animation_data") if isinstance(d, dict) else None
    if not isinstance(anim, dict):
        raise InputError(f"{path}: an MPFB2 walk cycle needs 'animation_data' {{bone: {{frame: {{channel: {{'values': [x, y, z]}}}}}}}}")
    meta = d.get("metadata") if isinstance(d.get("metadata"), dict) else {}
    rig = str(meta.get("rig", "default"))
    if not rig.startswith("default"):
        raise InputError(f"{path}: walk cycle for MPFB2 rig {rig!r}; Anny's bones follow the 'default' rig")
    missing = [b for b in _REQUIRED if b not in anim]
    if missing:
        raise InputError(f"{path}: walk cycle lacks the IK helper bones {', '.join(missing)} (MPFB2 'LOWERUPPER' helpers)")
    keys: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
    try:
        for bone, frames in anim.items():
            per_kind: dict[str, list] = {}
            for frame, channels in frames.items():
                for kind in ("rotation_euler", "location"):
                    if kind in channels:
                        v = [float(x) for x in channels[kind]["values"]]
                        if len(v) != 3 or not all(math.isfinite(x) for x in v):
                            raise ValueError(f"{bone} frame {frame} {kind}: 3 finite values expected, got {v}")
                        per_kind.setdefault(kind, []).append((float(frame), v))
            for kind, rows in per_kind.items():
                rows.sort()
                keys[(bone, kind)] = (np.array([r[0] for r in rows]), np.array([r[1] for r in rows], np.float64))
        lengths = [meta.get("leg_length"), meta.get("arm_length")]
        lengths = [float(x) if x is not None else None for x in lengths]
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: bad walk cycle keys ({exc})") from None
    if any(x is not None and not (math.isfinite(x) and x > 0) for x in lengths):
        raise InputError(f"{path}: metadata leg_length / arm_length must be positive, got {lengths}")
    for need in [("root", "location"), ("root", "rotation_euler")] + [(b, "location") for b in _REQUIRED[1:]]:
        if need not in keys:
            raise InputError(f"{path}: walk cycle has no {need[1]} keys for {need[0]}")
    period = max(float(f[-1]) for f, _ in keys.values())
    if period <= 0:
        raise InputError(f"{path}: walk cycle keys span no time (last key frame {period})")
    return WalkCycle(path, keys, period, lengths[0], lengths[1], rig)


def sample_channels(cycle: WalkCycle, times: np.ndarray) -> dict[tuple[str, str], np.ndarray]:
    """Every channel at ``times`` (T,) Blender frames -> {(bone, kind): (T, 3)}.

    The keys repeat with the cycle's period: the travelling locations (:data:`TRAVELLING`) gain
    their key-0-to-last-key offset each period, as MPFB2's ``walk_cycle_from_dict`` lays them
    out; any other channel's first and last keys are averaged to close the loop. A monotone cubic
    (PCHIP) through the repeated keys stands in for Blender's auto-clamped Bezier handles: smooth,
    and no overshoot past a key (a stance foot does not sink or slide back).
    """
    from scipy.interpolate import PchipInterpolator

    P = cycle.period
    out = {}
    for (bone, kind), (f, v) in cycle.keys.items():
        f, v = f.copy(), v.copy()
        drift = np.zeros(3)
        if len(f) > 1 and f[0] == 0.0 and f[-1] == P:
            if kind == "location" and bone in TRAVELLING:
                drift = v[-1] - v[0]
            else:
                v[0] = v[-1] = 0.5 * (v[0] + v[-1])
            f, v = f[:-1], v[:-1]
        if len(f) == 1:
            out[(bone, kind)] = np.repeat(v, len(times), 0) + np.floor(np.asarray(times) / P)[:, None] * drift
            continue
        ff = np.concatenate([f - P, f, f + P, f + 2 * P])
        vv = np.concatenate([v - drift, v, v + drift, v + 2 * drift])
        out[(bone, kind)] = PchipInterpolator(ff, vv, axis=0)(np.asarray(times, np.float64))
    return out


def _axis_angle(axis, angle: float) -> np.ndarray:
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _turn(a, b) -> np.ndarray:
    """(3, 3) the smallest rotation taking direction ``a`` to direction ``b``."""
    a = np.asarray(a, np.float64) / np.linalg.norm(a)
    b = np.asarray(b, np.float64) / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = float(np.linalg.norm(axis)), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1.0, 0])
        return _axis_angle(perp, math.pi)
    return _axis_angle(axis, math.atan2(s, c))


def blender_bone_frame(head, tail, roll: float = 0.0) -> np.ndarray:
    """(3, 3) a bone's rest axes as Blender makes them (``vec_roll_to_mat3``): y along the bone,
    reached from +Y by the smallest rotation, then turned by ``roll`` about y."""
    d = np.asarray(tail, np.float64) - np.asarray(head, np.float64)
    d = d / np.linalg.norm(d)
    if d[1] < -1 + 1e-9:  # Blender's own choice for a bone along -Y
        base = np.diag([-1.0, -1.0, 1.0])
    else:
        base = _turn([0.0, 1.0, 0.0], d)
    return base @ _axis_angle([0.0, 1.0, 0.0], roll)


def _frame(t, n) -> np.ndarray:
    """(3, 3) orthonormal columns: t, n made perpendicular to t, and t x n."""
    t = t / np.linalg.norm(t)
    n = n - (n @ t) * t
    n = n / np.linalg.norm(n)
    return np.stack([t, n, np.cross(t, n)], 1)


def _sink(reach_vec, reach: float) -> float:
    """How far (>= 0) to raise a target at ``reach_vec`` (3,) from the hip, along Anny's up (+Z),
    for it to come within ``reach``."""
    d2, dz = float(reach_vec @ reach_vec), float(reach_vec[2])
    if d2 <= reach * reach:
        return 0.0
    disc = dz * dz - d2 + reach * reach
    return -dz - math.sqrt(disc) if disc >= 0 else max(-dz, 0.0)


def two_bone_ik(hip, target, pole, upper_rest, lower_rest, hinge_rest):
    """Global rotations (G_upper, G_lower) (3, 3) of a two-bone limb reaching ``target``.

    Args:
        hip: (3,) the limb's first joint, where it is now.
        target: (3,) where its end joint should go; pulled within reach if too far or too near.
        pole: (3,) a point the middle joint bends toward (MPFB2's knee / elbow target).
        upper_rest, lower_rest: (3,) the two segments (middle - first, end - middle) in the zero pose.
        hinge_rest: (3,) the middle joint's flexion axis in the zero pose (a positive turn about
            it bends the limb).

    The upper segment turns so that its hinge lies across the plane of hip, target and pole (the
    bend points to the pole); the lower segment then turns, about that hinge nearly, onto the
    target.
    """
    a, b = float(np.linalg.norm(upper_rest)), float(np.linalg.norm(lower_rest))
    reach = np.asarray(target, np.float64) - hip
    d_raw = float(np.linalg.norm(reach))
    u = reach / max(d_raw, 1e-12)
    d = min(max(d_raw, abs(a - b) + 1e-6), (a + b) * (1 - 1e-9))
    v = (np.asarray(pole, np.float64) - hip) - ((np.asarray(pole) - hip) @ u) * u
    if np.linalg.norm(v) < 1e-9:  # pole on the line: keep the rest bend direction
        v = np.cross(hinge_rest, u)
    v = v / np.linalg.norm(v)
    x = (a * a - b * b + d * d) / (2 * d)
    mid = hip + x * u + math.sqrt(max(a * a - x * x, 0.0)) * v
    hinge = np.cross(v, u)  # a positive turn about it takes the upper direction onto the lower
    G_upper = _frame(mid - hip, hinge) @ _frame(upper_rest, hinge_rest).T
    end = hip + d * u
    G_lower = _turn(G_upper @ lower_rest, end - mid) @ G_upper
    return G_upper, G_lower


@dataclass
class WalkFrames:
    """A sampled, solved walk cycle.

    ``poses`` (N, J, 3) Anny axis-angle poses (pose[:, 0] the global orientation, from
    ``base_pose``); ``targets[name]`` (N, 3) the IK targets ``left_foot`` (ankle), ``left_knee``
    (knee pole), ``left_hand`` (wrist), ``left_elbow`` (elbow pole) and the right ones, in Anny's
    internal axes (Z up, facing -Y) with the origin where Anny's forward kinematics puts the root
    head; ``times`` (N,) Blender frames; ``leg_scale`` / ``arm_scale`` the factors on the IK
    offsets (Anny's limb over the recorded one); ``pelvis_drop`` (N,) metres the feet and knee
    targets were raised by (the pelvis lowered) so that the legs reach them.
    """

    poses: np.ndarray
    targets: dict[str, np.ndarray]
    times: np.ndarray
    leg_scale: float
    arm_scale: float
    pelvis_drop: np.ndarray


class _Skeleton:
    """Anny's zero-pose skeleton for one shape: rest axes R (J, 3, 3), zero-pose joints z (J, 3)
    (Anny's own forward kinematics, root head at 0), parents and a parents-first order."""

    def __init__(self, body, shape=None):
        import torch

        phen = torch.as_tensor(shape if shape is not None else body.default_shape(1)[0], dtype=body.dtype).reshape(1, -1)
        with torch.no_grad():
            rest = body.rest_model(phen)["rest_bone_poses"]
            heads = body.bone_heads(torch.zeros(1, body.num_joints, 3, dtype=body.dtype), phen)
        self.R = rest[0, :, :3, :3].double().cpu().numpy()
        self.z = heads[0].double().cpu().numpy()
        self.names = tuple(body.bone_names)
        self.index = {n: i for i, n in enumerate(self.names)}
        self.parent = [int(p) for p in body._anny.bone_parents]
        order, seen = [], set()
        for i in range(len(self.names)):
            chain = []
            while i >= 0 and i not in seen:
                chain.append(i)
                i = self.parent[i]
            for j in reversed(chain):
                seen.add(j)
                order.append(j)
        self.order = order

    def length(self, bones) -> float:
        z = self.z[[self.index[b] for b in bones]]
        return float(np.linalg.norm(np.diff(z, axis=0), axis=1).sum())

    def forward(self, D: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Global rotations G (J, 3, 3) and joints w (J, 3) for local-ref deltas D (J, 3, 3)
        (D[0] ignored: the root stays put, as in AnnyBody)."""
        G = np.empty_like(D)
        w = np.empty((len(D), 3))
        for c in self.order:
            p = self.parent[c]
            if p < 0:
                G[c], w[c] = np.eye(3), self.z[c]
            else:
                G[c] = G[p] @ D[c]
                w[c] = w[p] + G[p] @ (self.z[c] - self.z[p])
        return G, w


def _root_geometry(rig: str) -> tuple[np.ndarray, np.ndarray]:
    """The recorded rig's root axes (3, 3) and the offset from its root head to its pelvis joint
    (3,): MPFB2's root is a bone from behind the pelvis to it, pointing forward."""
    data = anny_mpfb_dir()
    path = data / "rigs" / "standard" / f"rig.{rig}.json" if data is not None else Path(f"rig.{rig}.json")
    try:
        root = json.loads(path.read_text())["root"]
        head, tail = np.array(root["head"]["default_position"]), np.array(root["tail"]["default_position"])
        return blender_bone_frame(head, tail, float(root.get("roll", 0.0))), tail - head
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: cannot read the root bone of MPFB2 rig {rig!r} ({exc})") from None


FORWARD = np.array([0.0, -1.0, 0.0])  # Anny's and MPFB2's front: the walking direction


def _drift(cycle: WalkCycle, bone: str) -> np.ndarray:
    """(3,) a travelling bone's location change over one cycle (last key minus key 0)."""
    f, v = cycle.keys[(bone, "location")]
    return v[-1] - v[0] if len(f) > 1 and f[0] == 0.0 and f[-1] == cycle.period else np.zeros(3)


def walk_cycle_frames(body, frames: int = 16, shape=None, base_pose=None, cycle: str | Path | WalkCycle | None = None,
                      *, endpoint: bool = False, scale_to_body: bool = True, arm_parent: str = "spine01") -> WalkFrames:
    """Solve the walk cycle at ``frames`` evenly spaced times over one cycle.

    Args:
        body: an :class:`~diffav.body.anny_body.AnnyBody`.
        frames: N, the number of poses.
        shape: (6,) Anny phenotypes; the body's default when None.
        base_pose: (J, 3) pose whose global orientation (row 0) and whose bones the cycle does
            not drive (fingers, face, ...) are kept; zeros when None.
        cycle: a shipped cycle's name, a path, or a read :class:`WalkCycle`; the first shipped
            one when None.
        endpoint: include the cycle's end (equal to its start) as the last frame; for a loop
            leave it out.
        scale_to_body: scale the IK offsets and the root's motion by Anny's leg (arm) length over
            the recorded ``leg_length`` (``arm_length``).
        arm_parent: the bone the hand and elbow targets ride on: ``"spine01"`` (MPFB2's ``SPINE``
            parenting) or ``"root"``.

    Returns:
        :class:`WalkFrames`, poses (N, J, 3) float32.

    The walk is in place: the recorded pelvis travel (the root's location, and the turn of the
    root about its head behind the pelvis) is taken off the free foot and knee targets, and the
    root's rotation is given to its children about their own heads.

    The keys are offsets in the axes of the recording character's bones, which are not quite
    these: read in the default rig's root axes, the root's travel over a cycle climbs 6 cm while
    the feet's, in Anny's foot axes, stays within 1 cm of level (both are 0.7845 m long). So each travelling bone's axes are turned, by a few degrees, to
    make its travel over a cycle point straight forward; what is left (the knee targets travel
    2 cm further than the root) is taken off evenly over the cycle, so the loop closes.
    """
    if arm_parent not in ("spine01", "root"):
        raise ValueError(f"arm_parent must be 'spine01' or 'root', got {arm_parent!r}")
    if cycle is None:
        shipped = shipped_walk_cycles()
        if not shipped:
            raise InputError("anny ships no walk cycle (anny/data/mpfb2/walkcycles)")
        cycle = next(iter(shipped.values()))
    wc = cycle if isinstance(cycle, WalkCycle) else read_walk_cycle(cycle)
    sk = _Skeleton(body, shape)
    ix = sk.index
    J = len(sk.names)
    base = np.zeros((J, 3)) if base_pose is None else np.asarray(base_pose, np.float64).reshape(J, 3)
    leg_scale = sk.length(LEG["R"]) / wc.leg_length if scale_to_body and wc.leg_length else 1.0
    arm_scale = sk.length(ARM["R"]) / wc.arm_length if scale_to_body and wc.arm_length else 1.0

    # Rest axes the keys are read in. The foot and hand targets copy the foot's and wrist's; the
    # knee and elbow targets are new bones along upperleg02 / upperarm02, roll 0; the root is the
    # recorded rig's.
    B_root, root_to_pelvis = _root_geometry(wc.rig)
    axes = {"root": B_root}
    joint = {}  # the zero-pose joint each helper's rest head sits on
    for s in "LR":
        side = SIDE[s]
        axes[f"{side}_foot_ik"], joint[f"{side}_foot_ik"] = sk.R[ix[LEG[s][4]]], ix[LEG[s][4]]
        axes[f"{side}_hand_ik"], joint[f"{side}_hand_ik"] = sk.R[ix[ARM[s][4]]], ix[ARM[s][4]]
        axes[f"{side}_knee_ik"], joint[f"{side}_knee_ik"] = blender_bone_frame(sk.z[ix[LEG[s][1]]], sk.z[ix[LEG[s][2]]]), ix[LEG[s][2]]
        axes[f"{side}_elbow_ik"], joint[f"{side}_elbow_ik"] = blender_bone_frame(sk.z[ix[ARM[s][1]]], sk.z[ix[ARM[s][2]]]), ix[ARM[s][2]]
    travel_len = {}
    for b in TRAVELLING:
        d = axes[b] @ _drift(wc, b)
        if np.linalg.norm(d) > 1e-6:
            axes[b] = _turn(d, FORWARD) @ axes[b]
        travel_len[b] = leg_scale * float(np.linalg.norm(d))
    B_root = axes["root"]
    root_to_pelvis = leg_scale * float(np.linalg.norm(root_to_pelvis)) * B_root[:, 1]  # along the root bone

    times = wc.period * np.arange(frames) / (frames - 1 if endpoint and frames > 1 else frames)
    ch = sample_channels(wc, times)
    import roma
    import torch

    def rotmat(rv):
        return roma.rotvec_to_rotmat(torch.as_tensor(np.asarray(rv, np.float64))).numpy()

    def rotation(bone, i):
        key = (bone, "rotation_euler")
        return axes[bone] @ blender_euler_xyz(ch[key][i]) @ axes[bone].T if key in ch else np.eye(3)

    base_D = rotmat(base)
    fk_names = [b for b in FK_BONES if (b, "rotation_euler") in ch and b in ix]
    rest_R = torch.from_numpy(sk.R)  # the rest orientations mpfb_pose would compute per frame
    targets: dict[str, list] = {f"{SIDE[s]}_{k}": [] for s in "LR" for k in ("foot", "knee", "hand", "elbow")}
    poses, drops = [], []
    for i, t in enumerate(times):
        D = base_D.copy()
        fk = mpfb_pose(body, {b: ch[(b, "rotation_euler")][i] for b in fk_names}, shape, bones=rest_R)
        for b in fk_names:
            D[ix[b]] = rotmat(fk[ix[b]])
        # The root's turn, given to each child about the child's own head.
        G_root = rotation("root", i)
        for c in (c for c in range(J) if sk.parent[c] == 0):
            D[c] = G_root @ D[c]
        for s in "LR":
            for bone in LEG[s][:4] + ARM[s][:4]:
                D[ix[bone]] = np.eye(3)
        # Where the recorded pelvis went: the root's location plus its turn about its head.
        travel = leg_scale * (B_root @ ch[("root", "location")][i]) + (G_root - np.eye(3)) @ root_to_pelvis
        G, w = sk.forward(D)

        # The leg targets in place: rest joint + offset - pelvis travel - the rest of their drift.
        free = {}
        for bone in TRAVELLING[1:]:
            lag = (travel_len[bone] - travel_len["root"]) * (t / wc.period)
            free[bone] = sk.z[joint[bone]] + leg_scale * (axes[bone] @ ch[(bone, "location")][i]) - travel - lag * FORWARD
        # The hand and elbow targets ride on their parent: spine01, or the root turning about the
        # pelvis joint (spine05's head).
        pivot = ix["spine05"] if arm_parent == "root" else ix[arm_parent]
        G_carry = G_root if arm_parent == "root" else G[pivot]
        carried = {}
        for bone in (f"{SIDE[s]}_{k}_ik" for s in "LR" for k in ("hand", "elbow")):
            rest = sk.z[joint[bone]] + arm_scale * (axes[bone] @ ch[(bone, "location")][i])
            carried[bone] = w[pivot] + G_carry @ (rest - sk.z[pivot])
        # Where a leg falls short of its foot target, the pelvis sinks (the feet and knee targets
        # rise) just enough.
        drop = 0.0
        for s in "LR":
            ul, _, ll, _, foot = (ix[b] for b in LEG[s])
            reach = REACH * (np.linalg.norm(sk.z[ll] - sk.z[ul]) + np.linalg.norm(sk.z[foot] - sk.z[ll]))
            drop = max(drop, _sink(free[f"{SIDE[s]}_foot_ik"] - w[ul], reach))
        drops.append(drop)
        up = np.array([0.0, 0.0, drop])
        for s in "LR":
            side = SIDE[s]
            ul, _, ll, _, foot = (ix[b] for b in LEG[s])
            ankle_t, knee_t = free[f"{side}_foot_ik"] + up, free[f"{side}_knee_ik"] + up
            G1, G2 = two_bone_ik(w[ul], ankle_t, knee_t, sk.z[ll] - sk.z[ul], sk.z[foot] - sk.z[ll], sk.R[ll][:, 0])
            D[ul] = G[sk.parent[ul]].T @ G1
            D[ll] = G1.T @ G2
            D[foot] = G2.T @ rotation(f"{side}_foot_ik", i)  # MPFB2's copy-rotation: the target's world turn
            # The arms' parents (shoulder01) do not depend on the legs: G and w stay valid.
            ua, _, la, _, wr = (ix[b] for b in ARM[s])
            wrist_t, elbow_t = carried[f"{side}_hand_ik"], carried[f"{side}_elbow_ik"]
            G1, G2 = two_bone_ik(w[ua], wrist_t, elbow_t, sk.z[la] - sk.z[ua], sk.z[wr] - sk.z[la], sk.R[la][:, 0])
            D[ua] = G[sk.parent[ua]].T @ G1
            D[la] = G1.T @ G2
            D[wr] = G2.T @ G_carry @ rotation(f"{side}_hand_ik", i)
            for k, p in (("foot", ankle_t), ("knee", knee_t), ("hand", wrist_t), ("elbow", elbow_t)):
                targets[f"{side}_{k}"].append(p)
        pose = roma.rotmat_to_rotvec(torch.as_tensor(D)).numpy()
        pose[0] = base[0]
        poses.append(pose.astype(np.float32))
    return WalkFrames(np.stack(poses), {k: np.array(v) for k, v in targets.items()}, times, leg_scale, arm_scale, np.array(drops))


def walk_poses(body, base_pose: np.ndarray, frames: int = 16, shape=None, cycle=None) -> np.ndarray:
    """(N, J, 3) Anny's shipped walk cycle in place, from ``base_pose`` (its global orientation
    and undriven bones kept), for ``shape`` (the body's default when None)."""
    return walk_cycle_frames(body, frames, shape, base_pose, cycle).poses
