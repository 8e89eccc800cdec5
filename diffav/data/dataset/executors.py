"""Where subjects are built: in this process, in a pool of K local processes, or as Ray tasks.
Every executor runs the same :func:`~diffav.data.dataset.builder.build_subject`, and a subject's
output depends only on its inputs and the config, so all of them give the same samples.

Each worker process picks its own Mitsuba backend (the variant is per process) and gets an even
share of the CPU cores for Dr.Jit's thread pool, so K workers don't oversubscribe the machine.
"""

from __future__ import annotations

import logging
import os
import tempfile
from collections.abc import Iterator

import numpy as np

from diffav.data.dataset.builder import (
    BodyUV,
    SubjectResult,
    SubjectTask,
    build_subject,
)
from diffav.data.dataset.config import RunOptions
from diffav.errors import DiffavError, require
from diffav.render.backend import current_backend, set_backend

log = logging.getLogger(__name__)

_body_uv: BodyUV | None = None  # a pool worker's copy, sent once by the initializer


def setup_worker(threads: int | None = None) -> None:
    """Pick the Mitsuba backend in this process (once) and size Dr.Jit's thread pool."""
    if current_backend() is None:
        set_backend()
    if threads:
        import drjit as dr

        if dr.thread_count() != threads:
            dr.set_thread_count(int(threads))


def check_not_bootstrapping() -> None:
    """Refuse to start a build while a spawned worker re-imports an unguarded main script.

    'spawn' runs the parent's ``__main__`` again in every worker; a script that calls the
    builder at top level would start a build (and a pool) in each worker, which hangs.
    """
    import multiprocessing as mp

    if getattr(mp.current_process(), "_inheriting", False):
        raise DiffavError(
            "a dataset build was started while a worker process imported the main script: "
            "put the script's code under `if __name__ == '__main__':` (workers use 'spawn')"
        )


def threads_per_worker(workers: int) -> int:
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def run_tasks(tasks: list, body_uv: BodyUV, opts: RunOptions, fn=None) -> Iterator[SubjectResult]:
    """Yield each task's result as it finishes (any order).

    Args:
        fn: ``fn(task, body_uv) -> SubjectResult``, a module-level function (workers import it by
            name) that never raises; None: :func:`~diffav.data.dataset.builder.build_subject`.
    """
    if not tasks:
        return
    fn = fn or build_subject
    if opts.executor == "ray":
        yield from _run_ray(tasks, body_uv, opts, fn)
    elif opts.workers > 1 and len(tasks) > 1:
        yield from _run_pool(tasks, body_uv, opts.workers, fn)
    else:
        setup_worker()
        for task in tasks:
            yield fn(task, body_uv)


# ------------------------------------------------------------------------- local process pool


def _init_pool_worker(threads: int, body_uv_file: str, level: int) -> None:
    global _body_uv
    logging.basicConfig(level=level, format="diffav: %(message)s")
    setup_worker(threads)
    with np.load(body_uv_file) as z:
        _body_uv = BodyUV(z["parts"] if "parts" in z else None, z["layout"] if "layout" in z else None)


def _pool_task(task: SubjectTask, fn=build_subject) -> SubjectResult:
    return fn(task, _body_uv)


def _run_pool(tasks: list[SubjectTask], body_uv: BodyUV, workers: int, fn=build_subject) -> Iterator[SubjectResult]:
    """A 'spawn' pool: a fresh interpreter per worker (fork would copy Dr.Jit's threads and LLVM
    state, which is not fork-safe)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    workers = min(workers, len(tasks))
    level = logging.getLogger().getEffectiveLevel()
    # The body maps go through a file, not the initializer's arguments: spawn writes those down a
    # pipe while holding its read end, so a worker dying at start-up would block a large write
    # (and the whole build) forever.
    fd, body_uv_file = tempfile.mkstemp(prefix="diffav-body-uv-", suffix=".npz")
    os.close(fd)
    try:
        arrays = {k: v for k, v in (("parts", body_uv.parts), ("layout", body_uv.layout)) if v is not None}
        np.savez(body_uv_file, **arrays)
        with ProcessPoolExecutor(
            max_workers=workers,
            mp_context=mp.get_context("spawn"),
            initializer=_init_pool_worker,
            initargs=(threads_per_worker(workers), body_uv_file, level),
        ) as pool:
            futures = {pool.submit(_pool_task, t, fn): t for t in tasks}
            for fut in as_completed(futures):
                task = futures[fut]
                try:
                    yield fut.result()
                except BrokenProcessPool:
                    # A worker died (killed, out of memory, a native crash): its subjects fail.
                    yield SubjectResult(task.subject, "failed", message=f"{task.subject}: the worker process building it died")
    finally:
        os.unlink(body_uv_file)


# ----------------------------------------------------------------------------------------- Ray


def _ray_task(task: SubjectTask, body_uv: BodyUV, threads: int, fn=build_subject) -> SubjectResult:
    setup_worker(threads)
    return fn(task, body_uv)


def _run_ray(tasks: list[SubjectTask], body_uv: BodyUV, opts: RunOptions, fn=build_subject) -> Iterator[SubjectResult]:
    """One Ray task per subject (1 CPU each). Joins ``opts.address``, or starts a local cluster of
    ``opts.workers`` CPUs (shut down again afterwards)."""
    ray = require("ray", "ray", "--executor ray")
    started = not ray.is_initialized()
    if started:
        if opts.address:
            ray.init(address=opts.address, logging_level=logging.WARNING)
        else:
            ray.init(num_cpus=opts.workers, include_dashboard=False, logging_level=logging.WARNING)
    try:
        # On a local cluster each task gets its share of this machine's cores; on a remote
        # cluster Ray packs one task per CPU, so each task uses one thread.
        threads = threads_per_worker(opts.workers) if not opts.address else 1
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
        ref = ray.put(body_uv)
        pending = {remote.remote(t, ref, threads, fn): t for t in tasks}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for r in ready:
                task = pending.pop(r)
                try:
                    yield ray.get(r)
                except Exception as exc:  # noqa: BLE001 - a crashed worker fails its subject only
                    msg = " ".join(str(exc).split())[:300]
                    msg = f"{task.subject}: Ray task failed ({type(exc).__name__}: {msg})"
                    yield SubjectResult(task.subject, "failed", message=msg)
    finally:
        if started:
            ray.shutdown()
