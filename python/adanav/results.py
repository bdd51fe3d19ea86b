"""Typed results of the ``adanav`` functions.

The native extension hands its results over as JSON text; the wrapper functions parse it
once into these frozen dataclasses. Field names are the JSON keys (one exception:
:attr:`IterationLog.lambda_`, JSON ``"lambda"``, a Python keyword). Every class has
``as_dict()``, the plain dict of the JSON (nested results as dicts, sequences as lists,
non-finite numbers as ``float("inf")`` / ``float("nan")``), so ``json.dumps(r.as_dict())``
gives the JSON back (``metrics.json`` itself spells non-finite values ``"inf"`` /
``"nan"``). ``r["key"]`` still reads a field by its JSON key, for code written when these
functions returned dicts; prefer the attributes.

Units: distances and lengths in metres, times in the unit their name ends with (``_s``
seconds, ``_ms`` milliseconds), entropies in nats, shares in [0, 1].
"""

from __future__ import annotations

import dataclasses
import json
import math
import typing
from typing import Any, ClassVar, Dict, NamedTuple, Optional, Tuple, TypeVar, Union

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "ActResult",
    "Aggregate",
    "DatasetSummary",
    "EmbeddedEvalSummary",
    "EpisodeMetrics",
    "EpisodeScore",
    "EvalSummary",
    "IterationLog",
    "MetricMean",
    "MetricsReport",
    "MissingEpisodes",
    "RayEvalSummary",
    "RayTrainResult",
    "SplitSummary",
    "StartMismatch",
    "Throughput",
    "TrainResult",
]

R = TypeVar("R", bound="Result")

_NON_FINITE = {"inf": math.inf, "+inf": math.inf, "infinity": math.inf, "-inf": -math.inf,
               "-infinity": -math.inf, "nan": math.nan}


def _key(f: dataclasses.Field[Any]) -> str:
    key = f.metadata.get("key", f.name)
    assert isinstance(key, str)
    return key


def _convert(tp: Any, v: Any, where: str) -> Any:
    """``v`` (parsed JSON) as type ``tp``; a missing or mistyped value is a ValueError."""
    origin = typing.get_origin(tp)
    if origin is Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if v is None:
            return None
        return _convert(args[0], v, where)
    if tp is float:
        if isinstance(v, bool):
            raise ValueError(f"{where}: expected a number, got {v!r}")
        if isinstance(v, (int, float)):
            return float(v)
        if v is None:
            # serde_json writes a non-finite f64 as null.
            return math.nan
        if isinstance(v, str) and v.lower() in _NON_FINITE:
            return _NON_FINITE[v.lower()]
        raise ValueError(f"{where}: expected a number, got {v!r}")
    if tp is int:
        if isinstance(v, int) and not isinstance(v, bool):
            return v
        if isinstance(v, float) and v.is_integer():
            return int(v)
        raise ValueError(f"{where}: expected an integer, got {v!r}")
    if tp is str or tp is bool:
        if not isinstance(v, tp):
            raise ValueError(f"{where}: expected {tp.__name__}, got {v!r}")
        return v
    if origin is tuple:
        if not isinstance(v, list):
            raise ValueError(f"{where}: expected a list, got {type(v).__name__}")
        (item,) = [a for a in typing.get_args(tp) if a is not Ellipsis]
        return tuple(_convert(item, x, f"{where}[{i}]") for i, x in enumerate(v))
    if origin is dict:
        if not isinstance(v, dict):
            raise ValueError(f"{where}: expected an object, got {type(v).__name__}")
        _, item = typing.get_args(tp)
        return {str(k): _convert(item, x, f"{where}[{k!r}]") for k, x in v.items()}
    if isinstance(tp, type) and issubclass(tp, Result):
        return tp.from_json(v, where)
    raise TypeError(f"{where}: no conversion to {tp!r}")  # pragma: no cover


def _plain(v: Any) -> Any:
    if isinstance(v, Result):
        return v.as_dict()
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


