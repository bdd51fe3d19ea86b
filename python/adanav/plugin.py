"""AdaNav as a plugin around a Python model, and optionally a Python environment.

The loop, the action entropy, the trigger (prior, trained UAR block, baselines), the
records and the scoring are adanav's Rust code (the same ``run_eval`` as ``adanav eval``);
this module only adapts what a user's objects return.

**Model protocol** (any object; methods marked optional may be missing)::

    begin(slot, episode_id, instruction, seed)   # optional: an episode starts in a slot
    act(slot, obs) -> dict                       # an action for the current observation
    reason(slot, mode) -> str | (str, tokens)    # a reasoning text, kept in the context
    observe(slot, obs)                           # optional: frames of steps without a call
    end(slot)                                    # optional: the slot's episode ended
    feature_dims = (obs_dim, instr_dim)          # optional: when act returns features

``act`` returns a dict (or an object with these attributes):

- ``text``: the action text (NaVILA phrasing, e.g. ``"move forward 75 cm"``), parsed by
  adanav's NaVILA parser unless ``actions`` (a list of ids 0..3) is given;
- the per-token distributions of the generated action tokens, one of ``logprobs``
  (top-k log-probabilities per token, with ``vocab_size``), ``probs`` or ``logits`` (full
  vectors per token); the action entropy H_t is computed from them;
- optional ``obs_features`` / ``instr_features`` (o_t and I for the UAR block; without
  them adanav's light local encoder computes them from ``obs["rgb"]`` and the
  instruction), ``tokens`` (tokens decoded).

``mode`` is ``"description"``, ``"summary"``, ``"error_correction"`` or ``"generic"``.

**Env protocol**: ``env_factory(episode) -> env``, where ``episode`` is the episodes
file's entry as a dict. ``env.reset()`` returns ``obs`` or ``(obs, info)``;
``env.step(action)`` returns ``(obs, done)`` or Gymnasium's ``(obs, reward, terminated,
truncated, info)``. ``distance_to_goal`` (geodesic, metres), ``position`` ([x, y, z]) and
``heading`` (radians) are read from ``info`` or ``obs``, as habitat-lab's VLN-CE env
reports them. Without an env factory the embedded simulator runs, with observations
``{"rgb": (H, W, 3) uint8, "instruction": str}``.
"""

from __future__ import annotations

import json
import os
import sys
from typing import Any, Callable, NamedTuple, Optional, Tuple, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _native
from ._typing import EnvFactory, Resolution, StrPath
from .results import ActResult, EmbeddedEvalSummary, EvalSummary, TrainResult

DIST_KINDS = ("logprobs", "probs", "logits")


def _get(out: Any, key: str, default: Any = None) -> Any:
    if isinstance(out, dict):
        return out.get(key, default)
    return getattr(out, key, default)


def _rows(name: str, d: Any) -> list[list[float]]:
    if isinstance(d, np.ndarray):
        if d.ndim != 2:
            raise ValueError(f"act(): {name} must be one vector per generated token (2-D), "
                             f"got shape {d.shape}")
        rows: list[list[float]] = d.astype(np.float32, copy=False).tolist()
        return rows
    return [np.asarray(r, dtype=np.float32).tolist() for r in d]


def _vector(name: str, v: Optional[ArrayLike]) -> Optional[list[float]]:
    if v is None:
        return None
    out: list[float] = np.asarray(v, dtype=np.float32).reshape(-1).tolist()
    return out


