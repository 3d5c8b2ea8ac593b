"""Training of MV6D: the loss, the cyclical learning rate, checkpoints, distributed helpers, the loop.

- ``loss``: :class:`LossConfig`, :func:`loss_dict` (focal segmentation + foreground L1 offsets).
- ``schedule``: the triangular2 cyclical learning rate (:func:`cyclic_lr_scheduler`).
- ``checkpoint``: atomic :func:`save_checkpoint`, safe :func:`load_checkpoint`, :func:`load_model`.
- ``distributed``: torchrun set-up, rank checks, reductions.
- ``trainer``: :class:`TrainConfig` and :func:`train`.
"""

from mv6d.train.checkpoint import CheckpointError, load_checkpoint, load_model, save_checkpoint
from mv6d.train.loss import LossConfig, focal_loss, foreground_l1, loss_dict
from mv6d.train.schedule import cyclic_lr_scheduler, triangular2_lr
from mv6d.train.trainer import TrainConfig, evaluate, train

__all__ = [
    "CheckpointError",
    "LossConfig",
    "TrainConfig",
    "cyclic_lr_scheduler",
    "evaluate",
    "focal_loss",
    "foreground_l1",
    "load_checkpoint",
    "load_model",
    "loss_dict",
    "save_checkpoint",
    "train",
    "triangular2_lr",
]
