//! The paper's V-TCN (Kase et al., ICRA 2020): from the last camera frames and joint angles
//! to the truth of every ground predicate of the planning domain, with depth and
//! segmentation decoders as auxiliary outputs. burn on the CPU (`flex` backend); no IPC:
//! the perception process wires a [`Predictor`] to shared memory, `dpdl-train` runs
//! [`train::train`] over a [`cache::Cache`] built from recorded episodes.
//!
//! - [`frame`]: the pixels and joints as the network sees them (one code path for
//!   training and run time);
//! - [`model`]: the network;
//! - [`cache`]: the compact training set;
//! - [`train`]: the training loop, its validation metrics, checkpoints and curves;
//! - [`Predictor`]: inference at camera rate, each frame encoded once;
//! - [`Manifest`]: what a shipped model says about itself.

pub mod cache;
pub mod frame;
pub mod kinematics;
mod manifest;
pub mod model;
mod predictor;
pub mod train;

pub use manifest::{Manifest, facts_hash, load_model, load_weights, operators_hash, save_weights};
pub use model::{ModelKind, Vtcn, VtcnConfig};
pub use predictor::{FrameIn, Predictor};

use std::path::PathBuf;

/// What can go wrong.
#[derive(Debug, thiserror::Error)]
pub enum VtcnError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A file is not what it should be.
    #[error("{path}: {why}")]
    Format { path: PathBuf, why: String },
    /// A recorded episode could not be read.
    #[error(transparent)]
    Dataset(#[from] dpdl_dataset::DatasetError),
    /// A model or episode was made for another fact table.
    #[error(
        "{what} has a fact table of {theirs} facts that differs from this one's ({ours} facts)"
    )]
    FactTable {
        what: String,
        theirs: usize,
        ours: usize,
    },
    /// A model does not fit what it is asked to do.
    #[error("{0}")]
    Model(String),
}

/// Reads and parses a JSON file, naming the file in either error.
pub(crate) fn read_json<T: serde::de::DeserializeOwned>(
    path: &std::path::Path,
) -> Result<T, VtcnError> {
    let text = std::fs::read_to_string(path).map_err(|source| VtcnError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| VtcnError::Format {
        path: path.to_path_buf(),
        why: e.to_string(),
    })
}

/// The CPU device everything here runs on.
pub fn device() -> burn::tensor::Device {
    burn::tensor::Device::flex()
}
