//! The agent loop's bookkeeping: queued primitives (NaVILA semantics), records, reasoning
//! in context, parse fallbacks and determinism.

mod common;

use adanav::{
    ActOutput, ActRequest, Agent, AgentConfig, EnvSource, EpisodeStart, FeatureDims, ModeSet,
    NavModel, PriorConfig, ReasonOutput, ReasonRequest, Result, TokenDistributions, Trigger,
    TriggerConfig, TriggerKind,
};
use adanav_eval::ReasoningMode;
use adanav_sim::Action;
use common::{CorridorObs, CorridorSet, MockModel};

/// Says "forward x3" every time (top-k log-probs, vocabulary 100), or nothing parseable.
struct Chunky {
    acts: usize,
    garbage: bool,
    observed: usize,
}

impl NavModel for Chunky {
    type Obs = CorridorObs;
    fn feature_dims(&self) -> FeatureDims {
        FeatureDims { obs: 0, instr: 0 }
    }
    fn begin(&mut self, _: usize, _: &EpisodeStart) -> Result<()> {
        Ok(())
    }
    fn act(&mut self, r: &[ActRequest<'_, CorridorObs>]) -> Result<Vec<ActOutput>> {
        self.acts += r.len();
        Ok(r.iter()
            .map(|_| ActOutput {
                text: "move forward 75 cm".into(),
                actions: if self.garbage {
                    vec![]
                } else {
                    vec![Action::MoveForward; 3]
                },
                distributions: TokenDistributions::TopK {
                    logprobs: vec![vec![0.5f32.ln(), 0.3f32.ln()]],
                    vocab_size: 100,
                },
                obs_features: vec![],
                instr_features: vec![],
                tokens: 4,
                wall_ms: 0.0,
            })
            .collect())
    }
    fn reason(&mut self, r: &[ReasonRequest]) -> Result<Vec<ReasonOutput>> {
        Ok(r.iter()
            .map(|_| ReasonOutput {
                text: "x".into(),
                tokens: 7,
                wall_ms: 0.0,
            })
            .collect())
    }
    fn observe(&mut self, _: usize, _: &CorridorObs) -> Result<()> {
        self.observed += 1;
        Ok(())
    }
    fn end(&mut self, _: &[usize]) -> Result<()> {
        Ok(())
    }
}

fn easy_corridor() -> CorridorSet {
    CorridorSet {
        episodes: 2,
        length: 9,
        junctions: 0,
        max_steps: 7,
        seed: 0,
        prefix: "c",
    }
}

fn agent(modes: &ModeSet, kind: TriggerKind) -> Agent {
    let cfg = TriggerConfig {
        kind,
        interval: 2,
        ..TriggerConfig::default()
    };
    Agent {
        modes: modes.clone(),
        uar: None,
        trigger: Trigger::from_config(&cfg, 1.0).unwrap(),
        prior: PriorConfig::default(),
        cfg: AgentConfig::default(),
        success_distance: 0.5,
        seed: 9,
        scripts: None,
    }
}

#[test]
fn queued_primitives_call_the_model_once_per_action_text() {
    let modes = ModeSet::from_kind(&adanav::ModeSetKind::Single(ReasoningMode::Summary)).unwrap();
    let set = easy_corridor();
    let mut model = Chunky {
        acts: 0,
        garbage: false,
        observed: 0,
    };
    let envs = vec![(set.make(0).unwrap(), 0), (set.make(1).unwrap(), 0)];
    let out = agent(&modes, TriggerKind::Interval)
        .run_batch(&mut model, envs)
        .unwrap();
    // 7 env steps (max_steps) = decisions at steps 0, 3, 6: 3 decisions per episode; the
    // interval-2 trigger reasons at decisions 0 and 2, each followed by a second act call.
    for r in &out {
        assert_eq!(r.record.steps.len(), 7);
        assert_eq!(r.decisions.len(), 3);
        let with_entropy: Vec<usize> = r
            .record
            .steps
            .iter()
            .enumerate()
            .filter(|(_, s)| s.entropy.is_some())
            .map(|(i, _)| i)
            .collect();
        assert_eq!(with_entropy, vec![0, 3, 6]);
        assert_eq!(r.record.reasoning_calls[&ReasoningMode::Summary], 2);
        assert_eq!(r.record.reasoning_tokens, 14);
        assert_eq!(r.record.action_tokens, 4 * 5);
        let s0 = &r.record.steps[0];
        assert_eq!(s0.mode, Some(ReasoningMode::Summary));
        assert!(s0.entropy_upper.unwrap() > s0.entropy.unwrap());
        assert!((s0.missing_mass.unwrap() - 0.2).abs() < 1e-6);
        assert!(r.decisions[0].final_entropy.is_some());
        assert!(r.decisions[1].final_entropy.is_none());
        assert_eq!(r.outcome.steps[0].reasoning_tokens, 7);
        assert_eq!(r.outcome.steps[1].reasoning_tokens, 0);
        assert!(!r.outcome.success);
        assert_eq!(r.outcome.initial_distance, 9.0);
        assert_eq!(r.outcome.steps.last().unwrap().distance_after, 2.0);
    }
    assert_eq!(model.acts, 2 * (3 + 2));
    // Every frame reaches the model: 7 steps = 3 decisions (act) + the frames after steps
    // 1, 2, 4 and 5, whose next step drains the queue (observe); step 7 ends the episode.
    assert_eq!(model.observed, 2 * 4);
}

#[test]
fn unparseable_action_takes_the_fallback() {
    let modes = ModeSet::all();
    let set = easy_corridor();
    let mut model = Chunky {
        acts: 0,
        garbage: true,
        observed: 0,
    };
    let out = agent(&modes, TriggerKind::None)
        .run_batch(&mut model, vec![(set.make(0).unwrap(), 0)])
        .unwrap();
    // Default fallback STOP: one step, episode over, not a success (far from the goal).
    assert_eq!(out[0].record.parse_failures, 1);
    assert_eq!(out[0].record.steps.len(), 1);
    assert!(out[0].record.steps[0].stop);
}

#[test]
fn reasoning_stays_in_context_and_runs_are_deterministic() {
    let modes = ModeSet::all();
    let set = CorridorSet {
        episodes: 3,
        length: 10,
        junctions: 3,
        max_steps: 40,
        seed: 2,
        prefix: "d",
    };
    let go = |kind| {
        let mut model = MockModel::new(20);
        let envs = (0..3).map(|i| (set.make(i).unwrap(), 1)).collect();
        agent(&modes, kind).run_batch(&mut model, envs).unwrap()
    };
    // Always reasoning: every junction decision is re-acted confidently (the reasoning text
    // made at that cell is in context), so all reasoned actions have low entropy.
    let always = go(TriggerKind::Always);
    for r in &always {
        assert!(r
            .decisions
            .iter()
            .all(|d| d.final_entropy.unwrap().value < 0.2));
        assert!(r.record.steps[0].reasoning_text.is_some());
    }
    let a = go(TriggerKind::Random);
    let b = go(TriggerKind::Random);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.record.steps, y.record.steps);
        assert_eq!(x.seed, y.seed);
    }
}