class Result:
    """Base of the result classes: parsing from JSON, ``as_dict()``, ``r["key"]``."""

    _hints: ClassVar[Dict[type, Dict[str, Any]]] = {}

    @classmethod
    def from_json(cls: type[R], value: Any, where: Optional[str] = None) -> R:
        """The result from parsed JSON (a dict) or JSON text."""
        where = where or cls.__name__
        if isinstance(value, (str, bytes)):
            value = json.loads(value)
        if not isinstance(value, dict):
            raise ValueError(f"{where}: expected an object, got {type(value).__name__}")
        hints = Result._hints.get(cls)
        if hints is None:
            hints = typing.get_type_hints(cls)
            Result._hints[cls] = hints
        kwargs = {}
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            key = _key(f)
            if key not in value:
                raise ValueError(f"{where}: no field {key!r}")
            kwargs[f.name] = _convert(hints[f.name], value[key], f"{where}.{key}")
        return cls(**kwargs)

    def as_dict(self) -> dict[str, Any]:
        """The plain dict of the JSON this result was read from (JSON keys, nested results
        as dicts, sequences as lists)."""
        return {_key(f): _plain(getattr(self, f.name))
                for f in dataclasses.fields(self)}  # type: ignore[arg-type]

    def __getitem__(self, key: str) -> Any:
        """A field by its JSON key (compatibility with the dicts returned before)."""
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            if _key(f) == key:
                return getattr(self, f.name)
        raise KeyError(key)

    def __contains__(self, key: object) -> bool:
        return any(_key(f) == key for f in dataclasses.fields(self))  # type: ignore[arg-type]


# ---- metrics (metrics.json) ----

@dataclasses.dataclass(frozen=True)
class MetricMean(Result):
    """The mean of one metric over a set of episodes and what entered it.

    - ``mean``: the mean, in the metric's unit (may be inf / NaN in the ``vlnce``
      aggregation; NaN when no episode entered it);
    - ``episodes``: episodes that entered the mean;
    - ``non_finite``: episodes whose value was inf or NaN;
    - ``dropped``: episodes left out of the mean (only the ``navila`` aggregation drops
      any, from NE and SPL).
    """

    mean: float
    episodes: int
    non_finite: int
    dropped: int


@dataclasses.dataclass(frozen=True)
class Aggregate(Result):
    """Means of every metric over a set of episodes.

    - ``mode``: the aggregation (``vlnce``, ``navid`` or ``navila``);
    - ``episodes``: episodes aggregated;
    - ``distance_to_goal`` (NE, metres), ``success`` (SR, share), ``oracle_success`` (OS,
      share), ``spl`` (SPL, share), ``path_length`` (TL, metres), ``steps_taken`` (env steps,
      STOP included), ``oracle_distance_to_goal`` (oracle NE, metres), ``ndtw`` and
      ``sdtw`` (in [0, 1]): each a :class:`MetricMean`.
    """

    METRICS: ClassVar[Tuple[str, ...]] = (
        "distance_to_goal", "success", "oracle_success", "spl", "path_length", "steps_taken",
        "oracle_distance_to_goal", "ndtw", "sdtw")

    mode: str
    episodes: int
    distance_to_goal: MetricMean
    success: MetricMean
    oracle_success: MetricMean
    spl: MetricMean
    path_length: MetricMean
    steps_taken: MetricMean
    oracle_distance_to_goal: MetricMean
    ndtw: MetricMean
    sdtw: MetricMean

    def means(self) -> dict[str, MetricMean]:
        """The nine metrics by name, in the order of :attr:`METRICS`."""
        return {k: getattr(self, k) for k in self.METRICS}


