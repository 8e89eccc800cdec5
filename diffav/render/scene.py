"""Mitsuba scenes built in Python from meshes, textures, cameras and lights.

A :class:`RenderScene` is built once and reused across views: moving the camera updates the
sensor (and the lights that follow it) through ``mi.traverse``, which Dr.Jit treats as opaque
variables, so kernels compiled for the first view are reused for the next.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from diffav import paths
from diffav.core.mesh import RenderMesh
from diffav.errors import InputError
from diffav.io.images import read_image, srgb_to_linear
from diffav.render.backend import ensure_backend
from diffav.render.camera import Camera

# Mitsuba's camera looks down +Z with +X to the left and +Y up; OpenCV's has +X right, +Y down.
CV_TO_MI = np.diag([-1.0, -1.0, 1.0, 1.0])


@dataclass
class LightSpec:
    """A square area light. ``position`` in metres, in the camera's OpenCV frame when the preset
    follows the camera, else in the world; it faces ``target`` (same frame)."""

    name: str
    position: tuple[float, float, float]
    size: float = 1.0
    radiance: tuple[float, float, float] = (5.0, 5.0, 5.0)
    target: tuple[float, float, float] | None = None


@dataclass
class ScenePreset:
    """Lighting and background. See ``scenes/README.md``."""

    name: str = "studio"
    lights: list[LightSpec] = field(default_factory=list)
    ambient: float | tuple[float, float, float] = 0.3
    background: tuple[float, float, float] | str = (0.8, 0.8, 0.8)
    follow_camera: bool = True
    description: str = ""


PRESETS = ("studio", "plain", "image_bg")


def load_preset(name_or_path: str | Path = "studio") -> ScenePreset:
    """A preset by name (``scenes/NAME.json``) or JSON path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = paths.scenes_dir() / f"{name_or_path}.json"
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        avail = sorted(p.stem for p in paths.scenes_dir().glob("*.json"))
        raise InputError(f"{path}: scene preset not found (available: {', '.join(avail)})") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a readable scene preset ({exc})") from None
    try:
        lights = [LightSpec(**lt) for lt in d.get("lights", [])]
        return ScenePreset(
            name=d.get("name", path.stem),
            lights=lights,
            ambient=d.get("ambient", 0.3),
            background=tuple(d["background"]) if isinstance(d.get("background"), list) else d.get("background", (0.8,) * 3),
            follow_camera=bool(d.get("follow_camera", True)),
            description=d.get("description", ""),
        )
    except TypeError as exc:
        raise InputError(f"{path}: bad scene preset field ({exc})") from None


def background_image(background, width: int, height: int) -> np.ndarray:
    """(H, W, 3) linear RGB background: an RGB triple, ``"gradient"`` or an image path."""
    if isinstance(background, str):
        if background == "gradient":
            y = np.linspace(0, 1, height, dtype=np.float32)[:, None, None]
            top, bottom = np.array([0.55, 0.62, 0.72], np.float32), np.array([0.25, 0.22, 0.2], np.float32)
            return np.broadcast_to(top * (1 - y) + bottom * y, (height, width, 3)).copy()

        img = read_image(background)
        import cv2

        img = cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)
        return srgb_to_linear(img[..., :3])
    rgb = np.asarray(background, np.float32).reshape(-1)
    if rgb.size != 3:
        raise InputError(f"background must be an RGB triple, 'gradient' or an image path, got {background!r}")
    return np.broadcast_to(rgb, (height, width, 3)).copy()


def _light_to_world(light: LightSpec, cam_to_world: np.ndarray | None) -> np.ndarray:
    """(4, 4) Mitsuba to_world of a rectangle (its normal is local +Z) facing its target."""
    pos = np.asarray(light.position, np.float64)
    tgt = np.asarray(light.target if light.target is not None else (0.0, 0.0, 3.0 if cam_to_world is not None else 0.0))
    if cam_to_world is not None:
        pos = cam_to_world[:3, :3] @ pos + cam_to_world[:3, 3]
        tgt = cam_to_world[:3, :3] @ tgt + cam_to_world[:3, 3]
    z = tgt - pos
    z /= np.linalg.norm(z)
    up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.99 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    M = np.eye(4)
    half = light.size / 2
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = x * half, y * half, z, pos
    return M


