//! Every config file under `configs/`, `configs/pretrain-chain/` and `experiments/configs/` parses into its type (a
//! typo in a committed config would otherwise surface only when its long run starts).
//! Files are found by name, so a new config is covered without a new line here.

use std::path::PathBuf;

fn dir(sub: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(sub)
}

fn config(name: &str) -> PathBuf {
    dir("configs").join(name)
}

fn chain(name: &str) -> PathBuf {
    dir("configs/pretrain-chain").join(name)
}

fn experiment(name: &str) -> PathBuf {
    dir("experiments/configs").join(name)
}

/// Every `.toml` under both folders, sorted.
fn all() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = ["configs", "configs/pretrain-chain", "experiments/configs"]
        .iter()
        .flat_map(|d| std::fs::read_dir(dir(d)).unwrap())
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    v.sort();
    v
}

#[test]
fn every_committed_config_parses() {
    let mut seeds = Vec::new();
    let (mut pretrain, mut datasets) = (0, 0);
    for path in all() {
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let what = path.display().to_string();
        if name == "generate.toml" || name.starts_with("pretrain-data") {
            let args = crate::cmd::generate::Args {
                out: PathBuf::from("unused"),
                seed: None,
                config: Some(path.clone()),
                train: None,
                val_seen: None,
                val_unseen: None,
                quiet: true,
            };
            let cfg =
                crate::cmd::generate::resolve(&args).unwrap_or_else(|e| panic!("{what}: {e:#}"));
            seeds.push(cfg.seed);
            datasets += 1;
        } else if name.starts_with("pretrain") {
            let cfg = crate::cmd::pretrain::read_config(Some(&path))
                .unwrap_or_else(|e| panic!("{what}: {e:#}"));
            cfg.model
                .validate()
                .unwrap_or_else(|e| panic!("{what}: {e}"));
            pretrain += 1;
        } else if name == "demo.toml" || name.starts_with("study") {
            let cfg =
                crate::study::read_config(Some(&path)).unwrap_or_else(|e| panic!("{what}: {e:#}"));
            cfg.train
                .validate()
                .unwrap_or_else(|e| panic!("{what}: {e}"));
        } else if name == "train.toml" || name.starts_with("train-") {
            let text = std::fs::read_to_string(&path).unwrap();
            let cfg: adanav::TrainConfig =
                toml::from_str(&text).unwrap_or_else(|e| panic!("{what}: {e}"));
            cfg.validate().unwrap_or_else(|e| panic!("{what}: {e}"));
        } else if name == "openai.toml" {
            let text = std::fs::read_to_string(&path).unwrap();
            let cfg: adanav_model::OpenAiConfig =
                toml::from_str(&text).unwrap_or_else(|e| panic!("{what}: {e}"));
            cfg.validate().unwrap_or_else(|e| panic!("{what}: {e}"));
        } else {
            panic!("{what}: no test knows this config; add its type here");
        }
    }
    assert!(
        pretrain >= 13 && datasets >= 10,
        "{pretrain} pretrain, {datasets} dataset configs"
    );
    let n = seeds.len();
    seeds.sort_unstable();
    seeds.dedup();
    assert_eq!(seeds.len(), n, "two dataset configs share a root seed");
}

#[test]
fn the_demo_config_is_the_default() {
    let demo = crate::study::read_config(Some(&config("demo.toml"))).unwrap();
    assert_eq!(demo, crate::study::StudyConfig::default());
    let study = crate::study::read_config(Some(&config("study.toml"))).unwrap();
    assert_eq!(study.uar, None, "the full-size study trains its blocks");
    assert_eq!(
        study.train_episodes,
        study.train.iterations * study.train.episodes_per_iteration
    );
}

#[test]
fn a_train_table_overlays_the_study_defaults() {
    // The committed study configs spell their training settings out, so reading them
    // over the study defaults or over TrainConfig's gives the same config.
    for name in ["demo.toml", "study.toml", "study-paper.toml"] {
        let text = std::fs::read_to_string(config(name)).unwrap();
        let plain: crate::study::StudyConfig = toml::from_str(&text).unwrap();
        assert_eq!(crate::study::parse_config(&text).unwrap(), plain, "{name}");
    }
    // One training key keeps the study's modes and prior units (plain serde defaults
    // gave the paper's nats and all three modes).
    let defaults = crate::study::StudyConfig::default();
    let one = crate::study::parse_config("[train]\niterations = 3\n").unwrap();
    assert_eq!(one.train.iterations, 3);
    assert_eq!(one.train.modes, defaults.train.modes);
    assert_eq!(one.train.prior, defaults.train.prior);
    let sub = crate::study::parse_config("[train.prior]\ndelta = 2.0\n").unwrap();
    assert_eq!(sub.train.prior.delta, 2.0);
    assert_eq!(sub.train.prior.units, defaults.train.prior.units);
    assert_eq!(sub.train.prior.sigma, defaults.train.prior.sigma);
    // Misspelt keys are still refused by name.
    let e = crate::study::parse_config("[train]\nitertions = 3\n").unwrap_err();
    assert!(format!("{e:#}").contains("itertions"), "{e:#}");
    let e = crate::study::parse_config("[train.prior]\nsigm = 3\n").unwrap_err();
    assert!(format!("{e:#}").contains("sigm"), "{e:#}");
    assert!(crate::study::parse_config("train = 3\n").is_err());
}

#[test]
fn configs_say_what_their_runs_did() {
    let study = crate::study::read_config(Some(&config("study.toml"))).unwrap();
    assert_eq!(study.train.reward.reference, adanav::CostReference::Zero);
    assert!(study.train.entropy_coef > 0.0);
    let read = |p: PathBuf| crate::cmd::pretrain::read_config(Some(&p)).unwrap();
    let dagger = read(experiment("pretrain-dagger.toml"));
    assert!(dagger.policy_from.is_some() && dagger.sample_stop);
    assert_eq!(
        read(chain("pretrain-phase3.toml")).trajectory.stop_radius,
        Some(1.5)
    );
    assert_eq!(
        read(experiment("pretrain-phase5.toml")).reason_off_track_share,
        Some(0.6)
    );
    assert_eq!(read(chain("pretrain-phase6.toml")).model.reason_actions, 48);
    let phase9 = read(chain("pretrain-phase9.toml"));
    assert!(phase9.model.copy_head);
    assert_eq!(phase9.memory_swap_prob, Some(0.3));
    assert_eq!(phase9.reason_memory_previous_prob, Some(0.6));
    let phase11 = read(experiment("pretrain-phase11.toml"));
    assert!(phase11.policy_from.is_some());
    assert_eq!(phase11.trajectory.policy_levels, vec![0.0, 0.0, 0.25, 0.5]);
    // The reasoner: phase 10 grown to 12 layers, reasoning examples only.
    let r = read(experiment("pretrain-reasoner.toml"));
    assert_eq!((r.model.n_layers, r.model.reason_history), (12, 16));
    assert_eq!((r.action_samples, r.aux_vision_weight), (0, 0.0));
    assert!(r.model.grows(&read(chain("pretrain-phase10.toml")).model));
}