class _ModelAdapter:
    """The canonical protocol the Rust side calls (plain values only)."""

    def __init__(self, model: Any) -> None:
        if not callable(getattr(model, "act", None)):
            raise TypeError(f"{type(model).__name__} has no act(slot, obs) method")
        if not callable(getattr(model, "reason", None)):
            raise TypeError(f"{type(model).__name__} has no reason(slot, mode) method")
        self.model = model
        dims = getattr(model, "feature_dims", None)
        if callable(dims):
            dims = dims()
        self.own_features = dims is not None
        self.dims = tuple(dims) if dims is not None else (_native.OBS_FEATURE_DIM,
                                                          _native.INSTR_FEATURE_DIM)

    def feature_dims(self) -> Tuple[int, int]:
        return self.dims

    def begin(self, slot: int, episode_id: str, instruction: str, seed: int) -> None:
        f = getattr(self.model, "begin", None)
        if f is not None:
            f(slot, episode_id, instruction, seed)

    def act(self, slot: int, obs: Any) -> ActResult:
        out = self.model.act(slot, obs)
        text = _get(out, "text")
        if not isinstance(text, str):
            raise TypeError(f"act() must return a 'text' string, got {type(text).__name__}")
        kinds = [k for k in DIST_KINDS if _get(out, k) is not None]
        if len(kinds) != 1:
            raise ValueError("act() must return exactly one of 'logprobs' (top-k per token, "
                             "with 'vocab_size'), 'probs' or 'logits' (full vectors per token); "
                             f"got {kinds or 'none'}")
        kind = kinds[0]
        vocab = int(_get(out, "vocab_size", 0) or 0)
        actions = _get(out, "actions")
        if actions is not None:
            actions = [int(a) for a in actions]
            if any(a < 0 or a > 3 for a in actions):
                raise ValueError(f"act(): actions {actions} must be ids 0..3")
        obs_f = _vector("obs_features", _get(out, "obs_features"))
        instr_f = _vector("instr_features", _get(out, "instr_features"))
        rgb: Optional[NDArray[np.uint8]] = None
        if obs_f is None:
            rgb = obs.get("rgb") if isinstance(obs, dict) else getattr(obs, "rgb", None)
            if rgb is not None:
                rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
        tokens = _get(out, "tokens")
        return ActResult(text=text, actions=actions, kind=kind,
                         distributions=_rows(kind, _get(out, kind)), vocab_size=vocab,
                         obs_features=obs_f, instr_features=instr_f,
                         tokens=None if tokens is None else int(tokens), rgb=rgb)

    def reason(self, slot: int, mode: str) -> Tuple[str, int]:
        out = self.model.reason(slot, mode)
        if isinstance(out, str):
            return out, len(out.split())
        if isinstance(out, tuple):
            return str(out[0]), int(out[1])
        return str(_get(out, "text")), int(_get(out, "tokens", 0))

    def insert_reasoning(self, slot: int, mode: str, text: str) -> int:
        f = getattr(self.model, "insert_reasoning", None)
        if f is None:
            raise TypeError(
                "reasoning_text='oracle' puts the oracle's reasoning text into the model's "
                "context: give the model an insert_reasoning(slot, mode, text) method "
                "(returning the tokens it counts, or None)")
        out = f(slot, mode, text)
        return len(text.split()) if out is None else int(out)

    def observe(self, slot: int, obs: Any) -> None:
        f = getattr(self.model, "observe", None)
        if f is not None:
            f(slot, obs)

    def end(self, slot: int) -> None:
        f = getattr(self.model, "end", None)
        if f is not None:
            f(slot)


def _lookup(key: str, info: Any, obs: Any) -> Any:
    for src in (info, obs):
        if isinstance(src, dict) and key in src:
            return src[key]
    raise KeyError(f"the env reported no {key!r} (in info or obs)")


class EnvReset(NamedTuple):
    """A user env's reset in the canonical form the Rust loop reads: ``obs`` (what the model
    sees), ``distance_to_goal`` (geodesic, metres), ``position`` ([x, y, z], metres),
    ``heading`` (radians)."""

    obs: Any
    distance_to_goal: float
    position: list[float]
    heading: float


class EnvStep(NamedTuple):
    """A user env's step in the canonical form: ``obs``, ``done`` (the episode ended) and
    the state after the step as in :class:`EnvReset`."""

    obs: Any
    done: bool
    distance_to_goal: float
    position: list[float]
    heading: float