def _mesh_to_mitsuba(mesh: RenderMesh, mi):
    m = mi.Mesh(
        mesh.name,
        vertex_count=len(mesh.vertices),
        face_count=len(mesh.faces),
        has_vertex_normals=False,
        has_vertex_texcoords=mesh.uv is not None,
    )
    params = mi.traverse(m)
    params["vertex_positions"] = mi.Float(mesh.vertices.ravel())
    params["faces"] = mi.UInt32(mesh.faces.astype(np.uint32).ravel())
    if mesh.uv is not None:
        # Mitsuba's bitmap puts image row 0 at v = 0; we keep the OBJ convention (row 0 at v = 1).
        uv = mesh.uv.copy()
        uv[:, 1] = 1.0 - uv[:, 1]
        params["vertex_texcoords"] = mi.Float(uv.ravel())
    params.update()
    if mesh.texture is not None:
        reflectance = {
            "type": "bitmap",
            "bitmap": mi.Bitmap(np.clip(mesh.texture, 0, 1).astype(np.float32)),
            "raw": True,  # already linear
            "filter_type": "bilinear",
            "wrap_mode": "clamp",
        }
    elif mesh.vertex_colors is not None:
        m.add_attribute("vertex_color", 3, mi.Float(np.clip(mesh.vertex_colors, 0, 1).ravel()))
        reflectance = {"type": "mesh_attribute", "name": "vertex_color"}
    else:
        reflectance = {"type": "rgb", "value": list(map(float, mesh.albedo))}
    # Two-sided: open meshes (garments, scans with holes, flipped winding) must not render black
    # from behind. The nested BSDF keeps the parameter path "<mesh>.bsdf.brdf_0.reflectance".
    m.set_bsdf(
        mi.load_dict(
            {"type": "twosided", "id": f"{mesh.name}_bsdf", "brdf_0": {"type": "diffuse", "reflectance": reflectance}}
        )
    )
    return m


def auto_sampler(spp: int) -> str:
    """The lowest-noise Mitsuba sampler that renders exactly ``spp`` samples.

    multijitter, ldsampler and stratified were about equally good on our scenes
    (``eval/bench_render.py``), but they round other counts up (multijitter and stratified to a
    square, ldsampler to a square power of two); the independent sampler takes any count but
    needs about 4x the samples for the same noise.
    """
    root = int(round(spp**0.5))
    return "multijitter" if root * root == spp else "independent"


@dataclass
class RenderSettings:
    """How RGB images are path traced.

    Attributes:
        spp: samples per pixel.
        max_depth: path length (-1 unbounded); 4 bounces is plenty for a person in a studio.
        sampler: Mitsuba sampler, or ``auto`` (see :func:`auto_sampler`); ``multijitter``
            gives about 4x less variance than ``independent`` at equal spp on these scenes.
        rfilter: reconstruction filter (``box`` keeps pixels independent, like the AOV passes).
    """

    spp: int = 64
    max_depth: int = 5
    sampler: str = "auto"
    rfilter: str = "box"

    def __post_init__(self):
        if int(self.spp) <= 0:
            raise InputError(f"spp must be positive, got {self.spp}")
        if self.sampler == "auto":
            self.sampler = auto_sampler(int(self.spp))


