//! The default embedded checkpoint, wherever the binary runs.
//!
//! `--checkpoint` defaults to [`DEFAULT_CHECKPOINT`], a path inside the repository. An
//! installed binary (`cargo install --path crates/cli`) run from another directory does
//! not find it there, so the files of the committed checkpoints of both pairings
//! ([`crate::pairing`]) are compiled into the binary (1.8 MB each) and, when the path does not exist, written once into a cache directory
//! (`$ADANAV_CACHE`, else `$XDG_CACHE_HOME/adanav`, else `~/.cache/adanav`) named by their
//! digest, from where they load like any checkpoint. `$ADANAV_HOME` names a repository
//! checkout to take the checkpoint from instead. A path the user gives is used as given.

use std::path::{Path, PathBuf};

use anyhow::Context;

use adanav_vla::EmbeddedModel;

pub use crate::pairing::{DEFAULT_CHECKPOINT, VLA_BASE_CHECKPOINT};

/// One compiled-in checkpoint's files: (path inside the checkpoint, bytes). The config
/// comes last, so an interrupted extraction leaves no directory that loads.
type Files = &'static [(&'static str, &'static [u8])];

/// The committed checkpoints of the two pairings, compiled in.
const EMBEDDED: &[(&str, Files)] = &[
    (
        DEFAULT_CHECKPOINT,
        &[
            (
                "model.safetensors",
                include_bytes!("../../../models/vla-phase10/model.safetensors"),
            ),
            (
                "tokenizer.json",
                include_bytes!("../../../models/vla-phase10/tokenizer.json"),
            ),
            (
                "config.json",
                include_bytes!("../../../models/vla-phase10/config.json"),
            ),
        ],
    ),
    (
        VLA_BASE_CHECKPOINT,
        &[
            (
                "model.safetensors",
                include_bytes!("../../../models/vla-base/model.safetensors"),
            ),
            (
                "tokenizer.json",
                include_bytes!("../../../models/vla-base/tokenizer.json"),
            ),
            (
                "config.json",
                include_bytes!("../../../models/vla-base/config.json"),
            ),
        ],
    ),
];

/// The committed UAR blocks of the full-size study with the default pairing (relative to
/// the repository root).
pub const COMMITTED_UAR: &str = "models/uar-phase10";

/// The file in a committed UAR directory that says how its blocks were trained (command,
/// config, seed, time) and for which model (`model_id`, the model's identity digest).
pub const PROVENANCE_FILE: &str = "provenance.json";

/// The committed UAR blocks of `adanav demo` ([`COMMITTED_UAR`]), compiled in
/// like the checkpoints (80 KB); each arm's `checkpoint.json` after its files, and the
/// provenance last.
const EMBEDDED_UAR: (&str, Files) = (
    COMMITTED_UAR,
    &[
        (
            "main/uar-000050.safetensors",
            include_bytes!("../../../models/uar-phase10/main/uar-000050.safetensors"),
        ),
        (
            "main/optim-000050.safetensors",
            include_bytes!("../../../models/uar-phase10/main/optim-000050.safetensors"),
        ),
        (
            "main/train_log.jsonl",
            include_bytes!("../../../models/uar-phase10/main/train_log.jsonl"),
        ),
        (
            "main/config.json",
            include_bytes!("../../../models/uar-phase10/main/config.json"),
        ),
        (
            "main/checkpoint.json",
            include_bytes!("../../../models/uar-phase10/main/checkpoint.json"),
        ),
        (
            "rl_only/uar-000050.safetensors",
            include_bytes!("../../../models/uar-phase10/rl_only/uar-000050.safetensors"),
        ),
        (
            "rl_only/optim-000050.safetensors",
            include_bytes!("../../../models/uar-phase10/rl_only/optim-000050.safetensors"),
        ),
        (
            "rl_only/train_log.jsonl",
            include_bytes!("../../../models/uar-phase10/rl_only/train_log.jsonl"),
        ),
        (
            "rl_only/config.json",
            include_bytes!("../../../models/uar-phase10/rl_only/config.json"),
        ),
        (
            "rl_only/checkpoint.json",
            include_bytes!("../../../models/uar-phase10/rl_only/checkpoint.json"),
        ),
        (
            "provenance.json",
            include_bytes!("../../../models/uar-phase10/provenance.json"),
        ),
    ],
);

/// Where the embedded copy is extracted.
fn cache_root() -> PathBuf {
    let env = |k: &str| {
        std::env::var_os(k)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    if let Some(p) = env("ADANAV_CACHE") {
        return p;
    }
    if let Some(p) = env("XDG_CACHE_HOME") {
        return p.join("adanav");
    }
    if let Some(h) = env("HOME") {
        return h.join(".cache").join("adanav");
    }
    std::env::temp_dir().join("adanav-cache")
}

/// The directory holding the compiled-in checkpoint `checkpoint`, extracted on first use.
fn extracted(checkpoint: &str, files: Files) -> anyhow::Result<PathBuf> {
    let mut d = adanav_model::digest::Digest::default();
    for (name, bytes) in files {
        d.update(name.as_bytes());
        d.update(bytes);
    }
    let name = Path::new(checkpoint)
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "checkpoint".into());
    let dir = cache_root().join(format!("{name}-{}", d.hex()));
    // The last file written marks a complete extraction.
    if let Some((last, _)) = files.last() {
        if dir.join(last).is_file() {
            return Ok(dir);
        }
    }
    for (file, bytes) in files {
        let path = dir.join(file);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {} (set ADANAV_CACHE)", parent.display()))?;
        }
        adanav_sim::write_atomic(&path, bytes)
            .with_context(|| format!("writing {} (set ADANAV_CACHE)", path.display()))?;
    }
    Ok(dir)
}

/// Where `checkpoint` is: as given when it exists or is not a committed checkpoint;
/// otherwise that checkpoint from `$ADANAV_HOME` or the copy compiled into the binary.
pub fn resolve(checkpoint: &Path) -> anyhow::Result<PathBuf> {
    resolve_in(checkpoint, EMBEDDED)
}

/// [`resolve`] for the committed UAR blocks directory.
pub fn resolve_uar(dir: &Path) -> anyhow::Result<PathBuf> {
    resolve_in(dir, &[EMBEDDED_UAR])
}

fn resolve_in(checkpoint: &Path, known: &[(&str, Files)]) -> anyhow::Result<PathBuf> {
    let Some((name, files)) = known.iter().find(|(name, _)| checkpoint == Path::new(name)) else {
        return Ok(checkpoint.to_path_buf());
    };
    if checkpoint.exists() {
        return Ok(checkpoint.to_path_buf());
    }
    if let Some(home) = std::env::var_os("ADANAV_HOME").filter(|v| !v.is_empty()) {
        let p = PathBuf::from(home).join(name);
        if p.exists() {
            return Ok(p);
        }
    }
    extracted(name, files)
}

/// Loads the embedded model from `checkpoint` (resolved as [`resolve`] says).
pub fn load(checkpoint: &Path) -> anyhow::Result<EmbeddedModel> {
    let dir = resolve(checkpoint)?;
    EmbeddedModel::from_checkpoint(&dir).with_context(|| {
        format!(
            "loading the embedded model {} (the committed checkpoint, or one made with \
             adanav pretrain)",
            dir.display()
        )
    })
}
