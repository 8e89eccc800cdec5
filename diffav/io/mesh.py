"""Reading meshes with trimesh (OBJ+MTL with a texture, PLY with vertex colours, GLB, ...)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from diffav.errors import InputError
from diffav.io.images import read_image, srgb_to_linear
from diffav.render.mesh import RenderMesh

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")


def _texture_of(geom) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(uv (V, 2), texture (H, W, 3) linear) of a trimesh geometry, when it has them."""
    vis = getattr(geom, "visual", None)
    if vis is None or getattr(vis, "kind", None) != "texture":
        return None, None
    uv = getattr(vis, "uv", None)
    mat = getattr(vis, "material", None)
    img = None
    if mat is not None:
        img = getattr(mat, "image", None) or getattr(mat, "baseColorTexture", None)
    if uv is None or len(uv) != len(geom.vertices):
        return None, None
    if img is None:
        return np.asarray(uv, np.float32), None
    arr = np.asarray(img.convert("RGB"), dtype=np.float32) / 255.0
    return np.asarray(uv, np.float32), srgb_to_linear(arr)


def _vertex_colors_of(geom) -> np.ndarray | None:
    vis = getattr(geom, "visual", None)
    if vis is None or getattr(vis, "kind", None) != "vertex":
        return None
    cols = np.asarray(vis.vertex_colors, dtype=np.float32)[:, :3] / 255.0
    return srgb_to_linear(cols)


def load_meshes(path: str | Path, texture: str | Path | None = None, name: str = "mesh") -> list[RenderMesh]:
    """Load every triangle mesh in a file, in the file's own units and axes.

    Args:
        path: a mesh file trimesh reads.
        texture: an image that replaces the file's texture (the mesh needs uv coordinates).
    Raises:
        InputError: missing, unreadable or empty file; no faces; NaN vertices; bad texture.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: mesh file not found")
    try:
        loaded = trimesh.load(path, process=False, force=None)
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise InputError(f"{path}: not a readable mesh ({exc.__class__.__name__}: {str(exc)[:200]})") from None
    if isinstance(loaded, trimesh.Scene):
        geoms = []
        for node in loaded.graph.nodes_geometry:
            transform, gname = loaded.graph[node]
            g = loaded.geometry[gname].copy()
            g.apply_transform(transform)
            geoms.append(g)
    else:
        geoms = [loaded]
    geoms = [g for g in geoms if isinstance(g, trimesh.Trimesh)]
    if not geoms:
        raise InputError(f"{path}: contains no triangle mesh")
    override = None
    if texture is not None:
        override = srgb_to_linear(read_image(texture)[..., :3])
    meshes = []
    for i, g in enumerate(geoms):
        verts = np.asarray(g.vertices, dtype=np.float64)
        faces = np.asarray(g.faces, dtype=np.int64)
        if len(faces) == 0:
            raise InputError(f"{path}: mesh has no faces")
        if not np.isfinite(verts).all():
            raise InputError(f"{path}: vertices contain NaN or infinite values")
        uv, tex = _texture_of(g)
        if override is not None:
            if uv is None:
                raise InputError(f"{path}: --texture needs a mesh with uv coordinates, and this one has none")
            tex = override
        colors = _vertex_colors_of(g) if tex is None else None
        mname = f"{name}_{i}" if len(geoms) > 1 else name
        meshes.append(RenderMesh(verts, faces, uv=uv, texture=tex, vertex_colors=colors, name=mname))
    return meshes


def bounds(meshes: list[RenderMesh]) -> tuple[np.ndarray, np.ndarray]:
    """(lo (3,), hi (3,)) axis-aligned bounds of the meshes."""
    lo = np.min([m.vertices.min(0) for m in meshes], axis=0)
    hi = np.max([m.vertices.max(0) for m in meshes], axis=0)
    return lo, hi
