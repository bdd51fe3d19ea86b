"""The typed results: each public function returns its class, every field has the type the
class declares, and ``as_dict()`` is exactly the JSON the native extension emitted (a
field missing, renamed or mistyped in the class fails here)."""

import dataclasses
import json
import math
import os
import typing

import numpy as np
import pytest

import adanav
from adanav import _native, results
from adanav.examples.toy import ToyModel
from adanav.plugin import _ModelAdapter


def capture(monkeypatch, name):
    """Replaces ``_native.<name>`` with a spy that keeps what the native call returned."""
    raw = []
    real = getattr(_native, name)

    def spy(*args, **kwargs):
        out = real(*args, **kwargs)
        raw.append(out)
        return out

    monkeypatch.setattr(_native, name, spy)
    return raw


_NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def floats(v):
    """Parsed JSON with metrics.json's non-finite spellings as floats."""
    if isinstance(v, dict):
        return {k: floats(x) for k, x in v.items()}
    if isinstance(v, list):
        return [floats(x) for x in v]
    return _NON_FINITE.get(v, v) if isinstance(v, str) else v


def same_json(result, raw):
    """``result.as_dict()`` equals the native JSON: same keys at every level, same values,
    ints as ints and floats as floats (json.dumps writes 3 and 3.0 differently)."""
    want = floats(json.loads(raw) if isinstance(raw, str) else raw)
    got = result.as_dict()
    assert json.dumps(got, sort_keys=True) == json.dumps(want, sort_keys=True)
    # And it is plain JSON data, for json.dumps(r.as_dict()).
    json.dumps(got)


def check_types(obj, where="result"):
    """Every field of the dataclass ``obj`` (recursively) has its annotated type exactly."""
    assert dataclasses.is_dataclass(obj), where
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        _check(hints[f.name], getattr(obj, f.name), f"{where}.{f.name}")


def _check(tp, v, where):
    origin = typing.get_origin(tp)
    if origin is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if v is None:
            return
        tp, origin = args[0], typing.get_origin(args[0])
    if origin is tuple:
        assert type(v) is tuple, where
        (item,) = [a for a in typing.get_args(tp) if a is not Ellipsis]
        for i, x in enumerate(v):
            _check(item, x, f"{where}[{i}]")
    elif origin is dict:
        assert type(v) is dict, where
        _, item = typing.get_args(tp)
        for k, x in v.items():
            assert type(k) is str, where
            _check(item, x, f"{where}[{k!r}]")
    elif dataclasses.is_dataclass(tp):
        assert isinstance(v, tp), (where, type(v))
        check_types(v, where)
    else:
        assert type(v) is tp, (where, type(v), tp)


def test_scoring_returns_metrics_json_typed(val, tmp_path, monkeypatch):
    episodes, gt = val
    sim = adanav.Simulator(episodes, 8, 8)
    sim.reset(0)
    start = sim.pose()[0]
    eid = sim.episode_ids()[0]
    raw = capture(monkeypatch, "score_trajectories")
    r = adanav.metrics.score(episodes, gt, {eid: (np.array([start, start]), np.array([0, 1]))})
    assert isinstance(r, results.MetricsReport)
    check_types(r)
    same_json(r, raw[-1])
    d = json.loads(raw[-1])
    assert (r.aggregation, r.dtw, r.distance) == ("vlnce", "fast", "geodesic")
    assert r.success_distance == d["success_distance"] == 3.0
    assert r.episodes == d["episodes"] == 8 and r.with_trajectory == 1
    # The other seven episodes have no trajectory (missing="reset").
    assert r.missing.count == 7 and len(r.missing.episode_ids) == 7
    assert r.missing.policy == "reset" and eid not in r.missing.episode_ids
    assert [e.episode_id for e in r.per_episode] == sim.episode_ids()
    assert r.aggregate.mode == "vlnce" and r.aggregate.episodes == 8
    assert r.aggregate_with_trajectory.episodes == 1
    assert set(r.aggregate.means()) == set(results.Aggregate.METRICS)
    for name, m in r.aggregate.means().items():
        assert isinstance(m, results.MetricMean)
        assert m.episodes == d["aggregate"][name]["episodes"]
    first = r.by_episode()[eid]
    assert first.steps_taken == 1.0 and first.path_length == 0.0
    assert first.metrics() == results.EpisodeMetrics(**{
        k: v for k, v in floats(d["per_episode"][0]).items() if k != "episode_id"})

    # The file and records routes return the same class.
    path = tmp_path / "traj.json"
    path.write_text(json.dumps({eid: [{"position": list(start), "stop": False},
                                      {"position": list(start), "stop": True}]}))
    raw = capture(monkeypatch, "score_files")
    f = adanav.metrics.score_files(episodes, gt, path, out=tmp_path / "scored")
    check_types(f)
    same_json(f, raw[-1])
    assert f.aggregate == r.aggregate
    raw = capture(monkeypatch, "score_records")
    rec = adanav.metrics.score_records(episodes, gt, tmp_path / "scored" / "records.jsonl")
    check_types(rec)
    same_json(rec, raw[-1])


