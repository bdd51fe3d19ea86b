//! Embedded-model checkpoints: a directory with `model.safetensors` (weights),
//! `config.json` (architecture + how it was trained) and `tokenizer.json`, written
//! atomically file by file (weights last-but-one, config last, so a directory with a
//! config always has the weights it describes).
//!
//! Weights are initialised from our own seeded RNG (candle's CPU RNG cannot be seeded), so
//! the same seed gives the same initial model bit for bit.

use std::path::Path;

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::config::VlaConfig;
use super::tokenizer::VlaTokenizer;
use super::vla::{Vla, COPY_HEAD_PREFIX};
use adanav_model::error::{ModelError, Result};

/// Weights file of a checkpoint.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// Config file of a checkpoint.
pub const CONFIG_FILE: &str = "config.json";
/// Tokenizer file of a checkpoint.
pub const TOKENIZER_FILE: &str = "tokenizer.json";

/// `config.json`: the architecture and a free-form record of how the weights were made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointConfig {
    /// Architecture and context sizes.
    pub model: VlaConfig,
    /// How the weights were produced (command, seed, data, time); free-form.
    #[serde(default)]
    pub training: serde_json::Value,
}

/// A network with its variables and tokenizer.
pub struct LoadedVla {
    /// The network.
    pub vla: Vla,
    /// Its variables (for training and saving).
    pub varmap: VarMap,
    /// The tokenizer.
    pub tokenizer: VlaTokenizer,
    /// The checkpoint config.
    pub config: CheckpointConfig,
}

impl std::fmt::Debug for LoadedVla {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoadedVla")
            .field("config", &self.config)
            .field("tokenizer", &self.tokenizer)
            .finish_non_exhaustive()
    }
}

impl LoadedVla {
    /// Adopts `model`'s context settings (see [`VlaConfig::same_weights_as`]); an error if
    /// its weight shapes differ.
    pub fn set_context(&mut self, model: &VlaConfig) -> Result<()> {
        if !self.config.model.same_weights_as(model) {
            return Err(ModelError::Config {
                field: "model",
                problem: "the new context settings come with other weight shapes".into(),
            });
        }
        self.vla.set_config(model.clone());
        self.config.model = model.clone();
        Ok(())
    }
}

fn ck_err(path: &Path, problem: impl std::fmt::Display) -> ModelError {
    ModelError::Checkpoint {
        path: path.to_path_buf(),
        problem: problem.to_string(),
    }
}

fn normal(rng: &mut ChaCha8Rng, std: f64) -> f32 {
    let u1: f64 = rng.random::<f64>().max(1e-12);
    let u2: f64 = rng.random();
    ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos() * std) as f32
}

/// Re-initialises every variable from `seed`: embeddings N(0, 0.02); layer norms 1 / 0;
/// biases 0; other weights U(-1/sqrt(fan_in), 1/sqrt(fan_in)) (candle's default scale).
/// Variables are visited in name order, so the result depends only on the seed.
pub fn init_weights(varmap: &VarMap, seed: u64) -> Result<()> {
    let data = varmap
        .data()
        .lock()
        .map_err(|_| ModelError::Tensor("variable map lock poisoned".into()))?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for name in names {
        let var = &data[name];
        let dims = var.dims().to_vec();
        let n: usize = dims.iter().product();
        let leaf = name.rsplit('.').next().unwrap_or(name);
        let is_norm = name.contains("ln");
        let values: Vec<f32> = if is_norm && leaf == "weight" {
            vec![1.0; n]
        } else if leaf == "bias" {
            vec![0.0; n]
        } else if leaf == "weight" {
            let fan_in: usize = dims.iter().skip(1).product::<usize>().max(1);
            let b = 1.0 / (fan_in as f64).sqrt();
            (0..n).map(|_| rng.random_range(-b..b) as f32).collect()
        } else {
            (0..n).map(|_| normal(&mut rng, 0.02)).collect()
        };
        let t = Tensor::from_vec(values, dims.as_slice(), var.device())?;
        var.set(&t)?;
    }
    Ok(())
}

