"""Writing an avatar: binary glTF (one file, PBR base colour texture) and OBJ + MTL + PNG.

Both are atomic. The GLB is written to a temporary file and renamed. The OBJ's three files are
written into a temporary folder beside the target and then moved in, the OBJ last: a reader that
finds ``avatar.obj`` also finds the material and texture it names, and a killed export leaves no
half-written file under a final name.

The GLB holds the seam-split mesh (:func:`~diffav.avatar.assemble.avatar_render_mesh`): glTF
stores one uv per vertex, and doing the split here fixes the vertex count a viewer will see
(trimesh would otherwise split or merge at seams on its own terms). The OBJ keeps the body's own
topology, with texture coordinates indexed separately, as OBJ allows.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from diffav.avatar.assemble import Avatar, avatar_render_mesh


def glb_bytes(avatar: Avatar, name: str = "avatar") -> bytes:
    """The avatar as a binary glTF: seam-split vertices, uv, the texture as baseColorTexture
    (sRGB, as glTF wants it), non-metallic and fully rough (the texture is all there is)."""
    import trimesh
    from PIL import Image

    mesh, _ = avatar_render_mesh(avatar, name)
    material = trimesh.visual.material.PBRMaterial(
        name=f"{name}_material",
        baseColorTexture=Image.fromarray(avatar.texture8),
        metallicFactor=0.0,
        roughnessFactor=1.0,
        doubleSided=True,
    )
    visual = trimesh.visual.TextureVisuals(uv=mesh.uv, material=material)
    tm = trimesh.Trimesh(vertices=mesh.vertices, faces=mesh.faces, visual=visual, process=False)
    return trimesh.Scene({name: tm}).export(file_type="glb")


def export_glb(avatar: Avatar, path: str | Path) -> Path:
    """Write the avatar to ``path`` (.glb) atomically."""
    from diffav.io.atomic import write_bytes

    return write_bytes(path, glb_bytes(avatar, Path(path).stem or "avatar"))


def obj_text(vertices: np.ndarray, uv: np.ndarray, faces: np.ndarray, uv_faces: np.ndarray, mtl: str, material: str) -> bytes:
    """An OBJ file: ``v`` (metres, 6 decimals), ``vt``, and ``f v/vt`` triangles (1-based)."""
    v = np.asarray(vertices, np.float64)
    t = np.asarray(uv, np.float64)
    f = np.stack([np.asarray(faces) + 1, np.asarray(uv_faces) + 1], axis=2).reshape(-1, 6)
    # One %-format over a flat tuple is about 10x faster than np.savetxt.
    return "".join([
        f"# diffav avatar\nmtllib {mtl}\nusemtl {material}\n",
        ("v %.6f %.6f %.6f\n" * len(v)) % tuple(v.ravel()),
        ("vt %.6f %.6f\n" * len(t)) % tuple(t.ravel()),
        ("f %d/%d %d/%d %d/%d\n" * len(f)) % tuple(f.ravel().tolist()),
    ]).encode()


def mtl_text(material: str, texture: str) -> bytes:
    """A diffuse-only material (Kd 1, so viewers show the texture as is) that names ``texture``."""
    return f"newmtl {material}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\nmap_Kd {texture}\n".encode()


def export_obj(avatar: Avatar, path: str | Path) -> dict[str, Path]:
    """Write ``path`` (.obj) with its ``.mtl`` and ``.png`` beside it (same stem), atomically
    as a set (see the module docstring). Returns the three paths by kind (obj, mtl, png)."""
    from diffav.io.atomic import write_bytes
    from diffav.io.images import write_png

    path = Path(path)
    stem = path.stem or "avatar"
    final = {"png": path.with_suffix(".png"), "mtl": path.with_suffix(".mtl"), "obj": path.with_suffix(".obj")}
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{stem}.obj."))
    try:
        write_png(tmp / final["png"].name, avatar.texture8)
        write_bytes(tmp / final["mtl"].name, mtl_text(stem, final["png"].name))
        write_bytes(tmp / final["obj"].name, obj_text(avatar.vertices, avatar.uv, avatar.faces, avatar.uv_faces, final["mtl"].name, stem))
        for kind in ("png", "mtl", "obj"):  # the OBJ last: it is what readers look for
            os.replace(tmp / final[kind].name, final[kind])
    finally:
        with contextlib.suppress(FileNotFoundError):
            shutil.rmtree(tmp)
    return final
