//! Training runs: a learner, a dataset, a protocol, and a run folder that holds everything.
//!
//! RUN/run.json      what made the run (written before training: algorithm, resolved config,
//!                   settings, dataset, knowledge, seed, command, versions, machine)
//! RUN/metrics.csv   per-step statistics, averaged over log intervals (or per episode)
//! RUN/evaluations.csv  frozen-policy evaluations (fair) or the interleaved episodes' returns
//! RUN/evaluations-with-rules.csv  the same evaluations of the "+DK" ensemble, when asked for
//! RUN/in-range.csv  the environment's in-range measure at each evaluation (simglucose: time in range)
//! RUN/events.jsonl  ExID's teacher updates, one JSON object per line
//! RUN/checkpoint/   networks, targets, optimizer moments, every random stream, the position
//! RUN/final.json    the summary, once the run is complete
//!
//! Running the same command on an existing RUN resumes from its checkpoint; the rows logged after
//! the checkpoint are dropped and recomputed, so a resumed run ends bit-identical to one that was
//! never interrupted. A stop signal (see `interrupt`) is honoured at the next logged step (fair) or
//! episode end (interleaved): the run checkpoints there and returns `Interrupted`.

pub mod policy;
pub mod settings;

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::algos::{Learner, Progress, Stats};
use crate::data::batch::TensorDataset;
use crate::envs::Env;
use crate::eval::{EvalReport, EvalSettings, evaluate};
use crate::interrupt::Interrupted;
use crate::knowledge::Program;
use crate::printer::Printer;
use policy::{Greedy, WithKnowledge};
use settings::{Protocol, TrainSettings};

#[derive(Debug, Clone, Serialize, Deserialize)]
struct Position {
    /// Gradient steps done.
    step: u64,
    /// Interleaved protocol: episodes done, and their returns.
    episode: u64,
    returns: Vec<f64>,
    sampler: serde_json::Value,
    learner: serde_json::Value,
    best: Option<(u64, f64)>,
    /// The latest evaluation's (mean, std): the fair protocol's final figure.
    #[serde(default)]
    last: Option<(f64, f64)>,
    /// The same for the "+DK" ensemble, when the run evaluates one.
    #[serde(default)]
    rules_best: Option<(u64, f64)>,
    #[serde(default)]
    rules_last: Option<(f64, f64)>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Summary {
    pub protocol: Protocol,
    pub steps: u64,
    pub final_return: f64,
    pub final_std: f64,
    /// (step or episode, mean return) of the best evaluation.
    pub best: Option<(u64, f64)>,
    pub teacher_updates: u64,
    /// The environment's in-range measure (simglucose: time in range) at the last evaluation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_in_range: Option<f64>,
    /// The "+DK" ensemble (rule action where the rules fire, the agent's elsewhere), evaluated
    /// beside the agent at every evaluation, when the run was asked to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub with_rules: Option<RulesSummary>,
    pub seconds: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RulesSummary {
    pub final_return: f64,
    pub final_std: f64,
    pub best: Option<(u64, f64)>,
}

/// Averages of statistics over a log interval, kept as tensors until the row is written.
#[derive(Default)]
struct Accumulator {
    sums: Vec<(&'static str, Tensor)>,
    count: u64,
}

impl Accumulator {
    fn add(&mut self, stats: Stats) {
        if self.sums.is_empty() {
            self.sums = stats.into_iter().map(|(name, t)| (name, t.to_kind(tch::Kind::Double))).collect();
        } else {
            for ((_, sum), (_, value)) in self.sums.iter_mut().zip(stats) {
                *sum += value.to_kind(tch::Kind::Double);
            }
        }
        self.count += 1;
    }

    /// Means, and an error naming the first non-finite one.
    fn take(&mut self) -> Result<Vec<(&'static str, f64)>, (&'static str, f64)> {
        let count = self.count.max(1) as f64;
        let means: Vec<(&'static str, f64)> = self.sums.iter().map(|(name, sum)| (*name, sum.double_value(&[]) / count)).collect();
        self.sums.clear();
        self.count = 0;
        match means.iter().find(|(_, v)| !v.is_finite()) {
            Some(bad) => Err(*bad),
            None => Ok(means),
        }
    }
}

fn append(path: &Path, header: &str, line: &str) -> Result<()> {
    let fresh = !path.exists();
    let mut file = std::fs::OpenOptions::new().create(true).append(true).open(path).with_context(|| format!("opening {}", path.display()))?;
    if fresh {
        writeln!(file, "{header}")?;
    }
    writeln!(file, "{line}")?;
    Ok(())
}

/// Keep the header and the rows whose first column is at most `upto` (what the checkpoint saw).
fn truncate_after(path: &Path, upto: u64) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(()) };
    let mut kept = Vec::new();
    for (index, line) in text.lines().enumerate() {
        let first = line.split(',').next().unwrap_or("");
        let keep = index == 0 && first.parse::<u64>().is_err() || first.parse::<u64>().is_ok_and(|v| v <= upto);
        if keep {
            kept.push(line);
        }
    }
    let body = if kept.is_empty() { String::new() } else { kept.join("\n") + "\n" };
    crate::fsio::write_atomic(path, body.as_bytes())
}

fn truncate_events(path: &Path, upto: u64) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(()) };
    let kept: Vec<&str> = text
        .lines()
        .filter(|line| serde_json::from_str::<serde_json::Value>(line).ok().and_then(|v| v["step"].as_u64()).is_some_and(|s| s < upto))
        .collect();
    let body = if kept.is_empty() { String::new() } else { kept.join("\n") + "\n" };
    crate::fsio::write_atomic(path, body.as_bytes())
}