/// A randomly initialised network (deterministic in `seed`).
pub fn init_random(
    cfg: &VlaConfig,
    tokenizer: VlaTokenizer,
    seed: u64,
    training: serde_json::Value,
) -> Result<LoadedVla> {
    let varmap = VarMap::new();
    let vla = Vla::new(cfg, tokenizer.vocab_size(), &varmap, &Device::Cpu)?;
    init_weights(&varmap, seed)?;
    Ok(LoadedVla {
        vla,
        varmap,
        tokenizer,
        config: CheckpointConfig {
            model: cfg.clone(),
            training,
        },
    })
}

/// Writes a checkpoint directory (created if needed).
pub fn save_checkpoint(dir: &Path, model: &LoadedVla) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| ck_err(dir, format!("cannot create: {e}")))?;
    model.tokenizer.save(&dir.join(TOKENIZER_FILE))?;
    let weights = dir.join(WEIGHTS_FILE);
    adanav_sim::write_atomic_with(&weights, |tmp| {
        model.varmap.save(tmp).map_err(std::io::Error::other)
    })
    .map_err(|e| ck_err(&weights, format!("cannot write the weights: {e}")))?;
    let json = serde_json::to_string_pretty(&model.config).map_err(|e| ck_err(dir, e))?;
    adanav_sim::write_atomic(&dir.join(CONFIG_FILE), json.as_bytes())
        .map_err(|e| ck_err(&dir.join(CONFIG_FILE), e))
}

/// Variables of the pretraining-only auxiliary heads (vision's per-patch head, the
/// frame-action head).
fn is_training_head(name: &str) -> bool {
    name.starts_with("vision.aux.") || name.starts_with("aux_action.")
}

/// Reads a checkpoint directory. Errors name the file and say what is wrong. Checkpoints
/// without the pretraining-only auxiliary heads load with those heads at zero.
pub fn load_checkpoint(dir: &Path) -> Result<LoadedVla> {
    load_checkpoint_as(dir, None)
}

/// The copy head's starting weights, for a checkpoint made without one: the query at zero
/// (uniform attention over the instruction) and the gate at sigmoid(2) = 0.88 towards the
/// trained vocabulary head, so the phase starts from the checkpoint's own behaviour.
fn copy_head_init(name: &str, like: &Tensor) -> candle_core::Result<Tensor> {
    if name == "copy.gate.bias" {
        like.ones_like()? * 2.0
    } else {
        like.zeros_like()
    }
}

/// Tables a grown architecture may lengthen (rows: positions, recency slots).
fn is_growable_table(name: &str) -> bool {
    name == "pos_emb" || name == "slot_emb"
}

/// A lengthened table: the trained rows, then copies of the last one.
fn grow_table(trained: &Tensor, like: &Tensor) -> candle_core::Result<Tensor> {
    let (old_rows, d) = trained.dims2()?;
    let (rows, d2) = like.dims2()?;
    if d != d2 || rows < old_rows {
        candle_core::bail!("cannot grow a {old_rows}x{d} table to {rows}x{d2}");
    }
    let last = trained.narrow(0, old_rows - 1, 1)?;
    let extra = last.broadcast_as((rows - old_rows, d))?.contiguous()?;
    Tensor::cat(&[trained, &extra], 0)
}

/// Whether `name` belongs to a decoder block at index `old_layers` or above.
fn is_new_block(name: &str, old_layers: usize) -> bool {
    name.strip_prefix("decoder.block")
        .and_then(|rest| rest.split('.').next())
        .and_then(|i| i.parse::<usize>().ok())
        .is_some_and(|i| i >= old_layers)
}

/// A new decoder block's starting weights: layer norms 1 / 0, the attention's and MLP's
/// output projections zero (the block adds nothing to the residual stream, so the grown
/// network computes what the trained one did), the input projections uniform in
/// +-1/sqrt(fan_in) from a seed derived from the name (deterministic, and non-zero so
/// the output projections get gradients).
fn new_block_init(name: &str, like: &Tensor) -> candle_core::Result<Tensor> {
    let leaf = name.rsplit('.').next().unwrap_or(name);
    if name.contains("ln") {
        return if leaf == "weight" {
            like.ones_like()
        } else {
            like.zeros_like()
        };
    }
    if leaf == "bias" || name.contains("attn.out") || name.contains("mlp.proj") {
        return like.zeros_like();
    }
    let mut d = adanav_model::digest::Digest::default();
    d.update(name.as_bytes());
    let seed = u64::from_str_radix(&d.hex()[..16], 16).unwrap_or(0);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let dims = like.dims().to_vec();
    let fan_in: usize = dims.iter().skip(1).product::<usize>().max(1);
    let b = 1.0 / (fan_in as f64).sqrt();
    let n: usize = dims.iter().product();
    let values: Vec<f32> = (0..n).map(|_| rng.random_range(-b..b) as f32).collect();
    Tensor::from_vec(values, dims.as_slice(), like.device())
}

