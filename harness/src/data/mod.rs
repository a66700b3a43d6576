//! Offline datasets: the on-disk format with provenance and checksums, reduction by omission
//! specs, and coverage metrics. Collecting data (which trains behaviour policies) lives in
//! `collect`, above the learners.

pub mod batch;
pub mod behaviour;
mod format;
pub mod metrics;
pub mod minari;
pub mod omission;
pub mod reduce;

pub use format::{
    ARRAYS_FILE, Actions, BehaviourRecord, Collection, Counts, Dataset, EnvRecord, FORMAT, Import, ImportRecord, MANIFEST_FILE, Manifest, Origin,
    ParentRecord, Reduction, Transitions, column_ranges, feature_statistics, read_manifest,
    sha256_file, usable_scale, verify_files, write,
};
