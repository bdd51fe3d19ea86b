"""AdaNav around a Python model and env: the records of the Rust loop, the action entropy
from the model's logits, resume, the env protocol (a Python env equal to the native one),
a numpy env, errors, the step-by-step trigger against the loop, and training."""

import json
import os

import numpy as np
import pytest

import adanav
from adanav.examples.toy import ToyEnv, ToyModel
from adanav.plugin import gym_env_factory

import gymnasium


def records(out):
    with open(os.path.join(out, "records.jsonl")) as f:
        return [json.loads(line) for line in f]


def no_timings(rs):
    from adanav.ray import without_timings
    return [without_timings(r) for r in rs]


def entropy_np(logits):
    """Eq. 5 in numpy: the mean over tokens of the softmax entropy."""
    z = logits - logits.max(axis=1, keepdims=True)
    p = np.exp(z) / np.exp(z).sum(axis=1, keepdims=True)
    return float(np.mean(-(p * np.log(np.where(p > 0, p, 1))).sum(axis=1)))


class Recording(ToyModel):
    """The toy model, remembering the logits of each draft."""

    def __init__(self):
        super().__init__()
        self.drafts = {}

    def act(self, slot, obs):
        re_act = self.ctx[slot].get("re_act", False)
        out = super().act(slot, obs)
        if not re_act:
            self.drafts.setdefault(self.episode[slot], []).append(out["logits"])
        return out

    def begin(self, slot, episode_id, instruction, seed):
        super().begin(slot, episode_id, instruction, seed)
        self.episode = getattr(self, "episode", {})
        self.episode[slot] = episode_id


def test_toy_model_on_the_simulator(val, tmp_path):
    episodes, gt = val
    model = Recording()
    s = adanav.evaluate(model, episodes, tmp_path, reasoning="every-2", resolution=48, batch=2)
    assert s.ran == 8 and s.skipped == 0
    rs = records(tmp_path)
    assert sorted(r["episode_id"] for r in rs) == sorted(
        adanav.Simulator(episodes, 8, 8).episode_ids())
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["episodes"] == 8
    assert json.loads((tmp_path / "run.json").read_text())["model"]["python_model"].endswith(
        "Recording")
    for r in rs:
        decided = [st for st in r["steps"] if "entropy" in st]
        # every-2: reasoning at decision steps 0, 2, 4, ...
        assert [("mode" in st) for st in decided] == [i % 2 == 0 for i in range(len(decided))]
        # The record's entropy is the draft's, computed from the model's logits (Eq. 5).
        for st, logits in zip(decided, model.drafts[r["episode_id"]]):
            assert st["entropy"] == pytest.approx(entropy_np(logits), rel=1e-5)
            assert st["entropy"] == pytest.approx(adanav.action_entropy(logits=logits), rel=1e-6)
        assert all(st["reasoning_text"].startswith(st["mode"]) for st in decided if "mode" in st)
        assert r["steps"][-1]["stop"] or len(r["steps"]) == 500


def test_resume_and_run_identity(val, tmp_path):
    episodes, _ = val
    a = adanav.evaluate(ToyModel(), episodes, tmp_path, limit=3, resolution=32)
    assert a.ran == 3
    with pytest.raises(adanav.AdanavError, match="resume"):
        adanav.evaluate(ToyModel(), episodes, tmp_path, resolution=32)
    b = adanav.evaluate(ToyModel(), episodes, tmp_path, resume=True, resolution=32)
    assert (b.ran, b.skipped) == (5, 3)
    with pytest.raises(adanav.AdanavError, match="model"):
        adanav.evaluate(ToyModel(), episodes, tmp_path, resume=True, resolution=32,
                        model_id={"another": "model"})
    whole = tmp_path.parent / (tmp_path.name + "-whole")
    adanav.evaluate(ToyModel(), episodes, whole, resolution=32)
    key = lambda r: r["episode_id"]  # noqa: E731
    assert no_timings(sorted(records(tmp_path), key=key)) == no_timings(
        sorted(records(whole), key=key))


