"""Bodies and poses of synthetic subjects: Anny phenotypes and plausible standing poses, built
with :class:`diffav.body.posing.PoseBuilder` (rotations about world axes)."""

from __future__ import annotations

import numpy as np

from diffav.body.anny_body import PHENOTYPES
from diffav.body.posing import PoseBuilder
from diffav.data.synth.config import SynthConfig

HARD_KINDS = ("bent_elbows", "arm_raised", "twist", "step", "mixed")


def sample_phenotype(rng: np.random.Generator, cfg: SynthConfig) -> dict[str, float]:
    """An adult's phenotype: {name: value in [0, 1]} for Anny's ``PHENOTYPES``.

    Gender is 0 for male and 1 for female in Anny; most draws are near either end, a few between.
    """
    kind = rng.choice(3, p=[0.42, 0.42, 0.16])
    gender = (rng.uniform(0.0, 0.15), rng.uniform(0.85, 1.0), rng.uniform(0.15, 0.85))[kind]
    vals = {
        "gender": gender,
        "age": rng.uniform(*cfg.age),
        "muscle": rng.uniform(*cfg.muscle),
        "weight": rng.uniform(*cfg.weight),
        "height": rng.uniform(*cfg.height),
        "proportions": rng.uniform(*cfg.proportions),
    }
    return {k: float(vals[k]) for k in PHENOTYPES}


def _arm(pb: PoseBuilder, side: str, down: float, forward: float, elbow: float, twist: float) -> None:
    """Pose one arm: ``down`` radians below horizontal, swung ``forward``, elbow bent ``elbow``."""
    s = 1.0 if side == "L" else -1.0
    name = "left" if side == "L" else "right"
    d_up = pb.limb_dir(f"{name}_shoulder", f"{name}_elbow")
    rest_down = float(np.arcsin(np.clip(-d_up[1], -1, 1)))
    lift = rest_down - down  # > 0 raises the arm (about +Z for the left arm, -Z for the right)
    if lift > 0.6:  # arms above about 20 degrees below horizontal: the clavicle helps, as in life
        pb.rotate(f"clavicle.{side}", (0, 0, s), 0.25 * (lift - 0.6))
        pb.rotate(f"shoulder01.{side}", (0, 0, s), 0.25 * (lift - 0.6))
        lift = 0.6 + 0.5 * (lift - 0.6)
    pb.rotate(f"upperarm01.{side}", (0, 0, s), lift)
    pb.rotate(f"upperarm01.{side}", (1, 0, 0), -forward)
    pb.rotate(f"upperarm02.{side}", d_up, s * twist)
    # The hinge is perpendicular to the upper arm and to the body's forward axis: flexing swings
    # the forearm forward and up.
    hinge = np.cross(d_up, (0.0, 0.0, 1.0))
    pb.rotate(f"lowerarm01.{side}", hinge, s * elbow)


def hand_front_arm(rng: np.random.Generator, side: str) -> dict:
    """Arm parameters (see :func:`_arm`) that hold the hand of ``side`` ("L" or "R") in front of
    the torso, about chest or belly height and 10-20 cm in front of it: the upper arm a little
    forward, the elbow bent 70-110 degrees, the upper arm turned inwards so that the forearm
    crosses towards the midline."""
    # _arm's elbow hinge is not mirrored between the sides (its sign for the right arm bends it
    # backwards); the ordinary poses' small bends keep it, the right hand's mirror image of the
    # left one's pose needs the opposite sign.
    elbow = float(rng.uniform(1.25, 1.9))
    return {
        "down": float(rng.uniform(0.8, 1.0)),
        "forward": float(rng.uniform(0.25, 0.6)),
        "elbow": elbow if side == "L" else -elbow,
        "twist": float(rng.uniform(0.3, 0.9)),
    }


