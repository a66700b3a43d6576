//! `exid bench pack`: gradient updates per second and per seed of K seeds trained as one stacked
//! pack (`algos::pack`), side by side with the same K seeds as K single learners updated in turn
//! (what a sweep without packing does, one process after another), in one run, as ratios: the
//! discrete learners on discrete data, the continuous ones on continuous data.
//!
//! Both sides do the same work per round: every seed samples its own minibatch (from its own
//! stream, as in a run) and takes one gradient step; measurements alternate side by side, so
//! drift on a shared machine hits both, and ratios are paired by repeat.
//!
//! The frozen-policy evaluations likewise: K seeds' greedy evaluations in turn, each seed's
//! episodes one after another in one environment (`eval::evaluate`, a single run's), beside the
//! same evaluations side by side in one environment per seed with one batched forward of the
//! pack per tick (`eval::evaluate_side_by_side`, a packed run's), in environment steps per second
//! and per seed.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use serde::Serialize;

use super::{BenchData, Summary};
use crate::algos::{self, Algo, Learner, Progress, Spec};
use crate::data::Dataset;
use crate::envs::Registry;
use crate::printer::Printer;

#[derive(Debug, Clone, Serialize)]
pub struct Settings {
    pub algos: Vec<Algo>,
    pub packs: Vec<usize>,
    pub batches: Vec<i64>,
    pub repeats: usize,
    pub min_seconds: f64,
    pub warmup: usize,
    /// Episodes per seed and measurement of the evaluation benchmark (0 leaves it out).
    pub eval_episodes: usize,
}

/// The evaluations of one pack size: environment steps per second and per seed.
#[derive(Debug, Clone, Serialize)]
pub struct EvalRow {
    pub algo: Algo,
    pub seeds: usize,
    /// Copies of one seed (episodes of equal length) rather than K seeds.
    pub alike: bool,
    pub in_turn: Summary,
    pub side_by_side: Summary,
    /// side by side / in turn, paired by repeat.
    pub speedup: Summary,
}

#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub algo: Algo,
    pub batch: i64,
    pub seeds: usize,
    /// Per-seed gradient updates per second.
    pub single: Summary,
    pub packed: Summary,
    /// packed / single, paired by repeat.
    pub speedup: Summary,
}

/// Rounds per second of `round` (each round one update of every seed), run until `min_seconds`,
/// after a warm-up of `warmup` rounds or a fifth of `min_seconds`, whichever ends first (at least
/// one round: the slow continuous learners at K = 10 take seconds per round).
fn rounds_per_second(min_seconds: f64, warmup: usize, mut round: impl FnMut()) -> f64 {
    let warming = Instant::now();
    for _ in 0..warmup.max(1) {
        round();
        if warming.elapsed().as_secs_f64() >= min_seconds / 5.0 {
            break;
        }
    }
    let started = Instant::now();
    let mut rounds = 0u64;
    while started.elapsed().as_secs_f64() < min_seconds {
        round();
        rounds += 1;
    }
    rounds as f64 / started.elapsed().as_secs_f64()
}

/// The data the learners of one action kind train on, with what their specs need besides it.
struct Input<'a> {
    data: BenchData,
    env: &'a crate::envs::EnvSpec,
    /// BVE's next actions and MCE's returns-to-go, from the behaviour's episodes (a reduced
    /// dataset's parents), when a learner needs them.
    behaviour: Option<crate::data::behaviour::BehaviourEpisodes>,
    /// ExID's (or ExID-SAC's) teacher folder, and its coverage rules if not the teacher's own.
    teacher: Option<&'a Path>,
    rules: Option<&'a Path>,
}

impl Input<'_> {
    /// A fresh learner's spec; each ExID seed refines a teacher of its own, loaded anew.
    fn spec(&self, algo: Algo, seed: u64) -> Result<Spec> {
        let knowledge = match (algo.needs_teacher(), self.teacher) {
            (true, Some(teacher)) => Some(crate::jobs::train::load_knowledge(teacher, self.rules, self.env)?.0),
            (true, None) => {
                let flag = if algo.is_continuous() { "--continuous-teacher" } else { "--teacher" };
                return Err(crate::input_error!("--algos {}: it needs {flag} DIR (made by `exid teacher` from {}'s data)", algo.name(), self.env.id));
            }
            (false, _) => None,
        };
        let behaviour = self.behaviour.clone().filter(|_| algo.needs_behaviour());
        Ok(Spec { observation_dim: self.data.observation_dim, actions: self.data.actions, seed, config: toml::Table::new(), knowledge, continuous: self.data.continuous.clone(), dynamics: None, behaviour })
    }
}

