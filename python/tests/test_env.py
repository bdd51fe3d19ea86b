"""The Gymnasium env: the checker, spaces, termination, determinism with a seed, the vector
form, and end-of-episode metrics equal to adanav's scoring of the same trajectories."""

import os
import shutil
import subprocess

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import adanav


def make(data, **kw):
    kw.setdefault("resolution", 64)
    return gymnasium.make("adanav/VLNCE-v0", data=data, split="val_unseen", **kw)


def test_check_env_passes(data):
    check_env(make(data).unwrapped, skip_render_check=False)


def test_observations_actions_and_info(data):
    env = make(data, resolution=(80, 48))
    assert env.action_space == gymnasium.spaces.Discrete(4)
    obs, info = env.reset(seed=0)
    assert obs["rgb"].shape == (48, 80, 3) and obs["rgb"].dtype == np.uint8
    # The frame is the Rust buffer handed over, not a copy of it.
    assert not obs["rgb"].flags["OWNDATA"] and obs["rgb"].base is not None
    assert obs in env.observation_space
    assert isinstance(obs["instruction"], str) and obs["instruction"]
    assert set(info) >= {"episode_id", "position", "heading", "distance_to_goal"}
    assert "metrics" not in info
    before = info["distance_to_goal"]
    obs, reward, terminated, truncated, info = env.step(1)
    assert not terminated and not truncated
    # The reward is the progress toward the goal (geodesic).
    assert reward == pytest.approx(before - info["distance_to_goal"])
    obs, reward, terminated, truncated, info = env.step(0)
    assert terminated and not truncated  # STOP terminates
    m = info["metrics"]
    assert m["steps_taken"] == 2.0
    assert set(m) == {"distance_to_goal", "success", "oracle_success", "spl", "path_length",
                      "steps_taken", "oracle_distance_to_goal", "ndtw", "sdtw"}
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(1)


def test_step_cap_truncates(data):
    env = make(data, max_steps=3)
    env.reset(seed=1)
    out = [env.step(2) for _ in range(3)]
    assert [o[2] for o in out] == [False] * 3
    assert [o[3] for o in out] == [False, False, True]
    assert out[-1][4]["metrics"]["steps_taken"] == 3.0


def test_reset_by_episode_id_and_errors(data):
    env = make(data)
    ids = env.unwrapped.episode_ids
    _, info = env.reset(options={"episode_id": ids[2]})
    assert info["episode_id"] == ids[2]
    with pytest.raises(KeyError, match="nope"):
        env.reset(options={"episode_id": "nope"})
    with pytest.raises(adanav.AdanavError, match="action 7"):
        env.unwrapped.sim.step(7)
    with pytest.raises(FileNotFoundError, match="adanav generate"):
        gymnasium.make("adanav/VLNCE-v0", data=str(data) + "-missing")


def rollout(env, seed, n=40):
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    frames, infos = [obs["rgb"].copy()], [info]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(int(rng.integers(1, 4)))
        frames.append(obs["rgb"].copy())
        infos.append(info)
        if term or trunc:
            break
    return frames, infos


def test_deterministic_with_a_seed(data):
    a, b = make(data), make(data)
    fa, ia = rollout(a, 7)
    fb, ib = rollout(b, 7)
    assert ia[0]["episode_id"] == ib[0]["episode_id"]
    assert all(np.array_equal(x, y) for x, y in zip(fa, fb))
    assert [i["distance_to_goal"] for i in ia] == [i["distance_to_goal"] for i in ib]
    # Another seed picks episodes from the same seeded stream, reproducibly.
    picks = lambda e: [e.reset(seed=s)[1]["episode_id"] for s in range(6)]  # noqa: E731
    assert picks(a) == picks(b)


def episode_trajectories(data, seeds):
    """Runs one random episode per seed to the end; returns trajectories (r2r inference
    format) and the env's end-of-episode metrics."""
    env = make(data, max_steps=60)
    trajectories, metrics = {}, {}
    for seed in seeds:
        rng = np.random.default_rng(seed)
        obs, info = env.reset(seed=seed)
        eid = info["episode_id"]
        traj = [{"position": info["position"].tolist(), "heading": info["heading"], "stop": False}]
        while True:
            a = 0 if rng.random() < 0.03 else int(rng.integers(1, 4))
            obs, r, term, trunc, info = env.step(a)
            traj.append({"position": info["position"].tolist(), "heading": info["heading"],
                         "stop": bool(term)})
            if term or trunc:
                break
        trajectories[eid], metrics[eid] = traj, info["metrics"]
    return trajectories, metrics


