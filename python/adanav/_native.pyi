"""Type stubs of ``adanav._native``, the compiled extension (python/src/*.rs).

The functions that return ``str`` return JSON text (``generate_dataset``: the Rust debug
form of its summary); the modules of the ``adanav`` package parse it into the classes of
``adanav.results``.
"""

import os
from pathlib import Path
from typing import Any, Callable, Optional, Sequence, Union, final

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "AdanavError",
    "BatchSimulator",
    "INSTR_FEATURE_DIM",
    "OBS_FEATURE_DIM",
    "Simulator",
    "Trigger",
    "action_entropy_of",
    "count_episodes",
    "default_checkpoint",
    "embedded_feature_dims",
    "episode_list",
    "episode_metrics",
    "evaluate_embedded",
    "evaluate_plugin",
    "generate_dataset",
    "score_files",
    "score_records",
    "score_trajectories",
    "train_distributed",
    "train_plugin",
    "train_rollouts",
    "write_episode_subset",
]

_Path = Union[str, os.PathLike[str]]
_Frame = NDArray[np.uint8]
_Vec3 = list[float]

class AdanavError(RuntimeError):
    """An adanav operation failed (the message names the file, episode or field)."""

OBS_FEATURE_DIM: int
INSTR_FEATURE_DIM: int

# ---- sim.rs ----

@final
class Simulator:
    """The embedded simulator over an episodes file."""

    def __new__(
        cls,
        episodes: _Path,
        width: int = 224,
        height: int = 224,
        hfov_deg: Optional[float] = None,
        max_steps: Optional[int] = None,
        gt: Optional[_Path] = None,
    ) -> Simulator: ...
    def __len__(self) -> int: ...
    def episode_ids(self) -> list[str]: ...
    def instructions(self) -> list[str]: ...
    @property
    def max_steps(self) -> int: ...
    def reset(self, index: int) -> tuple[_Frame, str, str]:
        """Starts episode ``index``: (frame (H, W, 3), instruction, episode id)."""
    def step(self, action: int) -> tuple[_Frame, bool, bool]:
        """(frame, stop called, step cap reached)."""
    def pose(self) -> tuple[_Vec3, float]:
        """(position [x, y, z] metres, heading radians)."""
    def distance_to_goal(self) -> float: ...
    def steps_taken(self) -> int: ...
    def metrics(self) -> dict[str, float]:
        """The episode's metrics so far (no ``ndtw`` / ``sdtw`` without a gt file)."""

@final
class BatchSimulator:
    """N simulator episodes stepped together."""

    def __new__(
        cls,
        episodes: _Path,
        num_envs: int,
        width: int = 224,
        height: int = 224,
        hfov_deg: Optional[float] = None,
        max_steps: Optional[int] = None,
        gt: Optional[_Path] = None,
        threads: Optional[int] = None,
    ) -> BatchSimulator: ...
    def step(
        self, actions: Sequence[int], resets: Sequence[int]
    ) -> tuple[_Frame, list[bool], list[bool], list[str]]:
        """(frames (N, H, W, 3), stopped, capped, episode ids)."""
    def states(self) -> list[tuple[_Vec3, float, float]]:
        """Per slot: (position, heading, geodesic distance to the goal)."""
    def metrics(self, slot: int) -> dict[str, float]: ...
    def episode_ids(self) -> list[str]: ...

def generate_dataset(
    out: _Path,
    train: int = 3000,
    val_seen: int = 1000,
    val_unseen: int = 1000,
    train_houses: Optional[int] = None,
    val_unseen_houses: Optional[int] = None,
    seed: int = 0,
) -> str:
    """The dataset summary as Rust debug text (``adanav.generate_dataset`` parses it)."""

# ---- metrics.rs ----

def score_files(
    episodes: _Path,
    gt: _Path,
    trajectories: _Path,
    distance: str = "geodesic",
    dtw: str = "fast",
    aggregate: str = "vlnce",
    threshold: float = 3.0,
    missing: str = "reset",
    out: Optional[_Path] = None,
) -> str:
    """metrics.json's text."""

def score_trajectories(
    episodes: _Path,
    gt: _Path,
    trajectories_json: str,
    distance: str = "geodesic",
    dtw: str = "fast",
    aggregate: str = "vlnce",
    threshold: float = 3.0,
    missing: str = "reset",
    out: Optional[_Path] = None,
) -> str:
    """metrics.json's text."""

def score_records(
    episodes: _Path, gt: _Path, records: _Path, out: Optional[_Path] = None
) -> str:
    """metrics.json's text."""