class RenderScene:
    """A Mitsuba scene for one set of meshes, reused across views.

    Args:
        meshes: the meshes to render.
        camera: the first camera; sets the film size.
        preset: lighting and background.
        settings: path-tracing settings.
    """

    def __init__(
        self,
        meshes: list[RenderMesh],
        camera: Camera,
        preset: ScenePreset | None = None,
        settings: RenderSettings | None = None,
        integrator: dict | None = None,
    ):
        self.backend = ensure_backend()
        import mitsuba as mi

        self.mi = mi
        self.meshes = list(meshes)
        if not self.meshes:
            raise InputError("nothing to render: no meshes")
        self.preset = preset or load_preset("studio")
        self.settings = settings or RenderSettings()
        self.width, self.height = camera.width, camera.height
        self._integrator = integrator or {
            "type": "path",
            "max_depth": int(self.settings.max_depth),
            "hide_emitters": True,
        }
        names = [m.name for m in self.meshes]
        if len(set(names)) != len(names) or any(n.startswith("light_") for n in names):
            raise InputError(f"mesh names must be unique and not start with 'light_', got {names}")
        self.shape_names = names
        self._background_cache: dict = {}
        self.background()  # a bad background image path fails now, not after the first render
        self._build(camera)

    def _build(self, camera: Camera) -> None:
        mi = self.mi
        self.camera = camera
        scene: dict = {"type": "scene", "integrator": dict(self._integrator), "sensor": self._sensor_dict(camera)}
        amb = self.preset.ambient
        if (np.asarray(amb) > 0).any():
            scene["ambient"] = {"type": "constant", "radiance": {"type": "rgb", "value": np.broadcast_to(amb, 3).tolist()}}
        # Every shape is instantiated here, one by one: Mitsuba keeps instantiated objects in
        # dict order, but orders shapes it builds from nested dicts differently from load to
        # load, and the emitter order decides which light a sample picks, so the same seed gave
        # different noise.
        c2w = camera.cam_to_world if self.preset.follow_camera else None
        for light in self.preset.lights:
            scene[f"light_{light.name}"] = mi.load_dict(
                {
                    "type": "rectangle",
                    "id": f"light_{light.name}",
                    "to_world": mi.ScalarTransform4f(_light_to_world(light, c2w).tolist()),
                    "emitter": {"type": "area", "radiance": {"type": "rgb", "value": list(light.radiance)}},
                }
            )
        for mesh in self.meshes:
            scene[mesh.name] = _mesh_to_mitsuba(mesh, mi)
        self.scene = mi.load_dict(scene, parallel=False)
        self.params = mi.traverse(self.scene)
        self.set_camera(camera, _rebuild=False)  # camera and light transforms become opaque

    def _sensor_dict(self, cam: Camera) -> dict:
        mi = self.mi
        K = cam.K
        if abs(K[0, 0] - K[1, 1]) > 1e-6 * K[0, 0]:
            raise InputError(f"camera '{cam.name}': non-square pixels (fx != fy) are not supported")
        return {
            "type": "perspective",
            "fov": cam.fov_x_deg,
            "fov_axis": "x",
            # Mitsuba's offsets are fractions of the film, with the opposite sign to OpenCV's
            # principal-point shift (checked by tests/test_camera.py).
            "principal_point_offset_x": float(-(cam.K[0, 2] - (cam.width - 1) / 2) / cam.width),
            "principal_point_offset_y": float(-(cam.K[1, 2] - (cam.height - 1) / 2) / cam.height),
            "near_clip": 0.01,
            "far_clip": 1000.0,
            "to_world": mi.ScalarTransform4f((cam.cam_to_world @ CV_TO_MI).tolist()),
            "film": {
                "type": "hdrfilm",
                "width": cam.width,
                "height": cam.height,
                "pixel_format": "rgba",
                "rfilter": {"type": self.settings.rfilter},
                "sample_border": True,
            },
            "sampler": {"type": self.settings.sampler, "sample_count": int(self.settings.spp)},
        }

    @property
    def sensor(self):
        return self.scene.sensors()[0]

    def set_camera(self, cam: Camera, _rebuild: bool = True) -> None:
        """Move the camera (and the lights that follow it). The film size must not change."""
        if (cam.width, cam.height) != (self.width, self.height):
            raise InputError(
                f"camera '{cam.name}' is {cam.width}x{cam.height} but the scene was built for {self.width}x{self.height}"
            )
        p = self.params
        if _rebuild and (abs(cam.fov_x_deg - self.camera.fov_x_deg) > 1e-9 or not np.allclose(cam.K[:2, 2], self.camera.K[:2, 2])):
            # FOV and principal point are not traversable: rebuild (rare within a rig).
            self._build(cam)
            return
        p["sensor.to_world"] = self._opaque_transform(cam.cam_to_world @ CV_TO_MI)
        if self.preset.follow_camera:
            for light in self.preset.lights:
                p[f"light_{light.name}.to_world"] = self._opaque_transform(_light_to_world(light, cam.cam_to_world))
        p.update()
        self.camera = cam

    def _opaque_transform(self, M: np.ndarray):
        # A transform assigned as a literal is baked into the compiled kernel, so every new view
        # would recompile (about 0.3 s at 512²); an opaque one is a kernel input instead.
        import drjit as dr

        T = self.mi.Transform4f(self.mi.Matrix4f(np.asarray(M, np.float64).tolist()))
        dr.make_opaque(T)
        return T

    def background(self) -> np.ndarray:
        """(H, W, 3) linear background for compositing."""
        key = (self.width, self.height)
        if key not in self._background_cache:
            self._background_cache[key] = background_image(self.preset.background, self.width, self.height)
        return self._background_cache[key]

    def shape_index(self, name: str) -> int:
        return self.shape_names.index(name)
