"""Pinhole cameras in OpenCV convention (x right, y down, z forward), and the camera rigs.

A camera maps a world point X (metres, diffav frame: Y up) to pixels by x ~ K (R X + t).
Pixel (0, 0) is the centre of the top-left pixel, as in OpenCV.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from diffav.errors import InputError
from diffav.io.jsonfile import read_json


@dataclass
class Camera:
    """A pinhole camera.

    Attributes:
        K: (3, 3) intrinsics in pixels (fx, fy, cx, cy; no skew).
        R: (3, 3) world-to-camera rotation, OpenCV axes.
        t: (3,) world-to-camera translation, metres.
        width, height: image size in pixels.
        name: a label written to the JSON.
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int
    name: str = ""

    def __post_init__(self):
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        self.t = np.asarray(self.t, dtype=np.float64).reshape(3)
        self.width, self.height = int(self.width), int(self.height)
        if self.width <= 0 or self.height <= 0:
            raise InputError(f"camera resolution must be positive, got {self.width}x{self.height}")

    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates, metres."""
        return -self.R.T @ self.t

    @property
    def cam_to_world(self) -> np.ndarray:
        """(4, 4) camera-to-world transform, OpenCV camera axes."""
        M = np.eye(4)
        M[:3, :3] = self.R.T
        M[:3, 3] = self.center
        return M

    @property
    def fov_x_deg(self) -> float:
        """Horizontal field of view, degrees."""
        return math.degrees(2 * math.atan(self.width / (2 * self.K[0, 0])))

    def project(self, points, min_depth: float | None = None):
        """Project world points (see :func:`project_points`).

        Args:
            points: (..., 3) metres: a numpy array (projected in float64), or a torch tensor
                (projected in its dtype, differentiably).
            min_depth: depth the division is clamped to, metres (None: no clamp).
        Returns:
            pixels (..., 2) in OpenCV pixel coordinates (x, y), and depth (...,) along +z, metres.
        """
        if isinstance(points, np.ndarray) or not hasattr(points, "new_tensor"):
            return project_points(np.asarray(points, np.float64), self.K, self.R, self.t, min_depth)
        return project_points(points, *(points.new_tensor(a) for a in (self.K, self.R, self.t)), min_depth)

    def resized(self, width: int, height: int) -> "Camera":
        """The same camera with the image scaled to ``width`` x ``height``."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0] *= sx
        K[1] *= sy
        # Pixel centres: OpenCV's (0,0) is a pixel centre, so cx scales about -0.5.
        K[0, 2] = (self.K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (self.K[1, 2] + 0.5) * sy - 0.5
        return Camera(K, self.R, self.t, width, height, self.name)

    def cropped(self, x0: int, y0: int, width: int, height: int) -> "Camera":
        """The window of ``width`` x ``height`` pixels whose top-left pixel is (x0, y0): a pixel
        of the crop sees exactly what pixel (x0 + x, y0 + y) of this camera sees."""
        K = self.K.copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
        return Camera(K, self.R, self.t, int(width), int(height), self.name)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "convention": "opencv",
            "world": "diffav: Y up, body faces +Z, metres",
            "width": self.width,
            "height": self.height,
            "K": self.K.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "dist": [0.0, 0.0, 0.0, 0.0, 0.0],
            "fov_x_deg": self.fov_x_deg,
            "center": self.center.tolist(),
        }

    @staticmethod
    def from_dict(d: dict, source: str = "camera") -> "Camera":
        try:
            return Camera(d["K"], d["R"], d["t"], d["width"], d["height"], d.get("name", ""))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{source}: not a camera JSON (needs K, R, t, width, height): {exc}") from None

    @staticmethod
    def load(path: str | Path) -> "Camera":
        """Read a camera JSON written by :meth:`to_dict` (OpenCV convention)."""
        return Camera.from_dict(read_json(path, "camera"), str(path))


