"""Build (or resume) the completion dataset: every subject of a scan folder through an executor
(:mod:`~diffav.data.dataset.executors`), then the manifest. The per-subject work and the output
layout are in :mod:`~diffav.data.dataset.builder`."""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from diffav.data.dataset import inputs
from diffav.data.dataset.builder import SubjectResult, SubjectTask, body_uv_info
from diffav.data.dataset.config import BuildConfig, RunOptions
from diffav.io.atomic import check_writable_dir, ensure_writable_dir, write_json
from diffav.io.manifest import MANIFEST, assemble_manifest


def build_dataset(scans: str | Path, out: str | Path, cfg: BuildConfig, opts: RunOptions) -> dict:
    """Build (or resume) the dataset of every complete subject of ``scans`` in this shard.

    Returns:
        a summary (also written to ``OUT/build.json``): samples in the manifest, subjects done,
        skipped and failed (with the failure messages), seconds.

    Raises:
        InputError: a bad option, a missing or empty scan folder, an unwritable output folder.
    """
    from tqdm import tqdm

    from diffav.data.dataset.executors import check_not_bootstrapping, run_tasks

    t0 = time.perf_counter()
    check_not_bootstrapping()
    cfg.validate()
    opts.validate()
    scans = Path(scans).resolve()
    complete, incomplete = inputs.discover_subjects(scans)
    check_writable_dir(out)
    i, n = opts.shard
    mine = complete[i::n]
    out_dir = ensure_writable_dir(out).resolve()
    body_uv = body_uv_info(cfg.uv_res)
    tasks = [SubjectTask(s, str(scans), str(out_dir), cfg, opts.resume) for s in mine]
    results: list[SubjectResult] = []
    with tqdm(total=len(tasks), desc="subjects", unit="subject", disable=not opts.progress) as bar:
        for r in run_tasks(tasks, body_uv, opts):
            results.append(r)
            bar.update(1)
            if r.status == "failed":
                bar.write(f"diffav: subject failed: {r.message}")
    lines, missing = assemble_manifest(out_dir, complete, cfg.hash())
    seconds = time.perf_counter() - t0
    by = {k: sorted((r for r in results if r.status == k), key=lambda r: r.subject) for k in ("done", "skipped", "failed")}
    built = sum(r.samples for r in by["done"])
    cov = [c for r in by["done"] for c in r.coverage]
    summary = {
        "config": {**asdict(cfg), "hash": cfg.hash()},
        "run": {"shard": f"{i}/{n}", "workers": opts.workers, "executor": opts.executor, "resume": opts.resume},
        "subjects": {"found": len(complete) + len(incomplete), "complete": len(complete), "shard": len(mine),
                     "done": len(by["done"]), "skipped": len(by["skipped"]), "failed": len(by["failed"]),
                     "incomplete": incomplete},
        "failures": [r.message for r in by["failed"]],
        "samples": lines,
        "samples_built": built,
        "missing": missing,
        "coverage": {"mean": float(np.mean(cov)), "min": float(np.min(cov)), "max": float(np.max(cov))} if cov else None,
        "seconds": seconds,
        "samples_per_minute": 60.0 * built / seconds if built else 0.0,
        "manifest": str(out_dir / MANIFEST),
    }
    write_json(out_dir / "build.json", summary)
    return summary


def format_summary(summary: dict) -> str:
    """A few lines for the terminal."""
    s = summary["subjects"]
    lines = [
        f"{summary['samples']} sample(s) in {summary['manifest']}; this run: {s['done']} subject(s) built "
        f"({summary['samples_built']} samples), {s['skipped']} already done, {s['failed']} failed, "
        f"{summary['seconds']:.1f} s ({summary['samples_per_minute']:.1f} samples/min)"
    ]
    if s["incomplete"]:
        lines.append(f"  skipped {len(s['incomplete'])} incomplete subject folder(s): {', '.join(s['incomplete'][:10])}")
    for msg in summary["failures"]:
        lines.append(f"  failed: {msg}")
    if summary["coverage"]:
        c = summary["coverage"]
        lines.append(f"  UV coverage per frontal view: mean {c['mean']:.1%} (min {c['min']:.1%}, max {c['max']:.1%})")
    return "\n".join(lines)
