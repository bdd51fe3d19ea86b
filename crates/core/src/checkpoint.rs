//! Training checkpoints, written so that a crash at any moment leaves either the previous
//! or the new checkpoint, never a mix: the UAR weights and the optimizer moments go to files
//! named by iteration, then `checkpoint.json` (the commit point, written atomically) names
//! them; files of older checkpoints are removed afterwards.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::Tensor;

use serde::{Deserialize, Serialize};

use crate::adamw::AdamW;
use crate::config::TrainConfig;
use crate::error::{CoreError, Result};
use crate::io::{read_json, write_json};
use crate::uar::{load_tensors, save_tensors, UarBlock, UarDims};

/// Name of the commit file inside a run directory.
pub const CHECKPOINT_FILE: &str = "checkpoint.json";

/// What `checkpoint.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// Iterations completed (the next iteration to run).
    pub iterations_done: usize,
    /// Optimizer steps taken.
    pub optimizer_step: u64,
    /// UAR sizes.
    pub dims: UarDims,
    /// UAR weights file, relative to the run directory.
    pub uar_file: String,
    /// Optimizer moments file, relative to the run directory.
    pub optimizer_file: String,
    /// The training procedure's own state beyond block and optimizer (the branch credit's
    /// buffer), relative to the run directory; `None` when it keeps none.
    #[serde(default)]
    pub state_file: Option<String>,
    /// The config the run was started with.
    pub config: TrainConfig,
}

fn names(iterations_done: usize) -> (String, String) {
    (
        format!("uar-{iterations_done:06}.safetensors"),
        format!("optim-{iterations_done:06}.safetensors"),
    )
}

/// Writes a checkpoint into `dir` (with `state`, the procedure's own tensors, when given)
/// and removes the files of the one it replaces.
pub fn save_checkpoint(
    dir: &Path,
    iterations_done: usize,
    uar: &UarBlock,
    opt: &AdamW,
    config: &TrainConfig,
    state: Option<&HashMap<String, Tensor>>,
) -> Result<()> {
    let previous = load_meta(dir)?;
    let (uar_file, optimizer_file) = names(iterations_done);
    uar.save(&dir.join(&uar_file))?;
    save_tensors(&opt.state_tensors(), &dir.join(&optimizer_file))?;
    let state_file = match state {
        Some(t) => {
            let f = format!("state-{iterations_done:06}.safetensors");
            save_tensors(t, &dir.join(&f))?;
            Some(f)
        }
        None => None,
    };
    let meta = CheckpointMeta {
        iterations_done,
        optimizer_step: opt.step_count(),
        dims: uar.dims(),
        uar_file: uar_file.clone(),
        optimizer_file: optimizer_file.clone(),
        state_file: state_file.clone(),
        config: config.clone(),
    };
    write_json(&dir.join(CHECKPOINT_FILE), &meta)?;
    if let Some(old) = previous {
        let keep = [Some(&uar_file), Some(&optimizer_file), state_file.as_ref()];
        for f in [Some(old.uar_file), Some(old.optimizer_file), old.state_file]
            .into_iter()
            .flatten()
        {
            if !keep.contains(&Some(&f)) {
                // A leftover file is harmless; the commit file no longer names it.
                let _ = std::fs::remove_file(dir.join(f));
            }
        }
    }
    Ok(())
}

/// Reads `checkpoint.json` of `dir`, `None` when there is none.
pub fn load_meta(dir: &Path) -> Result<Option<CheckpointMeta>> {
    let path = dir.join(CHECKPOINT_FILE);
    if !path.exists() {
        return Ok(None);
    }
    read_json(&path, "checkpoint").map(Some)
}

/// A restored checkpoint: metadata, weights, and the optimizer with its state.
#[derive(Debug)]
pub struct Restored {
    /// The metadata.
    pub meta: CheckpointMeta,
    /// The UAR block.
    pub uar: UarBlock,
    /// The optimizer over the block's parameters, state restored.
    pub opt: AdamW,
    /// The procedure's own tensors, when the checkpoint has them.
    pub state: Option<HashMap<String, Tensor>>,
}

/// Restores the checkpoint of `dir`, building the optimizer with `make_opt`.
pub fn load_checkpoint(
    dir: &Path,
    make_opt: impl FnOnce(&UarBlock) -> Result<AdamW>,
) -> Result<Option<Restored>> {
    let Some(meta) = load_meta(dir)? else {
        return Ok(None);
    };
    let uar = UarBlock::load(&dir.join(&meta.uar_file), meta.dims)?;
    let mut opt = make_opt(&uar)?;
    let opt_path: PathBuf = dir.join(&meta.optimizer_file);
    let tensors = load_tensors(&opt_path)?;
    opt.load_state(&tensors, meta.optimizer_step, &opt_path)?;
    let state = match &meta.state_file {
        Some(f) => Some(load_tensors(&dir.join(f))?),
        None => None,
    };
    Ok(Some(Restored {
        meta,
        uar,
        opt,
        state,
    }))
}

/// Errors when a resumed run's config differs from the checkpoint's.
pub fn check_same_config(dir: &Path, saved: &TrainConfig, given: &TrainConfig) -> Result<()> {
    if saved == given {
        Ok(())
    } else {
        Err(CoreError::Checkpoint {
            path: dir.join(CHECKPOINT_FILE),
            problem: "the config differs from the one this run was started with; resume \
                      with the run's saved config (config.json) or start a new run"
                .into(),
        })
    }
}
