//! `exid bench rules`: states per second of a rule tree evaluated on a batch as tensor ops (the
//! training path) and one state at a time by the interpreter, on the same random states, in
//! alternation. One libtorch thread unless `--threads` says otherwise.

use std::time::Instant;

use anyhow::Result;
use serde::Serialize;
use tch::Tensor;

use super::Summary;
use crate::knowledge::RuleSet;

#[derive(Debug, Clone, Serialize)]
pub struct RulesBench {
    pub rules: String,
    pub env: String,
    pub states: usize,
    pub repeats: usize,
    pub batched_states_per_second: Summary,
    pub interpreter_states_per_second: Summary,
    pub batched_over_interpreter: Summary,
}

pub fn run(rules: &RuleSet, states: usize, repeats: usize, seed: u64) -> Result<RulesBench> {
    let dims = rules.program.features_used.iter().max().map_or(1, |m| m + 1).max(1);
    let mut rng = crate::seed::rng(seed, "bench-rules-states");
    let batch = crate::nets::normal(&mut rng, &[states as i64, dims as i64], 1.0);
    let rows = Vec::<f32>::try_from(batch.view([-1]))?;
    let (mut batched, mut interpreted) = (Vec::new(), Vec::new());
    for _ in 0..repeats {
        let started = Instant::now();
        let prescription = rules.program.evaluate(&batch);
        let covered = i64::try_from(prescription.covered.sum(tch::Kind::Int64))?;
        batched.push(states as f64 / started.elapsed().as_secs_f64());

        let started = Instant::now();
        let mut count = 0i64;
        for state in rows.chunks(dims) {
            count += rules.program.interpret(state).is_some() as i64;
        }
        interpreted.push(states as f64 / started.elapsed().as_secs_f64());
        anyhow::ensure!(count == covered, "the batched and per-state evaluations disagree ({covered} vs {count} covered)");
        drop::<Tensor>(prescription.actions);
    }
    let ratio: Vec<f64> = batched.iter().zip(&interpreted).map(|(b, i)| b / i).collect();
    Ok(RulesBench {
        rules: crate::paths::shown(&rules.path),
        env: rules.env.clone(),
        states,
        repeats,
        batched_states_per_second: Summary::of(&batched),
        interpreter_states_per_second: Summary::of(&interpreted),
        batched_over_interpreter: Summary::of(&ratio),
    })
}

pub fn markdown(bench: &RulesBench, threads: i32, provenance: &crate::provenance::Provenance) -> String {
    let millions = |s: &Summary| format!("{:.2} [{:.2}, {:.2}]", s.median / 1e6, s.min / 1e6, s.max / 1e6);
    format!(
        "# Rule evaluation: batched tensor ops versus the per-state interpreter\n\n\
         `{}` ({}) on {} random states (standard normal features), {} runs alternating the two; \
         medians with [min, max]; {threads} libtorch thread(s). Goal: at least 1M states/s batched \
         on one core.\n\n\
         | evaluation | million states/s | \n|---|---|\n| batched (libtorch) | {} |\n| per-state interpreter (Rust) | {} |\n\n\
         Batched / interpreter: {:.2} [{:.2}, {:.2}]. Goal 1M states/s: {}.\n\n## Made by\n\n{}",
        bench.rules,
        bench.env,
        bench.states,
        bench.repeats,
        millions(&bench.batched_states_per_second),
        millions(&bench.interpreter_states_per_second),
        bench.batched_over_interpreter.median,
        bench.batched_over_interpreter.min,
        bench.batched_over_interpreter.max,
        if bench.batched_states_per_second.median >= 1e6 { "met" } else { "missed" },
        provenance.markdown()
    )
}