fn save_checkpoint(dir: &Path, learner: &dyn Learner, position: &Position) -> Result<()> {
    crate::fsio::publish_dir(&dir.join("checkpoint"), crate::fsio::CHECKPOINT, |staging| {
        let state = learner.state();
        for (name, tensor) in &state {
            if tensor.is_floating_point() && !bool::try_from(tensor.isfinite().all())? {
                bail!("refusing to checkpoint: {name} holds non-finite values");
            }
        }
        Tensor::write_safetensors(&state, staging.join("state.safetensors")).with_context(|| format!("writing the checkpoint of {}", dir.display()))?;
        std::fs::write(staging.join("position.json"), serde_json::to_string_pretty(position)?)?;
        Ok(())
    })
}

fn load_checkpoint(dir: &Path, learner: &mut dyn Learner) -> Result<Option<Position>> {
    let checkpoint = dir.join("checkpoint");
    if !checkpoint.join("position.json").is_file() {
        return Ok(None);
    }
    let position: Position = serde_json::from_str(&std::fs::read_to_string(checkpoint.join("position.json"))?).context("reading the checkpoint's position.json")?;
    let state: BTreeMap<String, Tensor> = Tensor::read_safetensors(checkpoint.join("state.safetensors"))?.into_iter().collect();
    learner.load_state(&state).context("restoring the checkpoint")?;
    learner.load_streams(&position.learner)?;
    Ok(Some(position))
}

fn log_events(dir: &Path, learner: &mut dyn Learner) -> Result<u64> {
    let events = learner.take_events();
    for event in &events {
        let mut file = std::fs::OpenOptions::new().create(true).append(true).open(dir.join("events.jsonl"))?;
        writeln!(file, "{event}")?;
    }
    Ok(events.len() as u64)
}

fn non_finite(name: &str, value: f64, step: u64, checkpoint: Option<u64>) -> anyhow::Error {
    let kept = checkpoint.map_or("no checkpoint was written yet".to_string(), |s| format!("the last good checkpoint (step {s}) is kept in checkpoint/"));
    anyhow::anyhow!("training diverged: {name} = {value} (mean over the interval ending at step {step}); {kept}")
}