def sample_pose(rng: np.random.Generator, cfg: SynthConfig, bone_names, joints, arms_override: dict | None = None) -> tuple[np.ndarray, str]:
    """A standing pose with small random articulation, arms clear of the torso.

    Args:
        rng: the subject's generator.
        bone_names: ``AnnyBody.bone_names`` (J = 104).
        joints: {COCO keypoint name: (3,) rest position} of the subject's body.
        arms_override: {"L" or "R": arm parameters} that replace the drawn ones (a hand held in
            front, :func:`hand_front_arm`); every draw of ``rng`` is made all the same, so the
            rest of the pose is the one drawn without it.

    Returns:
        pose (J, 3) float32 axis-angle (Anny's local-ref), and its kind: ``"standing"`` or one of
        :data:`HARD_KINDS`.
    """
    pb = PoseBuilder(bone_names, joints)
    a = cfg.articulation
    hard = rng.random() < cfg.hard_pose_prob
    kind = str(rng.choice(HARD_KINDS)) if hard else "standing"
    arms = {}
    for side in ("L", "R"):
        arms[side] = {
            "down": rng.uniform(*cfg.arm_down),
            "forward": rng.normal(0.1, 0.12),
            "elbow": abs(rng.normal(0.0, 0.15)),
            "twist": rng.normal(0.0, 0.2),
        }
    if kind in ("bent_elbows", "mixed"):
        for side in ("L", "R"):
            if side == "L" or rng.random() < 0.7:
                arms[side]["elbow"] = rng.uniform(0.6, 1.5)
                arms[side]["forward"] = rng.uniform(0.0, 0.5)
    if kind in ("arm_raised", "mixed"):
        side = "L" if rng.random() < 0.5 else "R"
        arms[side]["down"] = rng.uniform(-0.7, 0.1)  # up to 40 degrees above horizontal
        arms[side]["forward"] = rng.uniform(-0.1, 0.6)
        arms[side]["elbow"] = rng.uniform(0.0, 0.8)
    arms.update(arms_override or {})
    for side in ("L", "R"):
        _arm(pb, side, **arms[side])

    # Torso and head: a little lean and turn, more for the twist pose.
    twist = rng.uniform(-0.6, 0.6) if kind in ("twist", "mixed") else rng.normal(0, a)
    lean = rng.normal(0.0, a)
    side_lean = rng.normal(0.0, a * 0.6)
    for bone in ("spine03", "spine02", "spine01"):
        pb.rotate(bone, (0, 1, 0), twist / 3)
        pb.rotate(bone, (1, 0, 0), lean / 3)
        pb.rotate(bone, (0, 0, 1), side_lean / 3)
    head_turn = rng.normal(0.0, 2 * a) - 0.3 * twist
    pb.rotate("neck01", (0, 1, 0), head_turn / 2)
    pb.rotate("head", (0, 1, 0), head_turn / 2)
    # Pitch stays small and mostly downwards: looking up pushes Anny's throat cavity (skinned
    # to the head bone) out through the front of the neck.
    pb.rotate("head", (1, 0, 0), float(np.clip(rng.normal(0.03, a), -0.03, 0.15)))
    pb.rotate("head", (0, 0, 1), rng.normal(0.0, a))

    # Legs: slightly apart; the step pose bends one hip and knee, the foot kept level.
    step_side = ("L", "R")[int(rng.integers(2))] if kind in ("step", "mixed") else None
    for side in ("L", "R"):
        s = 1.0 if side == "L" else -1.0
        pb.rotate(f"upperleg01.{side}", (0, 0, 1), s * rng.uniform(0.0, 0.12))
        hip = rng.normal(0.0, a)
        knee = abs(rng.normal(0.0, a))
        if side == step_side:
            hip = rng.uniform(0.25, 0.7)
            knee = hip + rng.uniform(0.1, 0.6)
        pb.rotate(f"upperleg01.{side}", (1, 0, 0), -hip)
        pb.rotate(f"lowerleg01.{side}", (1, 0, 0), knee)
        pb.rotate(f"foot.{side}", (1, 0, 0), hip - knee)
    return pb.pose.astype(np.float32), kind


def hands_clear(vertices: np.ndarray, part_labels: np.ndarray, part_names, clearance: float = 0.03) -> bool:
    """Whether the forearms and hands of a posed body stay ``clearance`` metres from its head and
    torso (a hand inside the body would be a broken scan).

    Args:
        vertices: (V, 3) posed vertices. part_labels: (V,) into ``part_names``.
    """
    from scipy.spatial import cKDTree

    idx = {n: k for k, n in enumerate(part_names)}
    arms = np.isin(part_labels, [idx[n] for n in ("lower_arm_l", "lower_arm_r", "hand_l", "hand_r")])
    core = np.isin(part_labels, [idx["head"], idx["torso"]])
    d, _ = cKDTree(vertices[core]).query(vertices[arms], distance_upper_bound=clearance)
    return bool(np.isinf(d).all())
