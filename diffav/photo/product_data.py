"""Building the product dataset's samples (:mod:`diffav.data.dataset.product`: the layout, the
settings and the sizing): a generated subject photographed, then the photo job's own stages on
that photo file, exactly as ``diffav avatar PHOTO`` runs them (:func:`~diffav.photo.inputs.load_photo`,
:func:`~diffav.photo.pipeline.gather_evidence`, :func:`~diffav.photo.pipeline.completion_inputs`
with the job's default settings), and the subject's truth beside them.

It lives in the photo layer because it calls the job; the runs go through the dataset's
executors (:func:`diffav.data.dataset.executors.run_tasks`: in process, a spawn pool, or Ray).
"""

from __future__ import annotations

import contextlib
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from diffav.body import default_body
from diffav.core.seeds import stable_seed
from diffav.data.dataset.builder import BodyUV, SubjectResult
from diffav.data.dataset.executors import check_not_bootstrapping, run_tasks
from diffav.data.dataset.product import (
    GT_FILES,
    INPUT_FILES,
    SAMPLES,
    SETTINGS,
    ProductConfig,
    assemble_manifest,
    commit_dir,
    remove_stale,
    sample_name,
    sample_record,
    temporary_dir,
)
from diffav.data.synth.config import get_preset
from diffav.data.synth.photo import PhotoConfig, subject_photo
from diffav.errors import DiffavError, InputError
from diffav.io.atomic import (
    check_writable_dir,
    ensure_writable_dir,
    json_safe,
    write_json,
)
from diffav.io.images import write_exr, write_png
from diffav.photo.inputs import load_photo
from diffav.photo.pipeline import PhotoAvatarConfig, completion_inputs, gather_evidence

log = logging.getLogger(__name__)

_BODY = None  # one body per worker process
_MANIFEST_EVERY = 10  # results between rewrites of the manifest during a build


@dataclass
class ProductTask:
    """One sample to build. ``subject`` is the sample's name (the executors report by it)."""

    subject: str
    index: int
    out: str
    cfg: ProductConfig
    resume: bool = True


def _body():
    global _BODY
    if _BODY is None:
        _BODY = default_body()
    return _BODY


@contextlib.contextmanager
def _quiet(name: str):
    """Hold a logger's warnings back for a while (a build of thousands of photos would print
    the same few warnings thousands of times; each sample keeps its own)."""
    logger = logging.getLogger(name)
    old = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(old)


def build_sample(task: ProductTask, _body_uv=None) -> SubjectResult:
    """Build one sample; never raises (a failure is a ``failed`` result naming the sample)."""
    t0 = time.perf_counter()
    try:
        return _build_sample(task, t0)
    except Exception as exc:  # noqa: BLE001 - one sample's failure must not stop the run
        text = " ".join(str(exc).split()) or type(exc).__name__
        if not isinstance(exc, (DiffavError, OSError)):
            text = f"{type(exc).__name__}: {text}"
        log.warning("sample %s failed: %s", task.subject, text)
        return SubjectResult(task.subject, "failed", message=f"{task.subject}: {text}", seconds=time.perf_counter() - t0)


def _build_sample(task: ProductTask, t0: float) -> SubjectResult:
    from diffav.data.synth.generate import generate_subject

    cfg, name, out = task.cfg, task.subject, Path(task.out)
    h = cfg.hash()
    if task.resume:
        rec = sample_record(out, name, h)
        if rec is not None:
            return SubjectResult(name, "skipped", samples=int(rec.get("status") != "rejected"), seconds=time.perf_counter() - t0)
    remove_stale(out, name)
    body = _body()
    subj = generate_subject(body, cfg.seed, task.index, get_preset(cfg.preset), uv_res=cfg.uv_res, texture_res=cfg.texture_res)
    pcfg = PhotoConfig(width=cfg.width, height=cfg.height, spp=cfg.spp)
    shot = subject_photo(subj, body, pcfg, stable_seed(cfg.seed, task.index, "product-photo"))
    tmp = temporary_dir(out, name)
    try:
        return _write_sample(task, subj, shot, tmp, h, t0)
    finally:
        if tmp.exists():  # not moved into place: the sample failed
            import shutil

            shutil.rmtree(tmp, ignore_errors=True)


