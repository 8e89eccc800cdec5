"""Several photos in one process: ``diffav avatar A.jpg B.jpg ... --out DIR``.

Each photo runs the one photo -> avatar job (:func:`~diffav.photo.pipeline.photo_avatar`) into
``DIR/<photo stem>``. What a fresh process pays before and around the first photo is paid once:
the imports (torch, warp, MediaPipe, Mitsuba), Anny and the completion models, and Dr.Jit's
kernels, loaded from its disk cache at their first launch: about 4 s a photo after the first
on 2 cores (eval/bench_photo.py --speed, the batch rows: ryota.png and a 512² synthetic photo,
each twice, 60.2 s in four processes, 47.8 s in one, 41.2 s with ``--jobs 2``; the outputs the
same bytes).

A batch resumes: a photo whose folder holds the ``report.json`` of the same settings, newer
than the photo, is skipped, so a batch stopped midway starts again where it stopped and loses
no finished avatar. A photo the job rejects (no person in it, not an image) is reported in one
line and the batch goes on; the command then exits with 2. At the end ``DIR/batch.json`` lists
every photo (status, folder, fit IoU, re-render PSNR, garment consistency, seconds) and
``DIR/contact_sheet.png`` shows a row per finished photo: it, and its avatar from the front, a
side, the back and the other side (:func:`write_batch_summary`).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from diffav.errors import DiffavError, InputError
from diffav.io.atomic import check_writable_dir, write_json
from diffav.io.images import write_png
from diffav.photo.inputs import check_photo_file
from diffav.photo.pipeline import photo_avatar
from diffav.render.outputs import contact_sheet

# Settings that change how a job shows its progress, not what it writes.
DISPLAY_ONLY = ("progress",)


@dataclass
class BatchItem:
    """One photo of a batch: its job's config, and what became of it.

    Attributes:
        cfg: the photo's :class:`~diffav.photo.pipeline.PhotoAvatarConfig` (its own ``out``).
        status: ``done`` (written now), ``skipped`` (a finished report of the same settings was
            there) or ``failed``. report: the job's report, written now or found (None when ``failed``).
        error: the one-line reason of a failure.
    """

    cfg: object
    status: str
    report: dict | None = None
    error: str | None = None


def batch_configs(base, photos: Sequence[str]) -> list:
    """One config per photo: ``base`` with ``photo`` and ``out = base.out/<stem>``, checked
    (every option, every photo's file, no two photos with the same stem) before any work.

    Raises:
        InputError: no photo, a missing or unreadable photo, two photos that would share an output folder,
            a per-photo file (``--mask``, ``--keypoints``, ``--labels``) given for several, an
            ``out`` that cannot be written, or a bad option.
    """
    if not photos:
        raise InputError("give the photo: diffav avatar PHOTO [PHOTO ...] --out DIR")
    per_photo = [f"--{n}" for n in ("mask", "keypoints", "labels") if getattr(base, n)]
    if per_photo and len(photos) > 1:
        raise InputError(f"{', '.join(per_photo)} belong to one photo: give them with a single PHOTO, not {len(photos)}")

    check_writable_dir(base.out)  # once, not one failure per photo
    seen: dict[str, str] = {}
    cfgs = []
    for p in photos:
        path = check_photo_file(p)  # a photo that is not an image fails alone, the batch going on
        stem = path.stem
        if stem in seen:
            raise InputError(f"{seen[stem]} and {p} would share the output folder {Path(base.out) / stem}; rename one")
        seen[stem] = p
        cfgs.append(replace(base, photo=str(p), out=str(Path(base.out) / stem)).validate())
    return cfgs


def finished_report(cfg) -> dict | None:
    """The report in ``cfg.out`` when it is this job's finished result (the ``report.json`` the
    job writes last, atomically, of the same settings, display-only ones aside, newer than the
    photo); None otherwise."""
    report = Path(cfg.out) / "report.json"
    try:
        if report.stat().st_mtime < Path(cfg.photo).stat().st_mtime:
            return None
        rep = json.loads(report.read_text())
        settings = rep.get("settings", {})
    except (OSError, ValueError, AttributeError):
        return None
    want = json.loads(json.dumps(asdict(cfg)))  # the report's JSON types (tuples as lists)
    same = {k: v for k, v in settings.items() if k not in DISPLAY_ONLY} == {k: v for k, v in want.items() if k not in DISPLAY_ONLY}
    return rep if same else None


def finished(cfg) -> bool:
    """Whether ``cfg.out`` holds this job's finished result (see :func:`finished_report`)."""
    return finished_report(cfg) is not None


