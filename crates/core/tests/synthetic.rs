//! Heuristic-to-RL on the synthetic corridor (see `common`): reasoning helps only at
//! high-entropy junction steps and costs tokens. Training must learn to reason there and
//! not elsewhere, and beat both `always` and `none` on return. Removing the gradient step
//! (pi_sel stays uniform, argmax then never reasons) or flipping its sign (it learns the
//! opposite) makes this test fail.

mod common;

use adanav::calibrate::calibrate_tau0;
use adanav::reward::{group_reference, task_return};
use adanav::schedule::lambda_final;
use adanav::CalibrationStatistic;
use adanav::{
    train, Agent, EnvSource, ModeSet, ModeSetKind, RewardConfig, Rollout, TrainConfig,
    TrainOptions, Trigger, TriggerConfig, TriggerKind, UarBlock,
};
use common::{CorridorSet, MockModel};

fn set(prefix: &'static str, episodes: usize, seed: u64) -> CorridorSet {
    CorridorSet {
        episodes,
        length: 10,
        junctions: 3,
        max_steps: 40,
        seed,
        prefix,
    }
}

fn config() -> TrainConfig {
    let mut cfg = TrainConfig {
        seed: 11,
        iterations: 300,
        episodes_per_iteration: 2,
        group_size: 5,
        lr: 0.05,
        modes: ModeSetKind::All,
        ..TrainConfig::default()
    };
    cfg.reward = RewardConfig {
        beta: 0.99,
        cost_weight: 0.3,
        l_window: 40.0,
        success_distance: 0.5,
        ..RewardConfig::default()
    };
    cfg.agent.max_steps = 40;
    cfg
}

fn run(
    model: &mut MockModel,
    episodes: &CorridorSet,
    cfg: &TrainConfig,
    kind: TriggerKind,
    uar: Option<&UarBlock>,
    rollouts: u64,
) -> Vec<Rollout> {
    let modes = ModeSet::from_kind(&cfg.modes).unwrap();
    let trigger_cfg = TriggerConfig {
        kind,
        ..TriggerConfig::default()
    };
    let agent = Agent {
        modes: modes.clone(),
        uar: uar.cloned(),
        trigger: Trigger::from_config(&trigger_cfg, lambda_final(&cfg.schedule)).unwrap(),
        prior: cfg.prior,
        cfg: cfg.agent,
        success_distance: cfg.reward.success_distance,
        seed: 1234,
        scripts: None,
    };
    let mut envs = Vec::new();
    for i in 0..episodes.len() {
        for r in 0..rollouts {
            envs.push((episodes.make(i).unwrap(), r));
        }
    }
    agent.run_batch(model, envs).unwrap()
}

