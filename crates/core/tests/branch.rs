//! The branch credit (`credit = "branch"`): replays retrace their rollout's prefix, a
//! branch's advantage is the difference of the two replays' returns, and on a toy task in
//! which reasoning pays at one known state per episode (the corridor's single junction)
//! the trained block reasons there and almost nowhere else.

mod common;

use adanav::reward::group_returns;
use adanav::train::branch_rollouts;
use adanav::{
    train, training_agent, Agent, CostReference, Credit, EnvSource, ModeSet, ModeSetKind, Rollout,
    Script, Scripts, Selection, TrainConfig, TrainOptions, Trigger, TriggerConfig, TriggerKind,
    UarBlock,
};
use adanav_eval::ReasoningMode;
use common::{CorridorSet, MockModel};

fn set(prefix: &'static str, episodes: usize, seed: u64) -> CorridorSet {
    CorridorSet {
        episodes,
        length: 10,
        junctions: 1,
        max_steps: 40,
        seed,
        prefix,
    }
}

fn config() -> TrainConfig {
    let mut cfg = TrainConfig {
        seed: 4,
        iterations: 60,
        episodes_per_iteration: 4,
        group_size: 1,
        lr: 0.2,
        modes: ModeSetKind::Single(ReasoningMode::Summary),
        credit: Credit::Branch,
        ..TrainConfig::default()
    };
    cfg.branch.decisions_per_rollout = 4;
    cfg.prior.tau0 = 1.1;
    cfg.reward.beta = 1.0;
    cfg.reward.reference = CostReference::Zero;
    cfg.reward.cost_weight = 0.0;
    cfg.reward.call_cost = 0.3;
    cfg.reward.success_bonus = 2.0;
    cfg.reward.success_distance = 0.5;
    cfg.agent.max_steps = 40;
    cfg.agent.history.progress_features = true;
    cfg
}

fn keyed_model() -> MockModel {
    let mut m = MockModel::new(20);
    m.keyed = true;
    m
}

fn run_jobs(
    model: &mut MockModel,
    episodes: &CorridorSet,
    agent: &Agent,
    jobs: &[(usize, u64)],
) -> Vec<Rollout> {
    let envs = jobs
        .iter()
        .map(|&(i, r)| (episodes.make(i).unwrap(), r))
        .collect();
    agent.run_batch(model, envs).unwrap()
}

#[test]
fn replays_retrace_their_prefix_and_gains_are_the_difference_of_returns() {
    let cfg = config();
    let modes = ModeSet::from_kind(&cfg.modes).unwrap();
    let mut model = keyed_model();
    let episodes = set("branch", 6, 3);
    let dims = adanav::train::uar_dims(&cfg, &modes, adanav::FeatureDims { obs: 1, instr: 1 });
    let uar = UarBlock::new(dims, 0.5, 1).unwrap();
    let lambda = 0.5;
    let agent = training_agent(&cfg, &modes, &uar, lambda);
    let jobs: Vec<(usize, u64)> = (0..6).map(|i| (i, i as u64)).collect();
    let rollouts = run_jobs(&mut model, &episodes, &agent, &jobs);
    let branches = branch_rollouts(
        &cfg,
        &modes,
        &uar,
        lambda,
        0,
        &jobs,
        &rollouts,
        &mut |a: &Agent, j: &[(usize, u64)]| Ok(run_jobs(&mut model, &episodes, a, j)),
    )
    .unwrap();
    assert!(branches.gains.len() >= 12, "{branches:?}");

    // The same replays by hand: the rollout's seed, its decisions forced up to k, then no
    // more reasoning (the default continuation).
    let mut trigger = Trigger::training(cfg.trigger, lambda);
    trigger.selection = Selection::Argmax;
    let mut flips = 0;
    for (&(pos, k, mode), gain) in branches.at.iter().zip(&branches.gains) {
        let original = &rollouts[pos];
        let mut arms = Vec::new();
        for arm in [0, mode] {
            let mut forced: Vec<usize> = original.decisions[..k].iter().map(|d| d.index).collect();
            forced.push(arm);
            let scripts = Scripts::from([(
                77,
                Script {
                    seed_of: jobs[pos].1,
                    forced,
                    after: Some(0),
                },
            )]);
            let a = Agent {
                trigger,
                scripts: Some(scripts.clone()),
                ..training_agent(&cfg, &modes, &uar, lambda)
            };
            let replay = run_jobs(&mut model, &episodes, &a, &[(jobs[pos].0, 77)]).remove(0);
            // The prefix retraces the original rollout step for step.
            let at = original.decisions[k].env_step;
            assert_eq!(
                replay.record.steps[..at],
                original.record.steps[..at],
                "rollout {pos}, decision {k}"
            );
            assert_eq!(replay.decisions[k].index, arm);
            assert!(replay.decisions[k + 1..].iter().all(|d| d.index == 0));
            arms.push(replay);
        }
        let returns = group_returns(
            &[arms[0].outcome.clone(), arms[1].outcome.clone()],
            &cfg.reward,
        );
        assert_eq!(
            *gain,
            returns[1] - returns[0],
            "rollout {pos}, decision {k}"
        );
        flips += (arms[0].record.steps != arms[1].record.steps) as usize;
    }
    assert!(flips > 0, "some branch must change the rollout");
}

#[test]
fn branch_credit_learns_to_reason_at_the_one_paying_state() {
    let cfg = config();
    let mut model = keyed_model();
    let out = train(
        &mut model,
        &set("train", 40, 1),
        &cfg,
        TrainOptions::default(),
    )
    .unwrap();
    assert_eq!(out.logs.last().unwrap().lambda, 0.0);
    assert!(out.logs.iter().all(|l| l.branches > 0));

    // The trained block at lambda 0 and argmax on unseen corridors.
    let modes = ModeSet::from_kind(&cfg.modes).unwrap();
    let trigger = Trigger::from_config(
        &TriggerConfig {
            kind: TriggerKind::AdaNav,
            ..TriggerConfig::default()
        },
        0.0,
    )
    .unwrap();
    let agent = Agent {
        trigger,
        ..training_agent(&cfg, &modes, &out.uar, 0.0)
    };
    let eval = set("eval", 40, 99);
    let jobs: Vec<(usize, u64)> = (0..40).map(|i| (i, 0)).collect();
    let rs = run_jobs(&mut model, &eval, &agent, &jobs);
    let (hi_rate, hi, lo_rate, lo) = common::reasoning_rates(&rs);
    let summary = format!(
        "reasoning at the junction {hi_rate:.2} ({hi}), elsewhere {lo_rate:.2} ({lo}); last log {:?}",
        out.logs.last().unwrap()
    );
    println!("{summary}");
    assert!(hi_rate > 0.9, "{summary}");
    assert!(lo_rate < 0.05, "{summary}");
}

#[test]
fn a_branch_run_needs_the_zero_reference() {
    let cfg = TrainConfig {
        reward: adanav::RewardConfig::default(),
        ..config()
    };
    let e = cfg.validate().unwrap_err().to_string();
    assert!(e.contains("train.reward.reference"), "{e}");
}
