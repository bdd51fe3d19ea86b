"""Ray on a local cluster with two workers: the merged records equal a single-process
``adanav eval``; a worker killed mid-run loses nothing and duplicates nothing; an
interrupted run resumes."""

import dataclasses
import json
import os
import time

import pytest

ray = pytest.importorskip("ray")

import adanav  # noqa: E402
from adanav import ray as adanav_ray  # noqa: E402
from adanav.examples.toy import ToyModel  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"RAYON_NUM_THREADS": "1"}})
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def reference(val, tmp_path_factory):
    """The single-process run (the embedded model, seed 3) the Ray runs must equal."""
    episodes, _ = val
    out = tmp_path_factory.mktemp("single")
    adanav.evaluate_embedded(episodes, out, batch=4, seed=3)
    return adanav_ray.read_records(os.path.join(out, "records.jsonl")), out


def same(records, reference):
    key = lambda r: r["episode_id"]  # noqa: E731
    a = [adanav_ray.without_timings(r) for r in sorted(records, key=key)]
    b = [adanav_ray.without_timings(r) for r in sorted(reference, key=key)]
    return a == b


def test_two_workers_equal_one_process(cluster, val, reference, tmp_path):
    episodes, _ = val
    s = adanav_ray.evaluate(episodes, tmp_path, workers=2, shards_per_worker=2, batch=4, seed=3)
    assert isinstance(s, adanav.results.RayEvalSummary)
    assert (s.episodes, s.shards, s.restarts) == (8, 4, 0)
    rs = adanav_ray.read_records(tmp_path / "records.jsonl")
    ids = adanav.Simulator(episodes, 8, 8).episode_ids()
    assert [r["episode_id"] for r in rs] == ids  # file order, each once
    assert same(rs, reference[0])
    single = adanav.MetricsReport.from_json((reference[1] / "metrics.json").read_text())
    assert isinstance(s.metrics, adanav.MetricsReport)
    assert s.metrics.aggregate == single.aggregate
    # The summary's metrics are the metrics.json the merge wrote.
    assert s.metrics == adanav.MetricsReport.from_json((tmp_path / "metrics.json").read_text())


def first_record(path, timeout=60.0):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if os.path.exists(path) and adanav_ray.read_records(path):
            return len(adanav_ray.read_records(path))
        time.sleep(0.005)
    raise TimeoutError(path)


def test_a_killed_worker_loses_and_duplicates_nothing(cluster, val, reference, tmp_path):
    episodes, _ = val
    # One shard per worker and batch 1: the shard is still running after its first record.
    ev = adanav_ray.Evaluation(episodes, tmp_path, workers=2, shards_per_worker=1, batch=1,
                               seed=3).start()
    shard0 = os.path.join(tmp_path, "shards", "000", "records.jsonl")
    before = first_record(shard0)
    ray.kill(ev.actors[0])
    s = ev.wait(timeout_s=300)
    assert s.restarts >= 1, "the shard had finished before the kill"
    assert 1 <= before < 4
    rs = adanav_ray.read_records(tmp_path / "records.jsonl")
    assert sorted(r["episode_id"] for r in rs) == sorted(
        adanav.Simulator(episodes, 8, 8).episode_ids())
    assert same(rs, reference[0])


def test_an_interrupted_run_resumes(cluster, val, reference, tmp_path):
    episodes, _ = val
    ev = adanav_ray.Evaluation(episodes, tmp_path, workers=2, shards_per_worker=1, batch=1,
                               seed=3).start()
    first_record(os.path.join(tmp_path, "shards", "000", "records.jsonl"))
    ev.abort()  # the driver goes away with its actors
    with pytest.raises(adanav.AdanavError, match="resume"):
        adanav_ray.Evaluation(episodes, tmp_path, workers=2, seed=3)
    with pytest.raises(adanav.AdanavError, match="seed"):
        adanav_ray.Evaluation(episodes, tmp_path, workers=2, shards_per_worker=1, batch=1,
                              seed=4, resume=True)
    s = adanav_ray.evaluate(episodes, tmp_path, workers=2, shards_per_worker=1, batch=1,
                            seed=3, resume=True)
    assert s.episodes == 8
    assert same(adanav_ray.read_records(tmp_path / "records.jsonl"), reference[0])


def test_a_python_model_on_actors(cluster, val, tmp_path):
    episodes, _ = val
    single = tmp_path / "single"
    adanav.evaluate(ToyModel(), episodes, single, reasoning="every-2", resolution=32, seed=5)
    s = adanav_ray.evaluate(episodes, tmp_path / "ray", workers=2, model_factory=ToyModel,
                            reasoning="every-2", resolution=32, seed=5, batch=1,
                            model_id={"python_model": "adanav.examples.toy.ToyModel"})
    assert s.episodes == 8
    ref = adanav_ray.read_records(single / "records.jsonl")
    assert same(adanav_ray.read_records(tmp_path / "ray" / "records.jsonl"), ref)


def test_training_rollouts_on_actors_equal_one_process(cluster, train_split, tmp_path):
    cfg = {"iterations": 2, "episodes_per_iteration": 2, "group_size": 2, "checkpoint_every": 1}
    single = adanav.train(ToyModel(), train_split, tmp_path / "single", config=cfg, tau0=0.6,
                          resolution=32)
    dist = adanav_ray.train(train_split, tmp_path / "ray", workers=2, config=cfg, tau0=0.6,
                            model_factory=ToyModel, resolution=32)
    assert isinstance(dist, adanav.results.RayTrainResult)
    assert dist.iterations_done == 2 and dist.restarts == 0
    strip = lambda logs: [dataclasses.replace(l, wall_ms=0.0) for l in logs]  # noqa
    assert strip(dist.logs) == strip(single.logs)
    meta = json.loads((tmp_path / "single" / "checkpoint.json").read_text())
    uar = meta["uar_file"]
    assert (tmp_path / "ray" / uar).read_bytes() == (tmp_path / "single" / uar).read_bytes()


class DiesOnce(ToyModel):
    """The toy model, whose worker process dies at its first act while `marker` is absent."""

    def __init__(self, marker):
        super().__init__()
        self.marker = marker

    def act(self, slot, obs):
        if not os.path.exists(self.marker):
            open(self.marker, "w").close()
            os._exit(1)
        return super().act(slot, obs)


def test_a_dead_training_worker_is_replaced(cluster, train_split, tmp_path):
    import functools
    import sys
    # The actors cannot import this test module: ship its classes by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    cfg = {"iterations": 1, "episodes_per_iteration": 2, "group_size": 2}
    single = adanav.train(ToyModel(), train_split, tmp_path / "single", config=cfg, tau0=0.6,
                          resolution=32)
    factory = functools.partial(DiesOnce, str(tmp_path / "died"))
    dist = adanav_ray.train(train_split, tmp_path / "ray", workers=2, config=cfg, tau0=0.6,
                            model_factory=factory, resolution=32)
    assert dist.restarts == 1
    assert [l.pg_loss for l in dist.logs] == [l.pg_loss for l in single.logs]