def project_points(points, K, R, t, min_depth: float | None = None):
    """The one pinhole projection of diffav, x ~ K (R X + t), for numpy arrays or torch tensors
    alike (all four of one kind; torch keeps the gradients, e.g. of a fitted R and t).

    Args:
        points: (..., 3) world points, metres. K: (3, 3) intrinsics (no skew). R: (3, 3), t: (3,)
            world to camera, OpenCV axes.
        min_depth: the depth the division is clamped to (None: none), so that points behind or
            at the camera give large finite pixels instead of inf or a sign flip during a fit.
    Returns:
        pixels (..., 2) and depth (...,) along +z, metres (unclamped).
    """
    pc = points @ R.T + t
    z = pc[..., 2:3] if min_depth is None else pc[..., 2:3].clip(min=min_depth)
    return pc[..., :2] / z * K[[0, 1], [0, 1]] + K[[0, 1], [2, 2]], pc[..., 2]


def intrinsics(width: int, height: int, fov_x_deg: float) -> np.ndarray:
    """(3, 3) K for a centred principal point and square pixels."""
    if not 0 < fov_x_deg < 180:
        raise InputError(f"field of view must be in (0, 180) degrees, got {fov_x_deg}")
    f = width / (2 * math.tan(math.radians(fov_x_deg) / 2))
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])


