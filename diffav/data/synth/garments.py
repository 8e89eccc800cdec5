"""Outfits on the body surface: which body face each garment covers, from rest-pose geometry.

Garments are rules on the zero-pose body (arms down at 45 degrees, facing +Z; Anny's rest
vertices sit a few centimetres away from it, in their own frame, so rules use the zero-pose
vertices and keypoints, which agree): body part, height,
and a coordinate along each limb (0 at the shoulder or hip joint, 0.5 at the elbow or knee, 1 at
the wrist or ankle), so a sleeve of length 0.3 ends a little above the elbow whatever the body's
proportions. Every face gets one *layer* (the outermost thing on it: a shirt under an open
jacket shows only in the front opening), which gives its label in
:data:`diffav.core.labels.GARMENT_LABELS` and its texture and thickness.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from diffav.core.labels import GARMENT_LABELS
from diffav.paths import anny_data_dir

# Layers: what is outermost on a face. Each maps to one garment label.
LAYERS: tuple[str, ...] = ("skin", "face", "hair", "shirt", "jacket", "lower", "shoes")
LAYER_LABEL = np.array([GARMENT_LABELS.index(x) for x in ("skin", "face", "hair", "upper", "upper", "lower", "shoes")], np.uint8)
# Anny's UV-space region image names faces inside the head (eye sockets, mouth, tongue) and the
# eyeballs; they are never hair and never move.
_INTERIOR_REGIONS = ("eye_cavity.L", "eye_cavity.R", "mouth_cavity", "tongue")
_EYE_REGIONS = ("eye_front.L", "eye_front.R", "eye_back.L", "eye_back.R")
# Rest-pose sizes of Anny's average body, metres: head measures scale with the ear distance,
# torso ones with the shoulder width.
_EAR_DIST = 0.148
_SHOULDER_WIDTH = 0.308


@dataclass
class RestGeometry:
    """The subject's body in the zero pose (no offsets) and the coordinates garments are defined in.

    Attributes:
        vertices: (V, 3) zero-pose vertices, metres. normals: (V, 3) their unit vertex normals.
        rest_vertices: (V, 3) Anny's rest vertices (the frame offsets D are added in), metres.
        rest_normals: (V, 3) their unit vertex normals.
        faces: (F, 3). uv: (U, 2); uv_faces: (F, 3).
        centroids: (F, 3) face centres. face_normals: (F, 3) unit.
        face_part: (F,) index into ``part_names``. part_names: the body's part names.
        joints: {keypoint name: (3,)} rest keypoints (COCO-17 and the feet).
        interior: (F,) bool, faces inside the head (sockets, mouth). eyes: (F,) bool, eyeballs.
        head_scale: ear distance over Anny's average. torso_scale: shoulder width over average.
        neck: (3,) centre of the neck's base.
    """

    vertices: np.ndarray
    normals: np.ndarray
    rest_vertices: np.ndarray
    rest_normals: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    uv_faces: np.ndarray
    centroids: np.ndarray
    face_normals: np.ndarray
    face_part: np.ndarray
    part_names: tuple[str, ...]
    joints: dict
    interior: np.ndarray
    eyes: np.ndarray
    head_scale: float
    torso_scale: float
    neck: np.ndarray

    def part_mask(self, *names: str) -> np.ndarray:
        """(F,) bool faces whose part is one of ``names``."""
        return np.isin(self.face_part, [self.part_names.index(n) for n in names])

    @property
    def hip_y(self) -> float:
        return float((self.joints["left_hip"][1] + self.joints["right_hip"][1]) / 2)

    @property
    def shoulder_y(self) -> float:
        return float((self.joints["left_shoulder"][1] + self.joints["right_shoulder"][1]) / 2)

    @property
    def torso_length(self) -> float:
        return self.shoulder_y - self.hip_y


def rest_geometry(body, shape) -> RestGeometry:
    """The geometry of ``body`` with phenotypes ``shape`` (1, 6): zero pose and rest."""
    import torch

    from diffav.uv import vertex_normals

    with torch.no_grad():
        out = body(shape=shape)
    v = out.vertices[0].double().cpu().numpy()
    rest = out.rest_vertices[0].double().cpu().numpy()
    faces = body.faces.cpu().numpy()
    joints = {n: out.joints[0, k].double().cpu().numpy() for k, n in enumerate(body.joint_names)}
    uv, uv_faces = body.uv.double().cpu().numpy(), body.uv_faces.cpu().numpy()
    tri = v[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-20)
    regions = anny_face_regions(uv, uv_faces)
    part = body.part_labels.cpu().numpy()
    head = part == body.part_names.index("head")
    base = head & (v[:, 1] < v[head, 1].min() + 0.04)
    return RestGeometry(
        vertices=v,
        normals=vertex_normals(v, faces),
        rest_vertices=rest,
        rest_normals=vertex_normals(rest, faces),
        faces=faces,
        uv=uv,
        uv_faces=uv_faces,
        centroids=tri.mean(1),
        face_normals=fn,
        face_part=body.face_part_labels().cpu().numpy(),
        part_names=tuple(body.part_names),
        joints=joints,
        interior=np.isin(regions, [_REGION_NAMES.index(r) for r in _INTERIOR_REGIONS]),
        eyes=np.isin(regions, [_REGION_NAMES.index(r) for r in _EYE_REGIONS]),
        head_scale=float(np.linalg.norm(joints["left_ear"] - joints["right_ear"]) / _EAR_DIST),
        torso_scale=float(np.linalg.norm(joints["left_shoulder"] - joints["right_shoulder"]) / _SHOULDER_WIDTH),
        neck=v[base].mean(0),
    )


_REGION_NAMES: tuple[str, ...] = ("body", "head", *_INTERIOR_REGIONS, *_EYE_REGIONS)


def anny_face_regions(uv: np.ndarray, uv_faces: np.ndarray) -> np.ndarray:
    """(F,) index into ``_REGION_NAMES`` per face, from Anny's UV region image (0 elsewhere).

    The image is read at each face's UV centre, as Anny itself does for its head submodel.
    """
    return _face_regions(uv.tobytes(), uv_faces.tobytes(), uv.shape[0])


@functools.lru_cache(maxsize=2)
def _face_regions(uv_bytes: bytes, uvf_bytes: bytes, nuv: int) -> np.ndarray:
    import yaml
    from PIL import Image

    uv = np.frombuffer(uv_bytes, np.float64).reshape(nuv, 2)
    uvf = np.frombuffer(uvf_bytes, np.int64).reshape(-1, 3)
    seg = anny_data_dir() / "segmentation"
    img = np.asarray(Image.open(seg / "body_parts_segmentation.png").convert("RGB"))
    colors = yaml.safe_load((seg / "body_parts_segmentation.yaml").read_text())["colors"]
    h, w = img.shape[:2]
    c = uv[uvf].mean(1)
    col = img[np.clip(np.round((1 - c[:, 1]) * h).astype(int), 0, h - 1), np.clip(np.round(c[:, 0] * w).astype(int), 0, w - 1)]
    out = np.zeros(len(uvf), np.int64)
    for k, name in enumerate(_REGION_NAMES):
        if name in colors and k:
            out[np.all(col == np.asarray(colors[name]), axis=1)] = k
    out.flags.writeable = False
    return out


# ------------------------------------------------------------------------------ coordinates


def limb_coordinate(points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(N,) position along the two-segment limb a -> b -> c: 0 at a, 0.5 at b, 1 at c.

    Each point is measured on the segment it is nearer to; beyond c the value keeps growing
    (hands and feet are > 1), before a it is 0.
    """
    def seg(p, s, e):
        d = e - s
        t = (p - s) @ d / max(float(d @ d), 1e-12)
        r = p - (s + np.clip(t, 0, 1)[:, None] * d)
        return t, np.einsum("ij,ij->i", r, r)

    t1, d1 = seg(points, a, b)
    t2, d2 = seg(points, b, c)
    return np.where(d1 <= d2, 0.5 * np.clip(t1, 0, 1), 0.5 + 0.5 * np.maximum(t2, 0))