@dataclasses.dataclass(frozen=True)
class EpisodeMetrics(Result):
    """One episode's VLN-CE metrics (what :func:`adanav.metrics.episode_metrics` returns).

    - ``distance_to_goal``: NE, distance from the final position to the goal, metres (inf
      when unreachable);
    - ``success``: SR, 1.0 if STOP was called within the success distance, else 0.0;
    - ``oracle_success``: OS, 1.0 if the agent was ever within the success distance;
    - ``spl``: success weighted by path length, in [0, 1] (NaN when the start distance is
      inf);
    - ``path_length``: TL, metres;
    - ``steps_taken``: env steps, STOP included (a float, as the JSON has it);
    - ``oracle_distance_to_goal``: the smallest distance to the goal on the path, metres;
    - ``ndtw``: normalised DTW to the reference path, in [0, 1];
    - ``sdtw``: success * nDTW.
    """

    distance_to_goal: float
    success: float
    oracle_success: float
    spl: float
    path_length: float
    steps_taken: float
    oracle_distance_to_goal: float
    ndtw: float
    sdtw: float


@dataclasses.dataclass(frozen=True)
class EpisodeScore(Result):
    """One entry of ``metrics.json``'s ``per_episode``: ``episode_id`` and the fields of
    :class:`EpisodeMetrics` (same names and units)."""

    episode_id: str
    distance_to_goal: float
    success: float
    oracle_success: float
    spl: float
    path_length: float
    steps_taken: float
    oracle_distance_to_goal: float
    ndtw: float
    sdtw: float

    def metrics(self) -> EpisodeMetrics:
        """The metric values without the episode id."""
        d = self.as_dict()
        del d["episode_id"]
        return EpisodeMetrics(**d)


@dataclasses.dataclass(frozen=True)
class MissingEpisodes(Result):
    """Episodes of the episodes file without a trajectory.

    - ``count``: how many;
    - ``policy``: the ``missing`` option (``reset`` or ``error``);
    - ``scored_as``: how they were scored, in words;
    - ``episode_ids``: their ids, in file order.
    """

    count: int
    policy: str
    scored_as: str
    episode_ids: Tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class StartMismatch(Result):
    """A trajectory whose entry 0 is not at the episode's start: ``episode_id`` and
    ``distance`` (between the two, metres)."""

    episode_id: str
    distance: float


@dataclasses.dataclass(frozen=True)
class MetricsReport(Result):
    """``metrics.json``: what :func:`adanav.metrics.score_files`, :func:`~adanav.metrics.score`
    and :func:`~adanav.metrics.score_records` return, and the ``metrics`` of an evaluation.

    - ``aggregation``: ``vlnce``, ``navid`` or ``navila``;
    - ``dtw``: the DTW of nDTW (``fast``, ``fast_compiled`` or ``exact``);
    - ``distance``: ``geodesic`` or ``euclidean``;
    - ``success_distance``: the success threshold, metres;
    - ``episodes``: episodes scored (all of the episodes file's selection);
    - ``with_trajectory``: those that had a trajectory;
    - ``missing``: the others (:class:`MissingEpisodes`);
    - ``start_mismatch``: trajectories not starting at the episode's start
      (:class:`StartMismatch`);
    - ``aggregate``: means over all episodes; ``aggregate_with_trajectory``: over those
      with a trajectory (:class:`Aggregate`);
    - ``per_episode``: each episode's metrics in file order (:class:`EpisodeScore`).
    """

    aggregation: str
    dtw: str
    distance: str
    success_distance: float
    episodes: int
    with_trajectory: int
    missing: MissingEpisodes
    start_mismatch: Tuple[StartMismatch, ...]
    aggregate: Aggregate
    aggregate_with_trajectory: Aggregate
    per_episode: Tuple[EpisodeScore, ...]

    def by_episode(self) -> dict[str, EpisodeScore]:
        """``per_episode`` keyed by episode id."""
        return {e.episode_id: e for e in self.per_episode}


# ---- evaluation ----