fn teacher_updates(events_file: &Path) -> u64 {
    std::fs::read_to_string(events_file).map_or(0, |text| text.lines().filter(|l| l.contains("\"teacher_update\"")).count() as u64)
}

fn checkpoint_now(dir: &Path, learner: &dyn Learner, sampler: &rand_pcg::Pcg64, position: &mut Position) -> Result<()> {
    position.sampler = crate::algos::stream_json(sampler);
    position.learner = learner.streams();
    save_checkpoint(dir, learner, position)
}

fn interrupted(dir: &Path, position: &Position) -> anyhow::Error {
    anyhow::Error::new(Interrupted(format!("checkpoint of {} written at step {} (episode {}); run the same command again to resume", dir.display(), position.step, position.episode)))
}

/// Train `learner` on `data` under `settings`, in run folder `dir` (resuming if it holds a
/// checkpoint). With `rules`, every fair evaluation also evaluates the "+DK" ensemble.
#[allow(clippy::too_many_arguments)]
pub fn train(dir: &Path, learner: &mut dyn Learner, data: &TensorDataset, env: &mut Env, settings: &TrainSettings, seed: u64, rules: Option<&Program>, printer: &Printer) -> Result<Summary> {
    settings.validate()?;
    if rules.is_some() && settings.protocol == Protocol::Interleaved {
        return Err(crate::input_error!("the \"+DK\" evaluation (rules at evaluation) is made under the fair protocol; the interleaved one evaluates while it trains"));
    }
    crate::interrupt::install();
    let started = std::time::Instant::now();
    let mut position = match load_checkpoint(dir, learner)? {
        Some(position) => {
            printer.note(format!("resuming {} from step {} (episode {})", dir.display(), position.step, position.episode));
            position
        }
        None => Position {
            step: 0,
            episode: 0,
            returns: Vec::new(),
            sampler: crate::algos::stream_json(&crate::seed::rng(seed, "minibatches")),
            learner: serde_json::json!({}),
            best: None,
            last: None,
            rules_best: None,
            rules_last: None,
        },
    };
    let mark = match settings.protocol {
        Protocol::Fair => position.step,
        Protocol::Interleaved => position.episode,
    };
    truncate_after(&dir.join("metrics.csv"), mark)?;
    truncate_after(&dir.join("evaluations.csv"), mark)?;
    truncate_after(&dir.join("evaluations-with-rules.csv"), mark)?;
    truncate_after(&dir.join("in-range.csv"), mark)?;
    truncate_events(&dir.join("events.jsonl"), position.step)?;
    let mut sampler: rand_pcg::Pcg64 = crate::algos::stream_from(&serde_json::json!({ "s": position.sampler }), "s")?;
    let eval = EvalSettings { episodes: settings.eval_episodes, seed: settings.eval_seed };
    match settings.protocol {
        Protocol::Fair => train_fair(dir, learner, data, env, settings, &eval, rules, &mut sampler, &mut position, printer)?,
        Protocol::Interleaved => train_interleaved(dir, learner, data, env, settings, &eval, &mut sampler, &mut position, printer)?,
    }
    // The fair loop always evaluates at its last step; that evaluation is the final one.
    let (final_return, final_std) = match settings.protocol {
        Protocol::Fair => position.last.context("the fair loop evaluates at its last step")?,
        Protocol::Interleaved => {
            let tail: Vec<f64> = position.returns.iter().rev().take(10).copied().collect();
            crate::eval::mean_std(&tail)
        }
    };
    let summary = Summary {
        protocol: settings.protocol,
        steps: position.step,
        final_return,
        final_std,
        best: position.best,
        teacher_updates: teacher_updates(&dir.join("events.jsonl")),
        final_in_range: last_in_range(&dir.join("in-range.csv")),
        with_rules: match (rules, position.rules_last) {
            (Some(_), Some((final_return, final_std))) => Some(RulesSummary { final_return, final_std, best: position.rules_best }),
            _ => None,
        },
        seconds: started.elapsed().as_secs_f64(),
    };
    let mut record = serde_json::to_value(&summary)?;
    record["seconds"] = serde_json::Value::Null; // wall time varies; it is printed, not recorded
    crate::fsio::write_atomic(&dir.join("final.json"), serde_json::to_string_pretty(&record)?.as_bytes())?;
    Ok(summary)
}

