//! Training runs: a learner, a dataset, a protocol, and a run folder that holds everything.
//!
//! RUN/run.json      what made the run (written before training: algorithm, resolved config,
//!                   settings, dataset, knowledge, seed, command, versions, machine)
//! RUN/metrics.csv   per-step statistics, averaged over log intervals (or per episode)
//! RUN/evaluations.csv  frozen-policy evaluations (fair) or the interleaved episodes' returns
//! RUN/evaluations-with-rules.csv  the same evaluations of the "+DK" ensemble, when asked for
//! RUN/in-range.csv  the environment's in-range measure at each evaluation (simglucose: time in range)
//! RUN/evaluations-frozen.csv  interleaved protocol: the final policy on the fair protocol's episodes
//! RUN/events.jsonl  ExID's teacher updates, one JSON object per line
//! RUN/checkpoint/   networks, targets, optimizer moments, every random stream, the position
//! RUN/final.json    the summary, once the run is complete (with `diverged` when the value
//!                   estimates left the data's bound, see [`ValueBound`]; with `broke_down`
//!                   and no final return when they became non-finite, see [`Breakdown`])
//!
//! Several runs alike but for their seeds can train as one pack ([`train_pack`], `algos::pack`),
//! each in its own folder and ending as it would alone.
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

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::algos::pack::{Pack, Solo};
use crate::algos::{Learner, Progress, Stats};
use crate::data::batch::TensorDataset;
use crate::envs::Env;
use crate::eval::{EvalReport, EvalSettings, evaluate, evaluate_side_by_side};
use crate::interrupt::Interrupted;
use crate::knowledge::Program;
use crate::printer::Printer;
use policy::{Greedy, PackPolicy};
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
    /// The first logged step whose value estimates left the data's bound.
    #[serde(default)]
    diverged: Option<Divergence>,
    /// Where the learner broke down (never checkpointed: a checkpoint holds finite state only).
    #[serde(skip)]
    broke_down: Option<Breakdown>,
}

/// The largest value a critic can honestly hold, from the data: no discounted return exceeds
/// max|r| / (1 − γ), and a critic beyond `factor` times that has diverged (its values grow
/// without the data's support; returns it still earns are results, but not of a working learner).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ValueBound {
    pub max_abs_reward: f64,
    pub gamma: f64,
    pub factor: f64,
}

impl ValueBound {
    /// Ten times the largest discounted return: a generous bound that a working critic, even an
    /// overestimating one, stays well inside (CQL on CartPole: |Q| ≈ 30 of a bound of 1,000).
    pub const FACTOR: f64 = 10.0;

    /// The bound for a learner with discount `gamma` on data whose largest |reward| is given;
    /// none for γ ≥ 1 (no finite bound) or data without rewards.
    pub fn of(max_abs_reward: f64, gamma: f64) -> Option<ValueBound> {
        (gamma < 1.0 && max_abs_reward > 0.0 && max_abs_reward.is_finite()).then_some(ValueBound { max_abs_reward, gamma, factor: ValueBound::FACTOR })
    }

    pub fn limit(&self) -> f64 {
        self.factor * self.max_abs_reward / (1.0 - self.gamma)
    }
}

/// Where a run's value estimates first left their bound (`final.json`'s `diverged`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Divergence {
    /// The logged step (fair) or gradient step at the episode's end (interleaved).
    pub step: u64,
    /// The logged statistic that left the bound (`q_mean` or `q_abs_max`), and its value.
    pub statistic: String,
    pub value: f64,
    pub limit: f64,
}

/// Where a run's learner broke down: a logged statistic or a tensor of its state (weights,
/// optimizer moments) became NaN or infinite. Nothing trained after that means anything, so the
/// run stops there, complete but without a final return (`final.json`'s `broke_down`); reports
/// count it apart from the seeds whose returns they average. Resuming from its last checkpoint
/// reaches the same breakdown at the same step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Breakdown {
    /// The logged step (fair) or gradient step at the episode's end (interleaved).
    pub step: u64,
    /// What was found non-finite: a statistic (`q_mean`, the interval's mean) or a state tensor
    /// (`critic.adam.v.0`).
    pub what: String,
    /// Its value as text (`NaN`, `inf`, `-inf`; JSON has no number for them), or `non-finite
    /// entries` for a tensor.
    pub value: String,
}