@dataclasses.dataclass(frozen=True)
class Throughput(Result):
    """Rollout throughput of an embedded-model evaluation (``throughput.json``).

    - ``episodes``: episodes in records.jsonl;
    - ``wall_s``: wall time, seconds;
    - ``env_steps``: env steps taken (primitives, STOP included);
    - ``decisions``: model decisions (agent steps);
    - ``env_steps_per_s``, ``decisions_per_s``: per second over the run;
    - ``reasoning_calls``: reasoning calls;
    - ``action_step_ms``: mean model time of a decision without reasoning, milliseconds;
    - ``reasoning_step_ms``: mean model time of a decision with reasoning (action +
      reasoning + action), milliseconds;
    - ``action_tokens_per_call``, ``reasoning_tokens_per_call``: mean tokens decoded per
      call;
    - ``slot_occupancy``: mean share of the batch slots busy per env step (None when not
      known).
    """

    episodes: int
    wall_s: float
    env_steps: int
    decisions: int
    env_steps_per_s: float
    decisions_per_s: float
    reasoning_calls: int
    action_step_ms: float
    reasoning_step_ms: float
    action_tokens_per_call: float
    reasoning_tokens_per_call: float
    slot_occupancy: Optional[float]


@dataclasses.dataclass(frozen=True)
class EvalSummary(Result):
    """What :func:`adanav.evaluate` returns (an ``adanav eval`` run).

    - ``ran``: episodes run by this call;
    - ``skipped``: episodes skipped because records.jsonl had them (``resume``);
    - ``wall_s``: wall time of this call's episodes, seconds;
    - ``parse_failures``: action texts that parsed to no action, over the records;
    - ``slot_occupancy``: mean share of the ``batch`` slots that held a running episode per
      env step (0 when nothing ran);
    - ``metrics``: the score of every selected episode in records.jsonl
      (:class:`MetricsReport`, ``metrics.json``); None without a gt file.
    """

    ran: int
    skipped: int
    wall_s: float
    parse_failures: int
    slot_occupancy: float
    metrics: Optional[MetricsReport]


@dataclasses.dataclass(frozen=True)
class EmbeddedEvalSummary(EvalSummary):
    """What :func:`adanav.evaluate_embedded` returns: the fields of :class:`EvalSummary`
    and ``throughput`` (:class:`Throughput`)."""

    throughput: Throughput


# ---- training ----

@dataclasses.dataclass(frozen=True)
class IterationLog(Result):
    """One iteration of Heuristic-to-RL training (a line of the training log).

    - ``iteration``: index, from 0;
    - ``lambda_`` (JSON ``"lambda"``): the iteration's lambda (weight of the prior in
      p_final);
    - ``mean_return``: mean return over the rollouts, metres (discounted progress toward
      the goal less the reasoning cost);
    - ``success_rate``: share of rollouts that succeeded;
    - ``reasoning_calls_per_episode``: reasoning calls per rollout, by enabled mode;
    - ``reasoning_tokens_per_episode``: reasoning tokens per rollout;
    - ``mean_p_final_entropy``: mean entropy of p_final over the decisions, nats;
    - ``pg_loss``: the policy-gradient loss before the step;
    - ``decisions``: decisions that entered the loss;
    - ``wall_ms``: wall time of the iteration, milliseconds;
    - ``branches``: branched decisions (branch credit; 0 otherwise);
    - ``branch_gain_mean``: mean return gain of reasoning at the branched decisions, metres;
    - ``branch_gain_positive``: share of branched decisions where reasoning returned more;
    - ``branch_pi_reason``: mean pi_sel reasoning mass at the branched decisions.
    """

    iteration: int
    lambda_: float = dataclasses.field(metadata={"key": "lambda"})
    mean_return: float
    success_rate: float
    reasoning_calls_per_episode: Dict[str, float]
    reasoning_tokens_per_episode: float
    mean_p_final_entropy: float
    pg_loss: float
    decisions: int
    wall_ms: float
    branches: int
    branch_gain_mean: float
    branch_gain_positive: float
    branch_pi_reason: float