/// The mean in-range share of the last row of `in-range.csv`, if the run wrote one.
fn last_in_range(path: &Path) -> Option<f64> {
    let text = std::fs::read_to_string(path).ok()?;
    text.lines().skip(1).last()?.split(',').nth(1)?.parse().ok()
}

/// The episodes' returns as one CSV field.
fn episode_returns(report: &EvalReport) -> String {
    report.episodes.iter().map(|e| e.return_.to_string()).collect::<Vec<_>>().join(";")
}

/// The best evaluation so far (step, mean) and the latest (mean, std).
fn keep_best_and_last(best: &mut Option<(u64, f64)>, last: &mut Option<(f64, f64)>, step: u64, report: &EvalReport) {
    if best.is_none_or(|(_, value)| report.mean_return > value) {
        *best = Some((step, report.mean_return));
    }
    *last = Some((report.mean_return, report.std_return));
}

#[allow(clippy::too_many_arguments)]
fn train_fair(dir: &Path, learner: &mut dyn Learner, data: &TensorDataset, env: &mut Env, settings: &TrainSettings, eval: &EvalSettings, rules: Option<&Program>, sampler: &mut rand_pcg::Pcg64, position: &mut Position, printer: &Printer) -> Result<()> {
    let bar = printer.progress(settings.steps, "training");
    bar.set_position(position.step);
    let mut accumulator = Accumulator::default();
    let mut last_checkpoint = (position.step > 0).then_some(position.step);
    while position.step < settings.steps {
        let batch = data.sample(sampler, settings.batch);
        let progress = Progress { step: position.step, unit: position.step / settings.unit_steps, step_in_unit: position.step % settings.unit_steps };
        accumulator.add(learner.update(&batch, progress));
        log_events(dir, learner)?;
        position.step += 1;
        bar.inc(1);
        let step = position.step;
        if step % settings.log_every == 0 || step == settings.steps {
            let means = accumulator.take().map_err(|(name, value)| non_finite(name, value, step, last_checkpoint))?;
            let header = std::iter::once("step").chain(means.iter().map(|(n, _)| *n)).collect::<Vec<_>>().join(",");
            let row = std::iter::once(step.to_string()).chain(means.iter().map(|(_, v)| format!("{v}"))).collect::<Vec<_>>().join(",");
            append(&dir.join("metrics.csv"), &header, &row)?;
        }
        if step % settings.eval_every == 0 || step == settings.steps {
            let report = evaluate(env, &mut Greedy { learner: &*learner }, eval)?;
            append(&dir.join("evaluations.csv"), "step,mean_return,std_return,returns", &format!("{step},{},{},{}", report.mean_return, report.std_return, episode_returns(&report)))?;
            if let Some(share) = report.mean_in_range {
                let episodes = report.episodes.iter().filter_map(|e| e.in_range).map(|v| v.to_string()).collect::<Vec<_>>().join(";");
                append(&dir.join("in-range.csv"), "step,mean_in_range,episodes", &format!("{step},{share},{episodes}"))?;
            }
            keep_best_and_last(&mut position.best, &mut position.last, step, &report);
            bar.set_message(format!("return {:.1}", report.mean_return));
            if let Some(rules) = rules {
                let mut ensemble = WithKnowledge { rules, agent: Greedy { learner: &*learner }, seen: 0, ruled: 0 };
                let report = evaluate(env, &mut ensemble, eval)?;
                let fired = ensemble.ruled as f64 / ensemble.seen.max(1) as f64;
                append(
                    &dir.join("evaluations-with-rules.csv"),
                    "step,mean_return,std_return,rule_share,returns",
                    &format!("{step},{},{},{fired},{}", report.mean_return, report.std_return, episode_returns(&report)),
                )?;
                keep_best_and_last(&mut position.rules_best, &mut position.rules_last, step, &report);
            }
        }
        let stop = crate::interrupt::requested() && step % settings.log_every == 0 && step < settings.steps;
        if step % settings.checkpoint_every == 0 || step == settings.steps || stop {
            checkpoint_now(dir, learner, sampler, position)?;
            last_checkpoint = Some(step);
        }
        if stop {
            bar.finish_and_clear();
            return Err(interrupted(dir, position));
        }
    }
    bar.finish_and_clear();
    Ok(())
}

