"""Checks of the rigged avatar file (issue 24) with the tools its users open it in, and the export's
time. For each avatar folder (written by ``diffav avatar``, ``diffav demo`` or ``diffav edit``):

- the Khronos glTF validator (npm ``gltf-validator``, tools/node): errors and warnings of
  ``avatar.glb``;
- the export: the avatar rebuilt from the folder's maps and fit.json, then the walk clip solved
  and the rigged GLB with it written (median of 3 after a warm-up, in this process, the body
  loaded, torch on one thread as the avatar job runs it); wall and CPU seconds, and the load
  average, since the machine is shared;
- headless Chromium (Debian's ``chromium``): ``diffav view``'s page from ``file://``, a
  screenshot in the fitted pose (the avatar's pixels: those off the page's grey background) and
  two of the walk clip, held at 0 s and at 0.8 s (``#clip=walk&t=...``), which must differ;
- Blender headless (Debian's ``blender``; eval/check_export_blender.py): the import's bone count,
  whether the mesh is bound, the clips and their frame ranges, how far the walk moves a vertex
  between its first and middle frames, and Workbench renders of both.

    .venv/bin/python eval/check_export.py AVATAR_DIR [AVATAR_DIR ...] [--out eval_out/check_export]
        [--bench BENCHMARKS.md] [--no-bench]

A tool that is not installed is reported as such (its columns empty), never as a pass.
Screenshots, renders and check_export.json go to --out.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "eval"))

from bench_render import append_section, machine, section_text

BACKGROUND = np.array([0x9A, 0x9A, 0x9A])  # the viewer page's clear colour
BONES = 104


def validate(glb: Path) -> dict:
    if shutil.which("node") is None or not (ROOT / "tools/node/node_modules/gltf-validator").is_dir():
        return {"available": False}
    r = subprocess.run(["node", str(ROOT / "tools/node/validate_gltf.js"), str(glb)], capture_output=True, text=True, check=False, timeout=300)
    rep = json.loads(r.stdout)[0]
    return {"available": True, "errors": rep.get("numErrors"), "warnings": rep.get("numWarnings"),
            "infos": rep.get("numInfos"), "hints": rep.get("numHints"), "messages": rep.get("messages", [])[:10]}


def export_timing(folder: Path, repeats: int = 3) -> dict:
    """Seconds to solve the walk clip, and to write the rigged GLB with it (medians)."""
    import os

    import torch

    from diffav.anim.clips import walk_clip
    from diffav.avatar.export import glb_bytes
    from diffav.body import default_body
    from diffav.edit.folder import read_avatar
    from diffav.edit.writer import build_avatar
    from diffav.fit.loop import torch_threads

    body = default_body()
    avatar = build_avatar(body, read_avatar(folder))
    walk_clip(body, avatar.pose, avatar.shape)  # warm-up: first calls of roma's and Anny's kernels
    solve, write, solve_cpu, write_cpu = [], [], [], []
    with torch_threads(1):
        threads = torch.get_num_threads()
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            clip = walk_clip(body, avatar.pose, avatar.shape)
            t1, c1 = time.perf_counter(), time.process_time()
            data = glb_bytes(avatar, body=body, clips=[clip])
            write.append(time.perf_counter() - t1)
            write_cpu.append(time.process_time() - c1)
            solve.append(t1 - t0)
            solve_cpu.append(c1 - c0)
    return {"walk_solve_s": statistics.median(solve), "glb_write_s": statistics.median(write),
            "walk_solve_cpu_s": statistics.median(solve_cpu), "glb_write_cpu_s": statistics.median(write_cpu),
            "load_average": os.getloadavg()[0], "keys": len(clip.poses), "texture": int(avatar.texture.shape[0]),
            "glb_bytes": len(data), "torch_threads": threads}


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


def _shot(browser: str, url: str, path: Path, budget_ms: int) -> np.ndarray | None:
    from PIL import Image

    cmd = [browser, "--headless=new", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
           "--hide-scrollbars", "--window-size=480,640", f"--virtual-time-budget={budget_ms}", f"--screenshot={path}", url]
    subprocess.run(cmd, capture_output=True, check=False, timeout=180)
    return np.asarray(Image.open(path).convert("RGB")).astype(np.int32) if path.is_file() else None


def browser_check(folder: Path, out: Path) -> dict:
    browser = _chromium()
    if browser is None:
        return {"available": False}
    from diffav.avatar.viewer import write_viewer

    page = write_viewer(folder, out / "viewer.html").resolve().as_uri()
    fitted = _shot(browser, page, out / "browser_fitted.png", 8000)
    a = _shot(browser, page + "#clip=walk&t=0", out / "browser_walk_a.png", 8000)
    b = _shot(browser, page + "#clip=walk&t=0.8", out / "browser_walk_b.png", 8000)
    if fitted is None or a is None or b is None:
        return {"available": True, "error": "no screenshot written"}
    body = (np.abs(fitted - BACKGROUND).sum(-1) > 24)
    body[:60] = False  # the control bar
    changed = (np.abs(a - b).sum(-1) > 24)
    changed[:60] = False
    return {"available": True, "chromium": subprocess.run([browser, "--version"], capture_output=True, text=True, check=False).stdout.strip(),
            "avatar_pixels": int(body.sum()), "avatar_fraction": float(body.mean()),
            "walk_changed_pixels": int(changed.sum()), "screenshots": ["browser_fitted.png", "browser_walk_a.png", "browser_walk_b.png"]}


def blender_check(glb: Path, out: Path) -> dict:
    blender = shutil.which("blender")
    if blender is None:
        return {"available": False}
    cmd = [blender, "-b", "-noaudio", "--factory-startup", "--python", str(ROOT / "eval/check_export_blender.py"), "--", str(glb), str(out)]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=600)
    report = out / "blender.json"
    if not report.is_file():
        return {"available": True, "error": (r.stderr or r.stdout).strip().splitlines()[-3:]}
    return {"available": True, "seconds": time.perf_counter() - t0, **json.loads(report.read_text())}


def check(folder: Path, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    glb = folder / "avatar.glb"
    return {"folder": str(folder), "validator": validate(glb), "export": export_timing(folder),
            "browser": browser_check(folder, out), "blender": blender_check(glb, out)}


def rows_of(name: str, rec: dict) -> list[tuple]:
    rows = []
    v = rec["validator"]
    counts = f"{v['errors']} errors, {v['warnings']} warnings, {v['infos']} infos, {v['hints']} hints" if v["available"] else "not installed"
    passed = v["available"] and v["errors"] == v["warnings"] == 0
    rows.append(("Khronos glTF validator", f"{name}/avatar.glb", counts, "0 errors, 0 warnings", "yes" if passed else "no"))
    e = rec["export"]
    config = (f"{name}: walk {e['keys']} keys, texture {e['texture']}², {e['glb_bytes'] / 1e6:.2f} MB, "
              f"torch on {e['torch_threads']} thread(s), load average {e['load_average']:.1f}")
    result = (f"write {e['glb_write_s']:.2f} s wall ({e['glb_write_cpu_s']:.2f} s CPU); "
              f"walk solve {e['walk_solve_s']:.2f} s wall ({e['walk_solve_cpu_s']:.2f} s CPU)")
    rows.append(("rigged GLB export, one clip", config, result, "< 2 s", "yes" if e["glb_write_s"] < 2 else "no"))
    b = rec["browser"]
    if not b["available"] or "error" in b:
        rows.append(("viewer in headless Chromium", name, b.get("error", "chromium not installed"), "avatar drawn, clip plays", "no"))
    else:
        ok = b["avatar_fraction"] > 0.03 and b["walk_changed_pixels"] > 500
        rows.append(("viewer in headless Chromium", f"{name}, {b['chromium']}, 480x640, SwiftShader",
                     f"{b['avatar_pixels']} avatar px ({100 * b['avatar_fraction']:.1f} %); walk frames differ in {b['walk_changed_pixels']} px",
                     "avatar drawn, clip plays", "yes" if ok else "no"))
    bl = rec["blender"]
    if not bl["available"] or "bones" not in bl:
        rows.append(("Blender import", name, str(bl.get("error", "blender not installed")), f"{BONES} bones, bound, clip plays", "no"))
    else:
        played = bl.get("played", {})
        acts = ", ".join(f"{a['name']} {a['frame_range'][0]:g}-{a['frame_range'][1]:g}" for a in bl.get("actions", []))
        ok = bl["bones"] == BONES and bl["bound"] and played.get("max_displacement_m", 0) > 0.05
        moved = f"frames {played.get('frames')} move a vertex {100 * played.get('max_displacement_m', 0):.1f} cm apart"
        result = f"{bl['bones']} bones, bound {bl['bound']}, actions {acts}; {moved}"
        rows.append(("Blender import", f"{name}, Blender {bl['blender']}", result, f"{BONES} bones, bound, > 5 cm", "yes" if ok else "no"))
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("avatars", nargs="+", help="avatar folders")
    ap.add_argument("--out", default=str(ROOT / "eval_out" / "check_export"))
    ap.add_argument("--bench", default=str(ROOT / "BENCHMARKS.md"))
    ap.add_argument("--no-bench", action="store_true", help="do not append a section to --bench")
    args = ap.parse_args()
    out = Path(args.out)
    records, rows = {}, []
    for i, folder in enumerate(map(Path, args.avatars)):
        name = folder.name or f"avatar_{i}"
        if not (folder / "avatar.glb").is_file():
            print(f"check_export: {folder}: no avatar.glb", file=sys.stderr)
            return 2
        records[name] = rec = check(folder, out / f"{i:02d}_{name}")
        rows += rows_of(name, rec)
        for r in rows_of(name, rec):
            print(" | ".join(map(str, r)))
    out.mkdir(parents=True, exist_ok=True)
    (out / "check_export.json").write_text(json.dumps(records, indent=1))
    if not args.no_bench:
        notes = [f"Machine: {machine()}.", ("Each avatar folder's avatar.glb as its users open it (eval/check_export.py); "
                                             "the export timed in one process with the body loaded (median of 3).")]
        append_section(args.bench, section_text("check_export.py", notes, rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
