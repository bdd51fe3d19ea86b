//! `adanav._native`: the Rust crates behind the Python package `adanav`. The simulator
//! (`Simulator`), the VLN-CE metrics (`score_*`, `episode_metrics`), the AdaNav loop around
//! a Python model and env (`evaluate_plugin`, `train_plugin`, `Trigger`) and the embedded
//! model's evaluation (`evaluate_embedded`). The Python modules under `python/adanav/` wrap
//! these; nothing here re-implements what the workspace crates do.

use pyo3::create_exception;
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;

mod distributed;
mod embedded;
mod metrics;
mod plugin;
mod policy;
mod sim;

create_exception!(
    _native,
    AdanavError,
    PyRuntimeError,
    "An adanav operation failed (the message names the file, episode or field)."
);

/// A Rust error as an [`AdanavError`] with its full message.
pub(crate) fn err(e: impl std::fmt::Display) -> PyErr {
    AdanavError::new_err(e.to_string())
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("AdanavError", m.py().get_type::<AdanavError>())?;
    m.add("OBS_FEATURE_DIM", adanav_model::features::OBS_DIM)?;
    m.add("INSTR_FEATURE_DIM", adanav_model::features::INSTR_DIM)?;
    sim::register(m)?;
    metrics::register(m)?;
    plugin::register(m)?;
    embedded::register(m)?;
    distributed::register(m)?;
    Ok(())
}
