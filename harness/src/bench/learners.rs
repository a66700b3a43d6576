//! `exid bench learners`: gradient updates per second of exid's learners, side by side with
//!
//! - the same updates written in PyTorch from Python ("pytorch", `scripts/reference/learners_reference.py`;
//!   the discrete learners but BC on CartPole data, and `continuous_reference.py`: SAC, CQL-SAC,
//!   TD3+BC, SCQ, A2PR and CPED on continuous data), started from the weights exid wrote and checked to
//!   give the same statistics step by step (the continuous learners' random draws, Gaussian and
//!   CQL-SAC's uniform proposals, replayed from exid's own streams);
//! - the authors' per-sample structure of CQL and ExID ("authors", re-written there);
//! - d3rlpy's DiscreteCQL and DiscreteBCQ ("d3rlpy") on the same data and network size.
//!
//! Every measurement is one seeded learner timed from a warm start until `min_seconds` have
//! passed, minibatch sampling included (d3rlpy's batches are drawn beforehand). exid and the
//! references alternate measurement by measurement, so drift on a shared machine hits both, and
//! ratios are paired by repeat. ExID runs in its warm start (the regulariser applies at every step).
//!
//! The compute-bound limit of each update is the time of its matrix products alone (forward
//! passes, and the two products per layer of each backward), timed in libtorch at the same shapes.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::Serialize;
use tch::{Kind, Tensor};

use super::{BenchData, Summary};
use crate::algos::{self, Algo, Learner, Progress, Spec};
use crate::data::Dataset;
use crate::data::batch::TensorDataset;
use crate::envs::Registry;
use crate::printer::Printer;

/// What the benchmark runs on.
pub struct Inputs {
    pub dataset: PathBuf,
    pub teacher: PathBuf,
    pub rules: Option<PathBuf>,
    /// Continuous-action data for the continuous learners (`scripts/bench` collects Sales
    /// Promotion's expert data).
    pub continuous: Option<PathBuf>,
    /// The benchmark environment's interpreter (torch and d3rlpy).
    pub python: PathBuf,
}

#[derive(Debug, Clone, Serialize)]
pub struct Settings {
    pub algos: Vec<Algo>,
    pub batches: Vec<i64>,
    pub repeats: usize,
    pub min_seconds: f64,
    pub warmup: usize,
    pub seed: u64,
    /// Steps of the exid/PyTorch agreement check.
    pub check_steps: usize,
}

/// Which implementation a measurement timed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Exid,
    Pytorch,
    Authors,
    D3rlpy,
}

