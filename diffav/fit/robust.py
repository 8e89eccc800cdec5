"""The one robust loss of the fits: Geman-McClure of squared residuals."""

from __future__ import annotations

import torch


def gmof(sq: torch.Tensor, sigma2: float, scale: float) -> torch.Tensor:
    """Geman-McClure of squared residuals ``sq`` (any shape): ``scale * sq / (sq + sigma2)``.

    Quadratic near 0 (``scale / sigma2 * sq``), bounded by ``scale`` for outliers. The scaling
    is the caller's: ``scale = sigma2`` is the classic GMoF (about ``sq`` for small residuals,
    in the residual's units: the photo fit), ``scale = 1`` a dimensionless cost that saturates
    at 1 (about ``sq / sigma2``: the registration, whose far pairs cost exactly 1).

    Args:
        sq: squared residuals. sigma2: the squared robust scale, in the residual's units squared.
        scale: the bound the cost tends to.
    """
    return scale * sq / (sq + sigma2)
