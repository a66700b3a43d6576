//! exid: an experiment harness for offline reinforcement learning with domain knowledge.
//!
//! Modules in dependency order: `envs` (the pyo3 bridge to the simulators) and, beside it, the
//! small shared pieces (`error`, `fsio`, `paths`, `provenance`, `python`, `seed`, `printer`);
//! `bench` (side-by-side benchmarks) and `cli` on top.

pub mod algos;
pub mod bench;
pub mod cli;
pub mod collect;
pub mod envs;
pub mod data;
pub mod error;
pub mod eval;
pub mod fsio;
pub mod interrupt;
pub mod knowledge;
pub mod nets;
pub mod numerics;
pub mod paths;
pub mod plot;
pub mod printer;
pub mod report;
pub mod run;
pub mod provenance;
pub mod python;
pub mod seed;
pub mod sweep;