def test_episode_metrics_typed(monkeypatch):
    raw = capture(monkeypatch, "episode_metrics")
    gt = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
    m = adanav.metrics.episode_metrics(gt, True, gt, [[1.0, 0.0, 0.0]])
    assert isinstance(m, results.EpisodeMetrics)
    check_types(m)
    same_json(m, raw[-1])


def test_evaluate_and_train_typed(val, train_split, tmp_path, monkeypatch):
    episodes, _ = val
    raw = capture(monkeypatch, "evaluate_plugin")
    s = adanav.evaluate(ToyModel(), episodes, tmp_path / "eval", reasoning="every-2",
                        resolution=32, limit=2)
    assert type(s) is results.EvalSummary
    check_types(s)
    same_json(s, raw[-1])
    assert (s.ran, s.skipped) == (2, 0) and s.wall_s > 0 and 0 < s.slot_occupancy <= 1
    assert isinstance(s.metrics, results.MetricsReport) and s.metrics.episodes == 2
    on_disk = results.MetricsReport.from_json((tmp_path / "eval" / "metrics.json").read_text())
    assert s.metrics == on_disk

    raw = capture(monkeypatch, "train_plugin")
    cfg = {"iterations": 1, "episodes_per_iteration": 1, "group_size": 2}
    t = adanav.train(ToyModel(), train_split, tmp_path / "train", config=cfg, tau0=0.6,
                     resolution=32, max_steps=30)
    assert type(t) is results.TrainResult
    check_types(t)
    same_json(t, raw[-1])
    assert t.iterations_done == 1 and len(t.logs) == 1
    log = t.logs[0]
    assert log.iteration == 0 and log.lambda_ == json.loads(raw[-1])["logs"][0]["lambda"]
    assert "lambda" in log.as_dict() and "lambda_" not in log.as_dict()
    assert log.reasoning_calls_per_episode and set(log.reasoning_calls_per_episode) <= {
        "description", "summary", "error_correction", "generic"}


def test_evaluate_embedded_typed(val, tmp_path, monkeypatch):
    episodes, _ = val
    raw = capture(monkeypatch, "evaluate_embedded")
    s = adanav.evaluate_embedded(episodes, tmp_path, limit=1, batch=1)
    assert type(s) is results.EmbeddedEvalSummary and isinstance(s, results.EvalSummary)
    check_types(s)
    same_json(s, raw[-1])
    assert s.ran == 1 and s.throughput.episodes == 1 and s.throughput.env_steps > 0
    assert s.throughput.slot_occupancy == s.slot_occupancy


def test_generate_dataset_typed(tmp_path):
    summary = adanav.generate_dataset(tmp_path, train=2, val_seen=1, val_unseen=3,
                                      train_houses=1, val_unseen_houses=1)
    assert isinstance(summary, results.DatasetSummary)
    check_types(summary)
    assert [s.split for s in summary.splits] == ["train", "val_seen", "val_unseen"]
    for s in summary.splits:
        path = os.path.join(tmp_path, "r2r", s.split, f"{s.split}.json.gz")
        assert s.episodes == _native.count_episodes(path)
    assert summary.split("val_unseen").episodes == 3 and summary.vocab_size > 0
    assert summary.split("val_unseen").mean_geodesic > 0
    # The JSON form round-trips.
    assert results.DatasetSummary.from_native(json.dumps(summary.as_dict())) == summary


def test_the_act_result_is_a_typed_tuple(val):
    episodes, _ = val
    sim = adanav.Simulator(episodes, 16, 16)
    frame, instruction, eid = sim.reset(0)
    model = _ModelAdapter(ToyModel())
    model.begin(0, eid, instruction, 0)
    out = model.act(0, {"rgb": frame, "instruction": instruction})
    assert isinstance(out, results.ActResult) and isinstance(out, tuple) and len(out) == 9
    assert out.text in ("move forward 25 cm", "turn left 15 degree", "turn right 15 degree",
                        "stop")
    assert out.kind == "logits" and out.actions is None and out.vocab_size == 0
    assert len(out.distributions) == len(out.text.split())
    assert out.obs_features is None and out.rgb.shape == (16, 16, 3)
    assert out.as_dict()["text"] == out.text


def test_parsing_refuses_missing_and_mistyped_fields():
    good = {"mean": 0.5, "episodes": 2, "non_finite": 0, "dropped": 0}
    assert results.MetricMean.from_json(good) == results.MetricMean(0.5, 2, 0, 0)
    assert math.isinf(results.MetricMean.from_json({**good, "mean": "inf"}).mean)
    with pytest.raises(ValueError, match="no field 'dropped'"):
        results.MetricMean.from_json({k: v for k, v in good.items() if k != "dropped"})
    with pytest.raises(ValueError, match="episodes: expected an integer"):
        results.MetricMean.from_json({**good, "episodes": "2"})
    with pytest.raises(ValueError, match="mean: expected a number"):
        results.MetricMean.from_json({**good, "mean": True})


def test_dict_style_reads_still_work():
    m = results.MetricMean(0.5, 2, 0, 0)
    assert m["mean"] == m.mean and "episodes" in m and "nope" not in m
    with pytest.raises(KeyError):
        m["nope"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.mean = 1.0
