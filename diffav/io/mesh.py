"""Reading meshes with trimesh (OBJ+MTL with a texture, PLY with vertex colours, GLB, ...), and
diffav's one OBJ writer (:func:`write_obj`: OBJ + MTL + PNG written as a set, texture
coordinates indexed apart from the vertices)."""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from diffav.core.mesh import RenderMesh
from diffav.errors import InputError
from diffav.io.atomic import write_bytes
from diffav.io.images import read_image, srgb_to_linear, write_png

log = logging.getLogger(__name__)

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")
# Zero-area faces are dropped with a warning; when more than this fraction of a file's faces
# have zero area, its faces are broken (an index layout misread, a collapsed export), and
# rendering what is left would show a fragment without a word, so the file is refused.
DEGENERATE_LIMIT = 0.5


def _material_color(mat) -> np.ndarray | None:
    """Linear RGB of a material's base colour (sRGB uint8 in trimesh), or None."""
    col = getattr(mat, "main_color", None) if mat is not None else None
    if col is None:
        return None
    col = np.asarray(col, dtype=np.float32).reshape(-1)
    if col.size < 3 or not np.isfinite(col[:3]).all():
        return None
    return srgb_to_linear(col[:3] / 255.0)


def _texture_of(geom) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(uv (V, 2), texture (H, W, 3) linear) of a trimesh geometry, when it has them."""
    vis = getattr(geom, "visual", None)
    if vis is None or getattr(vis, "kind", None) != "texture":
        return None, None
    uv = getattr(vis, "uv", None)
    mat = getattr(vis, "material", None)
    img = None
    if mat is not None:
        img = getattr(mat, "image", None)
        if img is None:
            img = getattr(mat, "baseColorTexture", None)
    if uv is None or len(uv) != len(geom.vertices):
        return None, None
    uv = np.asarray(uv, np.float32)
    if not np.isfinite(uv).all():
        return None, None
    if img is None:
        return uv, None
    arr = np.asarray(img.convert("RGB"), dtype=np.float32) / 255.0
    return uv, srgb_to_linear(arr)


def _vertex_colors_of(geom) -> np.ndarray | None:
    vis = getattr(geom, "visual", None)
    if vis is None or getattr(vis, "kind", None) not in ("vertex", "face"):
        return None
    # For face colours trimesh averages the faces around each vertex.
    cols = np.asarray(vis.vertex_colors, dtype=np.float32)
    if cols.ndim != 2 or len(cols) != len(geom.vertices) or cols.shape[1] < 3:
        return None
    return srgb_to_linear(cols[:, :3] / 255.0)


def read_texture(texture: str | Path) -> np.ndarray:
    """(H, W, 3) linear RGB of an sRGB image file given with ``--texture``."""
    img = read_image(texture)
    if img.shape[2] < 3:
        img = np.repeat(img[..., :1], 3, axis=2)
    return srgb_to_linear(img[..., :3])


def check_obj_references(path: Path) -> None:
    """Fail when an OBJ names a material library, or an MTL a texture, that is not there.

    trimesh quietly puts a 2x2 grey image in place of a missing material, so without this a
    scan whose texture went missing would render grey without a word.
    """
    try:
        with open(path, "rb") as f:
            libs = [line.split(None, 1)[1].decode("utf-8", "replace").strip() for line in f if line.startswith(b"mtllib ")]
    except OSError:
        return  # unreadable files get trimesh's own error below
    for lib in libs:
        mtl = path.parent / lib
        if not mtl.is_file():
            raise InputError(f"{path}: its material library '{lib}' is missing (looked for {mtl})")
        try:
            lines = mtl.read_text(errors="replace").splitlines()
        except OSError as exc:
            raise InputError(f"{mtl}: material library not readable ({exc.strerror})") from None
        for line in lines:
            parts = line.strip().split()
            if parts and parts[0] == "map_Kd" and len(parts) > 1:
                tex = mtl.parent / parts[-1]
                if not tex.is_file():
                    raise InputError(f"{mtl}: texture '{parts[-1]}' is missing (looked for {tex})")


def degenerate_faces(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) bool: the faces whose area is zero, to rounding: twice the area at most 1e-12 of
    the squared bounding-box diagonal (a repeated corner gives exactly 0; three collinear
    corners give rounding noise), so the test is the same in metres or millimetres."""
    tri = verts[faces]
    twice_area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    diag2 = float(np.sum(np.ptp(verts, axis=0) ** 2))
    return twice_area <= 1e-12 * diag2


