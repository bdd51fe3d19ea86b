"""adanav: AdaNav (uncertainty-adaptive reasoning for VLN-CE) from Python.

The Rust crates are the implementation; this package binds them (``adanav._native``):

- ``adanav.gym``: the Gymnasium environment ``adanav/VLNCE-v0`` over the embedded simulator;
- ``adanav.metrics``: the VLN-CE metrics and ``adanav score``;
- ``adanav.plugin``: AdaNav around a Python model (and optionally a Python env): evaluation,
  training of the UAR block, and the trigger alone;
- ``adanav.ray``: evaluation and training rollouts sharded over Ray actors;
- ``adanav.results``: the typed results these return (frozen dataclasses with
  ``as_dict()``).
"""

from __future__ import annotations

import os
from typing import Optional

import gymnasium as _gym

from ._native import (  # noqa: F401
    INSTR_FEATURE_DIM,
    OBS_FEATURE_DIM,
    AdanavError,
    Simulator,
    default_checkpoint,
)
from ._native import generate_dataset as _generate_dataset
from . import metrics, results  # noqa: F401
from ._typing import StrPath
from .plugin import Trigger, action_entropy, evaluate, evaluate_embedded, train  # noqa: F401
from .results import (  # noqa: F401
    DatasetSummary,
    EmbeddedEvalSummary,
    EvalSummary,
    MetricsReport,
    TrainResult,
)

__all__ = [
    "AdanavError",
    "DatasetSummary",
    "EmbeddedEvalSummary",
    "EvalSummary",
    "INSTR_FEATURE_DIM",
    "MetricsReport",
    "OBS_FEATURE_DIM",
    "Simulator",
    "TrainResult",
    "Trigger",
    "action_entropy",
    "default_checkpoint",
    "evaluate",
    "evaluate_embedded",
    "generate_dataset",
    "metrics",
    "results",
    "train",
]


def generate_dataset(out: StrPath, train: int = 3000, val_seen: int = 1000,
                     val_unseen: int = 1000, train_houses: Optional[int] = None,
                     val_unseen_houses: Optional[int] = None, seed: int = 0) -> DatasetSummary:
    """``adanav generate``: R2R-CE and RxR-CE episodes with gt files under ``out``. Returns
    a :class:`~adanav.results.DatasetSummary` (per split: episodes, houses, mean geodesic
    distance, ...; the R2R vocabulary size)."""
    return DatasetSummary.from_native(_generate_dataset(
        os.fspath(out), train, val_seen, val_unseen, train_houses, val_unseen_houses, seed))


if "adanav/VLNCE-v0" not in _gym.registry:
    _gym.register(id="adanav/VLNCE-v0", entry_point="adanav.gym:VLNCEEnv",
                  vector_entry_point="adanav.gym:VLNCEVectorEnv")
