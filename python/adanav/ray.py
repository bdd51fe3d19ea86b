"""Evaluation sharded over Ray actors: ``adanav.ray.evaluate(...)`` and
``python -m adanav.ray --episodes E --out DIR --workers N``.

The episodes file is cut into shards (``DIR/shards/NNN/episodes.json.gz``, file order kept);
each Ray actor builds its Rust objects itself (pyclasses are not picklable; the model is
the embedded one, or ``model_factory()`` called inside the actor) and runs the resumable
``adanav eval`` run on a shard, which appends one record per finished episode to the
shard's records.jsonl. The driver hands shards to idle actors; when an actor dies
(``ray.kill``, a node lost, an OOM kill) it starts a new one and resubmits the shard, which
resumes: the episodes it had finished are kept and only the ones in flight run again, so
every episode is recorded exactly once. When all shards are done the records are merged in
episodes-file order into ``DIR/records.jsonl`` and scored into ``DIR/metrics.json``.

Every rollout's seed comes from (root seed, episode id), so the merged records equal a
single-process ``adanav eval`` with the same seed, whatever the sharding (the timing fields
aside). A run that was interrupted resumes with ``resume=True``; ``DIR/ray_plan.json`` pins
the episodes, the shards and the options, and a resume with other ones is refused.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from typing import Any, Callable, Optional, Sequence, Tuple

import ray

from . import _native
from ._typing import EnvFactory, Resolution, StrPath
from .results import EvalSummary, MetricsReport, RayEvalSummary, RayTrainResult, TrainResult

PLAN_FILE = "ray_plan.json"
#: Record fields that hold wall times: they differ between any two runs.
TIMING_FIELDS = ("wall_ms",)
STEP_TIMING_FIELDS = ("model_ms",)


def _digest(path: StrPath) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_records(path: StrPath) -> list[dict[str, Any]]:
    """The records of a records.jsonl (a torn last line, from a kill mid-write, is
    skipped; the Rust reader drops it from the file when the shard resumes)."""
    out: list[dict[str, Any]] = []
    if not os.path.exists(path):
        return out
    with open(path, encoding="utf-8") as f:
        lines = f.read().split("\n")
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                continue
            raise ValueError(f"{path}: line {i + 1} is not an episode record") from None
    return out


def without_timings(record: dict[str, Any]) -> dict[str, Any]:
    """A record without its wall-time fields (for comparing runs)."""
    r = {k: v for k, v in record.items() if k not in TIMING_FIELDS}
    r["steps"] = [{k: v for k, v in s.items() if k not in STEP_TIMING_FIELDS}
                  for s in record.get("steps", [])]
    return r


def _threads_env(num_cpus: int) -> dict[str, Any]:
    """An actor's threads match its CPUs: the embedded model runs slots on
    ADANAV_SLOT_THREADS threads (default: every core of the machine, which N actors on one
    machine would oversubscribe N times)."""
    n = str(max(1, int(num_cpus)))
    return {"env_vars": {"ADANAV_SLOT_THREADS": n, "RAYON_NUM_THREADS": n}}


def _episode_ids(episodes: StrPath) -> list[str]:
    return [e for e, _ in _native.episode_list(os.fspath(episodes))]


class _Worker:
    """One Ray actor: runs shards with objects it builds itself."""

    def __init__(self, spec: dict[str, Any]) -> None:
        self.spec = spec
        self.model_factory = spec.get("model_factory")
        self.env_factory = spec.get("env_factory")

    def pid(self) -> int:
        return os.getpid()

    def run(self, shard_dir: str) -> EvalSummary:
        from . import plugin
        s = self.spec
        episodes = os.path.join(shard_dir, "episodes.json.gz")
        gt_file = os.path.join(shard_dir, "episodes_gt.json.gz")
        gt = gt_file if os.path.exists(gt_file) else None
        common = dict(gt=gt, reasoning=s["reasoning"], uar=s["uar"],
                      calibration=s["calibration"], batch=s["batch"],
                      resume=True, seed=s["seed"])
        if self.model_factory is None:
            # None: the embedded model's default pairing (summary).
            return plugin.evaluate_embedded(episodes, shard_dir, checkpoint=s["checkpoint"],
                                            modes=s["modes"], **common)
        return plugin.evaluate(self.model_factory(), episodes, shard_dir,
                               modes=s["modes"] or "all",
                               env_factory=self.env_factory, resolution=s["resolution"],
                               max_steps=s["max_steps"], model_id=s["model_id"], **common)


class Evaluation:
    """A sharded evaluation: :meth:`start` submits the shards, :meth:`wait` drives them to
    the end (restarting dead actors) and merges; ``actors`` maps shard index to the actor
    running it (what a test kills)."""

    def __init__(self, episodes: StrPath, out: StrPath, workers: int = 2,
                 shards_per_worker: int = 2, checkpoint: Optional[StrPath] = None,
                 model_factory: Optional[Callable[[], Any]] = None,
                 env_factory: Optional[EnvFactory] = None, gt: Optional[StrPath] = None,
                 reasoning: str = "none", uar: Optional[StrPath] = None,
                 calibration: Optional[StrPath] = None, modes: Optional[str] = None,
                 batch: int = 8, seed: int = 0, resume: bool = False,
                 resolution: Resolution = 224, max_steps: Optional[int] = None,
                 model_id: Any = None, max_restarts: int = 3, num_cpus_per_worker: int = 1,
                 limit: Optional[int] = None) -> None:
        if workers < 1:
            raise ValueError("workers must be at least 1")
        self.episodes = os.fspath(episodes)
        self.out = os.fspath(out)
        if gt is None:
            name = os.path.basename(self.episodes)
            i = name.find(".json")
            cand = os.path.join(os.path.dirname(self.episodes),
                                (name[:i] + "_gt" + name[i:]) if i >= 0 else name + "_gt")
            gt = cand if os.path.exists(cand) else None
        self.gt = None if gt is None else os.fspath(gt)
        self.workers = workers
        self.max_restarts = max_restarts
        self.restarts = 0
        self.spec = dict(checkpoint=None if checkpoint is None else os.fspath(checkpoint),
                         model_factory=model_factory, env_factory=env_factory,
                         reasoning=reasoning, uar=None if uar is None else os.fspath(uar),
                         calibration=None if calibration is None else os.fspath(calibration),
                         modes=modes, batch=batch, seed=seed, resolution=resolution,
                         max_steps=max_steps, model_id=model_id)
        self._actor_cls = ray.remote(num_cpus=num_cpus_per_worker,
                                     runtime_env=_threads_env(num_cpus_per_worker))(_Worker)
        self.limit = limit
        self.plan = self._plan(workers * shards_per_worker, resume)
        self.actors: dict[int, Any] = {}
        self._pending: dict[Any, Tuple[int, Any]] = {}
        self._queue: list[int] = []
        self._restarts_of: dict[int, int] = {}

    # ---- the plan: shards and options, pinned for resumes ----
    def _plan(self, n_shards: int, resume: bool) -> dict[str, Any]:
        ids = _episode_ids(self.episodes)
        if self.limit is not None:
            ids = ids[:self.limit]
        n = max(1, min(n_shards, len(ids)))
        # Contiguous shards keep file order within each.
        bounds = [round(k * len(ids) / n) for k in range(n + 1)]
        shards = [ids[bounds[k]:bounds[k + 1]] for k in range(n)]
        options = {k: v for k, v in self.spec.items() if k not in ("model_factory", "env_factory")}
        options["model"] = "embedded" if self.spec["model_factory"] is None else "python"
        options["limit"] = self.limit
        plan = {"episodes_digest": _digest(self.episodes), "shards": shards, "options": options}
        path = os.path.join(self.out, PLAN_FILE)
        if os.path.exists(path):
            with open(path, encoding="utf-8") as f:
                old: dict[str, Any] = json.load(f)
            if not resume:
                raise _native.AdanavError(
                    f"{path}: {self.out} already holds a Ray evaluation; pass resume=True to "
                    "continue it, or choose another out")
            if old["episodes_digest"] != plan["episodes_digest"] or old["options"] != options:
                diff = [k for k in options if old["options"].get(k) != options[k]]
                if old["episodes_digest"] != plan["episodes_digest"]:
                    diff.insert(0, "episodes")
                raise _native.AdanavError(
                    f"{path}: the run there used other settings ({', '.join(diff)} differ): "
                    "choose another out, or delete it to start over")
            return old
        os.makedirs(self.out, exist_ok=True)
        for k, shard in enumerate(shards):
            d = self._shard_dir(k)
            os.makedirs(d, exist_ok=True)
            _native.write_episode_subset(self.episodes, shard, os.path.join(d, "episodes.json.gz"),
                                         self.gt, None if self.gt is None else
                                         os.path.join(d, "episodes_gt.json.gz"))
        tmp = path + ".tmp"
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(plan, f, indent=1)
        os.replace(tmp, path)
        return plan

    def _shard_dir(self, k: int) -> str:
        return os.path.join(self.out, "shards", f"{k:03d}")

    # ---- driving ----
    def _new_actor(self) -> Any:
        return self._actor_cls.remote(self.spec)

    def _submit(self, k: int, actor: Any) -> None:
        self.actors[k] = actor
        self._pending[actor.run.remote(self._shard_dir(k))] = (k, actor)

    def start(self) -> Evaluation:
        """Starts ``workers`` actors on the first shards; the rest queue."""
        self._queue = list(range(len(self.plan["shards"])))
        for _ in range(min(self.workers, len(self._queue))):
            self._submit(self._queue.pop(0), self._new_actor())
        return self

    def wait(self, timeout_s: Optional[float] = None) -> RayEvalSummary:
        """Runs every shard to the end, then merges and scores; returns the summary
        (:class:`~adanav.results.RayEvalSummary`)."""
        t0 = time.time()
        while self._pending:
            left = None if timeout_s is None else max(0.0, timeout_s - (time.time() - t0))
            done, _ = ray.wait(list(self._pending), num_returns=1, timeout=left)
            if not done:
                raise TimeoutError(f"Ray evaluation in {self.out}: not done after {timeout_s} s "
                                   "(rerun with resume=True to continue)")
            ref = done[0]
            k, actor = self._pending.pop(ref)
            try:
                ray.get(ref)
            except (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError):
                # The actor died mid-shard: a new one resumes the shard.
                n = self._restarts_of.get(k, 0) + 1
                self._restarts_of[k] = n
                self.restarts += 1
                if n > self.max_restarts:
                    raise _native.AdanavError(
                        f"shard {k} ({self._shard_dir(k)}): its actor died {n} times; "
                        "rerun with resume=True to continue") from None
                self._submit(k, self._new_actor())
                continue
            del self.actors[k]
            if self._queue:
                self._submit(self._queue.pop(0), actor)
            else:
                ray.kill(actor)
        return self.merge()

    def abort(self) -> None:
        """Kills the actors (the shards keep what they recorded; resume continues)."""
        for actor in list(self.actors.values()):
            ray.kill(actor)
        self.actors.clear()
        self._pending.clear()

    def merge(self) -> RayEvalSummary:
        """Merges the shards' records in episodes-file order into ``out/records.jsonl``
        (every episode exactly once, else an error naming it) and scores them."""
        by_id: dict[str, str] = {}
        for k, shard in enumerate(self.plan["shards"]):
            path = os.path.join(self._shard_dir(k), "records.jsonl")
            wanted = set(shard)
            for line in _raw_lines(path):
                eid = json.loads(line)["episode_id"]
                if eid not in wanted:
                    raise _native.AdanavError(f"{path}: episode {eid} does not belong to shard {k}")
                if eid in by_id:
                    raise _native.AdanavError(f"{path}: episode {eid} recorded twice")
                by_id[eid] = line
        order = [e for shard in self.plan["shards"] for e in shard]
        missing = [e for e in order if e not in by_id]
        if missing:
            raise _native.AdanavError(
                f"{len(missing)} episodes have no record (first: {missing[:5]}): rerun with "
                "resume=True")
        path = os.path.join(self.out, "records.jsonl")
        tmp = path + ".tmp"
        with open(tmp, "w", encoding="utf-8") as f:
            for e in order:
                f.write(by_id[e] + "\n")
        os.replace(tmp, path)
        metrics = None
        if self.gt is not None:
            metrics = MetricsReport.from_json(
                _native.score_records(self.episodes, self.gt, path, self.out))
        return RayEvalSummary(episodes=len(order), shards=len(self.plan["shards"]),
                              restarts=self.restarts, metrics=metrics)


class _RolloutWorker:
    """One Ray actor of distributed training: its own model and envs, rebuilt once."""

    def __init__(self, spec: dict[str, Any]) -> None:
        from . import plugin
        self.spec = spec
        self.model: Optional[plugin._ModelAdapter] = None
        if spec["model_factory"] is not None:
            self.model = plugin._ModelAdapter(spec["model_factory"]())
        self.env_factory = plugin._factory(spec["env_factory"])

    def feature_dims(self) -> Tuple[int, int]:
        if self.model is None:
            return _native.embedded_feature_dims(self.spec["checkpoint"])
        return self.model.feature_dims()

    def rollouts(self, uar_bytes: bytes, lam: float,
                 jobs: Sequence[Tuple[int, int]]) -> list[str]:
        s = self.spec
        w, h = s["resolution"]
        return _native.train_rollouts(s["episodes"], s["config_json"], uar_bytes, lam, jobs,
                                      self.model, s["checkpoint"], self.env_factory, w, h,
                                      s["hfov_deg"], s["max_steps"])


def train(episodes: StrPath, out: StrPath, workers: int = 2,
          config: Optional[Any] = None, tau0: Optional[float] = None,
          model_factory: Optional[Callable[[], Any]] = None,
          env_factory: Optional[EnvFactory] = None, checkpoint: Optional[StrPath] = None,
          resume: bool = False, max_iterations_this_call: Optional[int] = None,
          resolution: Resolution = 224, hfov_deg: Optional[float] = None,
          max_steps: Optional[int] = None, max_restarts: int = 3,
          num_cpus_per_worker: int = 1) -> RayTrainResult:
    """Heuristic-to-RL training of the UAR block (``adanav train``) with each iteration's
    group rollouts on Ray actors and the update on the driver. The embedded model, or
    ``model_factory()`` built in each actor; ``config`` and ``tau0`` as
    :func:`adanav.train`. The jobs of an iteration are split evenly over the actors; an
    actor that dies is replaced and its share rerun (rollouts are seeded, so the rerun
    gives the same ones). The trained block equals :func:`adanav.train`'s for the same
    config and seed. Returns a :class:`~adanav.results.RayTrainResult`
    (``iterations_done``, ``logs``, ``restarts``: rollout actors replaced)."""
    from .plugin import _resolution
    if config is None:
        config = {}
    elif not isinstance(config, dict):
        from .plugin import read_toml
        config = read_toml(config)
    config = json.loads(json.dumps(config))
    if tau0 is not None:
        config.setdefault("prior", {})["tau0"] = float(tau0)
    if not ray.is_initialized():
        ray.init(num_cpus=max(workers, 1), include_dashboard=False)
    spec: dict[str, Any] = dict(episodes=os.fspath(episodes), config_json=json.dumps(config),
                model_factory=model_factory, env_factory=env_factory,
                checkpoint=None if checkpoint is None else os.fspath(checkpoint),
                resolution=_resolution(resolution), hfov_deg=hfov_deg, max_steps=max_steps)
    cls: Any = ray.remote(num_cpus=num_cpus_per_worker,
                     runtime_env=_threads_env(num_cpus_per_worker))(_RolloutWorker)
    actors: list[Any] = [cls.remote(spec) for _ in range(workers)]
    state = {"restarts": 0}

    def rollout_fn(uar_bytes: bytes, lam: float,
                   jobs: list[Tuple[int, int]]) -> list[str]:
        weights = ray.put(uar_bytes)
        n = len(actors)
        bounds = [round(k * len(jobs) / n) for k in range(n + 1)]
        chunks = [jobs[bounds[k]:bounds[k + 1]] for k in range(n)]
        results: list[list[str]] = [[] for _ in range(n)]
        pending = {actors[k].rollouts.remote(weights, lam, chunks[k]): k
                   for k in range(n) if chunks[k]}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            k = pending.pop(done[0])
            try:
                results[k] = ray.get(done[0])
            except (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError):
                state["restarts"] += 1
                if state["restarts"] > max_restarts:
                    raise
                actors[k] = cls.remote(spec)
                pending[actors[k].rollouts.remote(weights, lam, chunks[k])] = k
        return [r for chunk in results for r in chunk]

    try:
        dims = ray.get(actors[0].feature_dims.remote())
        text = _native.train_distributed(tuple(dims), _native.count_episodes(spec["episodes"]),
                                         os.fspath(out), spec["config_json"], rollout_fn,
                                         resume, max_iterations_this_call)
    finally:
        for a in actors:
            ray.kill(a)
    t = TrainResult.from_json(text)
    return RayTrainResult(iterations_done=t.iterations_done, logs=t.logs,
                          restarts=state["restarts"])


def _raw_lines(path: StrPath) -> list[str]:
    if not os.path.exists(path):
        return []
    with open(path, encoding="utf-8") as f:
        text = f.read()
    lines = text.split("\n")
    # A torn last line (the actor was killed while writing) is not a record.
    if lines and lines[-1].strip():
        try:
            json.loads(lines[-1])
        except json.JSONDecodeError:
            lines = lines[:-1]
    return [ln for ln in lines if ln.strip()]


def evaluate(episodes: StrPath, out: StrPath, workers: int = 2,
             **kwargs: Any) -> RayEvalSummary:
    """Runs :class:`Evaluation` to the end and returns its summary, a
    :class:`~adanav.results.RayEvalSummary` (``episodes``, ``shards``, ``restarts``,
    ``metrics`` = metrics.json). Starts a local Ray when none is running."""
    if not ray.is_initialized():
        ray.init(num_cpus=max(workers, 1), include_dashboard=False)
    return Evaluation(episodes, out, workers=workers, **kwargs).start().wait()


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m adanav.ray",
                                description="adanav eval --model embedded, sharded over Ray actors")
    p.add_argument("--episodes", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--shards-per-worker", type=int, default=2)
    p.add_argument("--checkpoint")
    p.add_argument("--gt")
    p.add_argument("--reasoning", default="none")
    p.add_argument("--uar")
    p.add_argument("--calibration")
    p.add_argument("--modes", default=None,
                   help="reasoning modes (default: summary, the embedded model's pairing)")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--limit", type=int, help="first N episodes of the file only")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--address", help="Ray cluster address (default: a local one)")
    a = p.parse_args(argv)
    if a.address:
        ray.init(address=a.address)
    else:
        ray.init(num_cpus=a.workers, include_dashboard=False)
    t0 = time.time()
    s = evaluate(a.episodes, a.out, workers=a.workers, shards_per_worker=a.shards_per_worker,
                 checkpoint=a.checkpoint, gt=a.gt, reasoning=a.reasoning, uar=a.uar,
                 calibration=a.calibration, modes=a.modes, batch=a.batch, seed=a.seed,
                 resume=a.resume, limit=a.limit)
    wall_s = time.time() - t0
    line = ""
    if s.metrics is not None:
        line = ", ".join(f"{k} {m.mean:.3f}" for k, m in s.metrics.aggregate.means().items())
    print(f"{s.episodes} episodes in {s.shards} shards, {s.restarts} actor restarts, "
          f"{wall_s:.1f} s" + (f"\n{line}" if line else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