/// The data the benchmark's learners train on: `dataset` (discrete actions) for the discrete
/// learners, `continuous_dataset` for the continuous ones; `teacher` and `continuous_teacher`:
/// the teacher folders (made by `exid teacher`) for `exid` and `exid-sac` among the algorithms.
pub struct Data<'a> {
    pub dataset: Option<&'a Path>,
    /// Discrete ExID's coverage rules (default: its teacher's own).
    pub rules: Option<&'a Path>,
    pub continuous_dataset: Option<&'a Path>,
    pub teacher: Option<&'a Path>,
    pub continuous_teacher: Option<&'a Path>,
}

/// The data of `algos` (all of one action kind, `continuous` or not) from `path`; None when there
/// are no such algorithms.
fn load<'a>(path: Option<&'a Path>, continuous: bool, (teacher, rules): (Option<&'a Path>, Option<&'a Path>), algos: &[Algo], registry: &'a Registry) -> Result<Option<Input<'a>>> {
    let (flag, kind) = if continuous { ("--continuous-dataset", "continuous") } else { ("--dataset", "discrete") };
    let path = match (path, algos.first()) {
        (_, None) => return Ok(None),
        (Some(path), Some(_)) => path,
        (None, Some(algo)) => return Err(crate::input_error!("--algos {}: it needs {flag} (data with {kind} actions)", algo.name())),
    };
    let dataset = Dataset::load(path)?;
    let data = BenchData::of(path, &dataset, registry)?.expecting(flag, continuous)?;
    let behaviour = algos.iter().any(|a| a.needs_behaviour()).then(|| crate::data::behaviour::BehaviourEpisodes::of(&dataset)).transpose()?;
    Ok(Some(Input { env: registry.get(&data.env)?, data, behaviour, teacher, rules }))
}

/// What one benchmark run measured, and on which data.
#[derive(Debug, Clone, Serialize)]
pub struct Measured {
    pub rows: Vec<Row>,
    pub evaluations: Vec<EvalRow>,
    /// Each dataset trained on: "folder (N transitions of env)".
    pub data: Vec<String>,
}