def episode_metrics(
    positions: Sequence[Sequence[float]],
    stop: bool,
    reference: Sequence[Sequence[float]],
    goals: Sequence[Sequence[float]],
    threshold: float = 3.0,
    dtw: str = "fast",
) -> dict[str, float]: ...

# ---- plugin.rs ----

def evaluate_plugin(
    model: Any,
    episodes: _Path,
    out: _Path,
    env_factory: Optional[Callable[[str], Any]] = None,
    gt: Optional[_Path] = None,
    reasoning: str = "none",
    uar: Optional[_Path] = None,
    calibration: Optional[_Path] = None,
    modes: str = "all",
    limit: Optional[int] = None,
    batch: int = 1,
    resume: bool = False,
    seed: int = 0,
    width: int = 224,
    height: int = 224,
    hfov_deg: Optional[float] = None,
    max_steps: Optional[int] = None,
    model_id: str = "null",
    reasoning_text: str = "model",
) -> str:
    """The evaluation summary as JSON text."""

def train_plugin(
    model: Any,
    episodes: _Path,
    out: _Path,
    config_json: str = "{}",
    tau0: Optional[float] = None,
    env_factory: Optional[Callable[[str], Any]] = None,
    resume: bool = False,
    max_iterations_this_call: Optional[int] = None,
    width: int = 224,
    height: int = 224,
    hfov_deg: Optional[float] = None,
    max_steps: Optional[int] = None,
    reasoning_text: str = "model",
) -> str:
    """``{"iterations_done", "logs"}`` as JSON text."""

def action_entropy_of(
    kind: str,
    distributions: Sequence[Sequence[float]],
    vocab_size: int = 0,
    bound: str = "lower",
) -> tuple[float, float, float, bool]:
    """(value, lower, upper, exact), nats."""

@final
class Trigger:
    """The trigger alone, one decision at a time."""

    def __new__(
        cls,
        reasoning: str = "adanav",
        uar: Optional[_Path] = None,
        calibration: Optional[_Path] = None,
        modes: str = "all",
        seed: int = 0,
    ) -> Trigger: ...
    def begin(self, episode_id: str, rollout_index: int = 0, instruction: str = "") -> None: ...
    @property
    def feature_dims(self) -> Optional[tuple[int, int]]: ...
    def decide(
        self,
        entropy: float,
        obs_feature: Optional[Sequence[float]] = None,
        instruction_feature: Optional[Sequence[float]] = None,
        draft_stop: bool = False,
        forward_steps: int = 0,
    ) -> tuple[Optional[str], Optional[list[float]]]:
        """(mode or None, p_final of the lambda-based kinds or None)."""

# ---- embedded.rs ----

def default_checkpoint() -> Path: ...
def evaluate_embedded(
    episodes: _Path,
    out: _Path,
    checkpoint: Optional[_Path] = None,
    gt: Optional[_Path] = None,
    reasoning: str = "none",
    uar: Optional[_Path] = None,
    calibration: Optional[_Path] = None,
    modes: Optional[str] = None,
    limit: Optional[int] = None,
    batch: int = 8,
    resume: bool = False,
    seed: int = 0,
    instruction_spans: bool = True,
    reasoning_text: str = "model",
) -> str:
    """The evaluation summary (with ``throughput``) as JSON text."""

def write_episode_subset(
    src: _Path,
    ids: Sequence[str],
    dst: _Path,
    src_gt: Optional[_Path] = None,
    dst_gt: Optional[_Path] = None,
) -> int: ...

# ---- distributed.rs ----

def episode_list(episodes: _Path) -> list[tuple[str, str]]:
    """(episode id, instruction) per episode, in file order."""

def train_distributed(
    feature_dims: tuple[int, int],
    num_episodes: int,
    out: _Path,
    config_json: str,
    rollout_fn: Callable[[bytes, float, list[tuple[int, int]]], Sequence[str]],
    resume: bool = False,
    max_iterations_this_call: Optional[int] = None,
) -> str:
    """``{"iterations_done", "logs"}`` as JSON text."""

def train_rollouts(
    episodes: _Path,
    config_json: str,
    uar_bytes: bytes,
    lambda_: float,
    jobs: Sequence[tuple[int, int]],
    model: Any = None,
    checkpoint: Optional[_Path] = None,
    env_factory: Optional[Callable[[str], Any]] = None,
    width: int = 224,
    height: int = 224,
    hfov_deg: Optional[float] = None,
    max_steps: Optional[int] = None,
) -> list[str]:
    """One rollout JSON text per job."""

def embedded_feature_dims(checkpoint: Optional[_Path] = None) -> tuple[int, int]: ...
def count_episodes(episodes: _Path) -> int: ...
