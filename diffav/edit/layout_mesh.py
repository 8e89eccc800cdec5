"""Meshes with their own UV layout, read from a file: what ``diffav export --layout`` bakes into
and ``diffav import-texture --layout`` reads from (:mod:`diffav.edit.layout`).

OBJ is read here, corner by corner, so that its texture coordinates keep their own indices
(``f v/vt``: a vertex on a UV seam stays one vertex with two uv); a common OBJ (triangles, positive
indices) takes a numpy path. Other formats go through trimesh, whose loaders split vertices at
UV seams (one uv per vertex).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from diffav.errors import InputError


@dataclass
class LayoutMesh:
    """A triangle mesh with its own UV layout.

    Attributes:
        vertices: (V, 3) float64, metres. faces: (F, 3) int64 into ``vertices``.
        uv: (U, 2) float64, v up (OBJ convention). uv_faces: (F, 3) int64 into ``uv``.
        path: the file it was read from ("" when made in memory).
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    uv_faces: np.ndarray
    path: str = ""


def _obj_index(token: str, count: int, path: Path, lineno: int) -> int:
    i = int(token)
    i = i - 1 if i > 0 else count + i  # OBJ indices are 1-based; negative ones count back
    if not 0 <= i < count:
        raise InputError(f"{path}:{lineno}: index {token} out of range (1..{count})")
    return i


def _numbers(lines: list[str], skip: int, width: int) -> np.ndarray | None:
    """(len(lines), width) float64 of lines that hold exactly ``width`` numbers after their
    ``skip``-character tag, or None when some line does not (the slow path reads those)."""
    if not lines:
        return np.zeros((0, width))
    try:
        arr = np.array(" ".join(line[skip:] for line in lines).split(), np.float64)
    except ValueError:
        return None
    return arr.reshape(-1, width) if arr.size == len(lines) * width else None


def _fast_obj(lines: list[str]) -> LayoutMesh | None:
    """The common OBJ (``v x y z``, ``vt u v``, triangles ``f a/b c/d e/f`` or ``a/b/n ...``) read
    with numpy, about 20x faster than line by line; None for anything else."""
    v = _numbers([s for s in lines if s.startswith("v ")], 2, 3)
    vt = _numbers([s for s in lines if s.startswith("vt ")], 3, 2)
    f = [s for s in lines if s.startswith("f ")]
    if v is None or vt is None or not f or not len(vt) or "//" in f[0]:
        return None
    per = f[0].split()[1].count("/") + 1
    if per not in (2, 3) or any("//" in s for s in f):
        return None
    idx = _numbers([s.replace("/", " ") for s in f], 2, 3 * per)
    if idx is None or (idx <= 0).any():  # negative (relative) indices: the slow path
        return None
    idx = idx.astype(np.int64) - 1
    faces, uv_faces = idx[:, 0::per], idx[:, 1::per]
    if faces.max() >= len(v) or uv_faces.max() >= len(vt):
        return None
    return LayoutMesh(v, faces, vt, uv_faces)


def _parse_obj(path: Path) -> LayoutMesh:
    v, vt, faces, uv_faces = [], [], [], []
    missing_uv = 0
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError as exc:
        raise InputError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    fast = _fast_obj(lines)
    if fast is not None:
        fast.path = str(path)
        return fast
    try:
        for lineno, line in enumerate(lines, 1):
            parts = line.split()
            if not parts:
                continue
            tag = parts[0]
            if tag == "v":
                v.append([float(x) for x in parts[1:4]])
            elif tag == "vt":
                vt.append([float(x) for x in parts[1:3]])
            elif tag == "f":
                corners = [c.split("/") for c in parts[1:]]
                if len(corners) < 3:
                    raise InputError(f"{path}:{lineno}: a face with fewer than 3 corners")
                vi = [_obj_index(c[0], len(v), path, lineno) for c in corners]
                if any(len(c) < 2 or not c[1] for c in corners):
                    missing_uv += 1
                    ti = [0] * len(corners)
                else:
                    ti = [_obj_index(c[1], len(vt), path, lineno) for c in corners]
                for k in range(1, len(corners) - 1):  # polygons as triangle fans
                    faces.append((vi[0], vi[k], vi[k + 1]))
                    uv_faces.append((ti[0], ti[k], ti[k + 1]))
    except ValueError as exc:
        raise InputError(f"{path}: not a readable OBJ file ({exc})") from None
    if not faces:
        raise InputError(f"{path}: has no faces")
    if not vt or missing_uv:
        what = "no texture coordinates (vt)" if not vt else f"{missing_uv} faces without texture coordinates"
        raise InputError(f"{path}: has {what}; a layout mesh needs a UV layout")
    return LayoutMesh(np.asarray(v, np.float64).reshape(-1, 3), np.asarray(faces, np.int64),
                      np.asarray(vt, np.float64).reshape(-1, 2), np.asarray(uv_faces, np.int64), str(path))


def _parse_other(path: Path) -> LayoutMesh:
    """PLY / GLB / ...: trimesh, whose loaders split vertices at UV seams (one uv per vertex)."""
    import trimesh

    try:
        mesh = trimesh.load(str(path), process=False, force="mesh")
    except Exception as exc:  # noqa: BLE001 -- trimesh raises many types for a bad file
        raise InputError(f"{path}: not a readable mesh ({exc.__class__.__name__}: {exc})") from None
    uv = getattr(getattr(mesh, "visual", None), "uv", None)
    if len(getattr(mesh, "faces", ())) == 0:
        raise InputError(f"{path}: has no faces")
    if uv is None or len(uv) != len(mesh.vertices):
        raise InputError(f"{path}: has no texture coordinates; a layout mesh needs a UV layout")
    faces = np.asarray(mesh.faces, np.int64)
    return LayoutMesh(np.asarray(mesh.vertices, np.float64), faces, np.asarray(uv, np.float64), faces.copy(), str(path))


def read_layout_mesh(path: str | Path) -> LayoutMesh:
    """Read a mesh and its UV layout (OBJ read here, corner by corner; other formats by trimesh).

    Raises:
        InputError: no such file; unreadable; no faces; no (or partial) texture coordinates;
            non-finite coordinates.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: mesh file not found")
    mesh = _parse_obj(path) if path.suffix.lower() == ".obj" else _parse_other(path)
    if not (np.isfinite(mesh.vertices).all() and np.isfinite(mesh.uv).all()):
        raise InputError(f"{path}: vertices or texture coordinates contain NaN or infinite values")
    return mesh