@dataclasses.dataclass(frozen=True)
class TrainResult(Result):
    """What :func:`adanav.train` returns: ``iterations_done`` (iterations completed in total,
    those before a resume included) and ``logs`` (this call's iterations,
    :class:`IterationLog`). The run directory holds the trained block."""

    iterations_done: int
    logs: Tuple[IterationLog, ...]


@dataclasses.dataclass(frozen=True)
class RayTrainResult(TrainResult):
    """What :func:`adanav.ray.train` returns: the fields of :class:`TrainResult` and
    ``restarts`` (rollout actors that died and were replaced)."""

    restarts: int


@dataclasses.dataclass(frozen=True)
class RayEvalSummary(Result):
    """What :func:`adanav.ray.evaluate` (and :meth:`adanav.ray.Evaluation.wait`) return.

    - ``episodes``: episodes in the merged records.jsonl;
    - ``shards``: shards of the run;
    - ``restarts``: actors that died and were replaced;
    - ``metrics``: the merged records' score (:class:`MetricsReport`); None without a gt
      file.
    """

    episodes: int
    shards: int
    restarts: int
    metrics: Optional[MetricsReport]


# ---- datasets ----

@dataclasses.dataclass(frozen=True)
class SplitSummary(Result):
    """One generated split.

    - ``split``: its name; ``episodes``: episodes; ``houses``: distinct houses;
    - ``mean_geodesic``: mean start-goal geodesic distance, metres;
    - ``mean_actions``: mean expert actions (STOP included);
    - ``mean_forward_steps``: mean expert forward steps;
    - ``mean_r2r_words``, ``mean_rxr_words``: mean instruction length in words (R2R / RxR
      style);
    - ``mean_collisions``: expert forward moves that collided, per episode.
    """

    split: str
    episodes: int
    houses: int
    mean_geodesic: float
    mean_actions: float
    mean_forward_steps: float
    mean_r2r_words: float
    mean_rxr_words: float
    mean_collisions: float


@dataclasses.dataclass(frozen=True)
class DatasetSummary(Result):
    """What :func:`adanav.generate_dataset` returns: ``splits`` (:class:`SplitSummary` per
    split) and ``vocab_size`` (the R2R vocabulary size)."""

    splits: Tuple[SplitSummary, ...]
    vocab_size: int

    def split(self, name: str) -> SplitSummary:
        """The split named ``name``."""
        for s in self.splits:
            if s.split == name:
                return s
        raise KeyError(name)

    @classmethod
    def from_native(cls, text: str) -> DatasetSummary:
        """From the native ``generate_dataset``'s JSON."""
        return cls.from_json(json.loads(text))


# ---- the model protocol ----

class ActResult(NamedTuple):
    """One ``act`` call of a Python model in the canonical form the Rust loop reads (what
    the model adapter of :mod:`adanav.plugin` makes of the user's dict). A tuple, so the
    native side takes it as it is.

    - ``text``: the action text (NaVILA phrasing, e.g. ``"move forward 75 cm"``);
    - ``actions``: action ids 0..3 (0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT) the
      model gave, or None to parse ``text``;
    - ``kind``: ``logprobs`` (top-k log-probabilities), ``probs`` or ``logits``;
    - ``distributions``: one vector per generated action token, of ``kind``;
    - ``vocab_size``: the model's vocabulary size (needed with top-k ``logprobs``; 0
      otherwise);
    - ``obs_features``, ``instr_features``: o_t and I for the UAR block, or None to have
      adanav's light encoder compute them;
    - ``tokens``: tokens decoded, or None to count ``distributions``;
    - ``rgb``: the observation's (H, W, 3) uint8 frame when the features are computed from
      it, else None.
    """

    text: str
    actions: Optional[list[int]]
    kind: str
    distributions: list[list[float]]
    vocab_size: int
    obs_features: Optional[list[float]]
    instr_features: Optional[list[float]]
    tokens: Optional[int]
    rgb: Optional[NDArray[np.uint8]]

    def as_dict(self) -> dict[str, Any]:
        """The fields as a dict."""
        return dict(self._asdict())
