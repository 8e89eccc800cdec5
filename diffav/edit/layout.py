"""Textures in other UV layouts: an avatar's maps baked into the layout of another mesh that lies
on the avatar's surface (an SMPL template a licence holder owns, the DensePose atlas, a re-UV'd
copy of Anny), and a texture made in such a layout brought onto the avatar.

Both directions are one closest-surface correspondence. For each texel of the layout being
filled: its 3D point on that layout's mesh (the UV raster of its faces, barycentric), the closest
point on the other mesh (:class:`~diffav.registration.closest.MeshQuery`, faces whose normal
disagrees passed over), that point's UV in the other layout (its barycentrics), and the other
layout's map sampled there (bilinear for colour, nearest for labels).

Nothing is invented silently. A texel the layout does not cover, or whose closest point lies
farther than ``max_distance``, takes no value from the other layout: on export it stays black
(label 0) and is marked in ``coverage.png``; on import it keeps the avatar's own texture, and
the report says how many did. Only a gutter of :data:`GUTTER` texels outside the layout's
islands is filled from the nearest baked texel, so bilinear lookups at an island's border never
blend in black; the report counts it.

Files: export writes ``texture.png``, ``segmentation.png``, ``coverage.png`` (255 baked, 128 on
the layout but too far from the avatar, 0 off the layout), ``layout.json`` and ``layout.obj`` /
``.mtl`` (the target mesh naming texture.png). Import writes an avatar folder of the kind
``diffav avatar`` writes (so ``diffav edit``, ``diffav view`` and the export still work) plus
``import.json`` and ``coverage.png``. Either is written into a temporary folder beside ``out``
and renamed into place.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from diffav.edit.folder import AvatarMaps, read_avatar
from diffav.edit.layout_mesh import LayoutMesh, read_layout_mesh
from diffav.errors import InputError
from diffav.io.atomic import check_writable_dir, write_bytes, write_json
from diffav.io.images import read_image, to_uint8, write_png
from diffav.io.mesh import mtl_bytes, obj_bytes
from diffav.photo.pipeline import write_outputs
from diffav.registration.bake import texel_surface
from diffav.registration.closest import MeshQuery

# Texels whose closest point on the other mesh is farther than this take nothing from it (metres).
MAX_DISTANCE = 0.03
# A layout with fewer texels than this within MAX_DISTANCE does not lie on the body: refused.
MIN_COVERAGE = 0.5
# Texels outside a layout's islands filled from the nearest baked texel (at 1024², scaled).
GUTTER = 4
# Texture sides accepted (texels).
MIN_SIZE, MAX_SIZE = 16, 8192
# Faces whose normal points away from the query texel's (dot below this) are passed over.
MIN_NORMAL_DOT = 0.2
POSES = ("fitted", "rest")


# ------------------------------------------------------------------------------ correspondence


@dataclass
class Correspondence:
    """Where the texels of layout A land in layout B (N = texels of A's layout, row-major).

    Attributes:
        mask: (H, W) bool texels covered by A's UV faces.
        face: (N,) int64 A's face under each texel.
        uv: (N, 2) float64 B's texture coordinates at each texel's closest point on B's mesh.
        distance: (N,) float64 distance from the texel's point on A's mesh to B's mesh, metres.
    """

    mask: np.ndarray
    face: np.ndarray
    uv: np.ndarray
    distance: np.ndarray

    @property
    def in_map(self) -> np.ndarray:
        """(N,) bool texels whose point in B's layout lies in B's map (u, v in [0, 1]): outside
        it a lookup would read B's border texels, not B's texture there."""
        return ((self.uv >= 0.0) & (self.uv <= 1.0)).all(1)

    def ok(self, max_distance: float) -> np.ndarray:
        """(N,) bool texels that take B's values: within ``max_distance`` metres of B's mesh, at
        a point inside B's map."""
        return (self.distance <= max_distance) & self.in_map

    def near(self, max_distance: float) -> np.ndarray:
        """(H, W) bool: :meth:`ok` as a map (False off A's layout)."""
        out = np.zeros(self.mask.shape, bool)
        out[self.mask] = self.ok(max_distance)
        return out


def correspond(a: LayoutMesh, b: LayoutMesh, resolution: int, query=None) -> Correspondence:
    """:class:`Correspondence` of A's layout at ``resolution``² into B's (see the module docstring).

    Args:
        query: a :class:`~diffav.registration.closest.MeshQuery` on B's mesh, when one is built.
    """
    from diffav.uv import surface_uv

    raster, points, normals = texel_surface(a.vertices, a.faces, a.uv, a.uv_faces, int(resolution))
    q = query or MeshQuery(b.vertices, b.faces)
    hit = q.query(points, normals, min_dot=MIN_NORMAL_DOT)
    uv = surface_uv(hit.face, hit.barycentric, b.uv, b.uv_faces)
    return Correspondence(np.asarray(raster.mask).copy(), np.asarray(raster.face_index)[raster.mask], uv, hit.distance)


def sample_texels(corr: Correspondence, texture: np.ndarray | None = None, labels: np.ndarray | None = None):
    """B's maps sampled at the texels of A's layout.

    Args:
        texture: (h, w, 3) float32 sRGB in [0, 1] in B's layout (bilinear). labels: (h', w') int
            in B's layout (nearest).

    Returns:
        (texture (N, 3) float32 or None, labels (N,) int64 or None), in ``corr.mask`` order.
    """
    from diffav.uv import sample_uv_map

    tex = None if texture is None else np.clip(sample_uv_map(np.asarray(texture, np.float32), corr.uv, "bilinear"), 0, 1).astype(np.float32)
    lab = None if labels is None else np.rint(sample_uv_map(np.asarray(labels, np.float32), corr.uv, "nearest")).astype(np.int64)
    return tex, lab


def with_gutter(uv_map: np.ndarray, mesh: LayoutMesh, pixels: int = 2) -> np.ndarray:
    """``uv_map`` (H, W[, C]) in ``mesh``'s layout with the texels off its layout within
    ``pixels`` of it set from their nearest layout texel: a lookup at an island's border (a
    nearest label, a bilinear colour) then never reads what lies off the layout."""
    from diffav.uv import dilate_map, rasterize_uv

    mask = np.asarray(rasterize_uv(mesh.uv, mesh.uv_faces, uv_map.shape[:2]).mask)
    return np.asarray(dilate_map(np.asarray(uv_map), mask, pixels)) if mask.any() else np.asarray(uv_map)


def distance_stats(distance: np.ndarray) -> dict:
    """{median, p95, max, mean} of distances (metres) in millimetres, 0.01 mm."""
    if distance.size == 0:
        return {"median": None, "p95": None, "max": None, "mean": None}
    d = np.asarray(distance, np.float64) * 1000.0
    return {"median": round(float(np.median(d)), 2), "p95": round(float(np.percentile(d, 95)), 2),
            "max": round(float(d.max()), 2), "mean": round(float(d.mean()), 2)}


def _check_on_body(corr: Correspondence, mesh_path: str, other: str, max_distance: float, min_coverage: float) -> None:
    frac = float((corr.distance <= max_distance).mean()) if corr.distance.size else 0.0
    if corr.distance.size == 0:
        raise InputError(f"{mesh_path}: its UV faces cover no texel of the map (are its texture coordinates in [0, 1]?)")
    if frac < min_coverage:
        raise InputError(
            f"{mesh_path}: does not lie on the avatar's surface ({other}): only {frac:.0%} of its layout's texels "
            f"are within {max_distance * 1000:.0f} mm (median distance {np.median(corr.distance) * 1000:.0f} mm, "
            f"needs {min_coverage:.0%}; --max-distance and --min-coverage set these)")


def _gutter(size: int) -> int:
    return max(1, round(GUTTER * size / 1024))


def _check_size(size: int, what: str) -> int:
    if not MIN_SIZE <= int(size) <= MAX_SIZE:
        raise InputError(f"{what} must be {MIN_SIZE}..{MAX_SIZE} texels, got {size}")
    return int(size)


def _check_limits(max_distance: float, min_coverage: float) -> None:
    if not (np.isfinite(max_distance) and max_distance > 0):
        raise InputError(f"--max-distance must be a positive distance in metres, got {max_distance}")
    if not 0.0 <= min_coverage <= 1.0:
        raise InputError(f"--min-coverage must be a fraction in 0..1, got {min_coverage}")


# ------------------------------------------------------------------------------ the avatar's surface


def avatar_surface(maps: AvatarMaps, pose: str = "fitted", body=None) -> LayoutMesh:
    """The avatar's clothed mesh in Anny's layout: ``avatar.obj`` as written (``"fitted"``: the
    fitted pose) or rebuilt in Anny's rest pose from the maps (``"rest"``: needs the body)."""
    if pose not in POSES:
        raise InputError(f"unknown --pose {pose!r}; choose one of {', '.join(POSES)}")
    folder = Path(maps.source)
    if pose == "fitted":
        obj = folder / "avatar.obj"
        if not obj.is_file():
            raise InputError(f"{folder}: not a complete avatar folder, missing avatar.obj (written by 'diffav avatar')")
        return read_layout_mesh(obj)
    from diffav.body import default_body
    from diffav.edit.writer import build_avatar

    body = body or default_body()
    av = build_avatar(body, maps)
    return LayoutMesh(av.rest_vertices.astype(np.float64), av.faces, av.uv.astype(np.float64), av.uv_faces, f"{folder} (rest pose)")


def _read_texture(path: str | Path) -> np.ndarray:
    """(S, S, 3) float32 sRGB in [0, 1]; InputError for a non-square or out-of-range size."""
    img = read_image(path)
    img = img.repeat(3, -1) if img.shape[-1] == 1 else img[..., :3]
    h, w = img.shape[:2]
    if h != w or not MIN_SIZE <= h <= MAX_SIZE:
        raise InputError(f"{path}: texture is {w}x{h}; a UV texture must be square, {MIN_SIZE}..{MAX_SIZE} texels a side")
    return np.ascontiguousarray(img, np.float32)


# ------------------------------------------------------------------------------ writing


@contextlib.contextmanager
def staged_folder(out: str | Path):
    """Yield an empty temporary folder beside ``out``; on success its files move into ``out``
    (the folder renamed when ``out`` does not exist yet, else file by file, each an atomic rename).
    On failure it is removed and ``out`` is untouched."""
    out = check_writable_dir(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}."))
    try:
        yield tmp
        if not out.exists():
            os.rename(tmp, out)
        else:
            for f in sorted(tmp.iterdir()):
                os.replace(f, out / f.name)
    finally:
        with contextlib.suppress(FileNotFoundError):
            shutil.rmtree(tmp)


def coverage_image(layout: np.ndarray, baked: np.ndarray) -> np.ndarray:
    """(H, W) uint8: 255 baked, 128 on the layout but not baked, 0 off the layout."""
    return np.where(baked, 255, np.where(layout, 128, 0)).astype(np.uint8)


# ------------------------------------------------------------------------------ export


@dataclass
class LayoutExport:
    """The avatar's maps in another layout (S = ``size``).

    Attributes:
        texture: (S, S, 3) float32 sRGB, 0 where not baked (the gutter filled).
        segmentation: (S, S) uint8 labels, 0 where not baked (the gutter filled).
        layout: (S, S) bool texels of the target's layout. baked: (S, S) bool texels that took
            the avatar's values.
        target: the target mesh. report: what ``layout.json`` holds.
    """

    texture: np.ndarray
    segmentation: np.ndarray
    layout: np.ndarray
    baked: np.ndarray
    target: LayoutMesh
    report: dict = field(default_factory=dict)


def export_layout(avatar_dir: str | Path, target: str | Path, size: int = 1024, max_distance: float = MAX_DISTANCE,
                  min_coverage: float = MIN_COVERAGE, pose: str = "fitted") -> LayoutExport:
    """Bake an avatar folder's texture (``avatar.png``) and segmentation into ``target``'s UV
    layout at ``size``², in memory (see the module docstring; :func:`write_layout_export` writes it).

    Raises:
        InputError: a bad avatar folder, target mesh (no UVs, not on the avatar's surface) or option.
    """
    from diffav.uv.raster import nearest_valid

    size = _check_size(size, "--size")
    _check_limits(max_distance, min_coverage)
    if pose not in POSES:
        raise InputError(f"unknown --pose {pose!r}; choose one of {', '.join(POSES)}")
    maps = read_avatar(avatar_dir)
    tgt = read_layout_mesh(target)
    surf = avatar_surface(maps, pose)
    corr = correspond(tgt, surf, size)
    _check_on_body(corr, str(target), surf.path, max_distance, min_coverage)
    near = corr.ok(max_distance)
    tex_n, lab_n = sample_texels(corr, with_gutter(maps.export_texture, surf), with_gutter(maps.segmentation, surf))
    tex = np.zeros((size, size, 3), np.float32)
    seg = np.zeros((size, size), np.uint8)
    baked = corr.near(max_distance)
    tex[baked] = tex_n[near]
    seg[baked] = lab_n[near].astype(np.uint8)
    g = _gutter(size)
    src, fill = nearest_valid(baked, g)
    # Only off-layout texels take gutter values: a layout texel that was too far stays black.
    gutter_texels = fill & ~corr.mask
    tex[gutter_texels] = tex.reshape(-1, 3)[src[gutter_texels]]
    seg[gutter_texels] = seg.ravel()[src[gutter_texels]]
    gutter = int(gutter_texels.sum())
    n_layout = int(corr.mask.sum())
    report = {
        "format": "diffav-layout-export-1",
        "avatar": str(avatar_dir), "target": str(target), "surface": surf.path, "pose": pose,
        "size": size, "max_distance_mm": round(max_distance * 1000, 3),
        "texels": {"layout": n_layout, "baked": int(near.sum()), "too_far": int((~near).sum()),
                   "off_layout": int(size * size - n_layout), "gutter_filled": gutter},
        "covered_fraction": round(float(near.mean()), 6),
        "distance_mm": distance_stats(corr.distance),
        # A face whose UVs lie outside [0, 1], or that holds no texel centre at this size, gets
        # nothing: counted, not dropped silently.
        "target_faces": {"total": len(tgt.faces), "with_texels": int(np.unique(corr.face).size),
                         "without_texels": int(len(tgt.faces) - np.unique(corr.face).size),
                         "uv_outside_unit_square": int((~((tgt.uv[tgt.uv_faces] >= 0) & (tgt.uv[tgt.uv_faces] <= 1)).all((1, 2))).sum())},
        "not_baked": "layout texels farther than max_distance_mm from the avatar are black in texture.png, label 0 "
                     "in segmentation.png and 128 in coverage.png (255 baked, 0 off the layout); off-layout texels "
                     f"within {g} of a baked one hold its values (a gutter for bilinear lookups)",
    }
    return LayoutExport(tex, seg, corr.mask, baked, tgt, report)


def write_layout_export(out: str | Path, result: LayoutExport) -> dict[str, str]:
    """Write :func:`export_layout`'s result into the folder ``out`` (see the module docstring)."""
    names = {"texture": "texture.png", "segmentation": "segmentation.png", "coverage": "coverage.png",
             "report": "layout.json", "obj": "layout.obj", "mtl": "layout.mtl"}
    with staged_folder(out) as tmp:
        write_png(tmp / names["texture"], to_uint8(result.texture))
        write_png(tmp / names["segmentation"], result.segmentation)
        write_png(tmp / names["coverage"], coverage_image(result.layout, result.baked))
        t = result.target
        write_bytes(tmp / names["mtl"], mtl_bytes("layout", names["texture"]))
        write_bytes(tmp / names["obj"], obj_bytes(t.vertices, t.faces, t.uv, t.uv_faces, comment="diffav avatar",
                                                  mtl=names["mtl"], material="layout"))
        write_json(tmp / names["report"], {**result.report, "files": names})
    return {k: str(Path(out) / v) for k, v in names.items()}


# ------------------------------------------------------------------------------ import


@dataclass
class TextureImport:
    """A texture from another layout on an avatar.

    Attributes:
        maps: the avatar's maps with the new texture (``texture`` at R, ``export_texture`` at T,
            and the partial texture where the completion saw the body).
        layout: (T, T) bool texels of Anny's layout. imported: (T, T) bool texels that took the
            new texture (the rest kept the avatar's own).
        report: what ``import.json`` holds.
    """

    maps: AvatarMaps
    layout: np.ndarray
    imported: np.ndarray
    report: dict = field(default_factory=dict)


def _imported_map(own: np.ndarray, corr: Correspondence, texture: np.ndarray, max_distance: float):
    """(own with the near layout texels replaced by ``texture`` sampled there, near (H, W) bool);
    off-layout texels within the gutter re-filled from the layout."""
    from diffav.uv import dilate_map

    new, _ = sample_texels(corr, texture)
    near = corr.ok(max_distance)
    out = np.array(own, np.float32)
    full = corr.near(max_distance)
    out[full] = new[near]
    g = _gutter(own.shape[0])
    out = np.where(corr.mask[..., None], out, dilate_map(out, corr.mask, g))
    return out.astype(np.float32), full


def import_texture(texture: str | Path, source: str | Path, avatar_dir: str | Path, max_distance: float = MAX_DISTANCE,
                   min_coverage: float = MIN_COVERAGE, pose: str = "fitted", body=None) -> TextureImport:
    """Bring ``texture`` (in ``source``'s UV layout) onto an avatar (see the module docstring).

    Both of the avatar's textures are filled: ``texture.png`` at R and ``avatar.png`` at T, each
    from its own correspondence. The labels stay the avatar's.

    Raises:
        InputError: a bad avatar folder, source mesh (no UVs, not on the avatar's surface),
            texture (unreadable, not square, size out of range) or option.
    """
    _check_limits(max_distance, min_coverage)
    if pose not in POSES:
        raise InputError(f"unknown --pose {pose!r}; choose one of {', '.join(POSES)}")
    maps = read_avatar(avatar_dir)
    src = read_layout_mesh(source)
    tex = with_gutter(_read_texture(texture), src)
    surf = avatar_surface(maps, pose, body)

    q = MeshQuery(src.vertices, src.faces)
    t = maps.export_texture.shape[0]
    corr_t = correspond(surf, src, t, q)
    _check_on_body(corr_t, str(source), surf.path, max_distance, min_coverage)
    big, imported = _imported_map(maps.export_texture, corr_t, tex, max_distance)
    corr_r = correspond(surf, src, maps.uv_res, q)
    small, imported_r = _imported_map(maps.texture, corr_r, tex, max_distance)
    # As texture.png and avatar.png store them: 8 bits.
    big = np.round(big * 255).astype(np.float32) / 255
    small = np.round(small * 255).astype(np.float32) / 255
    # What the completion saw is now the imported texture, so an edit completes from it.
    ptex = np.where((maps.visibility & imported_r)[..., None], small, maps.partial_texture).astype(np.float32)
    new = maps.replaced(texture=small, export_texture=big, partial_texture=ptex)
    near = corr_t.ok(max_distance)
    report = {
        "format": "diffav-texture-import-1",
        "texture": str(texture), "source": str(source), "avatar": str(avatar_dir), "surface": surf.path, "pose": pose,
        "texture_size": int(tex.shape[0]), "avatar_texture_size": t, "uv_res": maps.uv_res,
        "max_distance_mm": round(max_distance * 1000, 3),
        "texels": {"layout": int(corr_t.mask.sum()), "imported": int(near.sum()), "kept": int((~near).sum()),
                   "too_far": int((corr_t.distance > max_distance).sum()), "outside_source_map": int((~corr_t.in_map).sum()),
                   "layout_uv_res": int(corr_r.mask.sum()), "imported_uv_res": int(imported_r.sum())},
        "covered_fraction": round(float(near.mean()), 6),
        "distance_mm": distance_stats(corr_t.distance),
        "kept_texels": "layout texels farther than max_distance_mm from the source mesh, or whose closest point's texture "
                       "coordinates lie outside [0, 1] in the source layout, keep the avatar's own texture "
                       "(128 in coverage.png; 255 imported, 0 off the layout); the segmentation and displacement are the avatar's",
    }
    return TextureImport(new, corr_t.mask, imported, report)


def write_imported_avatar(out: str | Path, result: TextureImport, body=None) -> dict[str, str]:
    """Write :func:`import_texture`'s result as an avatar folder ``out`` (the files ``diffav
    avatar`` writes, with a rigged GLB), plus ``import.json`` and ``coverage.png``."""
    from diffav.body import default_body
    from diffav.edit.writer import build_avatar, completion_of, partial_of

    body = body or default_body()
    maps = result.maps
    avatar = build_avatar(body, maps)
    with staged_folder(out) as tmp:
        paths = write_outputs(tmp, avatar, completion_of(maps), partial_of(maps), maps.fit)
        paths["coverage"] = write_png(tmp / "coverage.png", coverage_image(result.layout, result.imported))
        paths["report"] = write_json(tmp / "import.json", result.report)
    return {k: str(Path(out) / Path(v).name) for k, v in paths.items()}