def test_a_python_env_equals_the_native_one(data, val, tmp_path):
    episodes, _ = val
    native = adanav.evaluate(ToyModel(), episodes, tmp_path / "native", reasoning="every-3",
                             resolution=40, limit=4)
    env = gymnasium.make("adanav/VLNCE-v0", data=data, split="val_unseen", resolution=40)
    py = adanav.evaluate(ToyModel(), episodes, tmp_path / "python", reasoning="every-3",
                         resolution=40, limit=4, env_factory=gym_env_factory(env))
    assert native.metrics is not None and py.metrics is not None
    assert native.metrics.aggregate == py.metrics.aggregate
    assert no_timings(records(tmp_path / "native")) == no_timings(records(tmp_path / "python"))


def test_a_numpy_env(val, tmp_path):
    episodes, _ = val
    s = adanav.evaluate(ToyModel(), episodes, tmp_path, env_factory=ToyEnv, limit=3,
                        reasoning="always")
    rs = records(tmp_path)
    assert s.ran == 3 and len(rs) == 3
    for r in rs:
        # ToyEnv's distances reach the records; every decision reasoned.
        assert all("distance_to_goal" in st for st in r["steps"])
        assert all("mode" in st for st in r["steps"] if "entropy" in st)


class Broken(ToyModel):
    def act(self, slot, obs):
        if self.ctx[slot]["decisions"] == 2:
            raise ValueError("boom in the user's model")
        return super().act(slot, obs)


class NoDistributions(ToyModel):
    def act(self, slot, obs):
        out = super().act(slot, obs)
        del out["logits"]
        return out


def test_errors_reach_the_user(val, tmp_path):
    episodes, _ = val
    with pytest.raises(ValueError, match="boom in the user's model"):
        adanav.evaluate(Broken(), episodes, tmp_path / "a", limit=1, resolution=32)
    with pytest.raises(ValueError, match="logprobs"):
        adanav.evaluate(NoDistributions(), episodes, tmp_path / "b", limit=1, resolution=32)
    with pytest.raises(TypeError, match="reason"):
        adanav.evaluate(object.__new__(type("M", (), {"act": lambda *a: None})), episodes,
                        tmp_path / "c")
    with pytest.raises(adanav.AdanavError, match="uar"):
        adanav.evaluate(ToyModel(), episodes, tmp_path / "d", reasoning="adanav")
    with pytest.raises(adanav.AdanavError, match="reasoning"):
        adanav.evaluate(ToyModel(), episodes, tmp_path / "e", reasoning="sometimes")


def test_the_trigger_alone_decides_as_the_loop(val, tmp_path):
    episodes, _ = val
    adanav.evaluate(ToyModel(), episodes, tmp_path, reasoning="random-0.5", seed=11,
                    resolution=32, limit=4)
    for r in records(tmp_path):
        t = adanav.Trigger("random-0.5", seed=11)
        t.begin(r["episode_id"])
        for st in r["steps"]:
            if "entropy" in st:
                assert t.decide(st["entropy"]) == st.get("mode")


def test_action_entropy_forms():
    logits = np.array([[2.0, 0.0, -1.0], [0.0, 0.0, 0.0]])
    p = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
    assert adanav.action_entropy(logits=logits) == pytest.approx(entropy_np(logits), rel=1e-6)
    assert adanav.action_entropy(probs=p) == pytest.approx(entropy_np(logits), rel=1e-6)
    # Top-2 of 3 leaves mass out: the lower bound is below the exact value.
    top2 = np.log(np.sort(p, axis=1)[:, ::-1][:, :2])
    lower = adanav.action_entropy(logprobs=top2, vocab_size=3)
    upper = adanav.action_entropy(logprobs=top2, vocab_size=3, bound="upper")
    assert lower <= entropy_np(logits) + 1e-6 <= upper + 2e-6
    with pytest.raises(ValueError, match="exactly one"):
        adanav.action_entropy()


