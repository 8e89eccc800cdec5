"""The one optimiser loop of the fits: gradient steps of a closure, keeping the best state.

Every fit in diffav (the photo fit's stages, its refinement, the scan registration) runs the
same loop: zero the gradients, evaluate, back-propagate, remember the state the evaluation saw
if it is the best so far, step, then the schedule and any projection onto the valid set.
Silhouette losses come from noisy Monte Carlo renders, so their last state need not be their
best: those callers pass ``snapshot`` and take :attr:`Trace.best`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from diffav.fit.adam import LinearDecay


@dataclass
class Trace:
    """What :func:`minimise` saw.

    Attributes:
        values: the value of each iteration (what ``step`` ranked it by), before its step.
        best_value: the smallest of them (inf when there were none); best_iter: its index (-1).
        best: ``snapshot()`` taken at that iteration, before its step (None without a snapshot).
    """

    values: list[float] = field(default_factory=list)
    best_value: float = float("inf")
    best_iter: int = -1
    best: object = None

    @property
    def first(self) -> float | None:
        return self.values[0] if self.values else None

    @property
    def last(self) -> float | None:
        return self.values[-1] if self.values else None


def minimise(opt, iters: int, step: Callable, *, snapshot: Callable | None = None,
             scheduler=None, after_step: Callable | None = None, progress: Callable | None = None) -> Trace:
    """``iters`` steps of ``opt`` on ``step``.

    Args:
        opt: the optimiser (a :class:`~diffav.fit.adam.Adam`: torch.optim's first step imports
            torch._dynamo), over the leaves ``step`` differentiates.
        step: ``step(i) -> loss`` or ``(loss, value)``: the scalar to back-propagate, and the
            float the iteration is ranked and recorded by (default: the loss itself).
        snapshot: ``() -> state``, called when an iteration's value is the best so far (after
            its backward, before its step: the state that was evaluated).
        scheduler: a learning-rate schedule, stepped after each optimiser step.
        after_step: called after each step and schedule (e.g. clamping parameters to their range).
        progress: called once per iteration, last.
    """
    trace = Trace()
    for i in range(iters):
        opt.zero_grad()
        out = step(i)
        loss, value = out if isinstance(out, tuple) else (out, None)
        loss.backward()
        value = float(loss.detach() if value is None else value)
        trace.values.append(value)
        if value < trace.best_value:
            trace.best_value, trace.best_iter = value, i
            if snapshot is not None:
                trace.best = snapshot()
        opt.step()
        if scheduler is not None:
            scheduler.step()
        if after_step is not None:
            after_step()
        if progress is not None:
            progress()
    return trace


def linear_decay(opt, steps: int, final: float = 0.1) -> LinearDecay:
    """Every learning rate decays linearly to ``final`` of its start over ``steps``: Adam at a
    constant rate keeps wandering in the noise of sampled correspondences or renders. ``opt``:
    a :class:`~diffav.fit.adam.Adam` (or any optimiser with ``param_groups``)."""
    return LinearDecay(opt, steps, final)


@contextlib.contextmanager
def torch_threads(n: int | None):
    """Torch on ``n`` intra-op threads inside the block (None: leave it), restored after.

    The fits' tensors are small (23 keypoints, a 14 000-vertex body, a few hundred parameters),
    so an iteration is hundreds of small ops: on a 2-core machine torch's second thread costs
    more in hand-offs than it gains, and its workers spin while Dr.Jit renders on the same cores.
    Measured on 2 loaded cores: the keypoint model's forward and backward 205 -> 39 ms, the
    body's (with offsets) 0.16-0.41 -> 0.11 s."""
    before = torch.get_num_threads()
    if n is not None:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