#[test]
fn finished_episodes_are_handed_over_as_they_end() {
    let modes = ModeSet::all();
    let set = easy_corridor();
    let mut model = Chunky {
        acts: 0,
        garbage: false,
        observed: 0,
    };
    let envs = vec![(set.make(0).unwrap(), 0), (set.make(1).unwrap(), 0)];
    let mut seen = Vec::new();
    let out = agent(&modes, TriggerKind::None)
        .run_batch_with(&mut model, envs, |i, r| {
            seen.push((i, r.record.episode_id.clone(), r.record.steps.len()));
            Ok(())
        })
        .unwrap();
    assert_eq!(seen.len(), 2, "one call per episode");
    for (i, id, steps) in &seen {
        assert_eq!(id, &out[*i].record.episode_id);
        assert_eq!(
            *steps,
            out[*i].record.steps.len(),
            "called with the finished record"
        );
    }
    // An error from the callback stops the batch.
    let envs = vec![(set.make(0).unwrap(), 0)];
    let err = agent(&modes, TriggerKind::None)
        .run_batch_with(&mut model, envs, |_, _| {
            Err(adanav::CoreError::config("records", "disk full"))
        })
        .unwrap_err();
    assert!(err.to_string().contains("disk full"));
}

/// [`MockModel`] that remembers the slots it was asked to begin and to act in.
struct SlotWatch {
    inner: MockModel,
    begun: Vec<usize>,
    max_slot: usize,
}

