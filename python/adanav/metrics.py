"""The VLN-CE metrics from Python, computed by adanav's Rust metrics code (the numbers of
``adanav score``).

- :func:`score_files`: ``adanav score`` over an r2r inference trajectories file;
- :func:`score`: the same over in-memory trajectories (``{episode_id: [{"position",
  "heading", "stop"}, ...]}`` or ``{episode_id: (positions (T, 3), stops (T,))}`` arrays);
- :func:`score_records`: over a ``records.jsonl`` (``adanav eval``, plugin or Ray runs);
- :func:`episode_metrics`: one episode over arrays, with a straight-line goal distance.

Metric keys: ``distance_to_goal`` (NE), ``success`` (SR), ``oracle_success`` (OS), ``spl``,
``path_length`` (TL), ``steps_taken``, ``oracle_distance_to_goal``, ``ndtw``, ``sdtw``.
The scoring functions return ``metrics.json`` as a :class:`~adanav.results.MetricsReport`
(non-finite values as floats; ``as_dict()`` for the plain dict): ``aggregate`` holds the
means, ``per_episode`` each episode's values; :func:`episode_metrics` returns an
:class:`~adanav.results.EpisodeMetrics`.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any, Mapping, Optional, Sequence, Union, cast

import numpy as np
from numpy.typing import ArrayLike

from . import _native
from ._typing import StrPath
from .results import EpisodeMetrics, MetricsReport

__all__ = ["EpisodeMetrics", "MetricsReport", "episode_metrics", "score", "score_files",
           "score_records"]

#: One episode's trajectory: entries ``{"position", "heading", "stop"}`` (entry 0 the reset
#: state), or arrays ``(positions (T, 3), stops (T,))`` / ``(positions, stops, headings)``.
Trajectory = Union[Sequence[Mapping[str, Any]], tuple[ArrayLike, ...]]


def _load(text: str) -> MetricsReport:
    # metrics.json spells non-finite values as strings (JSON has no inf / NaN); the
    # result's floats read them.
    return MetricsReport.from_json(text)


def score_files(episodes: StrPath, gt: StrPath, trajectories: StrPath,
                distance: str = "geodesic", dtw: str = "fast", aggregate: str = "vlnce",
                threshold: float = 3.0, missing: str = "reset",
                out: Optional[StrPath] = None) -> MetricsReport:
    """``adanav score --episodes E --gt G --trajectories T`` (``out``: also write
    metrics.json and records.jsonl there)."""
    return _load(_native.score_files(os.fspath(episodes), os.fspath(gt), os.fspath(trajectories),
                                     distance, dtw, aggregate, float(threshold), missing,
                                     None if out is None else os.fspath(out)))


def _number(v: Any) -> Union[float, str]:
    x = float(v)
    if math.isfinite(x):
        return x
    return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")


def _entries(episode_id: Any, traj: Trajectory) -> list[dict[str, Any]]:
    if isinstance(traj, tuple) and len(traj) in (2, 3):
        positions = np.asarray(traj[0], dtype=np.float64)
        stops = np.asarray(traj[1], dtype=bool)
        headings = (np.zeros(len(positions)) if len(traj) == 2
                    else np.asarray(traj[2], dtype=np.float64))
        if positions.ndim != 2 or positions.shape[1] != 3:
            raise ValueError(f"episode {episode_id}: positions must have shape (T, 3), "
                             f"got {positions.shape}")
        if stops.shape != (len(positions),) or headings.shape != (len(positions),):
            raise ValueError(f"episode {episode_id}: stops / headings must have shape "
                             f"({len(positions)},)")
        return [{"position": [_number(x) for x in p], "heading": _number(h), "stop": bool(s)}
                for p, s, h in zip(positions, stops, headings)]
    out = []
    for i, entry in enumerate(traj):
        e = cast(Mapping[str, Any], entry)
        try:
            out.append({"position": [_number(x) for x in e["position"]],
                        "heading": _number(e.get("heading", 0.0)), "stop": bool(e["stop"])})
        except (KeyError, TypeError) as err:
            raise ValueError(f"episode {episode_id}, entry {i}: needs 'position' and 'stop' "
                             f"({err})") from None
    return out


def score(episodes: StrPath, gt: StrPath, trajectories: Mapping[Any, Trajectory],
          distance: str = "geodesic", dtw: str = "fast", aggregate: str = "vlnce",
          threshold: float = 3.0, missing: str = "reset",
          out: Optional[StrPath] = None) -> MetricsReport:
    """:func:`score_files` over in-memory trajectories (entry 0 the reset state, then one per
    env step; the episode ends at the entry with ``stop``)."""
    body = {str(k): _entries(k, v) for k, v in trajectories.items()}
    return _load(_native.score_trajectories(os.fspath(episodes), os.fspath(gt), json.dumps(body),
                                            distance, dtw, aggregate, float(threshold), missing,
                                            None if out is None else os.fspath(out)))


def score_records(episodes: StrPath, gt: StrPath, records: StrPath,
                  out: Optional[StrPath] = None) -> MetricsReport:
    """Scores a records.jsonl as ``adanav eval`` scores its own run (``out``: write
    metrics.json there)."""
    return _load(_native.score_records(os.fspath(episodes), os.fspath(gt), os.fspath(records),
                                       None if out is None else os.fspath(out)))


def episode_metrics(positions: ArrayLike, stop: bool, reference: ArrayLike, goals: ArrayLike,
                    threshold: float = 3.0, dtw: str = "fast") -> EpisodeMetrics:
    """One episode's metrics: ``positions`` (T, 3) with entry 0 the reset position, whether
    the last step was STOP, the gt ``reference`` path (K, 3) for nDTW and the ``goals``
    (G, 3) (straight-line distance to the nearest)."""
    return EpisodeMetrics.from_json(_native.episode_metrics(
        _rows("positions", positions), bool(stop), _rows("reference", reference),
        _rows("goals", goals), float(threshold), dtw))


def _rows(name: str, a: ArrayLike) -> list[list[float]]:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {arr.shape}")
    rows: list[list[float]] = arr.tolist()
    return rows