def _write_sample(task: ProductTask, subj, shot, tmp: Path, h: str, t0: float) -> SubjectResult:
    cfg, name, out = task.cfg, task.subject, Path(task.out)
    body = _body()
    rel = f"{SAMPLES}/{name}"
    write_png(tmp / INPUT_FILES["photo"], shot.srgb8)
    write_png(tmp / INPUT_FILES["person_mask"], shot.person.astype(np.uint8) * 255, rle=True)
    write_png(tmp / INPUT_FILES["occluder_mask"], shot.occluder.astype(np.uint8) * 255, rle=True)
    write_png(tmp / GT_FILES["texture"], subj.gt_texture)
    write_png(tmp / GT_FILES["segmentation"], subj.segmentation.astype(np.uint8), rle=True)
    d = subj.displacement
    write_exr(tmp / GT_FILES["displacement"], {"disp.T": d[..., 0], "disp.B": d[..., 1], "disp.N": d[..., 2]})
    write_json(tmp / INPUT_FILES["truth"], json_safe({
        "camera": shot.camera.to_dict(), "pose": subj.pose.tolist(), "shape": subj.shape.tolist(), "phenotype": subj.phenotype,
        "pose_kind": subj.pose_kind, "outfit": subj.outfit, "photo": shot.info,
    }))
    common = {"subject": name, "view": 0, "seed": cfg.seed, "index": task.index, "uv_res": cfg.uv_res, "config_hash": h,
              "cases": subj.outfit.get("cases", {}), "photo": shot.info, "pose_kind": subj.pose_kind}

    # The job, as `diffav avatar photo.png` runs it (its defaults; no refinement).
    job = PhotoAvatarConfig(photo=str(tmp / INPUT_FILES["photo"]), out=str(tmp), views=0, progress=False)
    for k in ("keypoint_iters", "silhouette_iters"):
        if getattr(cfg, k) is not None:
            setattr(job, k, getattr(cfg, k))
    photo = load_photo(job.photo, job.max_side)
    try:
        with _quiet("diffav.photo.pipeline"):  # its warnings ("cut off by the frame") go to fit.json
            evidence = gather_evidence(photo, job)
    except InputError as exc:
        # The job refuses this photo (no person found): a user would get that error, the
        # completion nothing to learn from. Recorded, so that a rerun does not try again.
        write_json(tmp / "sample.json", {**common, "status": "rejected", "reason": " ".join(str(exc).replace(str(tmp), rel).split())})
        commit_dir(tmp, out, name)
        return SubjectResult(name, "done", samples=0, seconds=time.perf_counter() - t0)
    ci = completion_inputs(photo, evidence, job, body, cfg.uv_res)
    p = ci.partial
    write_png(tmp / INPUT_FILES["mask"], evidence.mask.astype(np.uint8) * 255, rle=True)
    write_json(tmp / INPUT_FILES["keypoints"], {"keypoints": np.round(evidence.keypoints.astype(np.float64), 3).tolist()})
    write_png(tmp / INPUT_FILES["labels"], np.asarray(ci.labels).astype(np.uint8), rle=True)
    write_json(tmp / INPUT_FILES["fit"], json_safe({
        "camera": ci.fit.camera.to_dict(), "pose": np.round(ci.fit.pose.astype(np.float64), 6).tolist(),
        "shape": np.round(ci.fit.shape.astype(np.float64), 6).tolist(), "metrics": ci.fit.metrics, "focal": ci.focal,
        "sources": {**evidence.sources, "labels": ci.label_source}, "cut_off": evidence.cut_off,
        "warnings": [w.replace(str(tmp), rel) for w in evidence.warnings],
    }))
    write_png(tmp / INPUT_FILES["partial_texture"], p.texture)
    write_png(tmp / INPUT_FILES["partial_segmentation"], np.asarray(p.segmentation).astype(np.uint8), rle=True)
    write_png(tmp / INPUT_FILES["visibility"], (np.asarray(p.visibility) > 0.5).astype(np.uint8) * 255, rle=True)
    write_png(tmp / INPUT_FILES["confidence"], np.clip(p.confidence, 0, 1))
    record = {**common, "status": "done",
              "files": {k: f"{rel}/{v}" for k, v in INPUT_FILES.items()}, "gt": {k: f"{rel}/{v}" for k, v in GT_FILES.items()},
              "coverage": round(float(p.coverage), 6), "texels": int(np.count_nonzero(p.visibility)),
              "label_source": ci.label_source, "sources": evidence.sources, "cut_off": evidence.cut_off,
              "fit": {k: ci.fit.metrics[k] for k in ("keypoint_error_px", "silhouette_iou") if k in ci.fit.metrics}}
    write_json(tmp / "sample.json", json_safe(record))  # last: its presence marks the sample done
    commit_dir(tmp, out, name)
    return SubjectResult(name, "done", samples=1, seconds=time.perf_counter() - t0, coverage=[float(p.coverage)])


