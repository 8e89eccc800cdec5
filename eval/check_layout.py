"""Checks of the layout transfer (issue 24, item 4: ``diffav export --layout`` and ``diffav
import-texture``) on avatar folders written by ``diffav avatar``, ``diffav demo`` or ``diffav edit``.
For each folder:

- **round trip**: ``avatar.obj`` re-UV'd by xatlas (its own surface, a new layout); the avatar's
  maps exported into that layout at each ``--sizes`` side, then imported back; the PSNR of the
  texture that comes back against ``avatar.png`` over the covered texels (target >= 35 dB), and
  the wall time of each export and import;
- **render**: a texture made in the xatlas layout (a smooth pattern of 3D position), imported;
  the avatar rendered next to the xatlas mesh wearing it, same camera, front and back, median
  ΔE00 over the pixels both cover (target <= 1); and, as the floor that rendering and the
  avatar's texture size set, the same for the pattern baked straight into Anny's layout;
- **another mesh near the surface**: the avatar's body without its clothing offsets (what a body
  model fitted to the avatar would be), as an export target in Anny's own layout: the coverage
  within --max-distance and the distance statistics.

    .venv/bin/python eval/check_layout.py AVATAR_DIR [AVATAR_DIR ...] [--sizes 1024 2048]
        [--res 256] [--spp 64] [--out eval_out/check_layout] [--bench BENCHMARKS.md] [--no-bench]

Maps, renders and check_layout.json go to --out.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "eval"))

from bench_render import append_section, machine, section_text


def pattern(p: np.ndarray) -> np.ndarray:
    """(N, 3) sRGB colours of 3D points (metres), smooth over tens of centimetres."""
    return (0.5 + 0.35 * np.stack([np.sin(9 * p[:, 0] + 2 * p[:, 1]), np.sin(7 * p[:, 1] - 3 * p[:, 2]),
                                   np.sin(11 * p[:, 2] + 4 * p[:, 0])], 1)).astype(np.float32)


def xatlas_copy(obj: Path, out: Path, resolution: int) -> tuple[Path, float, int]:
    """``obj`` with a new UV layout made by xatlas; (path, seconds, charts)."""
    import xatlas

    from diffav.edit.layout import read_layout_mesh
    from diffav.io.mesh import obj_bytes

    m = read_layout_mesh(obj)
    t0 = time.perf_counter()
    atlas = xatlas.Atlas()
    atlas.add_mesh(m.vertices.astype(np.float32), m.faces.astype(np.uint32))
    pack = xatlas.PackOptions()
    pack.resolution, pack.padding = resolution, 2
    atlas.generate(xatlas.ChartOptions(), pack)
    seconds = time.perf_counter() - t0
    vmap, idx, uv = atlas[0]
    out.write_bytes(obj_bytes(m.vertices[vmap], idx, uv, idx, comment="diffav avatar", mtl="none.mtl", material="xatlas"))
    return out, seconds, int(atlas.chart_count)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(-10 * np.log10(np.mean((np.asarray(a, np.float64) - b) ** 2)))


def median_de(a: np.ndarray, b: np.ndarray) -> float:
    import torch

    from diffav.core.colour import delta_e_ciede2000, srgb_to_lab

    return float(delta_e_ciede2000(srgb_to_lab(torch.from_numpy(a.astype(np.float64))),
                                   srgb_to_lab(torch.from_numpy(b.astype(np.float64)))).median())


def render_check(folder: Path, xa: Path, size: int, out: Path, res: int, spp: int, body) -> dict:
    from dataclasses import replace

    from diffav.avatar.assemble import avatar_render_mesh
    from diffav.avatar.rerender import lit_scene, render_view
    from diffav.body.posing import facing_yaw
    from diffav.core.mesh import body_render_mesh
    from diffav.edit.folder import read_avatar
    from diffav.edit.layout import import_texture, read_layout_mesh
    from diffav.edit.writer import build_avatar
    from diffav.io.images import srgb_to_linear, to_uint8, write_png
    from diffav.registration.bake import texel_surface
    from diffav.render.camera import orbit_camera
    from diffav.render.framing import framing
    from diffav.uv import dilate_map

    src = read_layout_mesh(xa)
    raster, pts, _ = texel_surface(src.vertices, src.faces, src.uv, src.uv_faces, size)
    tex = np.zeros((size, size, 3), np.float32)
    tex[raster.mask] = pattern(pts)
    tex8 = to_uint8(np.asarray(dilate_map(tex, raster.mask, 4), np.float32))
    write_png(out / "pattern.png", tex8)
    t0 = time.perf_counter()
    res_imp = import_texture(out / "pattern.png", xa, folder, body=body)
    t_import = time.perf_counter() - t0
    maps = read_avatar(folder)
    av = build_avatar(body, res_imp.maps)
    surf = read_layout_mesh(folder / "avatar.obj")
    t = maps.export_texture.shape[0]
    own_r, own_pts, _ = texel_surface(surf.vertices, surf.faces, surf.uv, surf.uv_faces, t)
    texel_de = median_de(res_imp.maps.export_texture[own_r.mask], pattern(own_pts))
    direct = np.zeros((t, t, 3), np.float32)
    direct[own_r.mask] = pattern(own_pts)
    direct = to_uint8(np.asarray(dilate_map(direct, own_r.mask, 4), np.float32)).astype(np.float32) / 255
    meshes = {"imported": avatar_render_mesh(av, "imported")[0],
              "direct": avatar_render_mesh(replace(av, texture=direct), "direct")[0],
              "xatlas": body_render_mesh(src.vertices, src.faces, src.uv, src.uv_faces,
                                         texture=srgb_to_linear(tex8.astype(np.float32) / 255), name="xatlas")[0]}
    rig = framing(av.vertices.min(0) - 0.03, av.vertices.max(0) + 0.03, fov=40.0)
    yaw0 = facing_yaw(av.pose[0])
    rec = {"import_s": round(t_import, 2), "texel_de00_median": round(texel_de, 3), "views": {}}
    for name, yaw in (("front", 0.0), ("back", np.pi)):
        cam = orbit_camera(yaw0 + yaw, res, res, rig, name)
        views = {k: render_view(lit_scene([m], cam, spp=spp), cam, spp) for k, m in meshes.items()}
        both = views["imported"].mask & views["xatlas"].mask
        rec["views"][name] = {"imported": round(median_de(views["imported"].srgb[both], views["xatlas"].srgb[both]), 3),
                              "direct": round(median_de(views["direct"].srgb[both], views["xatlas"].srgb[both]), 3),
                              "pixels": int(both.sum())}
        write_png(out / f"render_{name}.png", np.concatenate([to_uint8(views[k].srgb) for k in ("imported", "xatlas")], 1))
    return rec


def near_body_check(folder: Path, out: Path, size: int, body) -> dict:
    """The avatar's body without its clothing offsets as an export target (Anny's layout)."""
    from diffav.edit.folder import read_avatar
    from diffav.edit.layout import export_layout
    from diffav.edit.writer import build_avatar
    from diffav.io.mesh import obj_bytes

    maps = read_avatar(folder)
    naked = build_avatar(body, maps.replaced(displacement=np.zeros_like(maps.displacement)))
    target = out / "unclothed.obj"
    target.write_bytes(obj_bytes(naked.vertices, naked.faces, naked.uv, naked.uv_faces, comment="diffav avatar", mtl="none.mtl",
                                     material="unclothed"))
    ex = export_layout(folder, target, size=size, min_coverage=0.0)
    return {"covered_fraction": ex.report["covered_fraction"], "distance_mm": ex.report["distance_mm"],
            "max_distance_mm": ex.report["max_distance_mm"], "texels": ex.report["texels"]}


def check(folder: Path, out: Path, sizes: list[int], res: int, spp: int, body) -> dict:
    from diffav.edit.folder import read_avatar
    from diffav.edit.layout import export_layout, import_texture, write_layout_export

    out.mkdir(parents=True, exist_ok=True)
    xa, xa_s, charts = xatlas_copy(folder / "avatar.obj", out / "xatlas.obj", max(sizes))
    own = read_avatar(folder)
    rec = {"avatar": str(folder), "avatar_texture": own.export_texture.shape[0], "uv_res": own.uv_res,
           "xatlas_s": round(xa_s, 2), "xatlas_charts": charts, "round_trip": {}}
    for s in sizes:
        t0 = time.perf_counter()
        ex = export_layout(folder, xa, size=s)
        t_export = time.perf_counter() - t0
        paths = write_layout_export(out / f"export_{s}", ex)
        t0 = time.perf_counter()
        back = import_texture(paths["texture"], xa, folder, body=body)
        t_import = time.perf_counter() - t0
        cov = back.imported
        rec["round_trip"][s] = {"psnr_db": round(psnr(back.maps.export_texture[cov], own.export_texture[cov]), 2),
                                "texels": int(cov.sum()), "export_s": round(t_export, 2), "import_s": round(t_import, 2),
                                "export_covered": ex.report["covered_fraction"], "export_distance_mm": ex.report["distance_mm"]}
    rec["render"] = render_check(folder, xa, max(sizes), out, res, spp, body)
    rec["unclothed_target"] = near_body_check(folder, out, max(sizes), body)
    return rec


def rows_of(name: str, rec: dict, res: int, spp: int) -> list[list]:
    t = rec["avatar_texture"]
    rows = []
    for s, r in rec["round_trip"].items():
        rows.append([f"layout round trip, {name}", f"avatar.png {t}² -> xatlas {s}² ({rec['xatlas_charts']} charts) -> Anny",
                     f"{r['psnr_db']:.1f} dB over {r['texels']} texels; export {r['export_s']:.1f} s, import {r['import_s']:.1f} s wall",
                     ">= 35 dB", "yes" if r["psnr_db"] >= 35 else "no"])
    v = rec["render"]["views"]
    worst = max(v["front"]["imported"], v["back"]["imported"])
    rows.append([f"imported texture rendered, {name}", f"xatlas {max(rec['round_trip'])}² pattern -> avatar.png {t}²; {res}², {spp} spp",
                 (f"median dE00 front {v['front']['imported']:.2f}, back {v['back']['imported']:.2f} (pattern baked straight "
                 f"into Anny's layout: {v['front']['direct']:.2f}, {v['back']['direct']:.2f}); texels {rec['render']['texel_de00_median']:.2f}"),
                 "<= 1", "yes" if worst <= 1 else "no"])
    u = rec["unclothed_target"]
    rows.append([f"unclothed body as target, {name}", f"the avatar's body without clothing offsets, Anny's layout {max(rec['round_trip'])}²",
                 (f"{u['covered_fraction']:.1%} within {u['max_distance_mm']:g} mm; distance median {u['distance_mm']['median']} mm, "
                 f"p95 {u['distance_mm']['p95']} mm, max {u['distance_mm']['max']} mm"), "", ""])
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("avatars", nargs="+", help="avatar folders")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1024, 2048], help="sides of the xatlas maps")
    ap.add_argument("--res", type=int, default=256, help="render side, pixels")
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--out", default=str(ROOT / "eval_out" / "check_layout"))
    ap.add_argument("--bench", default=str(ROOT / "BENCHMARKS.md"))
    ap.add_argument("--no-bench", action="store_true", help="do not append a section to --bench")
    args = ap.parse_args()

    import diffav
    from diffav.body import default_body

    diffav.set_backend()
    body = default_body()
    out = Path(args.out)
    records, rows = {}, []
    for i, folder in enumerate(map(Path, args.avatars)):
        name = folder.name or f"avatar_{i}"
        if not (folder / "avatar.obj").is_file():
            print(f"check_layout: {folder}: no avatar.obj", file=sys.stderr)
            return 2
        records[name] = rec = check(folder, out / f"{i:02d}_{name}", args.sizes, args.res, args.spp, body)
        for r in rows_of(name, rec, args.res, args.spp):
            rows.append(r)
            print(" | ".join(map(str, r)))
    out.mkdir(parents=True, exist_ok=True)
    (out / "check_layout.json").write_text(json.dumps(records, indent=1))
    if not args.no_bench:
        load = os.getloadavg()[0]
        notes = [f"Machine: {machine()}, load average {load:.1f} at the end (shared).",
                 ("Layout transfer (eval/check_layout.py): each avatar's own mesh re-UV'd by xatlas, the maps exported "
                 "into it and imported back; a pattern texture made in the xatlas layout imported and rendered next to "
                 "the xatlas mesh wearing it (lit_scene, the studio preset); the body without clothing offsets as a target.")]
        append_section(args.bench, section_text("check_layout.py", notes, rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
