"""Cyclical learning rate, policy "triangular2" (Smith 2017, "Cyclical Learning Rates for Training
Neural Networks"), indexed by optimiser step.

The rate rises linearly from ``base_lr`` to a peak over half a cycle and falls back over the
other half; the peak's height above ``base_lr`` halves every cycle. With the half cycle ``h``
(steps) and step ``s >= 0``:

    cycle = floor(1 + s / (2 h))
    x     = |s / h - 2 cycle + 1|
    lr(s) = base_lr + (max_lr - base_lr) * max(0, 1 - x) / 2^(cycle - 1)

so ``lr(0) = base_lr``, ``lr(h) = max_lr``, ``lr(2h) = base_lr``, ``lr(3h) = base_lr + (max_lr -
base_lr) / 2``. The scheduler is ``torch.optim.lr_scheduler.CyclicLR`` (which implements exactly
this) without momentum cycling, so it works with Adam; :func:`triangular2_lr` is the closed form.
"""

from __future__ import annotations

import math

import torch

__all__ = ["triangular2_lr", "cyclic_lr_scheduler"]


def _check(base_lr: float, max_lr: float, cycle_steps: int) -> None:
    for name, value in (("base_lr", base_lr), ("max_lr", max_lr)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    if max_lr < base_lr:
        raise ValueError(f"max_lr must be >= base_lr, got max_lr {max_lr} < base_lr {base_lr}")
    if isinstance(cycle_steps, bool) or not isinstance(cycle_steps, int) or cycle_steps < 2:
        raise ValueError(f"cycle_steps must be an int >= 2 (a full cycle, up and down), got {cycle_steps!r}")


def triangular2_lr(step: int, base_lr: float, max_lr: float, cycle_steps: int) -> float:
    """Learning rate at optimiser step ``step`` (closed form of the module docstring).

    Args:
        step: number of optimiser steps taken so far, >= 0.
        base_lr: lowest rate (start and end of every cycle).
        max_lr: peak of the first cycle.
        cycle_steps: steps of one full cycle (up and down), >= 2; the half cycle is
            ``cycle_steps / 2``.
    """
    _check(base_lr, max_lr, cycle_steps)
    if isinstance(step, bool) or not isinstance(step, int) or step < 0:
        raise ValueError(f"step must be an int >= 0, got {step!r}")
    half = cycle_steps / 2
    cycle = math.floor(1 + step / (2 * half))
    x = abs(step / half - 2 * cycle + 1)
    return base_lr + (max_lr - base_lr) * max(0.0, 1.0 - x) / 2 ** (cycle - 1)


def cyclic_lr_scheduler(
    optimizer: torch.optim.Optimizer, base_lr: float, max_lr: float, cycle_steps: int
) -> torch.optim.lr_scheduler.CyclicLR:
    """The triangular2 scheduler; call ``scheduler.step()`` after every ``optimizer.step()``.

    Creating it sets the optimiser's rate to ``base_lr`` (step 0). Its ``state_dict`` holds
    only numbers, lists and strings, so it survives ``torch.load(..., weights_only=True)``.

    Args:
        optimizer: e.g. ``torch.optim.Adam``; every parameter group follows the same schedule.
        base_lr, max_lr, cycle_steps: as in :func:`triangular2_lr`.
    """
    _check(base_lr, max_lr, cycle_steps)
    return torch.optim.lr_scheduler.CyclicLR(
        optimizer,
        base_lr=base_lr,
        max_lr=max_lr,
        step_size_up=cycle_steps / 2,
        mode="triangular2",
        cycle_momentum=False,  # Adam has no momentum parameter to cycle
    )
