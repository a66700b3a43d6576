//! exid: an experiment harness for offline reinforcement learning with domain knowledge.
//!
//! Modules in dependency order, each layer using only those above it:
//! 1. small shared pieces: `error`, `interrupt`, `fsio`, `paths`, `seed`, `printer`,
//!    `numerics`, `python`, `provenance`, `plot`;
//! 2. `envs`: the pyo3 bridge to the simulators;
//! 3. `knowledge` (the rule language) and `nets` (tensors, networks, Adam);
//! 4. `eval` (evaluation episodes) and `data` (datasets, omission, metrics);
//! 5. `algos`: the learners;
//! 6. `collect` (behaviour runs) and `run` (one learner's training loop under a protocol);
//! 7. `jobs`: the work behind the commands (train a run folder, a teacher, a dynamics model; the
//!    shipped datasets; plots);
//! 8. `sweep`, `report` and `bench`, which call jobs;
//! 9. `cli` on top: it parses, resolves, calls and prints.

// Lints kept off on purpose: tch's `+=` is an in-place `add_` on a node of the autograd graph, so
// a loss is summed as `loss = loss + term`; `!(x > 0.0)` rejects NaN as well as the range's
// outside; a key's range check reads best as one `if` inside its own match arm.
#![allow(clippy::assign_op_pattern, clippy::neg_cmp_op_on_partial_ord, clippy::collapsible_match)]

pub mod error;
pub mod fsio;
pub mod interrupt;
pub mod numerics;
pub mod paths;
pub mod plot;
pub mod printer;
pub mod provenance;
pub mod python;
pub mod seed;

pub mod envs;

pub mod knowledge;
pub mod nets;

pub mod data;
pub mod eval;

pub mod algos;

pub mod collect;
pub mod run;

pub mod jobs;

pub mod bench;
pub mod report;
pub mod sweep;

pub mod cli;
