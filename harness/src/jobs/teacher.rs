//! Distilling a rule file into a teacher network on a dataset's states, into a teacher folder.

use std::path::Path;

use anyhow::Result;

use super::records::{DatasetRef, FileRef, TeacherRecord};
use crate::algos::teacher::{Teacher, TeacherConfig};
use crate::data::Dataset;
use crate::envs::{Env, Registry};
use crate::eval::{EvalSettings, evaluate};
use crate::knowledge::RuleSet;
use crate::printer::Printer;

/// What a teacher training made, for the caller's summary line.
pub struct Made {
    pub env: String,
    pub agreement: crate::algos::teacher::Agreement,
    pub evaluation: Option<crate::eval::EvalReport>,
}

/// Distil `rules` on the states of `dataset` into a teacher folder `out` (written whole or not at all).
pub fn train(rules: &Path, dataset: &Path, config: &TeacherConfig, seed: u64, episodes: usize, out: &Path, printer: &Printer) -> Result<Made> {
    crate::fsio::ensure_distinct(out, &[dataset, rules])?;
    crate::fsio::ensure_replaceable(out, crate::fsio::TEACHER)?;
    let registry = Registry::load_default()?;
    let data = Dataset::load(dataset)?;
    let spec = registry.get(&data.manifest.env.id)?;
    let rules = RuleSet::load(rules, spec)?;
    if config.batch < 1 || config.epochs == 0 || !(config.lr > 0.0) {
        return Err(crate::input_error!("--epochs, --batch and --lr must be positive"));
    }
    let mut env = Env::make(spec)?;
    let bounds = env.action_box();
    let states = crate::nets::states_tensor(&data.transitions.observations, data.transitions.observation_dim);
    let mut init = crate::seed::rng(seed, "teacher-init");
    let mut teacher = Teacher::new(spec.features.len(), &rules.program.action, bounds, config, &mut init);
    printer.note(format!("training the teacher on {} states of {} ({} epochs)…", data.transitions.len(), dataset.display(), config.epochs));
    teacher.train(&rules.program, &states, config, seed)?;
    if let Some(name) = teacher.non_finite_parameter() {
        anyhow::bail!("the teacher's training diverged: {name} holds non-finite values after {} epochs (lower --lr?); nothing was written", config.epochs);
    }
    let tolerance = match (&data.transitions.actions, &teacher.bounds) {
        (crate::data::Actions::Continuous { values, dims }, Some((low, high))) => Some(crate::algos::teacher::agreement_tolerance(values, *dims, (low, high))),
        _ => None,
    };
    let agreement = teacher.agreement(&rules.program, &states, tolerance.as_deref())?;
    let evaluation = match episodes {
        0 => None,
        episodes => Some(evaluate(&mut env, &mut teacher, &EvalSettings { episodes, seed })?),
    };
    let record = TeacherRecord {
        env: spec.id.clone(),
        rules: FileRef { file: rules.path.clone(), sha256: crate::data::sha256_file(&rules.path)? },
        dataset: DatasetRef { dir: dataset.to_path_buf(), key: data.manifest.key.clone() },
        config: config.clone(),
        seed,
        agreement: agreement.clone(),
        evaluation: evaluation.clone(),
        provenance: super::records::provenance(),
    };
    crate::fsio::publish_dir(out, crate::fsio::TEACHER, |staging| {
        teacher.save(&staging.join("teacher.safetensors"))?;
        std::fs::write(staging.join("teacher.json"), serde_json::to_string_pretty(&record)?)?;
        Ok(())
    })?;
    Ok(Made { env: spec.id.clone(), agreement, evaluation })
}