pub fn run(data: &Data, settings: &Settings, printer: &Printer) -> Result<Measured> {
    let registry = Registry::load_default()?;
    if let Some(algo) = settings.algos.iter().find(|a| !a.stacks() || **a == Algo::Mopo) {
        let stacking: Vec<&str> = Algo::all().iter().filter(|a| a.stacks() && **a != Algo::Mopo).map(|a| a.name()).collect();
        return Err(crate::input_error!("--algos {}: the pack benchmark times {} (MOPO packs too, but needs a trained dynamics model)", algo.name(), stacking.join(", ")));
    }
    let (continuous_algos, discrete_algos): (Vec<Algo>, Vec<Algo>) = settings.algos.iter().copied().partition(|a| a.is_continuous());
    let discrete = load(data.dataset, false, (data.teacher, data.rules), &discrete_algos, &registry)?;
    let continuous = load(data.continuous_dataset, true, (data.continuous_teacher, None), &continuous_algos, &registry)?;
    let input_of = |algo: Algo| -> &Input { if algo.is_continuous() { continuous.as_ref() } else { discrete.as_ref() }.expect("loaded for every algorithm above") };
    let mut rows = Vec::new();
    // Discrete rows first, then the continuous ones (the table sets them apart).
    for &algo in discrete_algos.iter().chain(&continuous_algos) {
        let input = input_of(algo);
        let (tensors, spec) = (&input.data.tensors, |algo, seed| input.spec(algo, seed));
        for &batch in &settings.batches {
            for &seeds in &settings.packs {
                let (mut single, mut packed, mut speedup) = (Vec::new(), Vec::new(), Vec::new());
                for repeat in 0..settings.repeats {
                    let seed_list: Vec<u64> = (0..seeds as u64).map(|k| 1 + k + 100 * repeat as u64).collect();
                    let mut streams: Vec<_> = seed_list.iter().map(|&seed| crate::seed::rng(seed, "minibatches")).collect();
                    let mut learners = seed_list.iter().map(|&seed| Ok(algos::build(algo, spec(algo, seed)?)?.0)).collect::<Result<Vec<Box<dyn Learner>>>>()?;
                    let alone = rounds_per_second(settings.min_seconds, settings.warmup, || {
                        for (learner, stream) in learners.iter_mut().zip(&mut streams) {
                            let _ = learner.update(&tensors.sample(stream, batch), Progress::default());
                        }
                    });
                    let specs: Vec<Spec> = seed_list.iter().map(|&seed| spec(algo, seed)).collect::<Result<_>>()?;
                    let mut pack = algos::build_pack(algo, specs)?.context("an algorithm that stacks builds a pack")?;
                    let together = rounds_per_second(settings.min_seconds, settings.warmup, || {
                        let batches: Vec<_> = streams.iter_mut().map(|stream| tensors.sample(stream, batch)).collect();
                        let _ = pack.update(&batches, Progress::default());
                    });
                    single.push(alone);
                    packed.push(together);
                    speedup.push(together / alone);
                }
                let row = Row { algo, batch, seeds, single: Summary::of(&single), packed: Summary::of(&packed), speedup: Summary::of(&speedup) };
                printer.note(format!("{} batch {batch}, {seeds} seeds: {:.0} updates/s per seed packed, {:.0} alone ({:.2}×)", algo.name(), row.packed.median, row.single.median, row.speedup.median));
                rows.push(row);
            }
        }
    }
    let mut evaluations = Vec::new();
    if settings.eval_episodes > 0 {
        let algo = settings.algos[0];
        let input = input_of(algo);
        let (env, spec) = (input.env, |algo, seed| input.spec(algo, seed));
        let eval = crate::eval::EvalSettings { episodes: settings.eval_episodes, seed: 7 };
        let mut envs: Vec<crate::envs::Env> = Vec::new();
        for (alike, &seeds) in [false, true].into_iter().flat_map(|alike| settings.packs.iter().map(move |k| (alike, k))) {
            while envs.len() < seeds {
                envs.push(crate::envs::Env::make(env)?);
            }
            let (mut in_turn, mut side_by_side, mut speedup) = (Vec::new(), Vec::new(), Vec::new());
            for repeat in 0..settings.repeats {
                // Alike: one seed's weights K times, so every seed's episodes are as long (the most a
                // side-by-side evaluation can gain); else K seeds, whose episodes differ in length.
                let seed_list: Vec<u64> = if alike { vec![1 + 100 * repeat as u64; seeds] } else { (0..seeds as u64).map(|k| 1 + k + 100 * repeat as u64).collect() };
                let specs: Vec<Spec> = seed_list.iter().map(|&seed| spec(algo, seed)).collect::<Result<_>>()?;
                let mut pack = algos::build_pack(algo, specs)?.context("an algorithm that stacks builds a pack")?;
                // Each side evaluates its K seeds again and again until `min_seconds` have passed.
                let timed = |evaluate_all: &mut dyn FnMut() -> Result<usize>| -> Result<(f64, usize)> {
                    let started = Instant::now();
                    let (mut steps, mut first) = (0, None);
                    while steps == 0 || started.elapsed().as_secs_f64() < settings.min_seconds {
                        let taken = evaluate_all()?;
                        first.get_or_insert(taken);
                        steps += taken;
                    }
                    Ok((steps as f64 / started.elapsed().as_secs_f64() / seeds as f64, first.unwrap_or(0)))
                };
                let steps_of = |report: &crate::eval::EvalReport| report.episodes.iter().map(|e| e.steps).sum::<usize>();
                let (alone, steps) = timed(&mut || {
                    let mut steps = 0;
                    for k in 0..seeds {
                        steps += steps_of(&crate::eval::evaluate(&mut envs[0], &mut crate::run::policy::Greedy { learner: &*pack.member(k)? }, &eval)?);
                    }
                    Ok(steps)
                })?;
                let (together, together_steps) = timed(&mut || {
                    let mut views: Vec<&mut crate::envs::Env> = envs.iter_mut().take(seeds).collect();
                    let mut policy = crate::run::policy::PackPolicy::new(pack.as_mut(), !algo.is_continuous(), None);
                    let reports = crate::eval::evaluate_side_by_side(&mut views, &vec![true; seeds], &mut policy, &eval)?;
                    Ok(reports.iter().flatten().map(steps_of).sum())
                })?;
                anyhow::ensure!(together_steps == steps, "the side-by-side evaluations took {together_steps} steps, the evaluations in turn {steps}: they should be the same episodes");
                in_turn.push(alone);
                side_by_side.push(together);
                speedup.push(together / alone);
            }
            let row = EvalRow { algo, seeds, alike, in_turn: Summary::of(&in_turn), side_by_side: Summary::of(&side_by_side), speedup: Summary::of(&speedup) };
            printer.note(format!("{} evaluation, {seeds} {}: {:.0} steps/s per seed side by side, {:.0} in turn ({:.2}×)", algo.name(), if alike { "copies of one seed" } else { "seeds" }, row.side_by_side.median, row.in_turn.median, row.speedup.median));
            evaluations.push(row);
        }
    }
    Ok(Measured { rows, evaluations, data: discrete.iter().chain(&continuous).map(|input| input.data.shown()).collect() })
}