def test_end_metrics_equal_adanav_scoring(data, val, tmp_path):
    episodes, gt = val
    trajectories, metrics = episode_trajectories(data, range(8))
    report = adanav.metrics.score(episodes, gt, trajectories)
    assert isinstance(report, adanav.MetricsReport)
    by_id = report.by_episode()
    assert set(metrics) <= set(by_id)
    for eid, m in metrics.items():
        for k, v in m.items():
            assert getattr(by_id[eid], k) == pytest.approx(v, rel=1e-12, abs=1e-12), (eid, k)
    # The trajectories file route and `adanav score` itself give the same numbers.
    import json
    path = tmp_path / "traj.json"
    path.write_text(json.dumps(trajectories))
    from_file = adanav.metrics.score_files(episodes, gt, path, missing="reset")
    assert from_file.aggregate == report.aggregate
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    exe = next((p for p in (os.path.join(root, "target", "release", "adanav"),
                            os.path.join(root, "target", "debug", "adanav"))
                if os.path.exists(p)), shutil.which("adanav"))
    if exe is None:
        pytest.skip("no adanav binary built (cargo build)")
    subprocess.run([exe, "score", "--episodes", episodes, "--gt", gt, "--trajectories",
                    str(path), "--out", str(tmp_path / "cli")], check=True,
                   capture_output=True)
    cli = adanav.MetricsReport.from_json((tmp_path / "cli" / "metrics.json").read_text())
    assert cli.aggregate == from_file.aggregate


def test_episode_metrics_over_arrays():
    gt = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]
    positions = gt + [gt[-1]]
    m = adanav.metrics.episode_metrics(positions, True, gt, [[2.0, 0.0, 0.0]])
    assert isinstance(m, adanav.results.EpisodeMetrics)
    assert (m.success, m.spl, m.ndtw, m.steps_taken) == (1.0, 1.0, 1.0, 3.0)
    m = adanav.metrics.episode_metrics(positions[:2], False, gt, [[2.0, 0.0, 0.0]])
    assert m.success == 0.0 and m.distance_to_goal == pytest.approx(1.0)
    with pytest.raises(ValueError, match="shape"):
        adanav.metrics.episode_metrics([[0, 0]], False, gt, gt)
    with pytest.raises(adanav.AdanavError, match="dtw"):
        adanav.metrics.episode_metrics(positions, True, gt, gt, dtw="slow")


def test_score_arrays_form(val):
    episodes, gt = val
    eid = adanav.Simulator(episodes, 8, 8).episode_ids()[0]
    sim = adanav.Simulator(episodes, 8, 8)
    sim.reset(0)
    start = sim.pose()[0]
    a = adanav.metrics.score(episodes, gt, {eid: (np.array([start, start]), np.array([0, 1]))})
    b = adanav.metrics.score(episodes, gt, {eid: [
        {"position": start, "stop": False}, {"position": start, "stop": True}]})
    assert a.aggregate == b.aggregate


def test_vector_env(data):
    envs = gymnasium.make_vec("adanav/VLNCE-v0", num_envs=3, vectorization_mode="sync",
                              data=data, split="val_unseen", resolution=32)
    obs, infos = envs.reset(seed=0)
    assert obs["rgb"].shape == (3, 32, 32, 3)
    for _ in range(5):
        obs, r, term, trunc, infos = envs.step(np.array([1, 2, 3]))
    assert obs["rgb"].shape == (3, 32, 32, 3) and r.shape == (3,)
    envs.close()


def test_rxr_files(data):
    env = gymnasium.make("adanav/VLNCE-v0", data=data, split="val_unseen", dataset="rxr",
                         resolution=32)
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space and obs["instruction"]
    with pytest.raises(ValueError, match="rxr"):
        gymnasium.make("adanav/VLNCE-v0", data=data, dataset="cvdn")


def test_native_vector_env_equals_single_envs(data):
    envs = gymnasium.make_vec("adanav/VLNCE-v0", num_envs=3, data=data, split="val_unseen",
                              resolution=32, max_steps=6)
    assert type(envs).__name__ == "VLNCEVectorEnv"
    ids = envs.unwrapped.episode_ids[:3]
    obs, infos = envs.reset(options={"episode_ids": ids})
    assert obs["rgb"].shape == (3, 32, 32, 3) and obs in envs.observation_space
    single = [make(data, resolution=32, max_steps=6) for _ in ids]
    first = [e.reset(options={"episode_id": i})[0] for e, i in zip(single, ids)]
    assert all(np.array_equal(obs["rgb"][k], first[k]["rgb"]) for k in range(3))
    # Slot 0 stops at step 2; the others run to the cap (6); next step resets (NEXT_STEP).
    plan = [[1, 2, 3], [0, 1, 1], [1, 1, 1], [2, 2, 2], [3, 3, 3], [1, 1, 1], [1, 1, 1]]
    for t, acts in enumerate(plan):
        obs, r, term, trunc, infos = envs.step(np.array(acts))
        for k in range(3):
            if (t, k) in ((2, 0), (6, 1), (6, 2)):
                # The autoreset step: a new episode, no reward, not done.
                assert not term[k] and not trunc[k] and r[k] == 0.0
                continue
            if k == 0 and t > 2:
                continue
            o, rr, te, tru, info = single[k].step(acts[k])
            assert np.array_equal(obs["rgb"][k], o["rgb"]), (t, k)
            assert (term[k], trunc[k]) == (te, tru) and r[k] == pytest.approx(rr)
            assert infos["distance_to_goal"][k] == info["distance_to_goal"]
            if te or tru:
                assert infos["_metrics"][k] and infos["metrics"][k] == info["metrics"]
    envs.close()
