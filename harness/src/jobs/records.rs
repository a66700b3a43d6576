//! The JSON records exid writes beside its outputs and reads back (run.json, teacher.json,
//! dynamics.json), as serde structs shared by writer and reader. [`read`] names the file and
//! the field when a record does not parse; a missing field is an error. Provenance is written
//! typed and kept as JSON when read: it is shown, never computed on, and older records hold
//! fewer of its fields.

use std::path::{Path, PathBuf};

use anyhow::Result;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::algos::Algo;
use crate::run::settings::TrainSettings;

/// Reads the record `path`, a `what` (e.g. "run record"), or says which file, field and line
/// do not fit.
pub fn read<T: DeserializeOwned>(path: &Path, what: &str) -> Result<T> {
    let text = crate::fsio::read_text(path, what)?;
    serde_json::from_str(&text).map_err(|e| crate::input_error!("{}: not a {what} of exid's: {e}", path.display()))
}

/// A dataset as a record names it: its folder and its key (the hash of how it was made).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetRef {
    pub dir: PathBuf,
    pub key: String,
}

/// A file and the SHA-256 of its bytes when it was used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileRef {
    pub file: PathBuf,
    pub sha256: String,
}

/// ExID's knowledge as a run used it: the teacher folder's weights and the coverage rules.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KnowledgeRef {
    pub teacher: PathBuf,
    pub teacher_sha256: String,
    pub rules: PathBuf,
    pub rules_sha256: String,
}

/// A dynamics model folder and the SHA-256 of its weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DynamicsRef {
    pub dir: PathBuf,
    pub sha256: String,
}

/// What makes a run the run it is: a folder is resumed only by a training of the same identity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunIdentity {
    pub algo: Algo,
    /// The learner's resolved config (every field, defaults filled in).
    pub config: serde_json::Value,
    pub settings: TrainSettings,
    pub seed: u64,
    pub dataset: DatasetRef,
    pub env: String,
    /// ExID and ExID-SAC: null for every other learner.
    pub knowledge: Option<KnowledgeRef>,
    pub protocol_note: String,
    /// The "+DK" rules; absent when the run evaluates none (as are the two below when unused).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub with_rules: Option<FileRef>,
    /// Continuous learners: the action box and observation statistics they were built with.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub continuous: Option<crate::algos::ContinuousSpace>,
    /// MOPO: its dynamics model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dynamics: Option<DynamicsRef>,
}

/// run.json.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunRecord {
    pub identity: RunIdentity,
    pub provenance: serde_json::Value,
}

/// teacher.json.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TeacherRecord {
    pub env: String,
    pub rules: FileRef,
    pub dataset: DatasetRef,
    pub config: crate::algos::teacher::TeacherConfig,
    pub seed: u64,
    pub agreement: crate::algos::teacher::Agreement,
    /// The teacher's own return on evaluation episodes (absent when none were run).
    pub evaluation: Option<crate::eval::EvalReport>,
    pub provenance: serde_json::Value,
}

/// dynamics.json.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DynamicsRecord {
    pub env: String,
    pub dataset: PathBuf,
    pub dataset_key: String,
    pub config: crate::algos::dynamics::DynamicsConfig,
    pub action: crate::algos::dynamics::ActionInput,
    pub seed: u64,
    pub fit: crate::algos::dynamics::Fit,
    pub provenance: serde_json::Value,
}

/// The current provenance as a record holds it.
pub fn provenance() -> serde_json::Value {
    serde_json::to_value(crate::provenance::Provenance::collect()).expect("provenance serialises")
}