def build_product_dataset(out: str | Path, cfg: ProductConfig, opts) -> dict:
    """Build (or resume) the samples of ``cfg`` in this shard of ``opts`` (a
    :class:`~diffav.data.dataset.config.RunOptions`), then the manifest of every finished one.

    Returns:
        a summary (also in ``OUT/product.json``): samples in the manifest, done, skipped, rejected
        and failed in this run (with the messages), seconds per built sample.

    Raises:
        InputError: a bad option or an unwritable output folder.
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    check_not_bootstrapping()
    cfg.validate()
    opts.validate()
    check_writable_dir(out)
    out_dir = ensure_writable_dir(out).resolve()
    names = [sample_name(i) for i in cfg.indices()]
    i, n = opts.shard
    tasks = [ProductTask(sample_name(k), k, str(out_dir), cfg, opts.resume) for k in cfg.indices()][i::n]
    results: list[SubjectResult] = []
    with tqdm(total=len(tasks), desc="product samples", unit="sample", disable=not opts.progress) as bar:
        for r in run_tasks(tasks, BodyUV(None, None), opts, build_sample):
            results.append(r)
            bar.update(1)
            if r.status == "failed":
                bar.write(f"diffav: sample failed: {r.message}")
            if r.status == "done" and len(results) % _MANIFEST_EVERY == 0:
                # A long build's finished samples can be trained on before it ends (the manifest
                # is rewritten whole, atomically, from the samples on disk).
                assemble_manifest(out_dir, names, cfg.hash())
    lines, missing, rejected = assemble_manifest(out_dir, names, cfg.hash())
    mix = dataset_mix(out_dir)
    by = {k: [r for r in results if r.status == k] for k in ("done", "skipped", "failed")}
    built = [r for r in by["done"] if r.samples]
    seconds = time.perf_counter() - t0
    summary = {
        "mode": "product",
        "config": {**asdict(cfg), "hash": cfg.hash()},
        "run": {"shard": f"{i}/{n}", "workers": opts.workers, "executor": opts.executor, "resume": opts.resume},
        "samples": lines,
        "requested": len(names),
        "this_run": {"built": len(built), "rejected": len(by["done"]) - len(built), "skipped": len(by["skipped"]), "failed": len(by["failed"])},
        "missing": missing,
        "rejected": rejected,
        "failures": sorted(r.message for r in by["failed"]),
        "mix": mix,
        "seconds": round(seconds, 3),
        "seconds_per_sample": round(float(np.mean([r.seconds for r in built])), 3) if built else None,
        "manifest": str(out_dir / "manifest.jsonl"),
    }
    write_json(out_dir / SETTINGS, summary)
    return summary


def dataset_mix(out: Path) -> dict:
    """How many manifest samples have each case, light, backdrop and crop (what the data holds)."""
    import json
    from collections import Counter

    path = Path(out) / "manifest.jsonl"
    recs = [json.loads(x) for x in path.read_text().splitlines() if x.strip()] if path.is_file() else []
    cases = Counter(c for r in recs for c in r.get("cases", {}) if c != "round_pattern_lower")
    return {"samples": len(recs), "cases": dict(sorted(cases.items())),
            "plain": sum(1 for r in recs if not r.get("cases")),
            "lights": dict(sorted(Counter(r["photo"]["light"] for r in recs).items())),
            "backdrops": dict(sorted(Counter(r["photo"]["backdrop"] for r in recs).items())),
            "crops": dict(sorted(Counter(str(r["photo"].get("crop")) for r in recs).items()))}


def format_product_summary(summary: dict) -> str:
    """A few lines for the terminal."""
    r = summary["this_run"]
    sps = summary["seconds_per_sample"]
    each = f" ({sps:.1f} s each)" if sps else ""
    lines = [(f"{summary['samples']} of {summary['requested']} sample(s) in {summary['manifest']}; this run: {r['built']} built"
              f"{each}, {r['skipped']} already done, {r['rejected']} rejected by the job, {r['failed']} failed, {summary['seconds']:.1f} s")]
    mix = summary.get("mix") or {}
    if mix.get("samples"):
        lines.append(f"  cases: {mix['cases']} (none: {mix['plain']}); lights: {mix['lights']}; crops: {mix['crops']}")
    for msg in summary["failures"]:
        lines.append(f"  failed: {msg}")
    if summary["missing"] and summary["run"]["shard"] != "0/1":
        lines.append(f"  {len(summary['missing'])} sample(s) are other shards' or not built yet")
    return "\n".join(lines)