def load_meshes(path: str | Path, texture: str | Path | np.ndarray | None = None, name: str = "mesh") -> list[RenderMesh]:
    """Load every triangle mesh in a file, in the file's own units and axes.

    Args:
        path: a mesh file trimesh reads.
        texture: an image (path, or (H, W, 3) linear RGB array) that replaces the file's texture
            (the mesh needs uv coordinates).
    Zero-area faces are dropped with a warning, unless they are more than
    :data:`DEGENERATE_LIMIT` of all faces.

    Raises:
        InputError: missing, unreadable or empty file; no faces; NaN or infinite vertices;
            face indices out of range; mostly zero-area faces; bad texture.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: mesh file not found")
    if not path.is_file():
        raise InputError(f"{path}: is a folder, not a mesh file")
    # Read the texture first: a bad --texture fails before the (slower) mesh parse.
    override = None
    if texture is not None:
        override = read_texture(texture) if not isinstance(texture, np.ndarray) else np.asarray(texture, np.float32)

    if path.suffix.lower() == ".obj" and override is None:
        check_obj_references(path)

    import trimesh

    try:
        loaded = trimesh.load(path, process=False, force=None)
    except Exception as exc:  # trimesh raises many types for corrupt files
        msg = str(exc).splitlines()[0][:200] if str(exc) else ""
        if isinstance(exc, IndexError):  # trimesh's OBJ reader indexes the vertex list with the faces
            raise InputError(f"{path}: face indices out of range: a face refers to a vertex that is not in the file ({msg})") from None
        raise InputError(f"{path}: not a readable mesh ({exc.__class__.__name__}: {msg})") from None
    if isinstance(loaded, trimesh.Scene):
        geoms = []
        try:
            for node in loaded.graph.nodes_geometry:
                transform, gname = loaded.graph[node]
                g = loaded.geometry[gname].copy()
                g.apply_transform(transform)
                geoms.append(g)
        except Exception as exc:  # a broken scene graph in a GLB/GLTF
            raise InputError(f"{path}: not a readable mesh (bad scene graph: {exc.__class__.__name__}: {exc})") from None
    else:
        geoms = [loaded]
    others = [g for g in geoms if not isinstance(g, trimesh.Trimesh)]
    geoms = [g for g in geoms if isinstance(g, trimesh.Trimesh)]
    if not geoms:
        what = f" (only {', '.join(sorted({type(g).__name__ for g in others}))})" if others else ""
        raise InputError(f"{path}: contains no triangle mesh{what}")
    checked = []
    for g in geoms:
        verts = np.asarray(g.vertices, dtype=np.float64)
        faces = np.asarray(g.faces, dtype=np.int64)
        if len(faces) == 0 or len(verts) == 0:
            raise InputError(f"{path}: mesh has no faces")
        # Renders hold vertices in float32: 1e39 is as infinite there as inf.
        with np.errstate(over="ignore"):
            bad = np.flatnonzero(~np.isfinite(verts.astype(np.float32)).all(1))
        if len(bad):
            raise InputError(f"{path}: vertices contain NaN or infinite values ({len(bad)} of {len(verts)}, "
                             f"the first is vertex {bad[0]}: {verts[bad[0]].tolist()})")
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise InputError(f"{path}: faces are not triangles (shape {faces.shape})")
        out = np.flatnonzero(((faces < 0) | (faces >= len(verts))).any(1))
        if len(out):
            raise InputError(f"{path}: face indices out of range: face {out[0]} is {faces[out[0]].tolist()} but the mesh "
                             f"has {len(verts)} vertices (0-{len(verts) - 1}; {len(out)} such faces)")
        checked.append((g, verts, faces, degenerate_faces(verts, faces)))
    n_deg = sum(int(d.sum()) for *_, d in checked)
    n_all = sum(len(f) for _, _, f, _ in checked)
    if n_deg > DEGENERATE_LIMIT * n_all:
        raise InputError(f"{path}: {n_deg} of {n_all} faces have zero area (repeated or collinear corners); "
                         "that is no surface to render or register")
    if n_deg:
        # Scanners and decimation leave a few slivers; they cover nothing and their normals are
        # undefined (NaN in shading and in closest-point queries), so they go.
        log.warning("%s: dropping %d of %d faces with zero area (repeated or collinear corners)", path, n_deg, n_all)
    meshes = []
    for i, (g, verts, faces, deg) in enumerate(checked):
        faces = faces[~deg]
        if not len(faces):
            continue  # a part made only of slivers (counted in the warning above)
        uv, tex = _texture_of(g)
        if override is not None:
            if uv is None:
                raise InputError(f"{path}: --texture needs a mesh with uv coordinates, and this one has none")
            tex = override
        colors = _vertex_colors_of(g) if tex is None else None
        albedo = None
        if tex is None and colors is None:
            albedo = _material_color(getattr(getattr(g, "visual", None), "material", None))
        mname = f"{name}_{i}" if len(geoms) > 1 else name
        extra = {"albedo": tuple(float(a) for a in albedo)} if albedo is not None else {}
        meshes.append(RenderMesh(verts, faces, uv=uv, texture=tex, vertex_colors=colors, name=mname, **extra))
    return meshes


def bounds(meshes: list[RenderMesh]) -> tuple[np.ndarray, np.ndarray]:
    """(lo (3,), hi (3,)) axis-aligned bounds of the meshes."""
    lo = np.min([m.vertices.min(0) for m in meshes], axis=0)
    hi = np.max([m.vertices.max(0) for m in meshes], axis=0)
    return lo, hi


def obj_bytes(vertices, faces, uv=None, uv_faces=None, *, comment: str = "diffav mesh", mtl: str | None = None,
              material: str | None = None) -> bytes:
    """An OBJ file: ``v`` (6 decimals), then with ``uv`` (T, 2) and ``uv_faces`` (F, 3) ``vt`` and
    ``f v/vt`` triangles whose texture coordinates are indexed apart from the vertices (as OBJ
    allows, so a UV seam needs no split vertices), else ``f v`` triangles; 1-based.

    Args:
        vertices: (V, 3); faces: (F, 3) 0-based vertex indices.
        comment: the first line's text, after ``# ``.
        mtl: the material library to name (``mtllib``), and ``material`` the material to use
            from it (``usemtl``; default: the library's stem); None: no material.
    """
    v = np.asarray(vertices, np.float64)
    head = f"# {comment}\n"
    if mtl is not None:
        head += f"mtllib {mtl}\nusemtl {material or Path(mtl).stem}\n"
    # One %-format over a flat tuple is about 10x faster than np.savetxt.
    parts = [head, ("v %.6f %.6f %.6f\n" * len(v)) % tuple(v.ravel())]
    if uv is not None:
        t = np.asarray(uv, np.float64)
        f = np.stack([np.asarray(faces) + 1, np.asarray(uv_faces) + 1], axis=2).reshape(-1, 6)
        parts += [("vt %.6f %.6f\n" * len(t)) % tuple(t.ravel()), ("f %d/%d %d/%d %d/%d\n" * len(f)) % tuple(f.ravel().tolist())]
    else:
        f = np.asarray(faces) + 1
        parts.append(("f %d %d %d\n" * len(f)) % tuple(f.ravel().tolist()))
    return "".join(parts).encode()


def mtl_bytes(material: str, texture: str) -> bytes:
    """A diffuse-only material (Kd 1, so viewers show the texture as it is) that names ``texture``."""
    return f"newmtl {material}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\nmap_Kd {texture}\n".encode()


def write_obj(path: str | Path, vertices, faces, uv=None, uv_faces=None, texture8: np.ndarray | None = None, *,
              comment: str = "diffav mesh", material: str | None = None) -> dict[str, Path]:
    """Write ``path`` (.obj) and, with ``texture8``, its ``.mtl`` and ``.png`` beside it (same
    stem), atomically as a set: the files are written into a temporary folder beside the target
    and then moved in, the OBJ last, so a reader that finds the OBJ also finds the material and
    texture it names, and a killed write leaves no half-written file under a final name.

    Args:
        vertices, faces, uv, uv_faces: as :func:`obj_bytes` (the texture needs ``uv``).
        texture8: (H, W, 3) uint8 sRGB texture, or None (an OBJ alone, naming no material).
        comment: the OBJ's first line. material: the material's name (default: the file's stem).

    Returns:
        the paths written, by kind (``png``, ``mtl``, ``obj``), in the order they were moved in.
    """
    path = Path(path)
    stem = path.stem or "mesh"
    if texture8 is None:
        return {"obj": write_bytes(path.with_suffix(".obj"), obj_bytes(vertices, faces, uv, uv_faces, comment=comment))}
    if uv is None:
        raise ValueError("write_obj: a texture needs texture coordinates (uv, uv_faces)")
    material = material or stem
    final = {"png": path.with_suffix(".png"), "mtl": path.with_suffix(".mtl"), "obj": path.with_suffix(".obj")}
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{stem}.obj."))
    try:
        write_png(tmp / final["png"].name, texture8)
        write_bytes(tmp / final["mtl"].name, mtl_bytes(material, final["png"].name))
        write_bytes(tmp / final["obj"].name, obj_bytes(vertices, faces, uv, uv_faces, comment=comment, mtl=final["mtl"].name, material=material))
        for kind in ("png", "mtl", "obj"):  # the OBJ last: it is what readers look for
            os.replace(tmp / final[kind].name, final[kind])
    finally:
        with contextlib.suppress(FileNotFoundError):
            shutil.rmtree(tmp)
    return final
