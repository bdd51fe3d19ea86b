"""The Gymnasium VLN-CE environment over the embedded simulator.

``gymnasium.make("adanav/VLNCE-v0", data="data/default", split="val_unseen", resolution=224)``

- observation: ``{"rgb": uint8 (H, W, 3), "instruction": str}``; the frame is the buffer the
  Rust renderer filled, handed to numpy without a copy;
- actions: ``Discrete(4)`` in VLN-CE's numbering (0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT,
  3 TURN_RIGHT);
- ``reset(seed=..., options={"episode_id": ...})``: the episode by id, else one drawn with
  the env's seeded generator;
- ``terminated`` when STOP is called, ``truncated`` at the step cap (500 by default, STOP
  included);
- ``info``: ``episode_id``, ``position``, ``heading``, ``distance_to_goal`` (geodesic,
  metres) and, when the episode ends, ``metrics`` (NE, SR, OS, SPL, TL, steps, oracle NE,
  nDTW, SDTW) computed by adanav's metrics code;
- reward: the decrease of the geodesic distance to the goal (Eq. 10's progress term), so
  an RL baseline has a signal; VLN-CE itself defines none.
"""

from __future__ import annotations

import os
import string
from typing import Any, Optional

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from ._native import Simulator
from ._typing import Resolution, StrPath

ACTIONS = ("STOP", "MOVE_FORWARD", "TURN_LEFT", "TURN_RIGHT")

#: An observation: ``{"rgb": uint8 (H, W, 3), "instruction": str}`` (batched in the
#: vector env: (N, H, W, 3) and a tuple of N instructions).
Obs = dict[str, Any]


def dataset_files(data: StrPath, split: str,
                  dataset: str = "r2r") -> tuple[str, Optional[str]]:
    """The episodes and gt files of ``split`` in a generated dataset directory."""
    if dataset == "r2r":
        stem = split
    elif dataset == "rxr":
        stem = f"{split}_guide"
    else:
        raise ValueError(f"dataset {dataset!r}: use 'r2r' or 'rxr'")
    d = os.path.join(os.fspath(data), dataset, split)
    episodes = os.path.join(d, f"{stem}.json.gz")
    gt = os.path.join(d, f"{stem}_gt.json.gz")
    if not os.path.isfile(episodes):
        raise FileNotFoundError(
            f"{episodes} does not exist: generate the dataset with `adanav generate --out "
            f"{data}` (or adanav.generate_dataset) or pass episodes=")
    return episodes, (gt if os.path.isfile(gt) else None)


def _resolution(resolution: Resolution) -> tuple[int, int]:
    if isinstance(resolution, int):
        return resolution, resolution
    w, h = resolution
    return int(w), int(h)