/// Reads a checkpoint directory as architecture `model` when given: the weights must
/// match except where `model` adds a copy head (see [`VlaConfig::can_start_from`]), whose
/// weights get a fixed initialisation. For `init_from` of a training phase.
pub fn load_checkpoint_as(dir: &Path, model: Option<&VlaConfig>) -> Result<LoadedVla> {
    let cfg_path = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&cfg_path).map_err(|e| {
        ck_err(
            &cfg_path,
            format!("cannot read ({e}); is this an embedded-model checkpoint directory (made by `adanav pretrain`)?"),
        )
    })?;
    let mut config: CheckpointConfig =
        serde_json::from_str(&text).map_err(|e| ck_err(&cfg_path, format!("bad config: {e}")))?;
    let old_layers = config.model.n_layers;
    let (adds_copy_head, grows) = match model {
        Some(m) => {
            if !m.can_start_from(&config.model) {
                return Err(ck_err(
                    &cfg_path,
                    "its architecture differs from the one asked for (only context settings, an added copy head and growth in layers, positions and history frames may differ)",
                ));
            }
            let adds = m.copy_head && !config.model.copy_head;
            let grows = m.weight_settings() != config.model.weight_settings();
            config.model = m.clone();
            (adds, grows)
        }
        None => (false, false),
    };
    let tokenizer = VlaTokenizer::load(&dir.join(TOKENIZER_FILE))?;
    let varmap = VarMap::new();
    let vla = Vla::new(&config.model, tokenizer.vocab_size(), &varmap, &Device::Cpu)?;
    let weights = dir.join(WEIGHTS_FILE);
    if !weights.is_file() {
        return Err(ck_err(&weights, "missing"));
    }
    let tensors = candle_core::safetensors::load(&weights, &Device::Cpu)
        .map_err(|e| ck_err(&weights, format!("cannot read the weights: {e}")))?;
    {
        let data = varmap
            .data()
            .lock()
            .map_err(|_| ck_err(&weights, "variable map lock poisoned"))?;
        for (name, var) in data.iter() {
            match tensors.get(name) {
                Some(t)
                    if grows && is_growable_table(name) && t.dims() != var.as_tensor().dims() =>
                {
                    var.set(&grow_table(t, var.as_tensor()).map_err(|e| ck_err(&weights, e))?)
                        .map_err(|e| ck_err(&weights, e))?;
                }
                Some(t) => {
                    if t.dims() != var.as_tensor().dims() {
                        return Err(ck_err(
                            &weights,
                            format!(
                                "`{name}` is {:?} but config.json / tokenizer.json give {:?}",
                                t.dims(),
                                var.as_tensor().dims()
                            ),
                        ));
                    }
                    var.set(t).map_err(|e| ck_err(&weights, e))?;
                }
                None if adds_copy_head && name.starts_with(COPY_HEAD_PREFIX) => {
                    var.set(
                        &copy_head_init(name, var.as_tensor()).map_err(|e| ck_err(&weights, e))?,
                    )
                    .map_err(|e| ck_err(&weights, e))?;
                }
                None if grows && is_new_block(name, old_layers) => {
                    var.set(
                        &new_block_init(name, var.as_tensor()).map_err(|e| ck_err(&weights, e))?,
                    )
                    .map_err(|e| ck_err(&weights, e))?;
                }
                // Pretraining-only heads of checkpoints made before they existed: inference
                // never reads them; zeros keep a later `init_from` run deterministic.
                None if is_training_head(name) => {
                    var.set(
                        &var.as_tensor()
                            .zeros_like()
                            .map_err(|e| ck_err(&weights, e))?,
                    )
                    .map_err(|e| ck_err(&weights, e))?;
                }
                None => {
                    return Err(ck_err(
                        &weights,
                        format!(
                        "`{name}` is missing: the file does not match config.json / tokenizer.json"
                    ),
                    ))
                }
            }
        }
    }
    Ok(LoadedVla {
        vla,
        varmap,
        tokenizer,
        config,
    })
}
