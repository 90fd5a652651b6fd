//! A shipped model's manifest (`manifest.json` beside `model.bpk`): enough to rebuild the
//! network, to refuse it for another domain, and to know how it was made.

use crate::{Vtcn, VtcnConfig, VtcnError};
use burn::store::{BurnpackStore, ModuleSnapshot};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// `manifest.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Manifest {
    /// What the network predicts: `perception` (predicates), `motion` (the joints at
    /// the operator's end) or `single` (the same from the task's goal, no operator).
    pub kind: String,
    /// The network's shape.
    pub architecture: VtcnConfig,
    /// Spacing of the input frames, s (the paper's 5 Hz).
    pub frame_spacing_s: f64,
    /// Ground facts in output order (the single V-TCN: of its goal input), and their
    /// [`facts_hash`] (hex).
    pub facts: Vec<String>,
    pub facts_hash: String,
    /// The low level's ground operators in input order (one-hot), and their hash (the
    /// same FNV-1a as the facts'); empty for the high level.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub operators: Vec<String>,
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub operators_hash: String,
    /// Where the data came from: scene seed range `[first, last]`, episodes used.
    pub data: serde_json::Value,
    /// The command that trained it, the commit it was trained at, when, how long.
    pub command: String,
    pub commit: String,
    pub training: serde_json::Value,
    /// Validation metrics of the shipped weights.
    pub metrics: serde_json::Value,
    /// The model it was fine-tuned from (`--init`): that model's command, commit and
    /// data, so the whole chain stays on record; absent when trained from scratch.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init: Option<serde_json::Value>,
}

impl Manifest {
    /// The share of its operators' moves a joint-predicting model was trained on
    /// (`dpdl-train --max-progress`; 1, every frame, for models before it): the frames it
    /// knows, and so when a policy should ask it.
    pub fn trained_max_progress(&self) -> f64 {
        (self.training["options"]["max_progress"].as_f64()).unwrap_or(1.0)
    }
}

/// FNV-1a over the fact names (each ended by a 0 byte), as 16 hex digits.
pub fn facts_hash(facts: &[String]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for f in facts {
        for b in f.bytes().chain(std::iter::once(0)) {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    format!("{h:016x}")
}

/// [`facts_hash`] of a low-level model's operator table; empty for a model without one
/// (the manifest's `operators_hash` is then left out).
pub fn operators_hash(operators: &[String]) -> String {
    if operators.is_empty() {
        String::new()
    } else {
        facts_hash(operators)
    }
}

impl Manifest {
    /// Reads `dir/manifest.json`.
    pub fn load(dir: &Path) -> Result<Self, VtcnError> {
        let path = dir.join("manifest.json");
        let m: Manifest = crate::read_json(&path)?;
        m.architecture.validate().map_err(|why| VtcnError::Format {
            path: path.clone(),
            why,
        })?;
        if m.architecture.fact_table_len() != m.facts.len() || facts_hash(&m.facts) != m.facts_hash
        {
            return Err(VtcnError::Format {
                path,
                why: "its fact list, fact count and facts_hash disagree".into(),
            });
        }
        let operators_agree = m.architecture.operators == m.operators.len()
            && (m.operators.is_empty() || facts_hash(&m.operators) == m.operators_hash);
        if !operators_agree {
            return Err(VtcnError::Format {
                path,
                why: "its operator list, operator count and operators_hash disagree".into(),
            });
        }
        Ok(m)
    }

    /// Refuses a low-level model unless its operators are exactly `operators` (the
    /// domain's ground operators, in wire order), naming both tables' hashes.
    pub fn check_operators(&self, operators: &[String], dir: &Path) -> Result<(), VtcnError> {
        if self.operators == operators {
            return Ok(());
        }
        Err(VtcnError::Model(format!(
            "the model in {} was trained for operator table {} ({} operators), the domain has {} ({} operators)",
            dir.display(),
            if self.operators_hash.is_empty() {
                "(none)"
            } else {
                &self.operators_hash
            },
            self.operators.len(),
            facts_hash(operators),
            operators.len()
        )))
    }

    /// Refuses the model unless its facts are exactly `facts` (the domain's, in wire
    /// order), naming both tables' hashes and the first difference.
    pub fn check_facts(&self, facts: &[String], dir: &Path) -> Result<(), VtcnError> {
        if self.facts == facts {
            return Ok(());
        }
        let first = self
            .facts
            .iter()
            .zip(facts)
            .position(|(a, b)| a != b)
            .map_or(String::new(), |i| {
                format!(
                    "; first difference at fact {i}: model {:?}, domain {:?}",
                    self.facts[i], facts[i]
                )
            });
        Err(VtcnError::Model(format!(
            "the model in {} was trained for fact table {} ({} facts), the domain has {} ({} facts){first}",
            dir.display(),
            self.facts_hash,
            self.facts.len(),
            facts_hash(facts),
            facts.len()
        )))
    }
}

/// Loads a model directory (`manifest.json` + `model.bpk`) for inference on `device`.
pub fn load_model(
    dir: &Path,
    device: &burn::tensor::Device,
) -> Result<(Manifest, Vtcn), VtcnError> {
    let manifest = Manifest::load(dir)?;
    let mut model = Vtcn::new(&manifest.architecture, device);
    let weights = dir.join("model.bpk");
    if !weights.exists() {
        return Err(VtcnError::Io {
            path: weights,
            source: std::io::ErrorKind::NotFound.into(),
        });
    }
    let mut store = BurnpackStore::from_file(&weights);
    let applied = model.load_from(&mut store).map_err(|e| VtcnError::Format {
        path: weights.clone(),
        why: format!("{e}"),
    })?;
    if !applied.missing.is_empty() || !applied.errors.is_empty() {
        return Err(VtcnError::Format {
            path: weights,
            why: format!(
                "weights do not fit the manifest's architecture ({} missing, {} errors)",
                applied.missing.len(),
                applied.errors.len()
            ),
        });
    }
    Ok((manifest, model))
}

/// Saves the weights as `path` (a burnpack file; `.bpk` is the convention).
pub fn save_weights(model: &Vtcn, path: &Path) -> Result<(), VtcnError> {
    let mut store = BurnpackStore::from_file(path)
        .overwrite(true)
        .auto_extension(false);
    model.save_into(&mut store).map_err(|e| VtcnError::Format {
        path: path.to_path_buf(),
        why: format!("{e}"),
    })
}

/// Loads weights saved by [`save_weights`] into `model`.
pub fn load_weights(model: &mut Vtcn, path: &Path) -> Result<(), VtcnError> {
    let mut store = BurnpackStore::from_file(path).auto_extension(false);
    let applied = model.load_from(&mut store).map_err(|e| VtcnError::Format {
        path: path.to_path_buf(),
        why: format!("{e}"),
    })?;
    if !applied.missing.is_empty() || !applied.errors.is_empty() {
        return Err(VtcnError::Format {
            path: path.to_path_buf(),
            why: format!(
                "weights do not fit this architecture ({} missing, {} errors)",
                applied.missing.len(),
                applied.errors.len()
            ),
        });
    }
    Ok(())
}