class VLNCEEnv(gym.Env[Obs, int]):
    """One VLN-CE episode at a time on the embedded simulator (see the module docstring)."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, data: StrPath = "data/default", split: str = "val_unseen",
                 resolution: Resolution = 224, dataset: str = "r2r",
                 episodes: Optional[StrPath] = None, gt: Optional[StrPath] = None,
                 max_steps: Optional[int] = None, hfov_deg: Optional[float] = None,
                 render_mode: Optional[str] = None) -> None:
        if episodes is None:
            episodes, found_gt = dataset_files(data, split, dataset)
            gt = gt if gt is not None else found_gt
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}: use 'rgb_array' or None")
        self.render_mode = render_mode
        w, h = _resolution(resolution)
        self.sim = Simulator(os.fspath(episodes), w, h, hfov_deg, max_steps,
                             None if gt is None else os.fspath(gt))
        self.episode_ids = self.sim.episode_ids()
        if not self.episode_ids:
            raise ValueError(f"{episodes}: no episodes")
        self._index = {e: i for i, e in enumerate(self.episode_ids)}
        instructions = self.sim.instructions()
        # Text's default charset is alphanumeric only: admit every character the
        # instructions use, so observations lie in the space.
        chars = set(string.printable) | {c for t in instructions for c in t}
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, shape=(h, w, 3), dtype=np.uint8),
            "instruction": spaces.Text(max_length=max(1, max(len(t) for t in instructions)),
                                       min_length=0, charset=frozenset(chars)),
        })
        self.action_space = spaces.Discrete(4)  # type: ignore[assignment]  # ids 0..3
        self._frame: Optional[NDArray[np.uint8]] = None
        self._obs_instruction = ""
        self._distance = 0.0
        self._over = True
        self.episode_id = ""

    def _info(self, end: bool) -> dict[str, Any]:
        position, heading = self.sim.pose()
        info: dict[str, Any] = {
            "episode_id": self.episode_id,
            "position": np.asarray(position, dtype=np.float64),
            "heading": float(heading),
            "distance_to_goal": float(self.sim.distance_to_goal()),
            "steps_taken": int(self.sim.steps_taken()),
        }
        if end:
            info["metrics"] = self.sim.metrics()
        return info

    def reset(self, *, seed: Optional[int] = None,
              options: Optional[dict[str, Any]] = None) -> tuple[Obs, dict[str, Any]]:
        super().reset(seed=seed)
        episode_id = (options or {}).get("episode_id")
        if episode_id is None:
            index = int(self.np_random.integers(len(self.episode_ids)))
        else:
            episode_id = str(episode_id)
            if episode_id not in self._index:
                raise KeyError(f"episode_id {episode_id!r} is not in this split")
            index = self._index[episode_id]
        frame, instruction, self.episode_id = self.sim.reset(index)
        self._frame, self._obs_instruction = frame, instruction
        self._distance = self.sim.distance_to_goal()
        self._over = False
        return {"rgb": frame, "instruction": instruction}, self._info(False)

    def step(self, action: int) -> tuple[Obs, float, bool, bool, dict[str, Any]]:
        if self._over:
            raise RuntimeError("the episode is over: call reset()")
        frame, stopped, capped = self.sim.step(int(action))
        self._frame = frame
        distance = self.sim.distance_to_goal()
        # Progress toward the goal (0 when the distance is not finite on either side).
        reward = float(self._distance - distance) if np.isfinite(distance) and np.isfinite(
            self._distance) else 0.0
        self._distance = distance
        self._over = stopped or capped
        obs = {"rgb": frame, "instruction": self._obs_instruction}
        return obs, reward, bool(stopped), bool(capped), self._info(self._over)

    def render(self) -> Optional[NDArray[np.uint8]]:
        if self.render_mode == "rgb_array":
            return self._frame
        return None


class VLNCEVectorEnv(gym.vector.VectorEnv[Obs, Any, Any]):
    """N episodes stepped together in Rust (one call steps and renders every slot on a thread
    pool and returns one (N, H, W, 3) array): ``gymnasium.make_vec("adanav/VLNCE-v0",
    num_envs=N, ...)``. Autoreset is Gymnasium's next-step mode: the step after an episode
    ends resets that slot (its action ignored, reward 0). ``infos`` hold arrays
    ``distance_to_goal``, ``position``, ``heading``, ``episode_id``, and ``metrics`` (a dict
    where ``_metrics`` is True: the episode ended at this step)."""

    metadata: dict[str, Any] = {"autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 4, data: StrPath = "data/default",
                 split: str = "val_unseen", resolution: Resolution = 224, dataset: str = "r2r",
                 episodes: Optional[StrPath] = None, gt: Optional[StrPath] = None,
                 max_steps: Optional[int] = None, hfov_deg: Optional[float] = None,
                 threads: Optional[int] = None, render_mode: Optional[str] = None) -> None:
        from ._native import BatchSimulator
        if episodes is None:
            episodes, found_gt = dataset_files(data, split, dataset)
            gt = gt if gt is not None else found_gt
        w, h = _resolution(resolution)
        self.num_envs = int(num_envs)
        self.sim = BatchSimulator(os.fspath(episodes), self.num_envs, w, h, hfov_deg, max_steps,
                                  None if gt is None else os.fspath(gt), threads)
        self.episode_ids = self.sim.episode_ids()
        self._index = {e: i for i, e in enumerate(self.episode_ids)}
        from ._native import episode_list
        instructions = [t for _, t in episode_list(os.fspath(episodes))]
        chars = set(string.printable) | {c for t in instructions for c in t}
        self.single_observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, shape=(h, w, 3), dtype=np.uint8),
            "instruction": spaces.Text(max_length=max(1, max(len(t) for t in instructions)),
                                       min_length=0, charset=frozenset(chars)),
        })
        self._instructions = dict(zip(self.episode_ids, instructions))
        self.single_action_space = spaces.Discrete(4)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space,
                                                              self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.render_mode = render_mode
        self._needs_reset = np.ones(self.num_envs, dtype=bool)
        self._distance = np.zeros(self.num_envs)
        self._ids = [""] * self.num_envs

    def _pick(self) -> int:
        return int(self.np_random.integers(len(self.episode_ids)))

    def _obs(self, frames: NDArray[np.uint8]) -> Obs:
        return {"rgb": frames, "instruction": tuple(self._instructions[e] for e in self._ids)}

    def _infos(self, ended: NDArray[np.bool_]) -> tuple[dict[str, Any], NDArray[np.float64]]:
        states = self.sim.states()
        infos: dict[str, Any] = {
            "episode_id": np.array(self._ids, dtype=object),
            "position": np.array([s[0] for s in states], dtype=np.float64),
            "heading": np.array([s[1] for s in states], dtype=np.float64),
            "distance_to_goal": np.array([s[2] for s in states], dtype=np.float64),
        }
        if ended.any():
            infos["metrics"] = np.array([self.sim.metrics(i) if e else None
                                         for i, e in enumerate(ended)], dtype=object)
            infos["_metrics"] = ended.copy()
        return infos, np.array([s[2] for s in states], dtype=np.float64)

    def reset(self, *, seed: Optional[int] = None,
              options: Optional[dict[str, Any]] = None) -> tuple[Obs, dict[str, Any]]:
        super().reset(seed=seed)
        ids = (options or {}).get("episode_ids")
        if ids is not None:
            if len(ids) != self.num_envs:
                raise ValueError(f"episode_ids: {len(ids)} ids for {self.num_envs} envs")
            missing = [e for e in ids if str(e) not in self._index]
            if missing:
                raise KeyError(f"episode_ids {missing} are not in this split")
            resets = [self._index[str(e)] for e in ids]
        else:
            resets = [self._pick() for _ in range(self.num_envs)]
        frames, _, _, self._ids = self.sim.step([0] * self.num_envs, resets)
        self._needs_reset[:] = False
        infos, self._distance = self._infos(np.zeros(self.num_envs, dtype=bool))
        return self._obs(frames), infos

    def step(self, actions: ArrayLike) -> tuple[Obs, NDArray[np.float64], NDArray[np.bool_],
                                                NDArray[np.bool_], dict[str, Any]]:
        actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)
        resets = [self._pick() if r else -1 for r in self._needs_reset]
        frames, stopped, capped, self._ids = self.sim.step(actions.tolist(), resets)
        stopped = np.asarray(stopped) & ~self._needs_reset
        capped = np.asarray(capped) & ~self._needs_reset
        ended = stopped | capped
        infos, distance = self._infos(ended)
        rewards = np.where(self._needs_reset | ~np.isfinite(distance) | ~np.isfinite(
            self._distance), 0.0, self._distance - distance)
        self._distance = distance
        self._needs_reset = ended
        return self._obs(frames), rewards, stopped, capped, infos