impl NavModel for SlotWatch {
    type Obs = CorridorObs;
    fn feature_dims(&self) -> FeatureDims {
        self.inner.feature_dims()
    }
    fn begin(&mut self, slot: usize, e: &EpisodeStart) -> Result<()> {
        self.begun.push(slot);
        self.max_slot = self.max_slot.max(slot);
        self.inner.begin(slot, e)
    }
    fn act(&mut self, r: &[ActRequest<'_, CorridorObs>]) -> Result<Vec<ActOutput>> {
        for q in r {
            self.max_slot = self.max_slot.max(q.slot);
        }
        self.inner.act(r)
    }
    fn reason(&mut self, r: &[ReasonRequest]) -> Result<Vec<ReasonOutput>> {
        self.inner.reason(r)
    }
    fn end(&mut self, slots: &[usize]) -> Result<()> {
        self.inner.end(slots)
    }
}

#[test]
fn continuous_batching_gives_the_rollouts_of_one_big_batch() {
    let modes = ModeSet::all();
    let set = CorridorSet {
        episodes: 9,
        length: 10,
        junctions: 3,
        max_steps: 40,
        seed: 5,
        prefix: "s",
    };
    let envs = || (0..9).map(|i| (set.make(i).unwrap(), i as u64 % 2));
    let reference = agent(&modes, TriggerKind::Random)
        .run_batch(&mut MockModel::new(20), envs().collect())
        .unwrap();
    let lengths: Vec<usize> = reference.iter().map(|r| r.record.steps.len()).collect();
    assert!(
        lengths.iter().any(|&l| l != lengths[0]),
        "episodes of different lengths make slots free up at different times: {lengths:?}"
    );
    for slots in [1, 2, 4] {
        let mut model = SlotWatch {
            inner: MockModel::new(20),
            begun: Vec::new(),
            max_slot: 0,
        };
        let mut got: Vec<Option<adanav::Rollout>> = (0..9).map(|_| None).collect();
        let mut order = Vec::new();
        let stats = agent(&modes, TriggerKind::Random)
            .run_stream(&mut model, envs().map(Ok), slots, |i, r| {
                order.push(i);
                got[i] = Some(r);
                Ok(())
            })
            .unwrap();
        assert_eq!(stats.env_steps, lengths.iter().sum::<usize>() as u64);
        assert!(stats.occupancy() > 0.0 && stats.occupancy() <= 1.0);
        if slots == 1 {
            assert_eq!(stats.occupancy(), 1.0, "one slot is always busy");
        }
        assert_eq!(model.begun.len(), 9, "every episode begun once");
        assert!(
            model.max_slot < slots,
            "slots {slots}: used {}",
            model.max_slot
        );
        assert_eq!(order.len(), 9, "every episode handed over once: {order:?}");
        for (i, (want, have)) in reference.iter().zip(&got).enumerate() {
            let have = have.as_ref().unwrap();
            assert_eq!(
                have.record.episode_id, want.record.episode_id,
                "episode {i}"
            );
            assert_eq!(
                have.record.steps, want.record.steps,
                "slots {slots}, episode {i}"
            );
            assert_eq!(have.decisions, want.decisions, "slots {slots}, episode {i}");
            assert_eq!(have.seed, want.seed);
            assert_eq!(have.outcome.success, want.outcome.success);
        }
    }
    // An empty batch is an empty result; no slots at all is a configuration error.
    let empty = agent(&modes, TriggerKind::None)
        .run_batch(
            &mut MockModel::new(20),
            Vec::<(common::Corridor, u64)>::new(),
        )
        .unwrap();
    assert!(empty.is_empty());
    let err = agent(&modes, TriggerKind::None)
        .run_stream(&mut MockModel::new(20), envs().map(Ok), 0, |_, _| Ok(()))
        .unwrap_err();
    assert!(err.to_string().contains("batch"), "{err}");
    // An env that cannot be made stops the run with its error.
    let failing = envs()
        .map(Ok)
        .take(3)
        .chain(std::iter::once(Err(adanav::CoreError::config(
            "episodes",
            "episode s3 has no scene",
        ))));
    let err = agent(&modes, TriggerKind::None)
        .run_stream(&mut MockModel::new(20), failing, 2, |_, _| Ok(()))
        .unwrap_err();
    assert!(err.to_string().contains("no scene"), "{err}");
}