def run_batch(cfgs: Sequence, on_item: Callable[[BatchItem], None] | None = None) -> Iterator[BatchItem]:
    """Run the job on each config in turn (the completion models loaded once), skipping the
    finished ones; yields a :class:`BatchItem` per photo, after ``on_item`` saw it.

    A photo the job rejects (:class:`~diffav.errors.DiffavError`: bad input, a missing optional
    dependency) becomes a ``failed`` item and the batch goes on; anything else (a full disk, an
    interrupt) stops it, every finished photo kept.
    """
    completer = None
    for cfg in cfgs:
        done = finished_report(cfg)
        if done is not None:
            item = BatchItem(cfg, "skipped", report=done)
        else:
            if completer is None:
                from diffav.completion.model import Completer, shipped_models_dir

                completer = Completer.load(Path(cfg.models) if cfg.models else shipped_models_dir())
            try:
                item = BatchItem(cfg, "done", report=photo_avatar(cfg, completer=completer).report)
            except DiffavError as exc:
                item = BatchItem(cfg, "failed", error=" ".join(str(exc).split()) or exc.__class__.__name__)
        if on_item is not None:
            on_item(item)
        yield item


def _worker(tasks, items) -> None:
    """One process of :func:`run_batch_parallel`: the next photo from ``tasks`` until its None,
    one after another (the models loaded once). Ctrl-C reaches every process of the terminal's
    group; the workers ignore it and the parent, which says what to do next, stops them (an
    interrupt inside a Dr.Jit operation would surface as a RuntimeError with a traceback). A
    finished photo's files are all in place by then."""
    import multiprocessing as mp
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        for item in run_batch(iter(tasks.get, None)):
            items.put(item)
    except OSError as exc:  # what the CLI turns into one line; a bug keeps its traceback
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        items.put(_WorkerError(mp.current_process().name, f"{where}{exc.strerror or exc}"))


@dataclass
class _WorkerError:
    """What a process of :func:`run_batch_parallel` sends instead of an item when it stops on an OSError."""

    process: str
    message: str


def run_batch_parallel(cfgs: Sequence, jobs: int, on_item: Callable[[BatchItem], None] | None = None) -> Iterator[BatchItem]:
    """:func:`run_batch` over ``jobs`` processes at once, each taking the next photo when it is
    done with one; yields the items as they finish (so not in order). Each process is a fresh
    interpreter (``spawn``: forking a process that runs Dr.Jit's threads is not safe), so each
    pays the imports and the loads once. Two on 2 cores: four photos in 41.2 s against 47.8 s in
    one process and 60.2 s in a process each, every output the same bytes (the backward is
    deterministic under any load). Memory is ``jobs`` times a job's (about 1 GB each for a 512²
    photo).

    Raises:
        ChildProcessError: a process died (killed for memory, say): raised once the others
            have finished every photo they could; what is finished is kept, and a rerun goes on.
    """
    import multiprocessing as mp
    import queue

    todo = []
    for c in cfgs:  # the finished ones here: no process started for them
        done = finished_report(c)
        if done is None:
            todo.append(c)
            continue
        item = BatchItem(c, "skipped", report=done)
        if on_item is not None:
            on_item(item)
        yield item
    jobs = max(1, min(int(jobs), len(todo)))
    if jobs == 1:
        yield from run_batch(todo, on_item)
        return
    ctx = mp.get_context("spawn")
    tasks, items = ctx.Queue(), ctx.Queue()
    for c in todo:
        tasks.put(replace(c, progress=False))
    for _ in range(jobs):
        tasks.put(None)  # one stop per process
    procs = [ctx.Process(target=_worker, args=(tasks, items), name=f"diffav-avatar-{k}", daemon=True) for k in range(jobs)]
    for p in procs:
        p.start()
    left = len(todo)
    try:
        while left:
            try:
                item = items.get(timeout=1.0)
                if isinstance(item, _WorkerError):  # a full disk, say: the sequential job's one line, exit 1
                    raise ChildProcessError(f"{item.process}: {item.message}; the finished photos are kept, rerun to go on")
            except queue.Empty:
                # a process that died leaves its photo unfinished; the others go on with theirs and the rest
                if not any(p.is_alive() for p in procs) and items.empty():
                    names = ", ".join(f"{p.name} (exit {p.exitcode})" for p in procs if p.exitcode) or "the processes"
                    raise ChildProcessError(f"{names} stopped with {left} photo{'s' if left != 1 else ''} unfinished; "
                                            "rerun the same command to go on") from None
                continue
            left -= 1
            if on_item is not None:
                on_item(item)
            yield item
    finally:
        for p in procs:
            p.join(timeout=5.0 if not left else 0.5)
            if p.is_alive():
                p.terminate()


