//! `train` with resume: an interrupted run continued from its checkpoint ends with the
//! same parameters, bit for bit, as an uninterrupted run.

mod common;

use adanav::checkpoint::{load_meta, CHECKPOINT_FILE};
use adanav::train::TRAIN_LOG_FILE;
use adanav::{train, IterationLog, TrainConfig, TrainOptions, UarBlock};
use common::{CorridorSet, MockModel};

fn corridors() -> CorridorSet {
    CorridorSet {
        episodes: 6,
        length: 8,
        junctions: 2,
        max_steps: 30,
        seed: 5,
        prefix: "ep",
    }
}

fn config() -> TrainConfig {
    let mut cfg = TrainConfig {
        seed: 3,
        iterations: 7,
        episodes_per_iteration: 2,
        group_size: 4,
        lr: 0.05,
        weight_decay: 0.01,
        checkpoint_every: 2,
        ..TrainConfig::default()
    };
    cfg.prior.tau0 = 1.1;
    cfg.reward.success_distance = 0.5;
    cfg.reward.l_window = 40.0;
    cfg
}

fn bits(uar: &UarBlock) -> Vec<u32> {
    uar.vars()
        .iter()
        .flat_map(|v| {
            v.as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        })
        .map(f32::to_bits)
        .collect()
}

fn read_log(dir: &std::path::Path) -> Vec<IterationLog> {
    std::fs::read_to_string(dir.join(TRAIN_LOG_FILE))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn resume_matches_uninterrupted_run_bit_for_bit() {
    resume_matches(&config());
}

/// The same with the branch credit: its replays, decisions drawn and regression resume too.
#[test]
fn a_branch_credit_run_resumes_bit_for_bit() {
    let mut cfg = config();
    cfg.credit = adanav::Credit::Branch;
    cfg.group_size = 1;
    cfg.branch.decisions_per_rollout = 2;
    cfg.reward.reference = adanav::CostReference::Zero;
    cfg.reward.call_cost = 0.2;
    cfg.reward.cost_weight = 0.0;
    cfg.agent.history.progress_features = true;
    resume_matches(&cfg);
}

fn resume_matches(cfg: &TrainConfig) {
    let cfg = cfg.clone();
    let set = corridors();

    let full_dir = tempfile::tempdir().unwrap();
    let full = train(
        &mut MockModel::new(20),
        &set,
        &cfg,
        TrainOptions {
            run_dir: Some(full_dir.path()),
            ..TrainOptions::default()
        },
    )
    .unwrap();
    assert_eq!(full.iterations_done, 7);

    // Interrupted after 3 iterations (checkpoints at 2 and at the end of the call: 3) ...
    let dir = tempfile::tempdir().unwrap();
    let first = train(
        &mut MockModel::new(20),
        &set,
        &cfg,
        TrainOptions {
            run_dir: Some(dir.path()),
            resume: false,
            max_iterations_this_call: Some(3),
        },
    )
    .unwrap();
    assert_eq!(first.iterations_done, 3);
    assert_eq!(load_meta(dir.path()).unwrap().unwrap().iterations_done, 3);
    assert_ne!(
        bits(&first.uar),
        bits(&full.uar),
        "training must move the parameters"
    );
    // ... and a stray log line of an iteration past the checkpoint (a crash between log and
    // checkpoint) that the resume must drop.
    let mut stray = first.logs[2].clone();
    stray.iteration = 3;
    let mut text = std::fs::read_to_string(dir.path().join(TRAIN_LOG_FILE)).unwrap();
    text.push_str(&serde_json::to_string(&stray).unwrap());
    text.push('\n');
    std::fs::write(dir.path().join(TRAIN_LOG_FILE), text).unwrap();

    let resumed = train(
        &mut MockModel::new(20),
        &set,
        &cfg,
        TrainOptions {
            run_dir: Some(dir.path()),
            resume: true,
            max_iterations_this_call: None,
        },
    )
    .unwrap();
    assert_eq!(resumed.iterations_done, 7);
    assert_eq!(resumed.logs.first().unwrap().iteration, 3);
    assert_eq!(bits(&resumed.uar), bits(&full.uar));

    // The checkpoint files on disk agree too, and old checkpoint files were removed.
    let a = std::fs::read(full_dir.path().join("uar-000007.safetensors")).unwrap();
    let b = std::fs::read(dir.path().join("uar-000007.safetensors")).unwrap();
    assert_eq!(a, b);
    let oa = std::fs::read(full_dir.path().join("optim-000007.safetensors")).unwrap();
    let ob = std::fs::read(dir.path().join("optim-000007.safetensors")).unwrap();
    assert_eq!(oa, ob);
    assert!(!dir.path().join("uar-000003.safetensors").exists());
    assert!(dir.path().join(CHECKPOINT_FILE).exists());

    // Same log lines (wall time aside), one per iteration.
    let strip = |mut l: IterationLog| {
        l.wall_ms = 0.0;
        l
    };
    let la: Vec<_> = read_log(full_dir.path()).into_iter().map(strip).collect();
    let lb: Vec<_> = read_log(dir.path()).into_iter().map(strip).collect();
    assert_eq!(la.len(), 7);
    assert_eq!(la, lb);

    // Resuming with another config is refused.
    let other = TrainConfig {
        lr: 0.1,
        ..cfg.clone()
    };
    let err = train(
        &mut MockModel::new(20),
        &set,
        &other,
        TrainOptions {
            run_dir: Some(dir.path()),
            resume: true,
            max_iterations_this_call: None,
        },
    )
    .unwrap_err();
    assert!(err.to_string().contains("config differs"), "{err}");
}
