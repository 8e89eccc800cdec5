"""Adam and its schedules for the fits, without ``torch.optim``.

``torch.optim.Optimizer`` wraps its methods in ``torch._disable_dynamo``, which imports all of
``torch._dynamo`` the first time one is called: 3.1 s of a fresh ``diffav avatar`` process on 2
cores (the photo fit is its only optimiser), more than the whole keypoint fit. :class:`Adam` is
``torch.optim.Adam``'s update as torch runs it on the CPU (its single-tensor path, the same
floating-point operations in the same order, so the same bits), and :class:`CosineDecay` is
``torch.optim.lr_scheduler.CosineAnnealingLR``'s recursion, :class:`LinearDecay` the
``LambdaLR`` of :func:`diffav.fit.loop.linear_decay`; tests/test_fit.py compares them with torch's.
"""

from __future__ import annotations

import math

import torch


class Adam:
    """``torch.optim.Adam(params, lr, betas, eps)`` (no weight decay, no amsgrad).

    Args:
        params: tensors, or dicts ``{"params": [...], "lr": ...}`` (param groups, as torch's).
        lr: the step size of groups that do not give one.
    """

    def __init__(self, params, lr: float = 1e-3, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        params = list(params)
        if not params:
            raise ValueError("Adam got an empty parameter list")
        groups = params if isinstance(params[0], dict) else [{"params": params}]
        self.param_groups = [{**g, "params": list(g["params"]), "lr": g.get("lr", lr)} for g in groups]
        self.betas, self.eps = betas, eps
        self.state: dict[torch.Tensor, dict] = {}

    def zero_grad(self) -> None:
        for g in self.param_groups:
            for p in g["params"]:
                p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        beta1, beta2 = self.betas
        for g in self.param_groups:
            lr = g["lr"]
            for p in g["params"]:
                if p.grad is None:
                    continue
                s = self.state.get(p)
                if s is None:
                    s = self.state[p] = {"step": 0, "exp_avg": torch.zeros_like(p), "exp_avg_sq": torch.zeros_like(p)}
                s["step"] += 1
                grad, exp_avg, exp_avg_sq = p.grad, s["exp_avg"], s["exp_avg_sq"]
                exp_avg.lerp_(grad, 1 - beta1)
                exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
                # torch keeps the step count in a float32 tensor and reads it back as a float
                step = float(torch.tensor(float(s["step"]), dtype=torch.float32))
                bias_correction1 = 1 - beta1**step
                bias_correction2 = 1 - beta2**step
                denom = (exp_avg_sq.sqrt() / bias_correction2**0.5).add_(self.eps)
                p.addcdiv_(exp_avg, denom, value=-(lr / bias_correction1))


class CosineDecay:
    """``CosineAnnealingLR(opt, T_max, eta_min)`` for :class:`Adam`: every group's rate falls
    from its start to ``eta_min`` along half a cosine over ``T_max`` steps (torch's recursion,
    stepped once after each optimiser step)."""

    def __init__(self, opt: Adam, T_max: int, eta_min: float = 0.0):
        self.opt, self.T_max, self.eta_min = opt, T_max, eta_min
        self.base_lrs = [g["lr"] for g in opt.param_groups]
        self.last_epoch = 0

    def step(self) -> None:
        self.last_epoch += 1
        e, T = self.last_epoch, self.T_max
        for g, base in zip(self.opt.param_groups, self.base_lrs):
            if (e - 1 - T) % (2 * T) == 0:
                g["lr"] = g["lr"] + (base - self.eta_min) * (1 - math.cos(math.pi / T)) / 2
            else:
                g["lr"] = (1 + math.cos(math.pi * e / T)) / (1 + math.cos(math.pi * (e - 1) / T)) * (g["lr"] - self.eta_min) + self.eta_min


class LinearDecay:
    """Every group's rate falls linearly from its start to ``final`` of it over ``steps`` steps,
    then stays: ``base * (1 - (1 - final) * min(n / max(steps - 1, 1), 1))`` for the n-th step,
    as ``LambdaLR(opt, that lambda)`` sets it (the same product, so the same bits). Set on
    construction, stepped once after each optimiser step. ``opt``: an :class:`Adam` or any
    optimiser with ``param_groups``."""

    def __init__(self, opt, steps: int, final: float = 0.1):
        self.opt, self.steps, self.final, self.n = opt, steps, final, 0
        self.base_lrs = [g["lr"] for g in opt.param_groups]
        self._apply()

    def factor(self, n: int) -> float:
        return 1.0 - (1.0 - self.final) * min(n / max(self.steps - 1, 1), 1.0)

    def _apply(self) -> None:
        f = self.factor(self.n)
        for g, base in zip(self.opt.param_groups, self.base_lrs):
            g["lr"] = base * f

    def step(self) -> None:
        self.n += 1
        self._apply()


class LinearWarmup:
    """Every group's rate ramps up linearly to its start value over the first ``steps`` steps
    (``base * min(1, (n + 1) / steps)`` for the n-th step), then stays. Set on construction,
    stepped once after each optimiser step, like torch's schedules."""

    def __init__(self, opt: Adam, steps: int):
        self.opt, self.steps, self.n = opt, max(int(steps), 1), 0
        self.base_lrs = [g["lr"] for g in opt.param_groups]
        self._apply()

    def _apply(self) -> None:
        f = min(1.0, (self.n + 1) / self.steps)
        for g, base in zip(self.opt.param_groups, self.base_lrs):
            g["lr"] = base * f

    def step(self) -> None:
        self.n += 1
        self._apply()