def _summary_row(item: BatchItem) -> dict:
    """A photo's line in ``batch.json``: what became of it and its headline figures."""
    row = {"photo": item.cfg.photo, "out": item.cfg.out, "status": item.status}
    if item.error:
        row["error"] = item.error
    rep = item.report
    if rep:
        m = rep.get("metrics", {})
        gc = m.get("garment_consistency") or {}
        row.update({
            "fit_silhouette_iou": (m.get("fit") or {}).get("silhouette_iou"),
            "rerender_psnr": (m.get("rerender") or {}).get("psnr"),
            "refined_psnr": (m.get("refined") or {}).get("psnr"),
            "consistency_worst_delta_e": (gc.get("worst_delta_e") or {}).get("value"),
            "consistency_worst_spread": (gc.get("worst_spread") or {}).get("value"),
            "seconds": (rep.get("timings_s") or {}).get("total"),
        })
    return row


def _sheet_row(item: BatchItem, tile: int) -> tuple[list, list]:
    """The photo (letterboxed square) and four turntable frames (front, a quarter turn, the back,
    three quarters) of a finished photo, with their labels."""
    import numpy as np
    from PIL import Image, ImageOps, ImageSequence

    photo = ImageOps.exif_transpose(Image.open(item.cfg.photo)).convert("RGBA")  # an RGBA photo's backdrop: white
    photo.thumbnail((tile, tile))
    square = Image.new("RGB", (tile, tile), (255, 255, 255))
    square.paste(photo, ((tile - photo.width) // 2, (tile - photo.height) // 2), photo)
    images, labels = [np.asarray(square)], [Path(item.cfg.photo).name]
    gif = Path(item.cfg.out) / "turntable.gif"
    frames = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(Image.open(gif))] if gif.is_file() else []
    for k, name in enumerate(("front", "90 deg", "back", "270 deg")):
        if frames:
            images.append(frames[round(k * len(frames) / 4) % len(frames)])
        else:
            images.append(np.full((tile, tile, 3), 255, np.uint8))
        labels.append(name if frames else "")
    return images, labels


def write_batch_summary(out: str | Path, items: Sequence[BatchItem], tile: int = 160) -> dict[str, Path]:
    """``out/batch.json`` (every photo: status, folder, fit IoU, re-render PSNR, consistency,
    seconds) and ``out/contact_sheet.png`` (a row per finished photo: the photo and four views of
    its avatar's turntable), both written whole or not at all. Returns the paths written."""
    out = Path(out)
    paths = {"batch_json": write_json(out / "batch.json", {"photos": [_summary_row(i) for i in items]})}
    images, labels = [], []
    for item in items:
        if item.report is not None:
            row_images, row_labels = _sheet_row(item, tile)
            images += row_images
            labels += row_labels
    if images:
        paths["contact_sheet"] = write_png(out / "contact_sheet.png", contact_sheet(images, columns=5, labels=labels, tile=tile))
    return paths