def arm_coordinate(geom: RestGeometry, points: np.ndarray) -> np.ndarray:
    """(N,) shoulder-to-wrist coordinate of points, each on the arm of its own side (x sign)."""
    return _sided(geom, points, "shoulder", "elbow", "wrist")


def leg_coordinate(geom: RestGeometry, points: np.ndarray) -> np.ndarray:
    """(N,) hip-to-ankle coordinate of points, each on the leg of its own side (x sign)."""
    return _sided(geom, points, "hip", "knee", "ankle")


def _sided(geom: RestGeometry, points: np.ndarray, a: str, b: str, c: str) -> np.ndarray:
    j = geom.joints
    out = np.empty(len(points))
    left = points[:, 0] >= 0
    for side, sel in (("left", left), ("right", ~left)):
        out[sel] = limb_coordinate(points[sel], j[f"{side}_{a}"], j[f"{side}_{b}"], j[f"{side}_{c}"])
    return out


def head_coordinates(geom: RestGeometry, points: np.ndarray):
    """Head-local (height above the ears, azimuth) of points, the height in average-head metres.

    Azimuth is 0 straight ahead (+Z), +-pi at the back.
    """
    j = geom.joints
    centre = (j["left_ear"] + j["right_ear"]) / 2
    d = (points - centre) / geom.head_scale
    # The ears sit behind the face's centre; measure azimuth about a point 2 cm further forward
    # so the sides of the face read as about +-pi/2.
    return d[:, 1], np.arctan2(d[:, 0], d[:, 2] - 0.02)


