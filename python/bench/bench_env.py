"""Benchmarks of the Python package (numbers in BENCHMARKS.md, "Python package").

1. Gymnasium ``adanav/VLNCE-v0`` env steps/s from Python at 128x128 and 224x224: one env,
   and a vector of N (``gymnasium.vector.SyncVectorEnv`` and ``AsyncVectorEnv``), random
   actions 1..3 (STOP never, so episodes end at the step cap), against the Rust loop
   (``adanav bench-sim``'s "env step + render" rows, run here at the same resolution) and
   against MiniWorld at the same resolution when it installs and renders headless.
2. Ray evaluation of the embedded model with 1 and 2 workers against the single-process
   ``adanav eval`` on the same episodes: scaling and overhead per episode.

Usage: ``python python/bench/bench_env.py --data data/default --json bench_python.json``
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import gymnasium
import numpy as np

import adanav


def env_steps_per_s(make, steps, vector=None):
    env = make()
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    n = env.num_envs if vector else 1
    t0 = time.perf_counter()
    done = 0
    while done < steps:
        if vector:
            env.step(rng.integers(1, 4, size=n))
        else:
            _, _, term, trunc, _ = env.step(int(rng.integers(1, 4)))
            if term or trunc:
                env.reset()
        done += n
    dt = time.perf_counter() - t0
    env.close()
    return done / dt


def rust_loop(exe, size, steps):
    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, "b.json")
        subprocess.run([exe, "bench-sim", "--frames", str(steps), "--sizes", str(size),
                        "--threads", "1", "--fields", "1", "--json", out], check=True,
                       capture_output=True)
        rows = json.load(open(out))
    rows = rows["rows"] if isinstance(rows, dict) else rows
    return {r["what"]: r["per_second"] for r in rows if r["threads"] == 1}


def miniworld(size, steps):
    # pyglet renders through EGL without a display only with this set (before its import).
    os.environ.setdefault("PYGLET_HEADLESS", "true")
    try:
        import miniworld  # noqa: F401
        env = gymnasium.make("MiniWorld-Hallway-v0", obs_width=size, obs_height=size)
        env.reset(seed=0)
        t0 = time.perf_counter()
        for i in range(steps):
            _, _, term, trunc, _ = env.step(int(i % 3))
            if term or trunc:
                env.reset()
        return steps / (time.perf_counter() - t0)
    except Exception as e:  # noqa: BLE001 (report whatever stops it)
        return f"{type(e).__name__}: {str(e).splitlines()[0][:200] if str(e) else ''}"


def ray_eval(episodes, limit, batch, repeats):
    """Single process, Ray with 1 and 2 workers, interleaved `repeats` times (medians), so
    that load from other jobs hits the three alike."""
    import ray
    from adanav import ray as adanav_ray
    times = {"single_process_s": [], "ray_1_workers_s": [], "ray_2_workers_s": []}
    d = tempfile.mkdtemp()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        for rep in range(repeats):
            t0 = time.perf_counter()
            adanav.evaluate_embedded(episodes, os.path.join(d, f"single{rep}"), limit=limit,
                                     batch=batch)
            times["single_process_s"].append(time.perf_counter() - t0)
            for w in (1, 2):
                t0 = time.perf_counter()
                s = adanav_ray.evaluate(episodes, os.path.join(d, f"ray{w}-{rep}"), workers=w,
                                        shards_per_worker=2, batch=batch, limit=limit)
                times[f"ray_{w}_workers_s"].append(time.perf_counter() - t0)
                assert s.episodes == limit
    finally:
        ray.shutdown()
        shutil.rmtree(d, ignore_errors=True)
    out = {k: float(np.median(v)) for k, v in times.items()}
    out["all_runs_s"] = times
    out["episodes"] = limit
    out["speedup_2_vs_1"] = out["ray_1_workers_s"] / out["ray_2_workers_s"]
    out["overhead_per_episode_ms_1_worker"] = 1e3 * (
        out["ray_1_workers_s"] - out["single_process_s"]) / limit
    return out


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--data", default="data/default")
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--vector", type=int, default=4)
    p.add_argument("--ray-episodes", type=int, default=64)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--skip-env", action="store_true")
    p.add_argument("--adanav", default="target/release/adanav")
    p.add_argument("--json")
    p.add_argument("--skip-ray", action="store_true")
    a = p.parse_args()
    res = {"load_average_before": os.getloadavg()}
    kw = dict(data=a.data, split="val_unseen")
    for size in (() if a.skip_env else (128, 224)):
        r = {}
        r["python_1_env"] = env_steps_per_s(
            lambda: gymnasium.make("adanav/VLNCE-v0", resolution=size, **kw), a.steps)
        r[f"python_sync_vector_{a.vector}"] = env_steps_per_s(
            lambda: gymnasium.make_vec("adanav/VLNCE-v0", num_envs=a.vector,
                                       vectorization_mode="sync", resolution=size, **kw),
            a.steps, vector=True)
        r[f"native_vector_{a.vector}"] = env_steps_per_s(
            lambda: gymnasium.make_vec("adanav/VLNCE-v0", num_envs=a.vector, resolution=size,
                                       **kw), a.steps, vector=True)
        r["python_async_vector_2"] = env_steps_per_s(
            lambda: gymnasium.make_vec("adanav/VLNCE-v0", num_envs=2,
                                       vectorization_mode="async", resolution=size, **kw),
            a.steps, vector=True)
        if os.path.exists(a.adanav):
            r["rust"] = rust_loop(a.adanav, size, a.steps)
        r["miniworld"] = miniworld(size, min(a.steps, 2000))
        res[f"{size}x{size}"] = r
        print(size, json.dumps(r), flush=True)
    if not a.skip_ray:
        episodes = os.path.join(a.data, "r2r", "val_unseen", "val_unseen.json.gz")
        res["ray"] = ray_eval(episodes, a.ray_episodes, a.batch, a.repeats)
        print("ray", json.dumps(res["ray"]), flush=True)
    res["load_average_after"] = os.getloadavg()
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
