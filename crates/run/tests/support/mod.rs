//! Test helpers of the runner's tests: a generated validation split and the committed
//! checkpoints.
#![allow(dead_code)]

/// A committed checkpoint directory under `models/`.
pub fn checkpoint(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../models")
        .join(name)
}

/// A generated validation split of `n` episodes in `houses` unseen houses: the directory
/// (kept alive by the caller) and the episodes file.
pub fn val_set(n: usize, houses: usize) -> (tempfile::TempDir, std::path::PathBuf) {
    use adanav_sim::dataset::{generate_dataset, DatasetConfig};
    let data = tempfile::tempdir().unwrap();
    let dcfg = DatasetConfig {
        train_episodes: 0,
        val_seen_episodes: 0,
        val_unseen_episodes: n,
        train_houses: 0,
        val_unseen_houses: houses,
        ..DatasetConfig::default()
    };
    generate_dataset(&dcfg, data.path(), &|_| {}).unwrap();
    let path = data.path().join("r2r/val_unseen/val_unseen.json.gz");
    (data, path)
}
