"""A scan to register: read with trimesh, its units and up axis found (or given), and moved into
the body model's frame (diffav world: Y up, metres, centred on its bounding box).

Which way the person faces is not found here: the keypoint initialisation estimates it, and
:meth:`InputScan.rotated_about_y` then turns the scan so that the body faces +Z.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from diffav.core.geometry import Z_UP_TO_Y_UP
from diffav.core.mesh import RenderMesh
from diffav.errors import InputError
from diffav.io.mesh import load_meshes

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
# A standing person is this many metres tall along the up axis; anything outside is an absurd
# scale for the units (or a scan of something else).
HEIGHT_RANGE = (0.5, 2.6)


@dataclass
class ColorPart:
    """Where the colour of a range of scan faces comes from.

    Attributes:
        start, stop: the faces ``[start, stop)`` of the scan this part covers.
        uv: (V, 2) per-vertex texture coordinates of the whole scan (v up), or None.
        texture: (H, W, 3) linear RGB, or None.
        vertex_colors: (V, 3) linear RGB of the whole scan, or None.
        albedo: (3,) flat linear colour, or None.
    """

    start: int
    stop: int
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None
    albedo: np.ndarray | None = None

    @property
    def has_color(self) -> bool:
        return self.texture is not None or self.vertex_colors is not None or self.albedo is not None


@dataclass
class InputScan:
    """A triangle-mesh scan in the diffav world frame.

    Attributes:
        vertices: (V, 3) float64 metres, Y up, centred on the bounding box.
        faces: (F, 3) int64.
        parts: colour sources per face range (one per mesh of the file).
        source: the file it came from.
        units: ``m``, ``cm`` or ``mm``; up: ``y`` or ``z``: what the file used.
        to_world: (4, 4) similarity from file coordinates to :attr:`vertices`.
        notes: how units and up axis were decided.
    """

    vertices: np.ndarray
    faces: np.ndarray
    parts: list[ColorPart]
    source: str
    units: str
    up: str
    to_world: np.ndarray
    notes: list[str] = field(default_factory=list)

    @property
    def has_color(self) -> bool:
        return any(p.has_color for p in self.parts)

    @property
    def height(self) -> float:
        return float(np.ptp(self.vertices[:, 1]))

    def face_colors_at(self, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """(N, 3) linear RGB at points given by scan face (N,) and barycentrics (N, 3); grey
        where a part has no colour."""
        from diffav.uv import sample_uv_map

        face = np.asarray(face, np.int64)
        out = np.full((len(face), 3), 0.6, np.float32)
        for p in self.parts:
            sel = np.flatnonzero((face >= p.start) & (face < p.stop))
            if not sel.size:
                continue
            corners = self.faces[face[sel]]  # (n, 3)
            w = np.asarray(bary[sel], np.float64)[..., None]
            if p.texture is not None and p.uv is not None:
                uv = (p.uv[corners] * w).sum(1)
                out[sel] = sample_uv_map(np.asarray(p.texture, np.float32), uv.astype(np.float32), "bilinear")
            elif p.vertex_colors is not None:
                out[sel] = (p.vertex_colors[corners] * w).sum(1)
            elif p.albedo is not None:
                out[sel] = p.albedo
        return out

    def vertex_colors(self) -> np.ndarray:
        """(V, 3) linear RGB per vertex (textures read at each vertex's uv)."""
        f = np.repeat(np.arange(len(self.faces)), 3)
        bary = np.tile(np.eye(3), (len(self.faces), 1))
        cols = self.face_colors_at(f, bary)
        out = np.zeros((len(self.vertices), 3))
        cnt = np.zeros(len(self.vertices))
        np.add.at(out, self.faces.ravel(), cols)
        np.add.at(cnt, self.faces.ravel(), 1.0)
        return (out / np.maximum(cnt, 1)[:, None]).astype(np.float32)

    def render_meshes(self, name: str = "scan"):
        """The scan as :class:`~diffav.core.mesh.RenderMesh` es, one per colour part."""
        meshes = []
        for i, p in enumerate(self.parts):
            f = self.faces[p.start : p.stop]
            used, local = np.unique(f, return_inverse=True)
            kw = {}
            if p.texture is not None and p.uv is not None:
                kw = {"uv": p.uv[used], "texture": p.texture}
            elif p.vertex_colors is not None:
                kw = {"vertex_colors": p.vertex_colors[used]}
            elif p.albedo is not None:
                kw = {"albedo": tuple(float(a) for a in p.albedo)}
            meshes.append(RenderMesh(self.vertices[used], local.reshape(-1, 3), name=f"{name}_{i}", **kw))
        return meshes

    def transformed(self, R: np.ndarray, t: np.ndarray) -> InputScan:
        """The scan moved by x -> R x + t (R a rotation)."""
        R = np.asarray(R, np.float64)
        t = np.asarray(t, np.float64)
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = R, t
        return replace(self, vertices=self.vertices @ R.T + t, to_world=M @ self.to_world)

    def rotated_about_y(self, yaw: float) -> InputScan:
        """The scan turned by ``yaw`` radians about the vertical axis through the origin."""
        c, s = np.cos(yaw), np.sin(yaw)
        return self.transformed(np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]), np.zeros(3))