/// The statistics checked against the bound: the mean Q of the data's actions, and the batch's
/// largest |Q| (their interval means).
const VALUE_STATISTICS: [&str; 2] = ["q_mean", "q_abs_max"];

fn check_bound(means: &[(&'static str, f64)], bound: Option<ValueBound>, step: u64, diverged: &mut Option<Divergence>) {
    let Some(bound) = bound else { return };
    if diverged.is_some() {
        return;
    }
    let limit = bound.limit();
    if let Some((name, value)) = means.iter().find(|(name, value)| VALUE_STATISTICS.contains(name) && value.abs() > limit) {
        *diverged = Some(Divergence { step, statistic: name.to_string(), value: *value, limit });
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Summary {
    pub protocol: Protocol,
    pub steps: u64,
    /// The last evaluation's mean and std over its episodes (fair), or the last 10 episodes'
    /// (interleaved); none when the learner broke down.
    pub final_return: Option<f64>,
    pub final_std: Option<f64>,
    /// (step or episode, mean return) of the best evaluation.
    pub best: Option<(u64, f64)>,
    pub teacher_updates: u64,
    /// The learner's own counts (ExID: teacher updates, steps that applied its regulariser,
    /// MC-dropout checks).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub counters: BTreeMap<String, u64>,
    /// Set when the value estimates left the data's bound ([`ValueBound`]): the run diverged.
    #[serde(default)]
    pub diverged: Option<Divergence>,
    /// Set when the learner's values became non-finite: training stopped at that step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub broke_down: Option<Breakdown>,
    /// Interleaved protocol: the final policy evaluated frozen on the fair protocol's episode
    /// seeds (`eval_seed`, `eval_episodes`), so both protocols are compared on one measure.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frozen_final: Option<(f64, f64)>,
    /// The environment's in-range measure (simglucose: time in range) at the last evaluation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_in_range: Option<f64>,
    /// The "+DK" ensemble (rule action where the rules fire, the agent's elsewhere), evaluated
    /// beside the agent at every evaluation, when the run was asked to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub with_rules: Option<RulesSummary>,
    /// Wall time, printed; final.json holds null (it varies from run to run), read back as NaN.
    #[serde(deserialize_with = "nan_when_null")]
    pub seconds: f64,
}

impl Summary {
    /// The run's result in words: its final return, or where it broke down.
    pub fn outcome(&self) -> String {
        match (&self.broke_down, self.final_return, self.final_std) {
            (Some(b), _, _) => format!("broke down at step {}: {} = {}, no return", b.step, b.what, b.value),
            (None, Some(mean), Some(std)) => format!("final return {mean:.2} ± {std:.2}"),
            _ => "no final return".to_string(),
        }
    }
}

fn nan_when_null<'de, D: serde::Deserializer<'de>>(deserializer: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(deserializer)?.unwrap_or(f64::NAN))
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RulesSummary {
    pub final_return: f64,
    pub final_std: f64,
    pub best: Option<(u64, f64)>,
}

/// Averages of statistics over a log interval, kept as tensors until the row is written. Each
/// statistic is averaged over the steps that measured it: a learner reports an empty tensor
/// ([`crate::algos::unmeasured`]) for a term it did not compute on a step (TD3's delayed actor),
/// which keeps the term's column in the header from the first step on.
#[derive(Default)]
struct Accumulator {
    /// (name, sum over the steps that measured it, how many did).
    sums: Vec<(&'static str, Option<Tensor>, u64)>,
}

impl Accumulator {
    fn add(&mut self, stats: Stats) {
        for (name, value) in stats {
            let index = match self.sums.iter().position(|(known, _, _)| *known == name) {
                Some(index) => index,
                None => {
                    self.sums.push((name, None, 0));
                    self.sums.len() - 1
                }
            };
            if value.numel() == 0 {
                continue;
            }
            let entry = &mut self.sums[index];
            let value = value.to_kind(tch::Kind::Double);
            entry.1 = Some(match entry.1.take() {
                Some(sum) => sum + value,
                None => value,
            });
            entry.2 += 1;
        }
    }

    /// Means (None for a statistic no step of the interval measured), and an error naming the
    /// first non-finite one.
    fn take(&mut self) -> Result<Means, (&'static str, f64)> {
        let means = Means(self.sums.drain(..).map(|(name, sum, count)| (name, sum.map(|sum| sum.double_value(&[]) / count as f64))).collect());
        match means.measured().into_iter().find(|(_, v)| !v.is_finite()) {
            Some(bad) => Err(bad),
            None => Ok(means),
        }
    }
}

/// One log interval's means, in the order the learner reports its statistics.
struct Means(Vec<(&'static str, Option<f64>)>);

impl Means {
    fn measured(&self) -> Vec<(&'static str, f64)> {
        self.0.iter().filter_map(|(name, mean)| mean.map(|mean| (*name, mean))).collect()
    }

    /// metrics.csv's header and row: `first` (the step or episode) under `key`, then every
    /// statistic; an unmeasured one is an empty field.
    fn csv(&self, key: &str, first: u64) -> (String, String) {
        let header = std::iter::once(key).chain(self.0.iter().map(|(name, _)| *name)).collect::<Vec<_>>().join(",");
        let row = std::iter::once(first.to_string()).chain(self.0.iter().map(|(_, mean)| mean.map_or(String::new(), |v| format!("{v}")))).collect::<Vec<_>>().join(",");
        (header, row)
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

/// The first tensor of the learner's state that holds a NaN or an infinity.
fn non_finite_tensor(state: &[(String, Tensor)]) -> Result<Option<String>> {
    for (name, tensor) in state {
        if tensor.is_floating_point() && !bool::try_from(tensor.isfinite().all())? {
            return Ok(Some(name.clone()));
        }
    }
    Ok(None)
}

/// Write `state` (checked finite by the caller) and `position` as the run's checkpoint.
fn save_checkpoint(dir: &Path, state: &[(String, Tensor)], position: &Position) -> Result<()> {
    crate::fsio::publish_dir(&dir.join("checkpoint"), crate::fsio::CHECKPOINT, |staging| {
        Tensor::write_safetensors(state, staging.join("state.safetensors")).with_context(|| format!("writing the checkpoint of {}", dir.display()))?;
        std::fs::write(staging.join("position.json"), serde_json::to_string_pretty(position)?)?;
        Ok(())
    })
}

/// Where a run folder's checkpoint stands; None when it has none.
fn read_position(dir: &Path) -> Result<Option<Position>> {
    let file = dir.join("checkpoint/position.json");
    if !file.is_file() {
        return Ok(None);
    }
    let position = serde_json::from_str(&std::fs::read_to_string(&file)?).context("reading the checkpoint's position.json")?;
    Ok(Some(position))
}

fn load_checkpoint(dir: &Path, learner: &mut dyn Learner) -> Result<Option<Position>> {
    let Some(position) = read_position(dir)? else { return Ok(None) };
    let state: BTreeMap<String, Tensor> = Tensor::read_safetensors(dir.join("checkpoint/state.safetensors"))?.into_iter().collect();
    learner.load_state(&state).context("restoring the checkpoint")?;
    learner.load_streams(&position.learner)?;
    Ok(Some(position))
}

/// The gradient step a run folder's checkpoint holds, if it holds a readable one (a sweep's
/// progress display; resuming reads the whole checkpoint).
pub fn checkpointed_step(dir: &Path) -> Option<u64> {
    read_position(dir).ok().flatten().map(|position| position.step)
}

fn log_events(dir: &Path, events: Vec<serde_json::Value>) -> Result<()> {
    for event in &events {
        let mut file = std::fs::OpenOptions::new().create(true).append(true).open(dir.join("events.jsonl"))?;
        writeln!(file, "{event}")?;
    }
    Ok(())
}

fn broke_down(what: &str, value: f64, step: u64) -> Breakdown {
    Breakdown { step, what: what.to_string(), value: value.to_string() }
}

fn teacher_updates(events_file: &Path) -> u64 {
    std::fs::read_to_string(events_file).map_or(0, |text| text.lines().filter(|l| l.contains("\"teacher_update\"")).count() as u64)
}

/// Where `state` holds a NaN or an infinity at `step`: a breakdown.
fn state_breakdown(state: &[(String, Tensor)], step: u64) -> Result<Option<Breakdown>> {
    Ok(non_finite_tensor(state)?.map(|name| Breakdown { step, what: name, value: "non-finite entries".to_string() }))
}

/// Checkpoint a run at the end of a stretch of training (a step of the fair loop, an episode of
/// the interleaved one), unless the learner's state is no longer finite: then the run broke down
/// at `step` (recorded in `position`; the last good checkpoint stays) and `true` ends its loop.
fn checkpoint(dir: &Path, learner: &dyn Learner, sampler: &rand_pcg::Pcg64, position: &mut Position, step: u64) -> Result<bool> {
    let state = learner.state();
    if let Some(breakdown) = state_breakdown(&state, step)? {
        position.broke_down = Some(breakdown);
        return Ok(true);
    }
    position.sampler = crate::algos::stream_json(sampler);
    position.learner = learner.streams();
    save_checkpoint(dir, &state, position)?;
    Ok(false)
}

fn interrupted(dir: &Path, position: &Position) -> anyhow::Error {
    anyhow::Error::new(Interrupted(format!("checkpoint of {} written at step {} (episode {}); run the same command again to resume", dir.display(), position.step, position.episode)))
}

/// What a run watches besides its settings: the "+DK" rules every fair evaluation also
/// evaluates, the value bound that marks divergence, and whether the learner pauses in the
/// interleaved protocol.
#[derive(Default)]
pub struct Watch<'a> {
    pub rules: Option<&'a Program>,
    pub value_bound: Option<ValueBound>,
    pub pauses: bool,
}

/// What one training run works on: its folder, learner, data and environment, and where it
/// reports progress.
pub struct Training<'a> {
    pub dir: &'a Path,
    pub learner: &'a mut dyn Learner,
    pub data: &'a TensorDataset,
    pub env: &'a mut Env,
    pub printer: &'a Printer,
}

/// What a pack of runs works on (see `algos::pack`): each seed's folder and seed, the seeds'
/// learners as one pack, and the data, environment and printer they share.
pub struct PackTraining<'a> {
    pub runs: &'a [(&'a Path, u64)],
    pub pack: &'a mut dyn Pack,
    pub data: &'a TensorDataset,
    pub env: &'a mut Env,
    pub printer: &'a Printer,
}

/// How a run trains and evaluates: its settings, the evaluations' episodes, what it watches.
struct Plan<'a> {
    settings: &'a TrainSettings,
    eval: EvalSettings,
    watch: &'a Watch<'a>,
}

/// Where a run stands: its minibatch stream and its position (what a checkpoint saves).
struct Cursor {
    sampler: rand_pcg::Pcg64,
    position: Position,
}

/// One run of a pack: its folder, where it stands, its log interval's statistics so far, and
/// whether it still trains (a run that broke down stops; its seed's slice of a stack trains on,
/// unrecorded).
struct Lane<'a> {
    dir: &'a Path,
    cursor: Cursor,
    accumulator: Accumulator,
    active: bool,
}

/// Train `training.learner` on its data under `settings`, in its run folder (resuming if that
/// holds a checkpoint); `seed` starts the minibatch stream of a fresh run.
pub fn train(training: Training, settings: &TrainSettings, seed: u64, watch: &Watch) -> Result<Summary> {
    let Training { dir, learner, data, env, printer } = training;
    let mut solo = Solo(learner);
    let summaries = train_pack(PackTraining { runs: &[(dir, seed)], pack: &mut solo, data, env, printer }, settings, watch)?;
    summaries.into_iter().next().context("a run of one seed has one summary")
}

/// Train every run of a pack under `settings`, each in its folder (resuming those that hold a
/// checkpoint; every run of a pack must stand at the same step), each seed's minibatches from its
/// own stream: every run ends as it would alone. The interleaved protocol trains one run at a
/// time (its episodes' lengths differ from seed to seed).
pub fn train_pack(training: PackTraining, settings: &TrainSettings, watch: &Watch) -> Result<Vec<Summary>> {
    let PackTraining { runs, pack, data, env, printer } = training;
    settings.validate()?;
    if watch.rules.is_some() && settings.protocol == Protocol::Interleaved {
        return Err(crate::input_error!("the \"+DK\" evaluation (rules at evaluation) is made under the fair protocol; the interleaved one evaluates while it trains"));
    }
    anyhow::ensure!(runs.len() == pack.len(), "a pack of {} learners for {} runs", pack.len(), runs.len());
    anyhow::ensure!(runs.len() == 1 || settings.protocol == Protocol::Fair, "the interleaved protocol trains one run at a time");
    crate::interrupt::install();
    let started = std::time::Instant::now();
    let mut lanes = Vec::new();
    for (k, &(dir, seed)) in runs.iter().enumerate() {
        lanes.push(open_lane(dir, seed, pack.member(k)?, settings, printer)?);
    }
    pack.restack()?;
    let step = lanes[0].cursor.position.step;
    anyhow::ensure!(lanes.iter().all(|lane| lane.cursor.position.step == step), "the runs of a pack stand at different steps (pack only runs whose checkpoints agree)");
    let plan = Plan { settings, eval: EvalSettings { episodes: settings.eval_episodes, seed: settings.eval_seed }, watch };
    match settings.protocol {
        Protocol::Fair => {
            // One environment per seed, so that the seeds' evaluations step side by side.
            let mut more = (1..runs.len()).map(|_| Env::make(env.spec())).collect::<Result<Vec<Env>, _>>()?;
            let mut envs: Vec<&mut Env> = std::iter::once(&mut *env).chain(more.iter_mut()).collect();
            train_fair(pack, &mut lanes, data, &mut envs, printer, &plan)?
        }
        Protocol::Interleaved => train_interleaved(&mut lanes[0], pack.member(0)?, data, env, printer, &plan)?,
    }
    let mut summaries = Vec::new();
    for (k, lane) in lanes.into_iter().enumerate() {
        summaries.push(finish_lane(lane, pack.member(k)?, env, printer, &plan, started)?);
    }
    Ok(summaries)
}

/// A run's folder made ready to train: its checkpoint (if any) restored into `learner`, the rows
/// logged after it dropped, its minibatch stream where the checkpoint left it.
fn open_lane<'a>(dir: &'a Path, seed: u64, learner: &mut dyn Learner, settings: &TrainSettings, printer: &Printer) -> Result<Lane<'a>> {
    let position = match load_checkpoint(dir, learner)? {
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
            diverged: None,
            broke_down: None,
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
    let sampler: rand_pcg::Pcg64 = crate::algos::stream_from(&serde_json::json!({ "s": position.sampler }), "s")?;
    Ok(Lane { dir, cursor: Cursor { sampler, position }, accumulator: Accumulator::default(), active: true })
}

/// A trained run's summary, written to its final.json.
fn finish_lane(lane: Lane, learner: &mut dyn Learner, env: &mut Env, printer: &Printer, plan: &Plan, started: std::time::Instant) -> Result<Summary> {
    let (dir, settings, eval, rules) = (lane.dir, plan.settings, &plan.eval, plan.watch.rules);
    let position = lane.cursor.position;
    // The interleaved run's final policy on the fair protocol's fixed episodes: greedy and
    // frozen, so recomputing it on a resumed run gives the same figures.
    let frozen_final = match settings.protocol {
        _ if position.broke_down.is_some() => None,
        Protocol::Fair => None,
        Protocol::Interleaved => {
            let report = evaluate(env, &mut Greedy { learner: &*learner }, eval)?;
            let row = format!("episode,mean_return,std_return,returns\n{},{},{},{}\n", position.episode, report.mean_return, report.std_return, episode_returns(&report));
            crate::fsio::write_atomic(&dir.join("evaluations-frozen.csv"), row.as_bytes())?;
            Some((report.mean_return, report.std_return))
        }
    };
    if let Some(divergence) = &position.diverged {
        printer.note(format!(
            "{}: diverged: {} = {:.3e} at step {} left the data's bound ±{:.3e} (10·max|r|/(1−γ)); the run went on, and is marked diverged",
            dir.display(), divergence.statistic, divergence.value, divergence.step, divergence.limit
        ));
    }
    if let Some(breakdown) = &position.broke_down {
        let kept = checkpointed_step(dir).map_or(String::new(), |step| format!("; its last good checkpoint, of step {step}, stays in checkpoint/"));
        printer.note(format!(
            "{}: broke down: {} = {} at step {}; training stopped there, and the run has no final return (reports count it apart){kept}",
            dir.display(), breakdown.what, breakdown.value, breakdown.step
        ));
    }
    // The fair loop always evaluates at its last step; that evaluation is the final one.
    let (final_return, final_std) = match settings.protocol {
        _ if position.broke_down.is_some() => (None, None),
        Protocol::Fair => {
            let (mean, std) = position.last.context("the fair loop evaluates at its last step")?;
            (Some(mean), Some(std))
        }
        Protocol::Interleaved => {
            let tail: Vec<f64> = position.returns.iter().rev().take(10).copied().collect();
            let (mean, std) = crate::eval::mean_std(&tail);
            (Some(mean), Some(std))
        }
    };
    let summary = Summary {
        protocol: settings.protocol,
        steps: position.step,
        final_return,
        final_std,
        best: position.best,
        teacher_updates: teacher_updates(&dir.join("events.jsonl")),
        counters: learner.counters().into_iter().map(|(name, count)| (name.to_string(), count)).collect(),
        diverged: position.diverged.clone(),
        broke_down: position.broke_down.clone(),
        frozen_final,
        final_in_range: last_in_range(&dir.join("in-range.csv")),
        with_rules: match (rules, position.rules_last) {
            (Some(_), Some((final_return, final_std))) if position.broke_down.is_none() => Some(RulesSummary { final_return, final_std, best: position.rules_best }),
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

/// The fair protocol: a fixed budget of gradient steps, every run of the pack on its own
/// minibatches, frozen-policy evaluations every `eval_every` steps (the seeds' side by side, one
/// environment each: `envs[k]` is seed k's).
fn train_fair(pack: &mut dyn Pack, lanes: &mut [Lane], data: &TensorDataset, envs: &mut [&mut Env], printer: &Printer, plan: &Plan) -> Result<()> {
    let settings = plan.settings;
    let mut step = lanes[0].cursor.position.step;
    let bar = printer.progress(settings.steps, "training");
    bar.set_position(step);
    while step < settings.steps && lanes.iter().any(|lane| lane.active) {
        let batches: Vec<_> = lanes.iter_mut().map(|lane| data.sample(&mut lane.cursor.sampler, settings.batch)).collect();
        let progress = Progress { step, unit: step / settings.unit_steps, step_in_unit: step % settings.unit_steps };
        let stats = pack.update(&batches, progress);
        step += 1;
        bar.inc(1);
        let stop = crate::interrupt::requested() && step.is_multiple_of(settings.log_every) && step < settings.steps;
        fair_step(pack, lanes, stats, step, stop, envs, plan).inspect_err(|_| bar.finish_and_clear())?;
        if step.is_multiple_of(settings.eval_every)
            && let Some((last, _)) = lanes.iter().find_map(|lane| lane.cursor.position.last)
        {
            bar.set_message(format!("return {last:.1}"));
        }
        if stop {
            bar.finish_and_clear();
            let folders = lanes.iter().map(|lane| lane.dir.display().to_string()).collect::<Vec<_>>().join(", ");
            return Err(anyhow::Error::new(Interrupted(format!("checkpoint of {folders} written at step {step}; run the same command again to resume"))));
        }
    }
    bar.finish_and_clear();
    Ok(())
}

/// What the runs of the fair loop do after gradient step `step`: log, evaluate and checkpoint when
/// due (checkpoint also when a stop was asked for). A run that broke down stops (`active`).
fn fair_step(pack: &mut dyn Pack, lanes: &mut [Lane], stats: Vec<Stats>, step: u64, stop: bool, envs: &mut [&mut Env], plan: &Plan) -> Result<()> {
    let (settings, watch) = (plan.settings, plan.watch);
    for (k, (lane, stats)) in lanes.iter_mut().zip(stats).enumerate().filter(|(_, (lane, _))| lane.active) {
        lane.accumulator.add(stats);
        log_events(lane.dir, pack.take_events(k))?;
        let position = &mut lane.cursor.position;
        position.step = step;
        if step.is_multiple_of(settings.log_every) || step == settings.steps {
            let means = match lane.accumulator.take() {
                Ok(means) => means,
                Err((name, value)) => {
                    position.broke_down = Some(broke_down(name, value, step));
                    lane.active = false;
                    continue;
                }
            };
            check_bound(&means.measured(), watch.value_bound, step, &mut position.diverged);
            let (header, row) = means.csv("step", step);
            append(&lane.dir.join("metrics.csv"), &header, &row)?;
        }
    }
    if step.is_multiple_of(settings.eval_every) || step == settings.steps {
        evaluate_lanes(pack, lanes, step, envs, plan)?;
    }
    let due = step.is_multiple_of(settings.checkpoint_every) || step == settings.steps;
    for (k, lane) in lanes.iter_mut().enumerate().filter(|(_, lane)| lane.active) {
        if (due || stop) && checkpoint(lane.dir, pack.member(k)?, &lane.cursor.sampler, &mut lane.cursor.position, step)? {
            lane.active = false;
        }
    }
    Ok(())
}

/// The frozen-policy evaluation of every active run at `step` (and of its "+DK" ensemble), the
/// seeds side by side (`eval::evaluate_side_by_side`): each run's figures are those it gets alone.
fn evaluate_lanes(pack: &mut dyn Pack, lanes: &mut [Lane], step: u64, envs: &mut [&mut Env], plan: &Plan) -> Result<()> {
    // A policy of non-finite weights acts on nothing: it is never evaluated.
    for (k, lane) in lanes.iter_mut().enumerate().filter(|(_, lane)| lane.active) {
        if let Some(breakdown) = state_breakdown(&pack.member(k)?.state(), step)? {
            lane.cursor.position.broke_down = Some(breakdown);
            lane.active = false;
        }
    }
    let wanted: Vec<bool> = lanes.iter().map(|lane| lane.active).collect();
    if !wanted.contains(&true) {
        return Ok(());
    }
    let discrete = matches!(envs[0].action_space(), crate::envs::Space::Discrete { .. });
    let reports = evaluate_side_by_side(envs, &wanted, &mut PackPolicy::new(pack, discrete, None), &plan.eval)?;
    for (lane, report) in lanes.iter_mut().zip(&reports) {
        let Some(report) = report else { continue };
        let (dir, position) = (lane.dir, &mut lane.cursor.position);
        append(&dir.join("evaluations.csv"), "step,mean_return,std_return,returns", &format!("{step},{},{},{}", report.mean_return, report.std_return, episode_returns(report)))?;
        if let Some(share) = report.mean_in_range {
            let episodes = report.episodes.iter().filter_map(|e| e.in_range).map(|v| v.to_string()).collect::<Vec<_>>().join(";");
            append(&dir.join("in-range.csv"), "step,mean_in_range,episodes", &format!("{step},{share},{episodes}"))?;
        }
        keep_best_and_last(&mut position.best, &mut position.last, step, report);
    }
    if let Some(rules) = plan.watch.rules {
        let mut ensemble = PackPolicy::new(pack, discrete, Some(rules));
        let reports = evaluate_side_by_side(envs, &wanted, &mut ensemble, &plan.eval)?;
        for (k, (lane, report)) in lanes.iter_mut().zip(&reports).enumerate() {
            let Some(report) = report else { continue };
            let fired = ensemble.ruled[k] as f64 / ensemble.seen[k].max(1) as f64;
            append(
                &lane.dir.join("evaluations-with-rules.csv"),
                "step,mean_return,std_return,rule_share,returns",
                &format!("{step},{},{},{fired},{}", report.mean_return, report.std_return, episode_returns(report)),
            )?;
            let position = &mut lane.cursor.position;
            keep_best_and_last(&mut position.rules_best, &mut position.rules_last, step, report);
        }
    }
    Ok(())
}

/// The authors' protocol: before every environment step of a greedy evaluation episode, one
/// gradient step (none while the pause holds, for a learner that pauses: last-10 average above
/// `pause_above`).
fn train_interleaved(lane: &mut Lane, learner: &mut dyn Learner, data: &TensorDataset, env: &mut Env, printer: &Printer, plan: &Plan) -> Result<()> {
    let dir = lane.dir;
    let (settings, eval, watch) = (plan.settings, &plan.eval, plan.watch);
    let (sampler, position) = (&mut lane.cursor.sampler, &mut lane.cursor.position);
    let bar = printer.progress(settings.episodes, "episodes");
    bar.set_position(position.episode);
    while position.episode < settings.episodes {
        let episode = position.episode;
        let mut accumulator = Accumulator::default();
        let average10 = |returns: &[f64]| crate::eval::mean_std(&returns[returns.len().saturating_sub(10)..]).0;
        let paused = watch.pauses && settings.pause_above.is_some_and(|tau| position.returns.len() >= 10 && average10(&position.returns) > tau);
        let mut observation = env.reset(Some(crate::eval::episode_seed(eval, episode as usize)))?;
        let (mut total, mut step_in_episode, mut trained) = (0.0, 0u64, 0u64);
        loop {
            if !paused {
                let batch = data.sample(sampler, settings.batch);
                let progress = if settings.units_in_steps {
                    Progress { step: position.step, unit: position.step / settings.unit_steps, step_in_unit: position.step % settings.unit_steps }
                } else {
                    Progress { step: position.step, unit: episode, step_in_unit: step_in_episode }
                };
                accumulator.add(learner.update(&batch, progress));
                log_events(dir, learner.take_events())?;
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
            let means = match accumulator.take() {
                Ok(means) => means,
                Err((name, value)) => {
                    position.broke_down = Some(broke_down(name, value, position.step));
                    break;
                }
            };
            check_bound(&means.measured(), watch.value_bound, position.step, &mut position.diverged);
            let (header, row) = means.csv("episode", done);
            append(&dir.join("metrics.csv"), &header, &row)?;
            if let Some(breakdown) = state_breakdown(&learner.state(), position.step)? {
                position.broke_down = Some(breakdown);
                break;
            }
        }
        bar.inc(1);
        bar.set_message(format!("average10 {avg:.1}"));
        let stop = crate::interrupt::requested() && done < settings.episodes;
        let due = done % settings.checkpoint_every == 0 || done == settings.episodes;
        let step = position.step;
        if (due || stop) && checkpoint(dir, learner, sampler, position, step).inspect_err(|_| bar.finish_and_clear())? {
            break;
        }
        if stop {
            bar.finish_and_clear();
            return Err(interrupted(dir, position));
        }
    }
    bar.finish_and_clear();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_statistic_is_averaged_over_the_steps_that_measured_it() {
        let mut accumulator = Accumulator::default();
        let scalar = |v: f32| Tensor::from(v);
        accumulator.add(vec![("td_loss", scalar(1.0)), ("actor_loss", crate::algos::unmeasured())]);
        accumulator.add(vec![("td_loss", scalar(3.0)), ("actor_loss", scalar(-4.0))]);
        let means = accumulator.take().unwrap();
        assert_eq!(means.csv("step", 2), ("step,td_loss,actor_loss".to_string(), "2,2,-4".to_string()));
        // An interval in which no step measured the actor keeps its column, empty.
        accumulator.add(vec![("td_loss", scalar(5.0)), ("actor_loss", crate::algos::unmeasured())]);
        assert_eq!(accumulator.take().unwrap().csv("step", 3).1, "3,5,");
        accumulator.add(vec![("td_loss", scalar(f32::NAN)), ("actor_loss", crate::algos::unmeasured())]);
        assert_eq!(accumulator.take().err().map(|(name, _)| name), Some("td_loss"));
    }
}