def test_train_then_evaluate_with_the_trained_block(val, train_split, tmp_path):
    episodes, _ = val
    cfg = {"iterations": 2, "episodes_per_iteration": 2, "group_size": 2, "checkpoint_every": 1}
    run = tmp_path / "train"
    t = adanav.train(ToyModel(), train_split, run, config=cfg, tau0=0.6, resolution=32)
    assert t.iterations_done == 2 and len(t.logs) == 2
    assert os.path.exists(run / "checkpoint.json")
    # The same seed trains the same block.
    again = adanav.train(ToyModel(), train_split, tmp_path / "again", config=cfg, tau0=0.6,
                         resolution=32)
    assert [l.pg_loss for l in again.logs] == [l.pg_loss for l in t.logs]
    s = adanav.evaluate(ToyModel(), episodes, tmp_path / "eval", reasoning="adanav", uar=run,
                        resolution=32, limit=3)
    assert s.ran == 3
    # The step-by-step trigger runs the trained block on given features.
    trig = adanav.Trigger("adanav", uar=run)
    obs_dim, instr_dim = trig.feature_dims
    trig.begin("x")
    mode = trig.decide(0.9, np.zeros(obs_dim), np.zeros(instr_dim))
    assert mode is None or mode in ("description", "summary", "error_correction")
    assert len(trig.last_p_final) == 4 and sum(trig.last_p_final) == pytest.approx(1.0)
    with pytest.raises(adanav.AdanavError, match="obs_feature"):
        trig.decide(0.9)


def test_embedded_eval_with_the_oracles_texts_is_marked(val, tmp_path):
    """A reasoner of known value from Python: the oracle's texts enter the embedded model's
    context and the run says so; a bad dial is refused naming the values."""
    episodes, _ = val
    out = tmp_path / "oracle"
    s = adanav.evaluate_embedded(episodes, out, reasoning="every-2", limit=2, batch=2,
                                 reasoning_text="oracle:0.5")
    assert s.ran == 2
    run = json.loads((out / "run.json").read_text())
    assert run["model"]["reasoning_text"] == "oracle:0.5"
    with pytest.raises(ValueError, match="oracle:Q"):
        adanav.evaluate_embedded(episodes, tmp_path / "bad", limit=1, reasoning_text="oracle:2")


def test_a_python_model_reasons_with_the_oracles_texts(val, train_split, tmp_path):
    """The plugin loop with a reasoner of known value: the oracle's texts go to the model's
    insert_reasoning instead of its reason; oracle:1 is the model's own again; the run is
    marked; training takes it too; a user env or a model without insert_reasoning is refused
    with a message that says what to do."""
    episodes, _ = val
    own_text = lambda st: st["reasoning_text"].startswith(st["mode"] + ":")  # noqa: E731
    out = tmp_path / "oracle"
    adanav.evaluate(ToyModel(), episodes, out, reasoning="every-2", resolution=48, batch=2,
                    limit=3, reasoning_text="oracle")
    calls = [st for r in records(out) for st in r["steps"] if "mode" in st]
    assert calls and not any(own_text(st) for st in calls)
    assert json.loads((out / "run.json").read_text())["model"]["reasoning_text"] == "oracle"
    mine = tmp_path / "own"
    adanav.evaluate(ToyModel(), episodes, mine, reasoning="every-2", resolution=48, batch=2,
                    limit=3, reasoning_text="oracle:1")
    calls = [st for r in records(mine) for st in r["steps"] if "mode" in st]
    assert calls and all(own_text(st) for st in calls)
    run = tmp_path / "train"
    adanav.train(ToyModel(), train_split, run, config={"iterations": 1, "group_size": 2,
                 "episodes_per_iteration": 1}, resolution=48, max_steps=30,
                 reasoning_text="oracle:0.5")
    assert (run / "reasoning_text.txt").read_text() == "oracle:0.5\n"

    class NoInsert(ToyModel):
        insert_reasoning = None

    with pytest.raises(TypeError, match="insert_reasoning"):
        adanav.evaluate(NoInsert(), episodes, tmp_path / "no", reasoning="always",
                        resolution=48, limit=1, reasoning_text="oracle")
    with pytest.raises(ValueError, match="env_factory"):
        adanav.evaluate(ToyModel(), episodes, tmp_path / "env", resolution=48, limit=1,
                        env_factory=lambda e: None, reasoning_text="oracle")
