//! The JSON records exid writes beside its outputs and reads back (run.json, teacher.json,
//! dynamics.json, a sweep's cell.json and behaviour evaluations), as serde structs shared by
//! writer and reader. [`read`] names the file and the field when a record does not parse; a
//! missing field is an error. Provenance is written typed and kept as JSON when read: it is
//! shown, never computed on, and older records hold fewer of its fields.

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

/// A behaviour controller's return on a sweep's evaluation episodes
/// (`COLLECT/behaviour-KIND-eEPISODESxSEED.json`), valid while the collected data beside it has
/// the key it names.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BehaviourEvaluationRecord {
    pub dataset_key: String,
    pub env: String,
    pub policy: String,
    pub provenance: serde_json::Value,
    pub report: crate::eval::EvalReport,
    pub seed: u64,
}

/// A sweep cell's cell.json: its labels and settings (`C`: the sweep's own cell when written,
/// the part a report reads when read back), the data's reference returns (for normalised
/// scores), the teacher's return, and the behaviour controller's on the same episodes. (Fields in
/// alphabetical order, as cell.json has always listed them.)
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CellRecord<C> {
    pub behaviour_evaluation: Option<BehaviourReturn>,
    pub cell: C,
    pub dataset_dir: PathBuf,
    /// The mean return of the episodes the dataset's transitions come from.
    pub dataset_return: f64,
    pub dataset_transitions: usize,
    /// The collection's random and expert returns, where it had both.
    pub reference: Option<crate::data::metrics::TqReference>,
    /// How well the cell's teacher learned its rules (`exid teacher`'s agreement); absent in
    /// cell records older than it.
    #[serde(default)]
    pub teacher_agreement: Option<crate::algos::teacher::Agreement>,
    pub teacher_dir: Option<PathBuf>,
    /// The teacher's own return on evaluation episodes, where it was evaluated.
    pub teacher_return: Option<f64>,
}

/// The behaviour controller's mean return (and in-range share) on a cell's evaluation episodes.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BehaviourReturn {
    pub mean_in_range: Option<f64>,
    pub mean_return: f64,
}

/// The current provenance as a record holds it.
pub fn provenance() -> serde_json::Value {
    serde_json::to_value(crate::provenance::Provenance::collect()).expect("provenance serialises")
}