class _EnvAdapter:
    """One user env in the canonical protocol: reset -> :class:`EnvReset`; step ->
    :class:`EnvStep`."""

    def __init__(self, env: Any, episode_id: Optional[str]) -> None:
        self.env, self.episode_id = env, episode_id

    def _state(self, obs: Any, info: Any) -> Tuple[float, list[float], float]:
        try:
            d = float(_lookup("distance_to_goal", info, obs))
            p = [float(x) for x in np.asarray(_lookup("position", info, obs)).reshape(3)]
            h = float(_lookup("heading", info, obs))
        except (KeyError, ValueError) as e:
            raise ValueError(f"episode {self.episode_id}: {e}") from None
        return d, p, h

    def reset(self) -> EnvReset:
        out = self.env.reset()
        obs, info = out if isinstance(out, tuple) and len(out) == 2 else (out, {})
        return EnvReset(obs, *self._state(obs, info))

    def step(self, action: int) -> EnvStep:
        out = self.env.step(action)
        if isinstance(out, tuple) and len(out) == 5:
            obs, _reward, terminated, truncated, info = out
            done = bool(terminated or truncated)
        elif isinstance(out, tuple) and len(out) == 2:
            (obs, done), info = out, {}
        else:
            raise ValueError(f"episode {self.episode_id}: step() must return (obs, done) or "
                             "(obs, reward, terminated, truncated, info)")
        return EnvStep(obs, bool(done), *self._state(obs, info))


def _factory(env_factory: Optional[EnvFactory]) -> Optional[Callable[[str], _EnvAdapter]]:
    if env_factory is None:
        return None

    def make(episode_json: str) -> _EnvAdapter:
        ep = json.loads(episode_json)
        return _EnvAdapter(env_factory(ep), ep.get("episode_id"))

    return make


def gym_env_factory(env: Any) -> EnvFactory:
    """An env factory over one Gymnasium env that takes ``options={"episode_id": ...}``
    (such as ``adanav/VLNCE-v0``): each episode resets it to that episode."""
    class _Episode:
        def __init__(self, episode_id: str) -> None:
            self.episode_id = episode_id

        def reset(self) -> Any:
            return env.reset(options={"episode_id": self.episode_id})

        def step(self, action: int) -> Any:
            return env.step(action)

    return lambda episode: _Episode(episode["episode_id"])


def _model_id(model: Any, model_id: Any) -> str:
    if model_id is None:
        model_id = {"python_model": f"{type(model).__module__}.{type(model).__qualname__}"}
    return json.dumps(model_id)


def _path(p: Optional[StrPath]) -> Optional[str]:
    return None if p is None else os.fspath(p)


def _resolution(resolution: Resolution) -> Tuple[int, int]:
    if isinstance(resolution, int):
        return resolution, resolution
    return int(resolution[0]), int(resolution[1])