#[test]
fn training_learns_to_reason_at_high_entropy_steps() {
    let mut model = MockModel::new(20);
    let mut cfg = config();

    // Calibrate tau0 on runs without reasoning (Eq. 8: 85th percentile of episode maxima).
    let calib_set = set("calib", 50, 7);
    let calib = run(&mut model, &calib_set, &cfg, TriggerKind::None, None, 1);
    let records: Vec<_> = calib.iter().map(|r| r.record.clone()).collect();
    cfg.prior.tau0 = calibrate_tau0(&records, 85.0, CalibrationStatistic::StepEntropy)
        .unwrap()
        .tau0;
    assert!(
        cfg.prior.tau0 > 1.0,
        "junction entropy ~1.19 nats: {}",
        cfg.prior.tau0
    );

    let train_set = set("train", 40, 1);
    let out = train(&mut model, &train_set, &cfg, TrainOptions::default()).unwrap();
    assert_eq!(out.logs.len(), cfg.iterations);
    assert_eq!(out.logs[0].lambda, 1.0);
    assert_eq!(out.logs.last().unwrap().lambda, 0.0);

    // Evaluate on unseen corridors: none, always, and the trained block (lambda at the end
    // of the schedule = 0, argmax).
    let eval_set = set("eval", 40, 99);
    let r_none = run(&mut model, &eval_set, &cfg, TriggerKind::None, None, 3);
    let r_always = run(&mut model, &eval_set, &cfg, TriggerKind::Always, None, 3);
    let r_ada = run(
        &mut model,
        &eval_set,
        &cfg,
        TriggerKind::AdaNav,
        Some(&out.uar),
        3,
    );

    // Returns against a common reference: per episode, L_shortest_success over the pooled
    // rollouts of all three policies (a policy's own group would excuse its own spending).
    let per_ep = 3;
    let mut means = [0.0f64; 3];
    for ep in 0..eval_set.len() {
        let slice = |rs: &[Rollout]| rs[ep * per_ep..(ep + 1) * per_ep].to_vec();
        let groups = [slice(&r_none), slice(&r_always), slice(&r_ada)];
        let pooled: Vec<_> = groups.iter().flatten().map(|r| r.outcome.clone()).collect();
        let l_ref = group_reference(&pooled, &cfg.reward);
        for (k, g) in groups.iter().enumerate() {
            for r in g {
                means[k] += task_return(&r.outcome, l_ref, &cfg.reward);
            }
        }
    }
    let n = (eval_set.len() * per_ep) as f64;
    let [ret_none, ret_always, ret_ada] = means.map(|m| m / n);

    // Where the trained policy reasons: by the draft entropy of each decision.
    let (hi_rate, hi, lo_rate, lo) = common::reasoning_rates(&r_ada);
    let sr = |rs: &[Rollout]| rs.iter().filter(|r| r.outcome.success).count() as f64 / n;
    let summary = format!(
        "returns: none {ret_none:.3} always {ret_always:.3} adanav {ret_ada:.3}; SR none {:.2} \
         always {:.2} adanav {:.2}; reasoning rate at high-entropy steps {hi_rate:.2} ({hi}), \
         elsewhere {lo_rate:.2} ({lo}); last log {:?}",
        sr(&r_none),
        sr(&r_always),
        sr(&r_ada),
        out.logs.last().unwrap()
    );
    println!("{summary}");
    assert!(hi_rate > 0.9, "{summary}");
    assert!(lo_rate < 0.1, "{summary}");
    assert!(ret_ada > ret_none + 0.5, "{summary}");
    assert!(ret_ada > ret_always + 0.5, "{summary}");
}

/// The entropy bonus (`entropy_coef`) alone, with G = 1 so every advantage is zero: it must
/// spread a randomly initialised pi_sel (raising its entropy at lambda = 0), and without it
/// (a vanishing bonus) nothing moves; G = 1 with no bonus at all is refused.
#[test]
fn the_entropy_bonus_spreads_pi_sel_and_zero_leaves_it() {
    let mut model = MockModel::new(20);
    let mut cfg = config();
    cfg.iterations = 30;
    cfg.group_size = 1;
    cfg.lr = 0.05;
    cfg.uar.init_std = 1.0;
    let train_set = set("bonus", 8, 3);
    let last_entropy = |coef: f64, model: &mut MockModel| {
        let c = TrainConfig {
            entropy_coef: coef,
            ..cfg.clone()
        };
        let out = train(model, &train_set, &c, TrainOptions::default()).unwrap();
        let last = out.logs.last().unwrap();
        assert_eq!(last.lambda, 0.0);
        last.mean_p_final_entropy
    };
    // A bonus of 0 with G = 1 trains nothing and is refused; 1e-12 is "without" in effect.
    let without = last_entropy(1e-12, &mut model);
    let with = last_entropy(1.0, &mut model);
    assert!(
        with > without + 0.1 && with <= (4f64).ln() + 1e-6,
        "entropy of pi_sel at lambda 0: {with} with the bonus, {without} without"
    );
    let bad = TrainConfig {
        entropy_coef: -1.0,
        ..cfg.clone()
    };
    let e = train(&mut model, &train_set, &bad, TrainOptions::default()).unwrap_err();
    assert!(e.to_string().contains("entropy_coef"), "{e}");
    let idle = TrainConfig {
        entropy_coef: 0.0,
        ..cfg.clone()
    };
    let e = train(&mut model, &train_set, &idle, TrainOptions::default()).unwrap_err();
    assert!(e.to_string().contains("group_size"), "{e}");
}