impl Side {
    fn name(self) -> &'static str {
        match self {
            Side::Exid => "exid",
            Side::Pytorch => "pytorch",
            Side::Authors => "authors",
            Side::D3rlpy => "d3rlpy",
        }
    }

    /// The reference implementations that exist for an algorithm.
    fn references(algo: Algo) -> Vec<Side> {
        let mut sides = vec![Side::Pytorch];
        if matches!(algo, Algo::Cql | Algo::Exid) {
            sides.push(Side::Authors);
        }
        if matches!(algo, Algo::Cql | Algo::Bcq) {
            sides.push(Side::D3rlpy);
        }
        sides
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Rates {
    pub algo: String,
    pub batch: i64,
    pub side: Side,
    /// Updates per second, one per repeat.
    pub per_repeat: Vec<f64>,
    pub summary: Summary,
}

/// exid's speed over a reference's, paired by repeat.
#[derive(Debug, Clone, Serialize)]
pub struct Ratio {
    pub algo: String,
    pub batch: i64,
    pub reference: Side,
    pub per_repeat: Vec<f64>,
    pub summary: Summary,
}

#[derive(Debug, Clone, Serialize)]
pub struct Agreement {
    pub algo: String,
    pub steps: usize,
    /// Largest |exid − PyTorch| / max(|exid|, 1e-6) over every statistic and step.
    pub max_relative_difference: f64,
    pub worst_statistic: String,
    pub passed: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct Bound {
    pub algo: String,
    pub batch: i64,
    /// Updates per second if the update cost only its matrix products.
    pub updates_per_second: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Shares {
    pub batch: i64,
    pub covered: f64,
    pub mismatch: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct LearnersBench {
    pub dataset: String,
    pub transitions: i64,
    pub env: String,
    /// The continuous learners' data, when any ran: (folder, transitions, environment).
    pub continuous_dataset: Option<(String, i64, String)>,
    pub rates: Vec<Rates>,
    pub ratios: Vec<Ratio>,
    /// exid CQL updates/s over exid ExID updates/s, paired (the regulariser's cost).
    pub exid_over_cql_cost: Vec<(i64, Summary)>,
    pub agreement: Vec<Agreement>,
    pub bounds: Vec<Bound>,
    pub exid_shares: Vec<Shares>,
    pub reference_versions: serde_json::Value,
}

/// The algorithms with a PyTorch reference: discrete ones (each with an update shape for the
/// matmul bound), then continuous ones.
const BENCHMARKED: [Algo; 15] = [
    Algo::Dqn,
    Algo::Cql,
    Algo::Bcq,
    Algo::QrDqn,
    Algo::Rem,
    Algo::Exid,
    Algo::Crr,
    Algo::Bve,
    Algo::Mce,
    Algo::Sac,
    Algo::CqlSac,
    Algo::Td3Bc,
    Algo::Scq,
    Algo::A2pr,
    Algo::Cped,
];

/// Draws replayed per check step and random stream, per batch row and action dimension: more
/// than any continuous learner takes (CQL-SAC's policy stream: 2 + 2·N with its N = 10 proposals).
const NOISE_PER_ROW_AND_DIMENSION: usize = 32;

impl BenchData {
    /// The transitions the reference worker loads for this data: its own for continuous data,
    /// none for the discrete data it started with.
    fn reference_transitions(&self) -> Option<PathBuf> {
        self.continuous.as_ref().map(|_| self.path.join("transitions.npz"))
    }

    /// The learner's initial state and, for a continuous learner, the action box and the state
    /// statistics it standardises with.
    fn state_of(&self, learner: &dyn Learner) -> Vec<(String, Tensor)> {
        let mut named = learner.state();
        if let Some(space) = &self.continuous {
            for (name, values) in [("low", &space.low), ("high", &space.high), ("mean", &space.observation_mean), ("std", &space.observation_std)] {
                named.push((format!("space.{name}"), Tensor::from_slice(values)));
            }
        }
        named
    }
}

/// The tolerance of the agreement check: both sides run libtorch 2.13.0 on the same weights and
/// batches; only the order of float reductions may differ.
const AGREEMENT_TOLERANCE: f64 = 1e-4;

pub fn run(inputs: &Inputs, settings: &Settings, printer: &Printer) -> Result<LearnersBench> {
    if settings.repeats == 0 || settings.batches.is_empty() || settings.algos.is_empty() {
        bail!(crate::error::InputError("--repeats, --batches and --algos must not be empty".into()));
    }
    if let Some(algo) = settings.algos.iter().find(|a| !BENCHMARKED.contains(a)) {
        let known: Vec<&str> = BENCHMARKED.iter().map(|a| a.name()).collect();
        bail!(crate::error::InputError(format!("--algos {}: the learner benchmark has references for {} only", algo.name(), known.join(", "))));
    }
    let registry = Registry::load_default()?;
    let data = Dataset::load(&inputs.dataset)?;
    let spec = registry.get(&data.manifest.env.id)?;
    let continuous_algos: Vec<Algo> = settings.algos.iter().copied().filter(|a| a.is_continuous()).collect();
    let continuous = match (&inputs.continuous, continuous_algos.is_empty()) {
        (_, true) => None,
        (None, false) => {
            let names: Vec<&str> = continuous_algos.iter().map(|a| a.name()).collect();
            bail!(crate::error::InputError(format!("--algos {}: continuous learners need --continuous-dataset (continuous-action data)", names.join(","))));
        }
        (Some(path), false) => Some(BenchData::of(path, &Dataset::load(path)?, &registry)?.expecting("--continuous-dataset", true)?),
    };
    if spec.id != "CartPole-v1" {
        bail!(crate::error::InputError(format!(
            "{}: the learner benchmark runs on CartPole-v1 data (the reference writes its coverage rule), not {}",
            inputs.dataset.display(),
            spec.id
        )));
    }
    let discrete = BenchData::of(&inputs.dataset, &data, &registry)?;
    let data_of = |algo: Algo| -> &BenchData { if algo.is_continuous() { continuous.as_ref().expect("checked above") } else { &discrete } };
    let mut worker = Worker::start(&inputs.python, &inputs.dataset.join("transitions.npz"))?;
    let versions = worker.ask(serde_json::json!({ "op": "versions" }))?;
    let scratch = tempfile::tempdir()?;
    let actions = spec.actions.len() as i64;
    // BVE's next actions and MCE's returns-to-go per dataset row, from the behaviour's episodes
    // (the reduced data's parents), for both sides: γ 0.99 is both learners' default.
    let behaviour = settings.algos.iter().any(|a| a.needs_behaviour()).then(|| crate::data::behaviour::BehaviourEpisodes::of(&data)).transpose()?;
    let columns_path = scratch.path().join("behaviour-columns.npz");
    if let Some(episodes) = &behaviour {
        let columns = episodes.columns(0.99);
        let known: Vec<f32> = columns.has_next.iter().map(|&k| if k { 1.0 } else { 0.0 }).collect();
        let named = [
            ("next_action".to_string(), Tensor::from_slice(&columns.next_action)),
            ("has_next".to_string(), Tensor::from_slice(&known)),
            ("return_to_go".to_string(), Tensor::from_slice(&columns.return_to_go)),
        ];
        Tensor::write_npz(&named, &columns_path).with_context(|| format!("writing {}", columns_path.display()))?;
    }
    let make = |algo: Algo, seed: u64| -> Result<Box<dyn Learner>> {
        let knowledge = if algo == Algo::Exid {
            Some(crate::jobs::train::load_knowledge(&inputs.teacher, inputs.rules.as_deref(), spec)?.0)
        } else {
            None
        };
        let behaviour = behaviour.clone().filter(|_| algo.needs_behaviour());
        let on = data_of(algo);
        let learner_spec = Spec { observation_dim: on.observation_dim, actions: on.actions, seed, config: toml::Table::new(), knowledge, continuous: on.continuous.clone(), dynamics: None, behaviour };
        Ok(algos::build(algo, learner_spec)?.0)
    };

    // The initial state of every learner, for the reference to start from, and the agreement check.
    let mut states = BTreeMap::new();
    let mut agreement = Vec::new();
    for &algo in &settings.algos {
        let learner = make(algo, settings.seed)?;
        let path = scratch.path().join(format!("state-{}.npz", algo.name()));
        let named: Vec<(String, Tensor)> = data_of(algo).state_of(learner.as_ref());
        Tensor::write_npz(&named, &path).with_context(|| format!("writing {}", path.display()))?;
        states.insert(algo, path);
        let check = check_agreement(algo, learner, data_of(algo), settings, (&states[&algo], &columns_path), scratch.path(), &mut worker)?;
        printer.note(format!(
            "{}: exid and PyTorch agree to {:.1e} over {} steps ({})",
            check.algo, check.max_relative_difference, check.steps, check.worst_statistic
        ));
        agreement.push(check);
    }

    let mut measured: BTreeMap<(Algo, i64, Side), Vec<f64>> = BTreeMap::new();
    for repeat in 0..settings.repeats {
        for &batch in &settings.batches {
            for &algo in &settings.algos {
                let seed = settings.seed + repeat as u64;
                let on = data_of(algo);
                let own = time_exid(make(algo, seed)?, &on.tensors, batch, seed, settings)?;
                measured.entry((algo, batch, Side::Exid)).or_default().push(own);
                let mut line = format!("repeat {}/{} batch {batch} {}: exid {own:.0}/s", repeat + 1, settings.repeats, algo.name());
                for side in Side::references(algo) {
                    let answer = worker.ask(serde_json::json!({
                        "op": "time", "impl": side.name(), "algo": algo.name(), "batch": batch, "seed": seed,
                        "state": states[&algo], "columns": columns_path, "actions": on.actions, "min_seconds": settings.min_seconds, "warmup": settings.warmup,
                        "data": on.reference_transitions(),
                    }))?;
                    let rate = answer["updates_per_second"].as_f64().context("the reference answered no updates_per_second")?;
                    measured.entry((algo, batch, side)).or_default().push(rate);
                    line.push_str(&format!(", {} {rate:.0}/s", side.name()));
                }
                printer.note(line);
            }
        }
    }

    let mut rates = Vec::new();
    let mut ratios = Vec::new();
    for ((algo, batch, side), values) in &measured {
        rates.push(Rates { algo: algo.name().into(), batch: *batch, side: *side, per_repeat: values.clone(), summary: Summary::of(values) });
        if *side != Side::Exid {
            let own = &measured[&(*algo, *batch, Side::Exid)];
            let paired: Vec<f64> = own.iter().zip(values).map(|(e, r)| e / r).collect();
            ratios.push(Ratio { algo: algo.name().into(), batch: *batch, reference: *side, summary: Summary::of(&paired), per_repeat: paired });
        }
    }
    let mut exid_over_cql_cost = Vec::new();
    for &batch in &settings.batches {
        if let (Some(cql), Some(exid)) = (measured.get(&(Algo::Cql, batch, Side::Exid)), measured.get(&(Algo::Exid, batch, Side::Exid))) {
            let paired: Vec<f64> = cql.iter().zip(exid).map(|(c, e)| c / e).collect();
            exid_over_cql_cost.push((batch, Summary::of(&paired)));
        }
    }
    let mut bounds = Vec::new();
    for &batch in &settings.batches {
        for &algo in settings.algos.iter().filter(|a| !a.is_continuous()) {
            let shape = UpdateShape::of(algo, spec.features.len() as i64, actions);
            bounds.push(Bound { algo: algo.name().into(), batch, updates_per_second: 1.0 / shape.matmul_seconds(batch) });
        }
    }
    let mut exid_shares = Vec::new();
    if settings.algos.contains(&Algo::Exid) {
        for &batch in &settings.batches {
            exid_shares.push(shares(make(Algo::Exid, settings.seed)?, &discrete.tensors, batch, settings.seed));
        }
    }
    Ok(LearnersBench {
        dataset: crate::paths::shown(&inputs.dataset),
        transitions: discrete.tensors.len,
        env: spec.id.clone(),
        continuous_dataset: continuous.as_ref().map(|c| (crate::paths::shown(&c.path), c.tensors.len, c.env.clone())),
        rates,
        ratios,
        exid_over_cql_cost,
        agreement,
        bounds,
        exid_shares,
        reference_versions: versions,
    })
}

fn progress(step: u64) -> Progress {
    // Unit 0: inside ExID's warm start, where the regulariser applies at every step.
    Progress { step, unit: 0, step_in_unit: step }
}

/// Updates per second of one exid learner, sampling included.
fn time_exid(mut learner: Box<dyn Learner>, data: &TensorDataset, batch: i64, seed: u64, settings: &Settings) -> Result<f64> {
    let mut rng = crate::seed::rng(seed, "bench-batches");
    let mut step = 0;
    for _ in 0..settings.warmup {
        learner.update(&data.sample(&mut rng, batch), progress(step));
        step += 1;
    }
    let started = Instant::now();
    let mut timed = 0u64;
    loop {
        let last = learner.update(&data.sample(&mut rng, batch), progress(step));
        step += 1;
        timed += 1;
        let elapsed = started.elapsed().as_secs_f64();
        if timed >= 20 && elapsed >= settings.min_seconds {
            // Read a statistic so that nothing is left pending (CPU ops run eagerly anyway).
            if let Some((_, value)) = last.first() {
                anyhow::ensure!(value.double_value(&[]).is_finite(), "a non-finite loss during the benchmark");
            }
            return Ok(timed as f64 / elapsed);
        }
    }
}

/// ExID's covered and mismatch shares over 200 batches (the regulariser's realistic load).
fn shares(mut learner: Box<dyn Learner>, data: &TensorDataset, batch: i64, seed: u64) -> Shares {
    let mut rng = crate::seed::rng(seed, "bench-batches");
    let (mut covered, mut mismatch) = (0.0, 0.0);
    let steps = 200;
    for step in 0..steps {
        let stats = learner.update(&data.sample(&mut rng, batch), progress(step));
        for (name, value) in &stats {
            match *name {
                "covered_share" => covered += value.double_value(&[]),
                "mismatch_share" => mismatch += value.double_value(&[]),
                _ => {}
            }
        }
    }
    Shares { batch, covered: covered / steps as f64, mismatch: mismatch / steps as f64 }
}

/// `check_steps` updates on the same batches by exid and by the PyTorch reference, from the
/// same weights (and the same behaviour columns); every statistic compared at every step.
#[allow(clippy::too_many_arguments)]
fn check_agreement(
    algo: Algo,
    mut learner: Box<dyn Learner>,
    on: &BenchData,
    settings: &Settings,
    (state, columns): (&Path, &Path),
    scratch: &Path,
    worker: &mut Worker,
) -> Result<Agreement> {
    let data = &on.tensors;
    let batch = settings.batches[0];
    let mut rng = crate::seed::rng(settings.seed, "bench-check");
    let indices: Vec<Tensor> = (0..settings.check_steps).map(|_| crate::nets::sample_indices(&mut rng, data.len, batch)).collect();
    let mut check: Vec<(String, Tensor)> = vec![("indices".into(), Tensor::stack(&indices, 0))];
    if algo == Algo::Rem {
        // REM's mixture weights come from its own stream: replay it for the reference.
        let mut mixtures = algos::stream_from(&learner.streams(), "mixtures")?;
        let heads = algos::rem::RemConfig::default().heads;
        let draws: Vec<f32> = (0..settings.check_steps as i64 * heads).map(|_| rand::RngExt::random::<f32>(&mut mixtures)).collect();
        check.push(("mixtures".into(), Tensor::from_slice(&draws).view([settings.check_steps as i64, heads])));
    }
    if algo == Algo::Crr {
        // CRR's baseline actions come from uniforms of its own stream: replay them too.
        let mut uniforms = algos::stream_from(&learner.streams(), "baseline_actions")?;
        let samples = algos::crr::CrrConfig::default().samples as i64;
        let draws: Vec<f32> = (0..settings.check_steps as i64 * samples * batch).map(|_| rand::RngExt::random::<f32>(&mut uniforms)).collect();
        check.push(("uniforms".into(), Tensor::from_slice(&draws).view([settings.check_steps as i64, samples, batch])));
    }
    if algo.is_continuous() {
        // Every random draw of a continuous learner comes from one of its named streams: replay
        // each from the start, in order (the reference takes them as it goes). CQL-SAC's
        // proposals are uniform f32, every other stream standard normal f64 (`nets::normal`).
        let streams = learner.streams();
        let names: Vec<String> = streams.as_object().map(|o| o.keys().cloned().collect()).unwrap_or_default();
        for name in names {
            let mut stream = algos::stream_from(&streams, &name)?;
            let count = settings.check_steps * NOISE_PER_ROW_AND_DIMENSION * batch as usize * on.actions as usize;
            let draws = if name == "proposals" {
                Tensor::from_slice(&(0..count).map(|_| rand::RngExt::random::<f32>(&mut stream)).collect::<Vec<f32>>())
            } else {
                Tensor::from_slice(&(0..count).map(|_| rand::RngExt::sample::<f64, _>(&mut stream, rand_distr::StandardNormal)).collect::<Vec<f64>>())
            };
            check.push((format!("noise.{name}"), draws));
        }
    }
    let check_path = scratch.join(format!("check-{}.npz", algo.name()));
    Tensor::write_npz(&check, &check_path)?;
    let mut own: Vec<BTreeMap<String, f64>> = Vec::new();
    for (step, index) in indices.iter().enumerate() {
        let stats = learner.update(&data.rows(index), progress(step as u64));
        own.push(stats.iter().filter(|(_, value)| value.numel() > 0).map(|(name, value)| (name.to_string(), value.double_value(&[]))).collect());
    }
    let answer = worker.ask(serde_json::json!({ "op": "check", "algo": algo.name(), "state": state, "columns": columns, "check": check_path, "actions": on.actions, "data": on.reference_transitions() }))?;
    let theirs = answer["stats"].as_array().context("the reference's check answered no stats")?;
    let (mut worst, mut worst_name) = (0.0f64, String::from("-"));
    for (step, (mine, reference)) in own.iter().zip(theirs).enumerate() {
        for (name, value) in reference.as_object().context("a stats row is not an object")? {
            let theirs = value.as_f64().context("a reference statistic is not a number")?;
            let Some(&ours) = mine.get(name) else { bail!("the reference reports {name}, which exid's {} does not", algo.name()) };
            let difference = (ours - theirs).abs() / ours.abs().max(1e-6);
            if difference > worst || worst_name == "-" {
                worst = worst.max(difference);
                worst_name = format!("{name} at step {}", step + 1);
            }
        }
    }
    Ok(Agreement { algo: algo.name().into(), steps: own.len(), max_relative_difference: worst, worst_statistic: worst_name, passed: worst <= AGREEMENT_TOLERANCE })
}

/// The matrix products of one update: networks run forward only, and forward with backward.
struct UpdateShape {
    layers: Vec<(i64, i64)>,
    outputs: i64,
    forward_only: usize,
    with_backward: usize,
}

impl UpdateShape {
    fn of(algo: Algo, inputs: i64, actions: i64) -> UpdateShape {
        let (outputs, forward_only, with_backward) = match algo {
            Algo::Dqn | Algo::Cql => (actions, 2, 1),    // online and target at s'; online at s
            Algo::Exid => (actions, 2, 1),               // as CQL (the teacher's actions are kept per row)
            Algo::Bcq => (actions, 3, 2),                // Q, imitation, target at s'; Q, imitation at s
            Algo::QrDqn => (actions * crate::algos::qrdqn::QrDqnConfig::default().quantiles, 1, 1), // target at s'
            Algo::Rem => (actions * crate::algos::rem::RemConfig::default().heads, 1, 1),           // target at s'
            Algo::Crr => (actions, 3, 2),   // Q at s for the advantage, π' and Q' at s'; π and Q at s
            Algo::Bve => (actions, 1, 1),   // target at s'; online at s
            Algo::Mce => (actions, 0, 1),   // online at s (no bootstrap)
            other => unreachable!("{} is refused before the benchmark starts", other.name()),
        };
        UpdateShape { layers: vec![(inputs, 256), (256, 256), (256, 256)], outputs, forward_only, with_backward }
    }

    /// Seconds of the update's matrix products at batch `batch`, timed in libtorch (median of 5).
    fn matmul_seconds(&self, batch: i64) -> f64 {
        let options = (Kind::Float, tch::Device::Cpu);
        let mut layers = self.layers.clone();
        layers.push((256, self.outputs));
        let weights: Vec<Tensor> = layers.iter().map(|&(i, o)| Tensor::randn([o, i], options)).collect();
        let activations: Vec<Tensor> = layers.iter().map(|&(i, _)| Tensor::randn([batch, i], options)).collect();
        let grads: Vec<Tensor> = layers.iter().map(|&(_, o)| Tensor::randn([batch, o], options)).collect();
        let forward = || {
            for (w, x) in weights.iter().zip(&activations) {
                let _ = x.mm(&w.tr());
            }
        };
        let backward = || {
            for (index, ((w, x), g)) in weights.iter().zip(&activations).zip(&grads).enumerate() {
                let _ = g.tr().mm(x); // dW
                if index > 0 {
                    let _ = g.mm(w); // dX (not needed for the input layer)
                }
            }
        };
        let once = || {
            for _ in 0..self.forward_only + self.with_backward {
                forward();
            }
            for _ in 0..self.with_backward {
                backward();
            }
        };
        let iterations = (20_000 / batch).max(20);
        for _ in 0..iterations / 4 {
            once();
        }
        let mut samples = Vec::new();
        for _ in 0..5 {
            let started = Instant::now();
            for _ in 0..iterations {
                once();
            }
            samples.push(started.elapsed().as_secs_f64() / iterations as f64);
        }
        Summary::of(&samples).median
    }
}

/// The reference worker: one JSON command per line on stdin, one JSON answer per line on stdout.
struct Worker {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
    /// The worker's stderr (import noise, d3rlpy's logs), shown only when it fails.
    stderr: tempfile::NamedTempFile,
}

impl Worker {
    fn start(python: &Path, transitions: &Path) -> Result<Worker> {
        if !python.exists() {
            bail!(crate::error::InputError(format!(
                "{}: the benchmark's Python (torch 2.13.0 and d3rlpy 2.8.1) is not set up; `scripts/bench` makes it, or pass --python",
                python.display()
            )));
        }
        let script = crate::paths::project_root().join("scripts/reference/learners_reference.py");
        let stderr = tempfile::NamedTempFile::new()?;
        let mut child = Command::new(python)
            .args(["-W", "ignore"])
            .arg(&script)
            .arg(transitions)
            .env("OMP_NUM_THREADS", "1")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(stderr.reopen()?)
            .spawn()
            .with_context(|| format!("starting {}", python.display()))?;
        let stdin = child.stdin.take().context("the worker's stdin")?;
        let stdout = BufReader::new(child.stdout.take().context("the worker's stdout")?);
        Ok(Worker { child, stdin, stdout, stderr })
    }

    fn ask(&mut self, command: serde_json::Value) -> Result<serde_json::Value> {
        writeln!(self.stdin, "{command}").context("writing to the reference worker")?;
        self.stdin.flush()?;
        let mut line = String::new();
        self.stdout.read_line(&mut line).context("reading the reference worker")?;
        if line.is_empty() {
            bail!("the reference worker exited while answering {command}:\n{}", self.stderr_tail());
        }
        let answer: serde_json::Value = serde_json::from_str(&line).with_context(|| format!("the reference worker answered {line:?}"))?;
        if let Some(error) = answer.get("error") {
            bail!("the reference worker failed on {command}: {}\n{}", error.as_str().unwrap_or_default(), self.stderr_tail());
        }
        Ok(answer)
    }

    fn stderr_tail(&self) -> String {
        let text = std::fs::read_to_string(self.stderr.path()).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(20)..].join("\n")
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The Markdown section: rates, ratios against each goal, the agreement check, the bound.
pub fn markdown(bench: &LearnersBench, settings: &Settings) -> String {
    let rate = |algo: &str, batch: i64, side: Side| bench.rates.iter().find(|r| r.algo == algo && r.batch == batch && r.side == side);
    let ratio = |algo: &str, batch: i64, side: Side| bench.ratios.iter().find(|r| r.algo == algo && r.batch == batch && r.reference == side);
    let bound = |algo: &str, batch: i64| bench.bounds.iter().find(|b| b.algo == algo && b.batch == batch);
    let verdict = |value: f64, goal: f64| if value >= goal { "met" } else { "missed" };
    let mut text = String::from("## Learner updates\n\n");
    text.push_str(&format!(
        "{} ({} transitions); updates per second, one libtorch/torch thread, each measurement a \
         fresh seeded learner timed after {} warm-up updates until {:.1} s have passed, minibatch \
         sampling included (d3rlpy's batches drawn beforehand); {} repeats alternating exid and the \
         references; medians with [min, max]; ratios paired by repeat. Networks 3×256 SELU \
         for the discrete learners. ExID runs in its warm start, the regulariser on every step.\n\n",
        bench.dataset, bench.transitions, settings.warmup, settings.min_seconds, settings.repeats
    ));
    if let Some((dataset, transitions, env)) = &bench.continuous_dataset {
        text.push_str(&format!(
            "The continuous learners (below the line) train on {dataset} ({transitions} transitions of {env}) with their \
             own networks (3×256 ReLU actors and twin critics; SCQ's and A2PR's VAEs 2×750, CPED's \
             4 coupling networks 2×256), sampling their random draws (Gaussian noise; CQL-SAC's uniform \
             proposals) as exid does (from a Rust stream) or PyTorch does (torch.randn, torch.rand). No matmul bound is computed for them.\n\n"
        ));
    }
    for &batch in &settings.batches {
        text.push_str(&format!("### Batch {batch}\n\n"));
        let goal = if batch <= 32 { 2.0 } else { 1.2 };
        text.push_str(&format!(
            "| algorithm | exid | PyTorch from Python | exid ÷ PyTorch | goal ≥ {goal} | matmul bound | exid share of bound |\n|---|---|---|---|---|---|---|\n"
        ));
        for algo in &settings.algos {
            let name = algo.name();
            let (Some(own), Some(reference), Some(paired)) = (rate(name, batch, Side::Exid), rate(name, batch, Side::Pytorch), ratio(name, batch, Side::Pytorch)) else {
                continue;
            };
            let (limit, share) = match bound(name, batch) {
                Some(b) => (format!("{:.0}", b.updates_per_second), format!("{:.0}%", 100.0 * own.summary.median / b.updates_per_second)),
                None => ("–".to_string(), "–".to_string()),
            };
            if algo.is_continuous() && !settings.algos.iter().take_while(|a| *a != algo).any(|a| a.is_continuous()) {
                text.push_str("| *continuous* | | | | | | |\n");
            }
            // The goals are the discrete learners' (the throughput issue's); none is set for the continuous ones.
            let goal_met = if algo.is_continuous() { "–" } else { verdict(paired.summary.median, goal) };
            text.push_str(&format!("| {name} | {} | {} | {} | {goal_met} | {limit} | {share} |\n", own.summary.show_rate(), reference.summary.show_rate(), paired.summary.show(2)));
        }
        text.push('\n');
        let mut others = String::new();
        for (algo, side, goal) in [("exid", Side::Authors, if batch <= 32 { 5.0 } else { 4.0 }), ("cql", Side::Authors, f64::NAN), ("cql", Side::D3rlpy, if batch <= 32 { 3.0 } else { f64::NAN }), ("bcq", Side::D3rlpy, f64::NAN)] {
            let (Some(own), Some(reference), Some(paired)) = (rate(algo, batch, Side::Exid), rate(algo, batch, side), ratio(algo, batch, side)) else {
                continue;
            };
            let label = match side {
                Side::Authors => format!("the authors' {} structure", if algo == "exid" { "ExID" } else { "CQL" }),
                _ => format!("d3rlpy Discrete{}", algo.to_uppercase()),
            };
            let goal_text = if goal.is_nan() { "–".to_string() } else { format!("≥ {goal}: {}", verdict(paired.summary.median, goal)) };
            let ours = if algo == "exid" { "ExID".to_string() } else { algo.to_uppercase() };
            others.push_str(&format!("| exid's {ours} vs {label} | {} | {} | {} | {goal_text} |\n", own.summary.show_rate(), reference.summary.show_rate(), paired.summary.show(2)));
        }
        if !others.is_empty() {
            text.push_str("| comparison | exid | reference | exid ÷ reference | goal |\n|---|---|---|---|---|\n");
            text.push_str(&others);
            text.push('\n');
        }
        if let Some((_, cost)) = bench.exid_over_cql_cost.iter().find(|(b, _)| *b == batch) {
            text.push_str(&format!(
                "ExID's update costs {} CQL updates (goal ≤ 1.3: {}).\n\n",
                cost.show(2),
                if cost.median <= 1.3 { "met" } else { "missed" }
            ));
        }
    }
    if !bench.exid_shares.is_empty() {
        text.push_str("ExID's regulariser load (mean over 200 updates from the benchmark's start): ");
        let parts: Vec<String> = bench.exid_shares.iter().map(|s| format!("batch {}: {:.1}% of states covered, {:.1}% in the mismatch set", s.batch, 100.0 * s.covered, 100.0 * s.mismatch)).collect();
        text.push_str(&parts.join("; "));
        text.push_str(".\n\n");
    }
    text.push_str(&format!(
        "### Same math\n\nexid and the PyTorch reference start from the same weights and take {} updates on the \
         same batches (batch {}; REM's mixture weights, CRR's sampling uniforms and the continuous learners' Gaussian and uniform draws \
         replayed from exid's streams, BVE's next actions and MCE's returns-to-go from the same behaviour columns); every statistic the \
         update reports is compared at every step (tolerance {AGREEMENT_TOLERANCE:.0e}, relative).\n\n\
         | algorithm | largest relative difference | where | verdict |\n|---|---|---|---|\n",
        settings.check_steps, settings.batches[0]
    ));
    for a in &bench.agreement {
        text.push_str(&format!("| {} | {:.1e} | {} | {} |\n", a.algo, a.max_relative_difference, a.worst_statistic, if a.passed { "same" } else { "DIFFERENT" }));
    }
    text.push_str(
        "\nThe matmul bound is the update's matrix products alone (forward passes, and per layer the \
         weight and input gradients of each backward), timed in libtorch at the same shapes on this \
         machine: what an update costs with zero per-operation overhead and no elementwise work.\n\n",
    );
    text.push_str(&format!("Reference side: {}.\n", bench.reference_versions));
    text
}