def evaluate(model: Any, episodes: StrPath, out: StrPath,
             env_factory: Optional[EnvFactory] = None, gt: Optional[StrPath] = None,
             reasoning: str = "none", uar: Optional[StrPath] = None,
             calibration: Optional[StrPath] = None, modes: str = "all",
             limit: Optional[int] = None, batch: int = 1, resume: bool = False, seed: int = 0,
             resolution: Resolution = 224, hfov_deg: Optional[float] = None,
             max_steps: Optional[int] = None, model_id: Any = None,
             reasoning_text: str = "model") -> EvalSummary:
    """``adanav eval`` around a Python ``model`` (see the module docstring): records.jsonl
    (one line per episode, written as it ends), run.json and metrics.json in ``out``.
    ``reasoning``: none, always, every-N, random-P, or prior / learned / adanav with
    ``uar`` (a training run directory) or, for prior, ``calibration``. ``model_id`` (any
    JSON value) names the model in run.json so that ``resume`` refuses another model's
    records. ``reasoning_text``: ``"model"`` (the model's own ``reason``), ``"oracle"``
    (the oracle's texts, privileged ground truth, given to the model's
    ``insert_reasoning(slot, mode, text)``; the run is marked so) or ``"oracle:Q"`` (each
    call the model's own with probability Q); the oracle runs on the simulator only.
    Returns an :class:`~adanav.results.EvalSummary` (``ran``, ``skipped``, ``wall_s``,
    ``parse_failures``, ``slot_occupancy``, ``metrics``: metrics.json as a
    :class:`~adanav.results.MetricsReport`)."""
    w, h = _resolution(resolution)
    text = _native.evaluate_plugin(
        _ModelAdapter(model), os.fspath(episodes), os.fspath(out), _factory(env_factory),
        _path(gt), reasoning, _path(uar), _path(calibration), modes, limit, batch, resume,
        seed, w, h, hfov_deg, max_steps, _model_id(model, model_id), reasoning_text)
    return EvalSummary.from_json(text)


def train(model: Any, episodes: StrPath, out: StrPath,
          config: Union[dict[str, Any], StrPath, None] = None, tau0: Optional[float] = None,
          env_factory: Optional[EnvFactory] = None, resume: bool = False,
          max_iterations_this_call: Optional[int] = None, resolution: Resolution = 224,
          hfov_deg: Optional[float] = None, max_steps: Optional[int] = None,
          reasoning_text: str = "model") -> TrainResult:
    """``adanav train`` (Heuristic-to-RL training of the UAR block) around a Python model:
    ``config`` is a dict of ``TrainConfig`` keys or a TOML file (configs/train.toml; omitted
    keys take their defaults), ``tau0`` the calibrated threshold. The run directory ``out``
    holds the log and the checkpoint that ``evaluate(..., uar=out)`` loads.
    ``reasoning_text`` as in ``evaluate`` (rollouts reasoning with the oracle's texts: a
    reasoner of known value). Returns a :class:`~adanav.results.TrainResult`
    (``iterations_done``, ``logs``: one :class:`~adanav.results.IterationLog` per
    iteration of this call)."""
    if config is None:
        config = {}
    elif not isinstance(config, dict):
        config = read_toml(config)
    w, h = _resolution(resolution)
    text = _native.train_plugin(
        _ModelAdapter(model), os.fspath(episodes), os.fspath(out), json.dumps(config),
        tau0, _factory(env_factory), resume, max_iterations_this_call, w, h, hfov_deg,
        max_steps, reasoning_text)
    return TrainResult.from_json(text)


def read_toml(path: StrPath) -> dict[str, Any]:
    """A TOML config as a dict (tomllib, Python >= 3.11; else the tomli package)."""
    if sys.version_info >= (3, 11):
        import tomllib
    else:
        try:
            import tomli as tomllib
        except ImportError:
            raise ImportError(f"reading {path} needs Python >= 3.11 or `pip install tomli`; "
                              "or pass the config as a dict") from None
    with open(path, "rb") as f:
        config: dict[str, Any] = tomllib.load(f)
    return config


def evaluate_embedded(episodes: StrPath, out: StrPath, checkpoint: Optional[StrPath] = None,
                      gt: Optional[StrPath] = None, reasoning: str = "none",
                      uar: Optional[StrPath] = None, calibration: Optional[StrPath] = None,
                      modes: Optional[str] = None, limit: Optional[int] = None, batch: int = 8,
                      resume: bool = False, seed: int = 0, instruction_spans: bool = True,
                      reasoning_text: str = "model") -> EmbeddedEvalSummary:
    """``adanav eval --model embedded`` in this process, with the CLI's default pairing
    (the compiled-in models/vla-phase10, ``modes="summary"``, instruction-span decoding)
    unless told otherwise. Returns an :class:`~adanav.results.EmbeddedEvalSummary` (the
    fields of :class:`~adanav.results.EvalSummary` and ``throughput``).

    ``reasoning_text``: ``"model"`` (the model's own texts), ``"oracle"`` (the oracle's:
    privileged ground truth, a reasoner of known value; the run's ``run.json`` says so) or
    ``"oracle:Q"`` (each call's text the model's own with probability Q)."""
    return EmbeddedEvalSummary.from_json(_native.evaluate_embedded(
        os.fspath(episodes), os.fspath(out), _path(checkpoint), _path(gt), reasoning,
        _path(uar), _path(calibration), modes, limit, batch, resume, seed, instruction_spans,
        reasoning_text))