def smoothstep(x, x0: float, x1: float):
    """Smooth 0 -> 1 as x goes from x0 to x1."""
    t = np.clip((np.asarray(x, np.float64) - x0) / (x1 - x0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def hairline(azimuth: np.ndarray, front: float, back: float) -> np.ndarray:
    """Height of the hairline above the ears, average-head metres, by azimuth.

    ``front`` at the forehead, about 0.025 over the ears at the sides, ``back`` at the nape.
    """
    a = np.abs(azimuth)
    side = 0.025
    return np.where(a < np.pi / 2, front + (side - front) * smoothstep(a, 0.5, np.pi / 2), side + (back - side) * smoothstep(a, np.pi / 2, 2.4))


# ----------------------------------------------------------------------------- the layout


@dataclass
class SurfacePoints:
    """Points on the rest body surface where garments are evaluated.

    Attributes:
        points: (N, 3) rest positions, metres. normals: (N, 3) unit normals.
        faces: (N,) the body face each point lies on (gives its body part).
    """

    points: np.ndarray
    normals: np.ndarray
    faces: np.ndarray

    @staticmethod
    def of_faces(geom: RestGeometry) -> SurfacePoints:
        """The centre of every body face."""
        return SurfacePoints(geom.centroids, geom.face_normals, np.arange(len(geom.faces)))

    @staticmethod
    def of_barycentric(geom: RestGeometry, faces: np.ndarray, bary: np.ndarray) -> SurfacePoints:
        """Points given as (body face (N,), barycentric (N, 3)) on the rest body."""
        corners = geom.faces[faces]
        p = np.einsum("nk,nkc->nc", bary, geom.vertices[corners])
        n = np.einsum("nk,nkc->nc", bary, geom.normals[corners])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        return SurfacePoints(p, n, np.asarray(faces, np.int64))


def _in_parts(geom: RestGeometry, sp: SurfacePoints, *names: str) -> np.ndarray:
    return np.isin(geom.face_part[sp.faces], [geom.part_names.index(n) for n in names])


def _upper_cover(geom: RestGeometry, sp: SurfacePoints, spec: dict, hem_y: float, arm_t: np.ndarray) -> np.ndarray:
    """(N,) bool points an upper garment covers: torso above its hem and sleeves, less the
    armholes of a sleeveless top and the neckline."""
    p = sp.points
    ts = geom.torso_scale
    # The lowest strip of the head part (the base of the neck, well below the chin) counts as
    # trunk too, so the collar's edge is the ball below, not the ragged boundary of the head part.
    neck = _in_parts(geom, sp, "head") & (p[:, 1] < geom.neck[1] + 0.01 * ts)
    torso = (_in_parts(geom, sp, "torso", "upper_leg_l", "upper_leg_r") | neck) & (p[:, 1] > hem_y)
    # Hands count as arm so a sleeve reaching the wrist ends at arm_t = sleeve, not at the ragged
    # boundary of the hand part.
    arms = _in_parts(geom, sp, "upper_arm_l", "upper_arm_r", "lower_arm_l", "lower_arm_r", "hand_l", "hand_r") & (arm_t < spec["sleeve"])
    cover = torso | arms
    if spec["sleeve"] <= 0:
        # Armholes: the torso's outer top corners, cut well inside the (ragged) boundary between
        # the torso and arm parts so the garment's edge is this smooth curve.
        inset, drop = spec.get("strap", 0.03) * ts, spec.get("armhole", 0.1) * ts
        for side in ("left", "right"):
            sh = geom.joints[f"{side}_shoulder"]
            t = np.clip((sh[1] - p[:, 1]) / drop, 0, 1)  # 0 at the joint's height, 1 at the armpit
            edge = abs(sh[0]) - inset * (0.3 + 0.7 * np.sqrt(1 - t**2))
            cover &= ~((np.sign(sh[0]) * p[:, 0] > edge) & (p[:, 1] > sh[1] - drop))
    # The collar: a flattened ball round the base of the neck (its trace on the body is a round
    # neckline, lower in front than at the back); scoops and Vs dip further into the front.
    d = p - geom.neck
    cover &= ~(np.sqrt(d[:, 0] ** 2 + (1.4 * d[:, 1]) ** 2 + d[:, 2] ** 2) < spec.get("collar", 0.085) * ts)
    depth = spec.get("neck_depth", 0.0) * ts
    if depth > 0:
        half = spec.get("neck_width", 0.07) * ts
        xn = np.clip(np.abs(p[:, 0]) / half, 0, 1)
        top = geom.shoulder_y + 0.07 * ts
        shape = xn if spec.get("neckline") == "v" else xn**2
        front = p[:, 2] > geom.neck[2]
        cover &= ~(front & (np.abs(p[:, 0]) < half) & (p[:, 1] > top - depth * (1 - shape)))
    return cover


def _jacket_cover(geom: RestGeometry, sp: SurfacePoints, spec: dict, arm_t: np.ndarray) -> np.ndarray:
    """(N,) bool points an open jacket covers: a long-sleeved top less the front opening."""
    hem_y = geom.hip_y + spec["hem"] * geom.torso_length
    cover = _upper_cover(geom, sp, {"sleeve": spec["sleeve"], "collar": 0.095}, hem_y, arm_t)
    p = sp.points
    ts = geom.torso_scale
    # The opening widens towards the top (the lapels).
    rel = np.clip((p[:, 1] - hem_y) / max(geom.shoulder_y + 0.07 * ts - hem_y, 1e-6), 0, 1)
    half = (spec["opening"] + spec["lapel"] * rel**2) * ts
    front = p[:, 2] > geom.neck[2] + 0.02 * ts
    return cover & ~(front & (np.abs(p[:, 0]) < half))


def hood_mask(geom: RestGeometry, sp: SurfacePoints, hood: dict) -> np.ndarray:
    """(N,) bool points a hood lying down covers: the back of the neck below the ears and a
    rounded flap on the upper back, ``hood["depth"]`` of the torso length below the shoulders and
    ``hood["width"]`` (metres, average body) to either side of the spine. Behind the neck's
    centre only, so it never reaches the front."""
    p = sp.points
    ts, tl = geom.torso_scale, geom.torso_length
    h, az = head_coordinates(geom, p)
    behind = (p[:, 2] < geom.neck[2] - 0.01 * ts) & (sp.normals[:, 2] < 0.2)
    nape = _in_parts(geom, sp, "head") & (h < -0.01) & (np.abs(az) > 1.9) & ~(geom.interior[sp.faces] | geom.eyes[sp.faces])
    top = geom.shoulder_y + 0.1 * ts
    end_y = geom.shoulder_y - hood["depth"] * tl
    rel = np.clip((top - p[:, 1]) / max(top - end_y, 1e-6), 0, 1)
    width = hood["width"] * ts * (0.8 + 0.4 * np.sqrt(rel))
    xw = np.clip(np.abs(p[:, 0]) / width, 0, 1)
    flap = _in_parts(geom, sp, "torso") & (p[:, 1] > end_y + 0.5 * (top - end_y) * xw**3) & (xw < 1)
    return behind & (nape | flap)


def tie_mask(geom: RestGeometry, sp: SurfacePoints, tie: dict) -> np.ndarray:
    """(N,) coverage in [0, 1] of a tie on the front of the shirt: a knot below the collar, a
    blade widening down the midline to ``tie["length"]`` of the torso length, a pointed tip."""
    p = sp.points
    ts, tl = geom.torso_scale, geom.torso_length
    top = geom.shoulder_y + 0.03 * ts
    t = (top - p[:, 1]) / max(tie["length"] * tl, 1e-6)  # 0 at the knot, 1 at the tip
    half = tie["width"] * ts * np.where(t < 0.08, 0.55, 0.45 + 0.55 * np.clip((t - 0.08) / 0.6, 0, 1))
    tip = 1.0 - 0.18 * np.abs(p[:, 0]) / np.maximum(half, 1e-6)  # the point: shorter at the edges
    inside = (np.abs(p[:, 0]) < half) & (t > 0) & (t < tip)
    front = (p[:, 2] > geom.neck[2]) & (sp.normals[:, 2] > 0.3)
    return (inside & front).astype(np.float64)


def garment_layers(geom: RestGeometry, outfit: dict, sp: SurfacePoints) -> np.ndarray:
    """(N,) uint8 outermost layer (index into :data:`LAYERS`) at each surface point.

    Every rule is a function of the rest position (and the body part, for what is torso, limb
    or head), so it can be evaluated at face centres, at texels and at the faces of a finer scan
    mesh alike, and borders are smooth curves rather than the body's triangle edges.
    """
    p = sp.points
    n = len(p)
    layer = np.full(n, LAYERS.index("skin"), np.uint8)
    head = _in_parts(geom, sp, "head")
    inside = geom.interior[sp.faces] | geom.eyes[sp.faces]
    h, az = head_coordinates(geom, p)
    ts = geom.torso_scale
    hip, tl = geom.hip_y, geom.torso_length
    arm_t = arm_coordinate(geom, p)
    leg_t = leg_coordinate(geom, p)

    # Face and neck: head-part points above a jaw line are the face, the neck below is skin.
    jaw = -0.05 + 0.025 * smoothstep(np.abs(az), 0.6, 1.6)
    layer[(head & (h > jaw)) | inside] = LAYERS.index("face")

    shoes = outfit["shoes"]
    legs_feet = _in_parts(geom, sp, "lower_leg_l", "lower_leg_r", "foot_l", "foot_r")
    layer[legs_feet & (leg_t > 1 - shoes["height"] - 0.03)] = LAYERS.index("shoes")

    lower = outfit["lower"]
    waist_y = hip + lower["waist"] * tl
    legs = _in_parts(geom, sp, "upper_leg_l", "upper_leg_r", "lower_leg_l", "lower_leg_r", "foot_l", "foot_r")
    trunk = _in_parts(geom, sp, "torso")
    layer[(trunk | legs) & (p[:, 1] < waist_y) & ~(legs & (leg_t > lower["length"]))] = LAYERS.index("lower")

    upper = outfit["upper"]
    hem_y = waist_y if upper.get("tucked") else hip + upper["hem"] * tl
    layer[_upper_cover(geom, sp, upper, hem_y, arm_t)] = LAYERS.index("shirt")
    if outfit.get("jacket"):
        layer[_jacket_cover(geom, sp, outfit["jacket"], arm_t)] = LAYERS.index("jacket")
    hood = outfit.get("hood")
    if hood:
        layer[hood_mask(geom, sp, hood)] = LAYERS.index(hood["on"])

    hair = outfit["hair"]
    if hair["length"] != "none":
        # Below the ears hair only grows behind them (the azimuth of the throat can read as
        # "back" too).
        behind = (h > 0) | (p[:, 2] < geom.joints["left_ear"][2])
        cap = head & (h > hairline(az, hair["front"], hair["back"])) & ~inside & behind
        # Ears stay visible.
        for side in ("left", "right"):
            cap &= np.linalg.norm(p - geom.joints[f"{side}_ear"], axis=1) > hair.get("ear_clear", 0.03) * geom.head_scale
        if hair["length"] == "long":
            # The back of the neck, and hair falling on the upper back between the shoulder blades.
            cap |= head & (np.abs(az) > 2.1) & (h < 0.0) & ~inside & behind
            top = geom.shoulder_y + 0.07 * ts
            end_y = geom.shoulder_y - hair["down_back"] * tl
            rel = np.clip((top - p[:, 1]) / max(top - end_y, 1e-6), 0, 1)
            width = hair["width"] * ts * (1.0 + 0.6 * np.sqrt(rel))
            xw = np.clip(np.abs(p[:, 0]) / width, 0, 1)
            back = trunk & (p[:, 2] < geom.neck[2] - 0.02 * ts) & (sp.normals[:, 2] < 0.1)
            # The ends are rounded: shortest at the sides.
            cap |= back & (p[:, 1] > end_y + 0.4 * (top - end_y) * xw**2) & (xw < 1)
        layer[cap] = LAYERS.index("hair")
    return layer


@dataclass
class GarmentLayout:
    """The outermost layer on each body face (evaluated at its centre).

    Attributes:
        face_layer: (F,) uint8 index into :data:`LAYERS`.
        face_labels: (F,) uint8 index into ``GARMENT_LABELS``.
    """

    face_layer: np.ndarray
    face_labels: np.ndarray

    def vertex_weights(self, faces: np.ndarray, num_vertices: int) -> np.ndarray:
        """(V, L) share of each layer among the faces around each vertex."""
        w = np.zeros((num_vertices, len(LAYERS)))
        for k in range(3):
            np.add.at(w, (faces[:, k], self.face_layer), 1.0)
        return w / np.maximum(w.sum(1, keepdims=True), 1.0)


def garment_layout(geom: RestGeometry, outfit: dict) -> GarmentLayout:
    """Layers and labels of every body face for an outfit (see :func:`garment_layers`)."""
    layer = garment_layers(geom, outfit, SurfacePoints.of_faces(geom))
    return GarmentLayout(face_layer=layer, face_labels=LAYER_LABEL[layer])
