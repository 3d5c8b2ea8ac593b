"""Distributed data-parallel helpers: set-up from torchrun's environment, rank checks, reductions.

``torchrun --nproc_per_node G -m mv6d train ...`` starts ``G`` processes and gives each the
environment variables ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK`` (and ``MASTER_ADDR`` /
``MASTER_PORT``). :func:`init_distributed` reads them and joins the process group: NCCL with
one GPU per process (``cuda:LOCAL_RANK``) on CUDA, Gloo on the CPU. Without those variables (or
with ``WORLD_SIZE=1``) it is a single process and no process group is made; every helper below
then works as the identity.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist

__all__ = [
    "DistInfo",
    "resolve_device",
    "init_distributed",
    "is_distributed",
    "is_main_process",
    "barrier",
    "all_reduce_mean",
    "all_gather_object",
    "cleanup",
]

_ENV_VARS = ("RANK", "WORLD_SIZE", "LOCAL_RANK")


@dataclass(frozen=True)
class DistInfo:
    """Where this process stands in the job."""

    rank: int
    """Global rank, ``0..world_size-1``."""
    world_size: int
    """Number of processes."""
    local_rank: int
    """Rank on this machine (selects the GPU)."""
    device: torch.device
    """The device this process computes on."""

    @property
    def is_main(self) -> bool:
        """True on rank 0, the process that logs and writes files."""
        return self.rank == 0


def resolve_device(device: str, local_rank: int = 0) -> torch.device:
    """``"auto"`` -> ``cuda:local_rank`` when CUDA is available, else the CPU; else ``device``.

    Raises:
        ValueError: an unknown device string, or ``"cuda..."`` without CUDA.
    """
    if device == "auto":
        return torch.device("cuda", local_rank) if torch.cuda.is_available() else torch.device("cpu")
    try:
        resolved = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {device!r}") from None
    if resolved.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {device!r} asks for CUDA, but CUDA is not available here")
        if resolved.index is None:
            resolved = torch.device("cuda", local_rank)
    elif resolved.type != "cpu":
        raise ValueError(f"device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {device!r}")
    return resolved


def _env_int(name: str) -> int:
    text = os.environ[name]
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"environment variable {name} must be an integer, got {text!r}") from None
    if value < 0:
        raise ValueError(f"environment variable {name} must be >= 0, got {value}")
    return value


def init_distributed(device: str = "auto") -> DistInfo:
    """Join the process group torchrun describes, or describe a single process.

    Args:
        device: ``"auto"``, ``"cpu"``, ``"cuda"`` or ``"cuda:N"`` (see :func:`resolve_device`);
            under torchrun, ``"auto"`` and ``"cuda"`` give each process ``cuda:LOCAL_RANK``.

    Returns:
        The :class:`DistInfo`. With ``WORLD_SIZE > 1`` the default process group is initialised
        (``env://``), with backend ``"nccl"`` on CUDA and ``"gloo"`` on the CPU.

    Raises:
        ValueError: only some of RANK / WORLD_SIZE / LOCAL_RANK are set, or they disagree.
    """
    present = [name for name in _ENV_VARS if name in os.environ]
    if not present:
        return DistInfo(0, 1, 0, resolve_device(device))
    if len(present) != len(_ENV_VARS):
        missing = [name for name in _ENV_VARS if name not in os.environ]
        raise ValueError(f"distributed environment is incomplete: {present} are set but {missing} are not")
    rank, world_size, local_rank = (_env_int(name) for name in _ENV_VARS)
    if world_size < 1 or rank >= world_size:
        raise ValueError(f"RANK must be in 0..WORLD_SIZE-1, got RANK={rank}, WORLD_SIZE={world_size}")
    resolved = resolve_device(device, local_rank)
    if world_size == 1:
        return DistInfo(0, 1, local_rank, resolved)
    if resolved.type == "cuda":
        torch.cuda.set_device(resolved)
    if not dist.is_initialized():
        dist.init_process_group(
            backend="nccl" if resolved.type == "cuda" else "gloo",
            init_method="env://",
            rank=rank,
            world_size=world_size,
        )
    return DistInfo(rank, world_size, local_rank, resolved)


def is_distributed() -> bool:
    """True inside an initialised process group of more than one process."""
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def is_main_process() -> bool:
    """True on rank 0, and in a single process."""
    return not is_distributed() or dist.get_rank() == 0


def barrier() -> None:
    """Wait for every process (no-op in a single process)."""
    if is_distributed():
        dist.barrier()


def all_reduce_mean(values: Mapping[str, torch.Tensor | float], device: torch.device | None = None) -> dict[str, float]:
    """The mean over all processes of each scalar, for logging.

    Args:
        values: ``name -> scalar`` (0-d tensor or number), the same names on every process.
        device: where to reduce (the process's compute device: NCCL needs CUDA tensors);
            None: the device of the first tensor, else the CPU.

    Returns:
        ``name -> mean`` as Python floats (the values themselves in a single process).
    """
    names = list(values)
    if not names:
        return {}
    if device is None:
        device = next((v.device for v in values.values() if isinstance(v, torch.Tensor)), torch.device("cpu"))
    stacked = torch.stack(
        [torch.as_tensor(values[n], dtype=torch.float64).detach().to(device).reshape(()) for n in names]
    )
    if is_distributed():
        dist.all_reduce(stacked, op=dist.ReduceOp.SUM)
        stacked /= dist.get_world_size()
    return dict(zip(names, stacked.cpu().tolist()))


def all_gather_object(value: Any) -> list[Any]:
    """Every process's ``value`` (picklable), in rank order; ``[value]`` in a single process."""
    if not is_distributed():
        return [value]
    gathered: list[Any] = [None] * dist.get_world_size()
    dist.all_gather_object(gathered, value)
    return gathered


def cleanup() -> None:
    """Leave the process group, if one was joined."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()