def _extent_check(h: float, units: str, path) -> None:
    lo, hi = HEIGHT_RANGE
    if not lo <= h <= hi:
        raise InputError(
            f"{path}: absurd scale: the scan is {h:.3g} m tall along its up axis in {units}; a standing person is "
            f"{lo}-{hi} m (give --units m|cm|mm and --up y|z if they were guessed wrong)"
        )


def detect_up(extent: np.ndarray) -> str:
    """``y`` or ``z``: the taller of the two candidate up axes of a standing person (x is left
    out: a T-pose is as wide as it is tall)."""
    return "z" if extent[2] > extent[1] * 1.05 else "y"


def detect_units(height: float) -> str | None:
    """The units in which a person ``height`` file-units tall is plausible, or None."""
    lo, hi = HEIGHT_RANGE
    for name, scale in UNITS.items():
        if lo <= height * scale <= hi:
            return name
    return None


def load_scan(path: str | Path, units: str = "auto", up: str = "auto") -> InputScan:
    """Read a scan and normalise it into the diffav world frame.

    Args:
        path: any mesh trimesh reads (OBJ+MTL with a texture, PLY with vertex colours, GLB, ...).
        units: ``m``, ``cm``, ``mm``, or ``auto`` (from the height of the scan).
        up: ``y``, ``z`` or ``auto`` (the taller of Y and Z).

    Raises:
        InputError: missing, unreadable or empty file; a point cloud; an absurd scale.
    """
    path = Path(path)
    if units not in ("auto", *UNITS):
        raise InputError(f"unknown --units {units!r}; choose auto, {', '.join(UNITS)}")
    if up not in ("auto", "y", "z"):
        raise InputError(f"unknown --up {up!r}; choose auto, y or z")
    try:
        meshes = load_meshes(path, name="scan")
    except InputError as exc:
        msg = str(exc)
        if "PointCloud" in msg:
            raise InputError(f"{path}: is a point cloud without faces; registration needs a triangle mesh "
                             "(mesh it first, e.g. by Poisson surface reconstruction)") from None
        if "no triangle mesh" in msg or "has no faces" in msg:
            raise InputError(f"{path}: the mesh is empty (no triangles to register)") from None
        raise
    verts, faces, parts = [], [], []
    nv = nf = 0
    for m in meshes:
        verts.append(m.vertices.astype(np.float64))
        faces.append(m.faces + nv)
        parts.append((nf, nf + len(m.faces), nv, m))
        nv += len(m.vertices)
        nf += len(m.faces)
    V = np.concatenate(verts)
    F = np.concatenate(faces)
    if len(F) < 100:
        raise InputError(f"{path}: only {len(F)} triangles; that is no scan of a person")
    color_parts = []
    for start, stop, off, m in parts:
        def full(a, width, off=off):  # per-vertex arrays of one mesh, spread over the whole scan
            if a is None:
                return None
            out = np.zeros((nv, width), np.float32)
            out[off : off + len(a)] = a
            return out

        albedo = None
        if m.texture is None and m.vertex_colors is None and tuple(m.albedo) != (0.6, 0.6, 0.6):
            albedo = np.asarray(m.albedo, np.float32)
        color_parts.append(ColorPart(start, stop, full(m.uv, 2) if m.texture is not None else None, m.texture,
                                     full(m.vertex_colors, 3), albedo))

    notes = []
    extent = np.ptp(V, axis=0)
    if up == "auto":
        up = detect_up(extent)
        notes.append(f"up axis {up} detected (extent y {extent[1]:.4g}, z {extent[2]:.4g})")
    R = Z_UP_TO_Y_UP if up == "z" else np.eye(3)
    height = float(extent[2] if up == "z" else extent[1])
    if units == "auto":
        units = detect_units(height)
        if units is None:
            raise InputError(
                f"{path}: absurd scale: the scan is {height:.4g} units tall along its up axis, no person in m, cm or mm "
                f"({HEIGHT_RANGE[0]}-{HEIGHT_RANGE[1]} m); give --units and --up if they are known"
            )
        notes.append(f"units {units} detected (height {height:.4g} file units)")
    s = UNITS[units]
    _extent_check(height * s, units, path)
    rotated = V @ (s * R).T
    centre = (rotated.min(0) + rotated.max(0)) / 2
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = s * R, -centre
    return InputScan(
        vertices=rotated - centre,
        faces=F.astype(np.int64),
        parts=color_parts,
        source=str(path),
        units=units,
        up=up,
        to_world=M,
        notes=notes,
    )