def action_entropy(logprobs: Optional[ArrayLike] = None, vocab_size: Optional[int] = None,
                   probs: Optional[ArrayLike] = None, logits: Optional[ArrayLike] = None,
                   bound: str = "lower") -> float:
    """The action entropy H_t (Eq. 5, nats): the mean per-token entropy of the generated
    action tokens, exact from full ``probs`` / ``logits`` per token, bracketed from top-k
    ``logprobs`` (``bound``: lower, upper or mid of the bracket)."""
    given = [(k, v) for k, v in (("logprobs", logprobs), ("probs", probs), ("logits", logits))
             if v is not None]
    if len(given) != 1:
        raise ValueError("give exactly one of logprobs (with vocab_size), probs or logits")
    kind, d = given[0]
    value, _lower, _upper, _exact = _native.action_entropy_of(kind, _rows(kind, d),
                                                               int(vocab_size or 0), bound)
    return value


class Trigger:
    """The trigger alone, for users who keep their own loop::

        t = Trigger("adanav", uar="runs/train")    # or "prior" with calibration=, "every-5", ...
        t.begin(episode_id)
        mode = t.decide(entropy, obs_feature, instruction_feature)   # None: no reasoning

    It keeps the episode's entropy history, runs the UAR block and the prior, fuses them
    (Eq. 9) and selects, with the agent loop's random stream (seeded from ``seed`` and the
    episode id), so the decisions equal those ``evaluate`` makes for the same entropies.
    ``last_p_final`` holds p_final of the last lambda-based decision."""

    def __init__(self, reasoning: str = "adanav", uar: Optional[StrPath] = None,
                 calibration: Optional[StrPath] = None, modes: str = "all",
                 seed: int = 0) -> None:
        self._t = _native.Trigger(reasoning, _path(uar), _path(calibration), modes, seed)
        self.last_p_final: Optional[list[float]] = None

    @property
    def feature_dims(self) -> Optional[Tuple[int, int]]:
        """Sizes of the UAR block's obs and instruction features (None without a block)."""
        return self._t.feature_dims

    def begin(self, episode_id: Union[str, int], rollout_index: int = 0,
              instruction: str = "") -> None:
        """Starts an episode; ``instruction`` feeds a block trained with progress features."""
        self._t.begin(str(episode_id), rollout_index, instruction)
        self.last_p_final = None

    def decide(self, entropy: float, obs_feature: Optional[ArrayLike] = None,
               instruction_feature: Optional[ArrayLike] = None, draft_stop: bool = False,
               forward_steps: int = 0) -> Optional[str]:
        """The mode to reason in before acting (None: act at once) for a draft action of
        ``entropy`` nats; ``draft_stop``: the draft's first action is STOP;
        ``forward_steps``: forward moves executed since the last decision."""
        mode, p = self._t.decide(float(entropy), _vector("obs_feature", obs_feature),
                                 _vector("instruction_feature", instruction_feature),
                                 bool(draft_stop), int(forward_steps))
        self.last_p_final = p
        return mode


__all__ = ["EnvReset", "EnvStep", "Trigger", "action_entropy", "evaluate",
           "evaluate_embedded", "gym_env_factory", "train"]