def look_at(eye, target, up=(0.0, 1.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera (R, t) in OpenCV axes for a camera at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(a, np.float64) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)  # OpenCV: x right = forward x up... y down completes the frame
    if np.linalg.norm(x) < 1e-8:
        x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


@dataclass
class RigConfig:
    """Where the cameras of a rig go. Angles in radians, distances in metres.

    Attributes:
        target: point the cameras look at (the subject's centre).
        distance: camera distance from ``target``; None frames a subject of ``subject_height``.
        subject_height: height the view must hold, with ``margin`` around it.
        elevation: camera height angle above ``target``.
        fov_x_deg: horizontal field of view.
        margin: fraction of extra room around the subject.
    """

    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    distance: float | None = None
    subject_height: float = 1.7
    elevation: float = 0.0
    fov_x_deg: float = 40.0
    margin: float = 0.1
    up: tuple[float, float, float] = field(default=(0.0, 1.0, 0.0))

    def framing_distance(self, width: int, height: int) -> float:
        if self.distance is not None:
            return self.distance
        fov_y = 2 * math.atan(math.tan(math.radians(self.fov_x_deg) / 2) * height / width)
        return self.subject_height * (1 + self.margin) / 2 / math.tan(fov_y / 2) + 0.3


def orbit_camera(yaw: float, width: int, height: int, rig: RigConfig, name: str = "") -> Camera:
    """A camera on a circle about the vertical axis. ``yaw = 0`` sees the body's front (+Z)."""
    d = rig.framing_distance(width, height)
    tgt = np.asarray(rig.target, np.float64)
    eye = tgt + d * np.array(
        [math.sin(yaw) * math.cos(rig.elevation), math.sin(rig.elevation), math.cos(yaw) * math.cos(rig.elevation)]
    )
    R, t = look_at(eye, tgt, rig.up)
    return Camera(intrinsics(width, height, rig.fov_x_deg), R, t, width, height, name)


def orbit_rig(n: int, width: int, height: int, rig: RigConfig | None = None) -> list[Camera]:
    """``n`` views evenly spaced around the vertical axis, starting at the front."""
    if n <= 0:
        raise InputError(f"number of views must be positive, got {n}")
    rig = rig or RigConfig()
    return [orbit_camera(2 * math.pi * i / n, width, height, rig, f"orbit_{i:03d}") for i in range(n)]


def turntable_rig(n: int, width: int, height: int, rig: RigConfig | None = None, elevation: float = 0.15) -> list[Camera]:
    """``n`` frames of a full turn, slightly from above, for animations."""
    rig = rig or RigConfig(elevation=elevation)
    return [orbit_camera(2 * math.pi * i / n, width, height, rig, f"turntable_{i:03d}") for i in range(n)]


def frontal_rig(
    k: int,
    width: int,
    height: int,
    rig: RigConfig | None = None,
    seed: int = 0,
    max_yaw: float = math.pi / 2,
    max_elevation: float = 0.25,
    distance_jitter: float = 0.1,
) -> list[Camera]:
    """``k`` random, roughly frontal views: yaw uniform in [-max_yaw, max_yaw] as in the paper,
    a little elevation and distance jitter. Deterministic in ``seed``."""
    if k <= 0:
        raise InputError(f"number of views must be positive, got {k}")
    rig = rig or RigConfig()
    rng = np.random.default_rng(seed)
    cams = []
    base = rig.framing_distance(width, height)
    for i in range(k):
        yaw = rng.uniform(-max_yaw, max_yaw)
        elev = rng.uniform(-max_elevation, max_elevation) * 0.5 + max_elevation * 0.25
        dist = base * (1 + rng.uniform(-distance_jitter, distance_jitter))
        r = RigConfig(rig.target, dist, rig.subject_height, elev, rig.fov_x_deg, rig.margin, rig.up)
        cams.append(orbit_camera(yaw, width, height, r, f"frontal_{i:03d}"))
    return cams


RIGS = ("orbit", "frontal", "turntable", "camera")


def make_rig(
    kind: str, views: int, width: int, height: int, rig: RigConfig | None = None, seed: int = 0, camera_file: str | None = None
) -> list[Camera]:
    """Cameras for a named rig: ``orbit``, ``frontal``, ``turntable`` or ``camera`` (a user's JSON,
    one camera or a list, scaled to ``width`` pixels wide, aspect kept; ``height`` is then unused)."""
    if kind == "orbit":
        return orbit_rig(views, width, height, rig)
    if kind == "frontal":
        return frontal_rig(views, width, height, rig, seed)
    if kind == "turntable":
        return turntable_rig(views, width, height, rig)
    if kind == "camera":
        if camera_file is None:
            raise InputError("rig 'camera' needs a camera JSON (--camera FILE)")
        return load_user_cameras(camera_file, width)
    raise InputError(f"unknown rig '{kind}'; choose one of {', '.join(RIGS)}")


def _safe_name(name: str) -> bool:
    return bool(re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}", name or ""))


def load_user_cameras(path: str | Path, width: int) -> list:
    """The cameras of a camera JSON (one camera or a list), scaled to ``width`` pixels wide with
    their aspect ratio kept (all to the first camera's size), named for their view files."""
    path = Path(path)
    data = read_json(path, "camera")
    items = data if isinstance(data, list) else [data]
    if not items:
        raise InputError(f"{path}: the camera list is empty")
    cams = []
    for i, d in enumerate(items):
        if not isinstance(d, dict):
            raise InputError(f"{path}: camera {i} is not a JSON object (needs K, R, t, width, height)")
        c = Camera.from_dict(d, f"{path} (camera {i})")
        if not (np.isfinite(c.K).all() and np.isfinite(c.R).all() and np.isfinite(c.t).all()):
            raise InputError(f"{path}: camera {i} has NaN or infinite values")
        if c.K[0, 0] <= 0 or c.K[1, 1] <= 0:
            raise InputError(f"{path}: camera {i} has a non-positive focal length")
        if not np.allclose(c.R @ c.R.T, np.eye(3), atol=1e-4) or np.linalg.det(c.R) < 0:
            raise InputError(f"{path}: camera {i}: R is not a rotation matrix")
        cams.append(c)
    w0, h0 = cams[0].width, cams[0].height
    height = max(1, int(round(width * h0 / w0)))
    names = [c.name for c in cams]
    keep_names = all(_safe_name(n) for n in names) and len(set(names)) == len(names)
    out = []
    for i, c in enumerate(cams):
        if abs(c.K[0, 0] - c.K[1, 1]) > 1e-6 * c.K[0, 0]:
            raise InputError(f"{path}: camera {i} ('{names[i]}') has non-square pixels (fx != fy), which is not supported")
        if (c.width, c.height) != (width, height):
            c = c.resized(width, height)
            # Rounding the height to whole pixels leaves fx and fy a hair apart; the renderer
            # (horizontal FOV, square pixels) renders fy = fx, so the JSON says so too.
            if abs(c.K[1, 1] / c.K[0, 0] - 1) > 1.0 / min(width, height):
                raise InputError(
                    f"{path}: camera {i} ('{names[i]}') is {cams[i].width}x{cams[i].height}, another aspect ratio "
                    f"than the first camera's {w0}x{h0}; give cameras of one aspect ratio"
                )
            c.K[1, 1] = c.K[0, 0]
        c.name = c.name if keep_names else f"view_{i:03d}"
        out.append(c)
    return out