/// The explanation and the table, without heading or provenance.
pub fn table(measured: &Measured, settings: &Settings, threads: i32) -> String {
    let mut text = format!(
        "Gradient updates per second and per seed of K seeds trained as one stacked pack, beside \
         the same K seeds as K single learners updated in turn (one round: every seed one update, \
         each on its own minibatch, sampling included), on {}. {} measurements per side and \
         setting, at least {} s each, alternating; medians with [min, max]; speed-up paired by \
         repeat; libtorch threads: {threads}. The goals (discrete learners): at K = 5, packed at \
         least 2.5× single at batch 32 and 1.2× at batch 256.\n\n",
        measured.data.join(" and "),
        settings.repeats,
        settings.min_seconds
    );
    text.push_str("| algorithm | batch | K | single: updates/s per seed | packed: updates/s per seed | packed / single | goal |\n|---|---|---|---|---|---|---|\n");
    let mut continuous_begun = false;
    for row in &measured.rows {
        if row.algo.is_continuous() && !std::mem::replace(&mut continuous_begun, true) {
            text.push_str("| *continuous* | | | | | | |\n");
        }
        let goal = match (row.seeds, row.batch, row.algo.is_continuous()) {
            (5, 32, false) => Some(2.5),
            (5, 256, false) => Some(1.2),
            _ => None,
        };
        let verdict = goal.map_or("–".to_string(), |goal| format!("≥ {goal}: {}", if row.speedup.median >= goal { "met" } else { "missed" }));
        text.push_str(&format!("| {} | {} | {} | {} | {} | {} | {verdict} |\n", row.algo.name(), row.batch, row.seeds, row.single.show_rate(), row.packed.show_rate(), row.speedup.show(2)));
    }
    text
}

/// The evaluation table, without heading.
pub fn eval_table(rows: &[EvalRow], settings: &Settings) -> String {
    let continuous = rows.first().is_some_and(|row| row.algo.is_continuous());
    // How the side-by-side policy acts: continuous seeds always one by one (a stack's final tanh
    // over more values takes ATen's vectorised path, which differs from one seed's in the last bit).
    let acting = if continuous {
        "each seed acting through its own learner at every tick (continuous actions: a stacked forward would change the last bit of the tanh)"
    } else {
        "one batched forward per tick while more than half of the seeds still run, seed by seed after that (a stack's forward at batch 1 reads every seed's weights)"
    };
    let mut text = format!(
        "Frozen-policy evaluations of K freshly built seeds ({}): {} episodes per seed, greedy, \
         in turn in one environment (a single run's evaluation, seed after seed) beside side by \
         side in one environment per seed (a packed run's), {acting}; environment steps per \
         second and per seed, each measurement at least {} s (the evaluations repeated), {} \
         repeats alternating; medians with [min, max]; ratios paired by repeat. Both sides step \
         the same episodes (checked). *K seeds*: distinct seeds, whose episodes differ in length, \
         as in a sweep; *K copies*: one seed's weights K times, every episode as long, the most \
         side by side can gain.\n\n",
        rows.first().map_or("–", |row| row.algo.name()),
        settings.eval_episodes,
        settings.min_seconds,
        settings.repeats
    );
    text.push_str("| policies | K | in turn: steps/s per seed | side by side: steps/s per seed | side by side / in turn |\n|---|---|---|---|---|\n");
    for row in rows {
        text.push_str(&format!("| {} | {} | {} | {} | {} |\n", if row.alike { "K copies" } else { "K seeds" }, row.seeds, row.in_turn.show_rate(), row.side_by_side.show_rate(), row.speedup.show(2)));
    }
    text
}
