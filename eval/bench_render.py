"""Render benchmarks for diffav. Writes rows to BENCHMARKS.md (appending a dated section).

    .venv/bin/python eval/bench_render.py [--quick]

Times are medians over repeats after one warm-up (which pays the JIT compile), taken after the
result is in numpy, so Dr.Jit's asynchronous launches are counted. Noise is the RMSE against a
1024-spp reference of the same view, inside the image.
"""

from __future__ import annotations

import argparse
import datetime
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import os

    return f"{os.cpu_count()} cores, {cpu}, {platform.system()}"


HEAD = "# diffav benchmarks\n\nRows are appended by the scripts in `eval/`. Each section is one run on one machine; compare numbers only within a section.\n"


def code_version() -> str:
    """``commit abc1234`` of this checkout (``, with uncommitted changes`` when dirty), or
    ``commit not recorded`` outside git: the summary of BENCHMARKS.md reads it."""
    import subprocess

    try:
        sha = subprocess.run(["git", "rev-parse", "--short=7", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "commit not recorded"
    return f"commit {sha}" + (", with uncommitted changes" if dirty else "")


def section_text(title: str, notes: list[str], rows) -> str:
    """A BENCHMARKS.md section: ``## title (date)``, one paragraph per note (the machine line
    first), the code it ran (:func:`code_version`), and the table of (benchmark, configuration,
    result, target, met) rows."""
    stamp = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    md = [f"\n## {title}, {stamp}\n", *(f"{n}\n" for n in notes), f"Code: {code_version()}.\n",
          "| benchmark | configuration | result | target | met |", "|---|---|---|---|---|"]
    md += [f"| {' | '.join(str(x) for x in r)} |" for r in rows]
    return "\n".join(md) + "\n"


def append_section(path: str | Path, text: str) -> Path:
    """Append a :func:`section_text` to ``path`` (created with :data:`HEAD`) and regenerate its
    summary (:mod:`bench_summary`), atomically."""
    sys.path.insert(0, str(ROOT))
    from diffav.io.atomic import write_bytes

    from bench_summary import with_summary

    path = Path(path)
    old = path.read_text() if path.exists() else HEAD
    write_bytes(path, with_summary(old.rstrip("\n") + "\n" + text).encode())
    print(f"wrote {path}")
    return path


def timed(fn, repeats=3):
    fn()  # warm-up: JIT compile
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def body_scene(res, spp, sampler="multijitter"):
    from diffav.render.camera import RigConfig, orbit_rig
    from diffav.render.scene import RenderScene, RenderSettings, load_preset
    from diffav.render_job import default_body_meshes

    meshes, _ = default_body_meshes()
    lo, hi = meshes[0].vertices.min(0), meshes[0].vertices.max(0)
    rig = RigConfig(target=tuple(((lo + hi) / 2).tolist()), subject_height=float(hi[1] - lo[1]))
    cam = orbit_rig(8, res, res, rig)[1]
    return RenderScene(meshes, cam, load_preset("studio"), RenderSettings(spp=spp, sampler=sampler)), meshes


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer repeats and views (smoke run)")
    ap.add_argument("--out", default=str(ROOT / "BENCHMARKS.md"))
    ap.add_argument("--parts", default="path,noise,surface,diff,turntable", help="which benchmarks to run (comma-separated)")
    args = ap.parse_args()
    reps = 1 if args.quick else 3
    parts = set(args.parts.split(","))

    import diffav

    backend = diffav.set_backend()
    from diffav.render.passes import render_rgb, render_surface

    rows = []

    def row(bench, config, value, unit, target="", ok=""):
        rows.append((bench, config, f"{value:.3f} {unit}" if isinstance(value, float) else str(value), target, ok))
        print(f"{bench:40s} {config:48s} {rows[-1][2]:>14s} {target} {ok}", flush=True)

    # Path tracing, per image.
    for res in (256, 512) if "path" in parts else ():
        rs, _ = body_scene(res, 64)
        for spp in (16, 64, 256):
            t = timed(lambda: render_rgb(rs, spp=spp), reps)
            tgt, ok = ("", "")
            if res == 512 and spp == 64:
                tgt, ok = "< 0.8 s", "yes" if t < 0.8 else "no"
            row("path traced RGB", f"{res}² {spp} spp multijitter", t, "s", tgt, ok)

    # Noise against a high-spp reference, per sampler, 512² 64 spp.
    if "noise" in parts:
        rs, _ = body_scene(512, 64)
        ref = render_rgb(rs, spp=1024, seed=12345).rgb
    for sampler in ("independent", "multijitter", "ldsampler", "stratified") if "noise" in parts else ():
        rs_s, _ = body_scene(512, 64, sampler)
        t = timed(lambda: render_rgb(rs_s, spp=64, seed=1), reps)
        err = float(np.sqrt(np.mean((render_rgb(rs_s, spp=64, seed=1).rgb - ref) ** 2)))
        row("noise (RMSE vs 1024 spp) / time", f"512² 64 spp {sampler}", f"{err:.4f} RMSE, {t:.3f} s", "", "default" if sampler == "multijitter" else "")

    # Surface (AOV) passes: one ray cast gives uv, part, mask, depth, normal, segmentation.
    for res in (256, 512) if "surface" in parts else ():
        rs, _ = body_scene(res, 64)
        t = timed(lambda: render_surface(rs), reps)
        tgt, ok = ("< 0.5 s", "yes" if t < 0.5 else "no") if res == 512 else ("", "")
        row("surface passes (full AOV set)", f"{res}² uv+part+mask+depth+normal+seg", t, "s", tgt, ok)

    # Differentiable forward + backward, body model included.
    if "diff" in parts:
        import torch

        # As the jobs run it (PhotoAvatarConfig.torch_threads): torch's second thread would spin
        # beside Dr.Jit's threads on a 2-core machine, and slow the renders it is timing.
        threads_before = torch.get_num_threads()
        torch.set_num_threads(1)

        from diffav.body import default_body
        from diffav.core.mesh import body_render_mesh
        from diffav.render.bridge import DiffRenderConfig, DiffRenderer
        from diffav.render.camera import RigConfig, orbit_rig

        body = default_body()
        out = body()
        tex = np.full((512, 512, 3), 0.5, np.float32)
        mesh, split = body_render_mesh(out.vertices[0].numpy(), body.faces.numpy(), body.uv.numpy(), body.uv_faces.numpy(), texture=tex)
        lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
        cam = orbit_rig(1, 256, 256, RigConfig(target=tuple(((lo + hi) / 2).tolist()), subject_height=float(hi[1] - lo[1])))[0]
        vi = torch.from_numpy(split.vertex_index)
        # The default backward runs on one Dr.Jit thread (bit-identical gradients); the last case is
        # the same render with the backward on every thread, for the price of that determinism.
        cases = (("rgb", "direct_projective", "none", True), ("silhouette", "direct_projective", "none", True), ("rgb", "prb", "none", True),
                 ("rgb", "direct_projective", "none", False))
        steps = {}
        for mode, integ, guiding, det in cases:
            R = DiffRenderer(mesh, cam, config=DiffRenderConfig(spp=2, integrator=integ, guiding=guiding, mode=mode, deterministic=det))
            with torch.no_grad():
                target = R(torch.from_numpy(mesh.vertices)).detach()
            shape = torch.full((1, 6), 0.45, requires_grad=True)
            texp = torch.full((512, 512, 3), 0.4, requires_grad=True)
            it = [0]

            def step(R=R, shape=shape, texp=texp, target=target, it=it):  # bound now: the steps are kept for the comparison below
                it[0] += 1
                v = body(shape=shape).vertices[0][vi]
                loss = ((R(v, texp, seed=it[0]) - target) ** 2).mean()
                loss.backward()

            steps[(mode, integ, det)] = step
            t = timed(step, max(reps, 3) + 2)
            tgt, ok = ("< 0.5 s", "yes" if t < 0.5 else "no") if integ == "direct_projective" and mode == "rgb" and det else ("", "")
            backward = "backward deterministic (its scattering traversal on 1 thread), the default" if det else "backward on all threads (deterministic=False)"
            row("differentiable fwd+bwd (body incl.)", f"256² 2 spp {integ} {mode}, guiding={guiding}, {backward}, torch 1 thread", t, "s", tgt, ok)

        # The price of determinism: the two rgb cases again, alternating step by step (this shared
        # machine's speed drifts), medians of each.
        det_t, free_t = [], []
        for _ in range(max(reps, 3) + 4):
            for step, ts in ((steps[("rgb", "direct_projective", True)], det_t), (steps[("rgb", "direct_projective", False)], free_t)):
                t0 = time.perf_counter()
                step()
                ts.append(time.perf_counter() - t0)
        ratio = statistics.median(det_t) / statistics.median(free_t)
        row("deterministic / non-deterministic backward", "256² 2 spp direct_projective rgb, fwd+bwd, alternating, medians",
            f"{statistics.median(det_t):.3f} s / {statistics.median(free_t):.3f} s = {ratio:.2f}×", "", "≤ 1.2×", "yes" if ratio <= 1.2 else "no")
        torch.set_num_threads(threads_before)  # the parts after this one time what they always timed

    if "turntable" in parts:
        # Turntable job: diffav's own overhead (set-up, conversions, file writing) against the time
        # the same views take to render alone, in the same process (so JIT kernels are warm for both).
        import json

        from diffav.render.camera import Camera
        from diffav.render_job import RenderJobConfig, run_render

        views = 8 if args.quick else 36
        rs, _ = body_scene(512, 64)
        # Job and render-only runs alternate, twice each, and the best of each is compared: this
        # shared 2-core machine's speed drifts by several percent between runs. The render-only
        # loop renders the very cameras the job wrote, so both frame the body alike.
        render_only, wall, cams = float("inf"), float("inf"), None
        for _ in range(1 if args.quick else 2):
            with tempfile.TemporaryDirectory() as tmp:
                cfg = RenderJobConfig(out=tmp, views=views, res=512, spp=64, rig="turntable", progress=False, animation="gif")
                t0 = time.perf_counter()
                s = run_render(cfg)
                wall = min(wall, time.perf_counter() - t0)
                cams = cams or [Camera.from_dict(d) for d in json.loads((Path(tmp) / "cameras.json").read_text())]
            t0 = time.perf_counter()
            for i, cam in enumerate(cams):
                rs.set_camera(cam)
                render_rgb(rs, seed=i)
                render_surface(rs)
            render_only = min(render_only, time.perf_counter() - t0)
        sec = s["seconds"]
        row("turntable job", f"{views} views 512² 64 spp, passes {cfg.passes}", f"{wall:.2f} s wall; render alone {render_only:.2f} s", "")
        ratio = (wall - render_only) / render_only
        row("turntable overhead / render", f"{views} views (job set-up {sec['setup']:.2f} s, incl. body + texture)", f"{100 * ratio:.1f} %", "", "< 10 %", "yes" if ratio < 0.1 else "no")
        ratio_noset = (wall - sec["setup"] - render_only) / render_only
        row("turntable overhead / render, excl. set-up", f"{views} views: writing, previews, GIF, sheet", f"{100 * ratio_noset:.1f} %", "")

    append_section(args.out, section_text("bench_render.py", [f"Machine: {machine()}; Mitsuba {backend.variant}."], rows))


if __name__ == "__main__":
    sys.exit(main())