/// The authors' protocol: before every environment step of a greedy evaluation episode, one
/// gradient step (none while ExID's pause holds: last-10 average above `pause_above`).
#[allow(clippy::too_many_arguments)]
fn train_interleaved(dir: &Path, learner: &mut dyn Learner, data: &TensorDataset, env: &mut Env, settings: &TrainSettings, eval: &EvalSettings, sampler: &mut rand_pcg::Pcg64, position: &mut Position, printer: &Printer) -> Result<()> {
    let bar = printer.progress(settings.episodes, "episodes");
    bar.set_position(position.episode);
    while position.episode < settings.episodes {
        let episode = position.episode;
        let mut accumulator = Accumulator::default();
        let average10 = |returns: &[f64]| crate::eval::mean_std(&returns[returns.len().saturating_sub(10)..]).0;
        let paused = settings.pause_above.is_some_and(|tau| position.returns.len() >= 10 && average10(&position.returns) > tau);
        let mut observation = env.reset(Some(crate::eval::episode_seed(eval, episode as usize)))?;
        let (mut total, mut step_in_episode, mut trained) = (0.0, 0u64, 0u64);
        loop {
            if !paused {
                let batch = data.sample(sampler, settings.batch);
                accumulator.add(learner.update(&batch, Progress { step: position.step, unit: episode, step_in_unit: step_in_episode }));
                log_events(dir, learner)?;
                position.step += 1;
                trained += 1;
            }
            let action = crate::envs::Policy::act(&mut Greedy { learner: &*learner }, &observation);
            let outcome = env.step(&action)?;
            total += outcome.reward;
            step_in_episode += 1;
            if outcome.terminated || outcome.truncated {
                break;
            }
            observation = outcome.observation;
        }
        position.returns.push(total);
        position.episode += 1;
        let done = position.episode;
        let avg = average10(&position.returns);
        if position.best.is_none_or(|(_, best)| avg > best) && position.returns.len() >= 10 {
            position.best = Some((done, avg));
        }
        append(&dir.join("evaluations.csv"), "episode,return,average10,gradient_steps,trained_steps", &format!("{done},{total},{avg},{},{trained}", position.step))?;
        if trained > 0 {
            let means = accumulator.take().map_err(|(name, value)| non_finite(name, value, position.step, None))?;
            let header = std::iter::once("episode").chain(means.iter().map(|(n, _)| *n)).collect::<Vec<_>>().join(",");
            let row = std::iter::once(done.to_string()).chain(means.iter().map(|(_, v)| format!("{v}"))).collect::<Vec<_>>().join(",");
            append(&dir.join("metrics.csv"), &header, &row)?;
        }
        bar.inc(1);
        bar.set_message(format!("average10 {avg:.1}"));
        let stop = crate::interrupt::requested() && done < settings.episodes;
        if done % settings.checkpoint_every == 0 || done == settings.episodes || stop {
            checkpoint_now(dir, learner, sampler, position)?;
        }
        if stop {
            bar.finish_and_clear();
            return Err(interrupted(dir, position));
        }
    }
    bar.finish_and_clear();
    Ok(())
}
