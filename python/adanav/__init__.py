"""adanav: AdaNav (uncertainty-adaptive reasoning for VLN-CE) from Python.

The Rust crates are the implementation; this package binds them (``adanav._native``):

- ``adanav.gym``: the Gymnasium environment ``adanav/VLNCE-v0`` over the embedded simulator;
- ``adanav.metrics``: the VLN-CE metrics and ``adanav score``;
- ``adanav.plugin``: AdaNav around a Python model (and optionally a Python env): evaluation,
  training of the UAR block, and the trigger alone;
- ``adanav.ray``: evaluation and training rollouts sharded over Ray actors.
"""

import gymnasium as _gym

from ._native import (  # noqa: F401
    INSTR_FEATURE_DIM,
    OBS_FEATURE_DIM,
    AdanavError,
    Simulator,
    default_checkpoint,
)
from ._native import generate_dataset as _generate_dataset
from . import metrics  # noqa: F401
from .plugin import Trigger, action_entropy, evaluate, evaluate_embedded, train  # noqa: F401

__all__ = [
    "AdanavError",
    "Simulator",
    "Trigger",
    "action_entropy",
    "default_checkpoint",
    "evaluate",
    "evaluate_embedded",
    "generate_dataset",
    "metrics",
    "train",
]


def generate_dataset(out, train=3000, val_seen=1000, val_unseen=1000, train_houses=None,
                     val_unseen_houses=None, seed=0):
    """``adanav generate``: R2R-CE and RxR-CE episodes with gt files under ``out``."""
    return _generate_dataset(str(out), train, val_seen, val_unseen, train_houses,
                             val_unseen_houses, seed)


if "adanav/VLNCE-v0" not in _gym.registry:
    _gym.register(id="adanav/VLNCE-v0", entry_point="adanav.gym:VLNCEEnv",
                  vector_entry_point="adanav.gym:VLNCEVectorEnv")
