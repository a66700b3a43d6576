//! ExID (Gangopadhyay et al., "ExID: Offline RL with Intuitive Expert Insights in Limited-Data
//! Settings"; arXiv 2406.07041; IEEE TAI 2025). Reference: the authors' code, sony/EXID.
//!
//! A discrete CQL critic Q_θ (see `cql`) regularised toward a teacher π_t (a network distilled from
//! domain-knowledge rules D, see `teacher`) on the batch states the rules cover, s ⊨ D:
//!
//! 1. a_s = argmax_a Q_θ(s,a) (critic), a_t = argmax_a π_t(a|s) (teacher);
//!    mismatch set M = {s ⊨ D : a_s ≠ a_t}.
//! 2. L_r = c · mean_M [Q_θ(s,a_s) − Q̂(s,a_t)]², 0 when M is empty, in one of three forms
//!    (`form`, see [`Form`]): what Q̂ is and c.
//! 3. L = L_TD + α·L_CQL + λ·L_r.
//! 4. Warm start: for the first `warm_start` units L_r always applies. After it, with
//!    μ_t = mean_M Q(s,a_t) and μ_s = mean_M Q(s,a_s):
//!    - μ_t ≥ μ_s: apply L_r;
//!    - μ_t < μ_s (the critic prefers its own actions): at the first `checks_per_unit` gradient
//!      steps of every `update_every`-th unit, estimate uncertainty by MC dropout (T passes, dropout
//!      p on the critic's last hidden layer): var_s = mean_M Var_T Q(s,a_s), var_t likewise. If
//!      var_s < var_t the critic is confidently better: update the teacher on M by cross-entropy
//!      toward softmax(Q_θ(s,·)) (detached), lr `teacher_lr`, gradient norm clipped to
//!      `teacher_clip`, and skip L_r this step; otherwise apply L_r. At other steps skip L_r
//!      (the authors', the default) or, with `regularize_when_critic_prefers_own`, apply it.
//!
//!    The decision is `gate.rs`'s, shared with the continuous ExID.
//!
//! The mean-Q test of step 4 cannot pass: a_s is the argmax of the very Q it averages, so on M
//! μ_t < μ_s always. With the authors' setting (`regularize_when_critic_prefers_own = false`) L_r
//! is therefore applied after the warm start only at the MC-dropout check steps (at most
//! `checks_per_unit` of every `update_every`-th unit), in the authors' code as here; every run
//! logs the share of steps that applied L_r (`regularizer_applied`) and the count of checks
//! (`mc_checks`) so that this is visible. The gate is kept as the authors wrote it; the setting
//! that keeps L_r on is a named switch (deviation 2).
//!
//! A unit is an evaluation episode in the authors' interleaved protocol and `unit_steps` gradient
//! steps in the fair one (the training loop says which).
//!
//! Seeds pack (`ExidPack`, the fair protocol's `--seeds` and sweeps): one stacked critic, and per
//! seed a `Guide` (rules, teacher, gate, MC-dropout stream, counters) deciding on its slice of Q.
//!
//! Deviations and their switches (the authors' choice is the faithful setting):
//! 1. `form = "code"` by default, the authors' released code rather than the paper's rebuttal
//!    (`"paper"`), which diverges; exid's target-network form is `"target"`. The ablation suite's
//!    fair protocol (`results/ablation/`, 7 environments × 5 seeds) chose it: `code` never
//!    diverged and is the only form never resolved below CQL (above it on Acrobot); `target`
//!    never diverged, is above CQL on highway-env and below it on CartPole; `paper` diverged on
//!    every seed of 4 of the 7 (see [`Form`]);
//! 2. `regularize_when_critic_prefers_own = false` (authors' code: true for MountainCar only).
//!    Set true, L_r stays on after the warm start except at the checks where the critic is
//!    confidently better: the ablation's part 3 (`results/ablation/gate-kept-on/`, fair protocol,
//!    7 environments × 5 seeds) found it beats CQL on Acrobot (+343.1 [+236.2, +402.1]),
//!    LunarLander (+149.6 [+68.9, +232.4]) and Dynamic-Obstacles (+0.42 [+0.17, +0.69]), where
//!    the authors' gate beats it on Acrobot only, and falls below it on highway-env (−4.2 [−7.1,
//!    −1.4]), whose rules' teacher alone is worse than random; normalised IQM 0.824 [0.696,
//!    0.936] against the authors' gate's 0.673 and CQL's 0.631. It is not the default because it
//!    is less stable: on the quick suite's CartPole data (shipped settings, 10,000 steps, seeds
//!    1, 42, 76, 7, 123) one seed's q_mean reaches 106 at the last step and is still climbing
//!    (45 at step 7,500; largest |Q| 177; TD loss 16 times its value at step 7,500), past the
//!    data's largest discounted return (100), where the authors' gate keeps every seed's under
//!    58, largest |Q| 68 (`exid train --algo exid --seeds 1,42,76,7,123` on the quick suite's data).
//!    Run on to 20,000 steps (`--seed 76 --steps 20000`) that seed diverges: flagged at step
//!    14,000 (largest |Q| 1,216 past the bound of 1,000), q_mean 4.5·10⁵ at step 20,000; with the
//!    authors' gate it stays at 69.5 (largest |Q| 83) and returns 311.8. Part 3's runs had 10,000
//!    steps; budgets beyond it may diverge there too;
//! 3. network initialisation changes with the run seed (the authors reseed inside constructors).
//!
//! With λ = 0 the critic's updates are those of CQL bit for bit (same streams, same losses + 0).

use std::borrow::Borrow;
use std::collections::BTreeMap;

use anyhow::Result;
use serde::{Deserialize, Serialize};
use tch::nn::Module;
use tch::{Kind, Tensor};

use super::gate::{self, GateConfig};
use super::cql::{Cql, CqlConfig, CqlTerms};
use super::pack::{self, Pack, Stack};
use super::teacher::Teacher;
use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::knowledge::Program;
use crate::nets::stack::StackedMlp;
use crate::nets::{self, adam::Adam};

/// What the regulariser pulls Q_θ(s,a_s) toward, and its factor c. First measured on the quick
/// suite's reduced CartPole replay data (`exid reproduce --suite quick`, λ 0.5, 10,000 steps; CQL
/// on the same data: q_mean 52–54 at step 8,500, final returns 15, 111, 43); then by the ablation
/// suite's fair protocol on the seven discrete environments (`results/ablation/`, 5 seeds, ExID −
/// CQL with 95% CIs):
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Form {
    /// The paper's rebuttal ("treating it as stable target and only Q(s,a_s) is adjusted"):
    /// Q̂ = Q_θ(s,a_t) with a stop-gradient, c = 1. Diverged on 3 of 3 seeds by step 500 (q_mean
    /// −2·10⁵ to −8·10⁵, then −10⁸): only Q(s,a_s) is pushed down, the shared network drags
    /// Q(s,a_t) down almost as fast, and the bootstrap carries the lower values on. Ablation:
    /// diverged on 5 of 5 seeds on CartPole, Acrobot, LunarLander and highway-env.
    Paper,
    /// The authors' released code: Q̂ = Q_θ(s,a_t) with its gradient, c = 2 (the gap closes from
    /// both ends, so it cannot run away one-sidedly). The default: q_mean 50–52 at step 8,500 on
    /// 5 of 5 seeds, like CQL's, never near the data's largest discounted return (100). Ablation:
    /// no divergence; above CQL on Acrobot (+170.6 [+12.9, +289.4]), below it nowhere.
    Code,
    /// exid's: Q̂ = Q_target(s,a_t), the target network's value, a fixed point between hard copies
    /// as TD's own target is; c = 1. Not diverged by the 10× bound, but its values overshoot the
    /// largest discounted return the data allows (q_mean 393 and 130 at step 8,500 on 2 of 3
    /// seeds), and its returns spread widely (380, 53, 9). Ablation: no divergence; above CQL on
    /// highway-env (+4.3 [+2.0, +6.7]), below it on CartPole (−178.6 [−324, −50]).
    Target,
}

/// Unknown fields are refused by `algos::parse_config` (serde cannot deny them past `flatten`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct ExidConfig {
    /// The CQL critic's settings, written flat beside ExID's own (`lr`, `gamma`, `target_every`,
    /// `alpha`, `hidden`); CQL's defaults are the authors' (CartPole; environments set their own).
    #[serde(flatten)]
    pub critic: CqlConfig,
    /// Regulariser weight λ. Default 0.5 (authors, classic control; MiniGrid 0.1).
    pub lambda: f64,
    /// The regulariser's form (see [`Form`]). Default `code` (the authors' code; stable where `paper` diverges).
    pub form: Form,
    /// The gate's schedule, MC-dropout check and teacher refinement (`gate.rs`), written flat;
    /// defaults the authors' (teacher lr 1e-2, CartPole; environments set their own).
    #[serde(flatten)]
    pub gate: GateConfig,
}

impl Default for ExidConfig {
    fn default() -> Self {
        ExidConfig { critic: CqlConfig::default(), lambda: 0.5, form: Form::Code, gate: GateConfig::authors() }
    }
}

/// The domain knowledge ExID is given: the rules (for coverage) and the teacher distilled from them.
pub struct Knowledge {
    pub rules: Program,
    pub teacher: Teacher,
}

/// The regulariser's pieces on one batch.
pub struct Regularizer {
    /// c · mean_M [Q(s,a_s) − Q(s,a_t)]² (0 when M is empty), with gradient.
    pub value: Tensor,
    /// f32 [B]: 1 on the mismatch set M.
    pub mismatch: Tensor,
    pub mismatch_count: Tensor,
    pub critic_actions: Tensor,
    pub teacher_actions: Tensor,
}

impl Form {
    /// c in L_r = c·mean_M[…]².
    pub fn factor(self) -> f64 {
        match self {
            Form::Code => 2.0,
            Form::Paper | Form::Target => 1.0,
        }
    }
}

/// L_r from the critic's Q_θ(s,·) (with gradient), the target network's Q_target(s,·) (used by
/// the `target` form), the coverage mask and the teacher's actions.
pub fn regularizer(q: &Tensor, q_target: &Tensor, covered: &Tensor, teacher_actions: &Tensor, form: Form) -> Regularizer {
    let critic_actions = nets::greedy(&q.detach());
    let mismatch = covered.logical_and(&critic_actions.ne_tensor(teacher_actions)).to_kind(Kind::Float);
    let count = mismatch.sum(Kind::Float);
    let q_critic = nets::q_taken(q, &critic_actions);
    let q_teacher = match form {
        Form::Paper => nets::q_taken(q, teacher_actions).detach(),
        Form::Code => nets::q_taken(q, teacher_actions),
        Form::Target => nets::q_taken(&q_target.detach(), teacher_actions),
    };
    let value = ((q_critic - q_teacher).square() * &mismatch).sum(Kind::Float) / count.clamp_min(1.0) * form.factor();
    Regularizer { value, mismatch, mismatch_count: count, critic_actions, teacher_actions: teacher_actions.shallow_clone() }
}

/// mean over the mask of `values` (0 for an empty mask).
pub(crate) fn masked_mean(values: &Tensor, mask: &Tensor) -> f64 {
    f64::try_from((values * mask).sum(Kind::Float) / mask.sum(Kind::Float).clamp_min(1.0)).unwrap_or(f64::NAN)
}

/// The coverage and the teacher's action of every row of the dataset batches come from: the
/// rules never change and the teacher only at its updates, so an update gathers both by row
/// instead of evaluating the rules and running the teacher on every batch.
struct RowKnowledge {
    source: Tensor,
    covered: Tensor,
    teacher_actions: Tensor,
}

/// ExID's side of one seed beside its critic: the rules, the teacher and its refinements, the
/// gate's MC-dropout stream and counters. A stack of seeds (`ExidPack`) keeps one per seed.
struct Guide {
    rules: Program,
    teacher: Teacher,
    rows: Option<RowKnowledge>,
    teacher_optimizer: Adam,
    dropout_masks: rand_pcg::Pcg64,
    config: ExidConfig,
    teacher_updates: u64,
    /// Steps that applied L_r, and MC-dropout checks run (see the module header on the gate).
    regularized_steps: u64,
    mc_checks: u64,
    events: Vec<serde_json::Value>,
}

/// One step's regulariser and the gate's decision on it.
struct Regularized {
    reg: Regularizer,
    covered: Tensor,
    apply: bool,
}

impl Guide {
    /// s ⊨ D and a_t for the batch, gathered from the per-row values of its dataset (made on first
    /// use and after every teacher update).
    fn knowledge_of(&mut self, batch: &Batch) -> (Tensor, Tensor) {
        let fresh = self.rows.as_ref().is_some_and(|rows| rows.source.data_ptr() == batch.source.data_ptr());
        if !fresh {
            let source = batch.source.shallow_clone();
            let covered = self.rules.evaluate(&source).covered;
            let teacher_actions = tch::no_grad(|| {
                let chunks: Vec<Tensor> = source.split(16_384, 0).iter().map(|chunk| nets::greedy(&self.teacher.forward(chunk))).collect();
                Tensor::cat(&chunks, 0)
            });
            self.rows = Some(RowKnowledge { source, covered, teacher_actions });
        }
        let rows = self.rows.as_ref().expect("made above");
        (rows.covered.index_select(0, &batch.index), rows.teacher_actions.index_select(0, &batch.index))
    }

    /// L_r on the batch from the critic's Q_θ(s,·) `q` (with gradient; `q_target`: the target
    /// network's, for the `target` form), and whether to apply it this step (the gate; `critic`
    /// gives the network its MC-dropout check runs, asked for only when a check runs).
    fn regularize<C: Borrow<nets::Mlp>>(&mut self, batch: &Batch, q: &Tensor, q_target: &Tensor, critic: impl FnOnce() -> C, progress: Progress) -> Regularized {
        let (covered, teacher_actions) = self.knowledge_of(batch);
        let reg = regularizer(q, q_target, &covered, &teacher_actions, self.config.form);
        let apply = self.gate(batch, q, &reg, critic, progress);
        self.regularized_steps += apply as u64;
        Regularized { reg, covered, apply }
    }

    /// Whether to apply L_r this step, and whether the teacher was updated instead.
    fn gate<C: Borrow<nets::Mlp>>(&mut self, batch: &Batch, q: &Tensor, reg: &Regularizer, critic: impl FnOnce() -> C, progress: Progress) -> bool {
        let c = &self.config;
        let mismatch_count = f64::try_from(&reg.mismatch_count).unwrap_or(0.0);
        let q = q.detach();
        let means = || (masked_mean(&nets::q_taken(&q, &reg.critic_actions), &reg.mismatch), masked_mean(&nets::q_taken(&q, &reg.teacher_actions), &reg.mismatch));
        let (mu_critic, mu_teacher) = match gate::before_check(&c.gate, progress, mismatch_count, means) {
            gate::Before::Decided(apply) => return apply,
            gate::Before::Check { mu_critic, mu_teacher } => (mu_critic, mu_teacher),
        };
        self.mc_checks += 1;
        let passes = tch::no_grad(|| critic().borrow().mc_dropout(&batch.observations, c.gate.dropout, c.gate.mc_passes, &mut self.dropout_masks));
        let variance = |actions: &Tensor| {
            let chosen = passes.gather(2, &actions.view([1, -1, 1]).expand([c.gate.mc_passes, -1, 1], false), false).squeeze_dim(2);
            masked_mean(&chosen.var_dim([0].as_slice(), true, false), &reg.mismatch)
        };
        let (var_critic, var_teacher) = (variance(&reg.critic_actions), variance(&reg.teacher_actions));
        if gate::after_check(var_critic, var_teacher) {
            return true;
        }
        // The critic is better and confident: distil its Boltzmann policy into the teacher on M.
        let target = q.softmax(1, Kind::Float);
        let log_teacher = self.teacher.forward(&batch.observations).log_softmax(1, Kind::Float);
        let per_state = -(target * log_teacher).sum_dim_intlist([1].as_slice(), false, Kind::Float);
        let loss = (per_state * &reg.mismatch).sum(Kind::Float) / reg.mismatch.sum(Kind::Float).clamp_min(1.0);
        self.teacher_optimizer.zero_grad();
        loss.backward();
        self.teacher_optimizer.clip_grad_norm(c.gate.teacher_clip);
        self.teacher_optimizer.step();
        self.teacher_updates += 1;
        self.rows = None; // the teacher's actions changed
        self.events.push(serde_json::json!({
            "event": "teacher_update", "step": progress.step, "unit": progress.unit,
            "mismatch": f64::try_from(&reg.mismatch_count).unwrap_or(f64::NAN),
            "mu_critic": mu_critic, "mu_teacher": mu_teacher, "var_critic": var_critic, "var_teacher": var_teacher,
            "teacher_loss": loss.double_value(&[]),
        }));
        false
    }

    /// ExID's statistics of a step, after the critic's.
    fn stats(&self, step: &Regularized) -> Stats {
        vec![
            ("regularizer", step.reg.value.detach()),
            ("regularizer_applied", Tensor::from(if step.apply { 1.0f32 } else { 0.0 })),
            ("covered_share", step.covered.to_kind(Kind::Float).mean(Kind::Float)),
            ("mismatch_share", step.reg.mismatch.mean(Kind::Float)),
            ("teacher_updates", Tensor::from(self.teacher_updates as f32)),
            ("mc_checks", Tensor::from(self.mc_checks as f32)),
        ]
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        vec![("teacher_updates", self.teacher_updates), ("regularized_steps", self.regularized_steps), ("mc_checks", self.mc_checks)]
    }
}

pub struct Exid {
    cql: Cql,
    guide: Guide,
}

impl Exid {
    pub fn new(mut spec: Spec, config: &ExidConfig) -> Result<Exid> {
        let Knowledge { rules, teacher } = spec
            .knowledge
            .take()
            .ok_or_else(|| crate::input_error!("exid needs domain knowledge: a teacher (--teacher DIR, made by `exid teacher`)"))?;
        let cql = Cql::new(&spec, &config.critic);
        let teacher_optimizer = Adam::new(&teacher.store, config.gate.teacher_lr);
        let guide = Guide {
            rules,
            teacher,
            rows: None,
            teacher_optimizer,
            dropout_masks: crate::seed::rng(spec.seed, "exid-mc-dropout"),
            config: config.clone(),
            teacher_updates: 0,
            regularized_steps: 0,
            mc_checks: 0,
            events: Vec::new(),
        };
        Ok(Exid { cql, guide })
    }

    /// s ⊨ D and a_t for the batch (see `Guide::knowledge_of`).
    pub fn knowledge_of(&mut self, batch: &Batch) -> (Tensor, Tensor) {
        self.guide.knowledge_of(batch)
    }

    /// Q_target(s,·) where the form needs it (`target`), else an empty tensor.
    fn target_q<N: Module>(form: Form, critic: &super::dqn::QCritic<N>, observations: &Tensor) -> Tensor {
        match form {
            Form::Target => tch::no_grad(|| critic.target.forward(observations)),
            Form::Paper | Form::Code => Tensor::empty([0], (Kind::Float, tch::Device::Cpu)),
        }
    }
}

/// K seeds of ExID as one pack: their critics stacked (one batched CQL update for all, `cql`'s
/// stack), their guides (rules, teachers and refinements, gates, MC-dropout streams, counters,
/// events) each its own, in the member learner of its seed. Seed k's regulariser is computed on
/// its slice of the stack's Q(s,·) and enters the summed loss only when its own gate applies it,
/// so the other seeds' gradients never see it: every seed computes the bits it computes alone
/// (`tests/pack.rs`). Its MC-dropout checks run on a view of its slice of the stacked critic.
pub struct ExidPack {
    /// The seeds' learners; the stack holds their critics (their guides stay in them).
    seeds: pack::Members<Exid>,
    critic: Cql<StackedMlp>,
}

impl ExidPack {
    /// The pack of `members` (each built as its seed's single run builds it).
    pub fn new(members: Vec<Exid>) -> Result<ExidPack> {
        let seeds = pack::Members::new(members)?;
        let critic = seeds.first().cql.stacked(seeds.count() as i64);
        let mut pack = ExidPack { seeds, critic };
        pack.restack()?;
        Ok(pack)
    }
}

impl pack::Member for Exid {
    fn stacked_part(&self) -> &dyn Learner {
        &self.cql
    }

    fn stacked_part_mut(&mut self) -> &mut dyn Learner {
        &mut self.cql
    }
}

impl Pack for ExidPack {
    fn len(&self) -> usize {
        self.seeds.count()
    }

    fn update(&mut self, batches: &[Batch], progress: Progress) -> Vec<Stats> {
        let batch = pack::stack_batches(batches);
        let terms = self.critic.terms(&batch);
        let (form, lambda) = (self.seeds.first().guide.config.form, self.seeds.first().guide.config.lambda);
        let q_target = Exid::target_q(form, &self.critic.critic, &batch.observations);
        let net = &self.critic.critic.net;
        let steps: Vec<Regularized> = (self.seeds.members.iter_mut().zip(batches).enumerate())
            .map(|(k, (member, batch))| member.guide.regularize(batch, &terms.q.get(k as i64), &pack::seed_value(&q_target, k), || net.member(k as i64), progress))
            .collect();
        // The seeds' losses summed (each seed's slice of the gradient is its own loss's), with
        // L_r only for the seeds whose gate applies it, in the order a single run adds it.
        let mut loss = self.critic.loss(&terms).sum(Kind::Float);
        for step in steps.iter().filter(|step| step.apply) {
            loss = loss + &step.reg.value * lambda;
        }
        self.critic.critic.step(&loss);
        self.seeds.behind();
        let critic_stats = super::cql::stats(&terms, &batch);
        (steps.iter().zip(&self.seeds.members).enumerate())
            .map(|(k, (step, member))| {
                let mut stats: Stats = critic_stats.iter().map(|(name, value)| (*name, pack::seed_value(value, k))).collect();
                stats.extend(member.guide.stats(step));
                stats
            })
            .collect()
    }

    fn member(&mut self, k: usize) -> Result<&mut dyn Learner> {
        Ok(self.seeds.current(k, &self.critic)?)
    }

    fn restack(&mut self) -> Result<()> {
        self.seeds.restack(&mut self.critic)
    }

    fn take_events(&mut self, k: usize) -> Vec<serde_json::Value> {
        std::mem::take(&mut self.seeds.members[k].guide.events)
    }

    fn greedy_actions(&mut self, states: &Tensor) -> Result<Tensor> {
        Ok(nets::greedy(&self.critic.critic.q(states)))
    }
}

impl Learner for Exid {
    fn update(&mut self, batch: &Batch, progress: Progress) -> Stats {
        let terms: CqlTerms = self.cql.terms(batch);
        let q_target = Exid::target_q(self.guide.config.form, &self.cql.critic, &batch.observations);
        let step = self.guide.regularize(batch, &terms.q, &q_target, || &self.cql.critic.net, progress);
        let mut loss = self.cql.loss(&terms);
        if step.apply {
            loss = loss + &step.reg.value * self.guide.config.lambda;
        }
        self.cql.critic.step(&loss);
        let mut stats = super::cql::stats(&terms, batch);
        stats.extend(self.guide.stats(&step));
        stats
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        self.guide.counters()
    }

    fn action_scores(&self, states: &Tensor) -> Tensor {
        self.cql.critic.q(states)
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        let mut state = self.cql.critic.state("critic");
        state.extend(super::trained_state("teacher", &self.guide.teacher.store, &self.guide.teacher_optimizer));
        for (name, count) in self.counters() {
            state.push(super::count_state(&format!("exid.{name}"), count));
        }
        state
    }

    fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        let guide = &mut self.guide;
        guide.rows = None; // the teacher's weights are replaced
        self.cql.critic.load_state("critic", state)?;
        super::load_trained("teacher", &mut guide.teacher.store, &mut guide.teacher_optimizer, state)?;
        guide.teacher_updates = super::load_count("exid.teacher_updates", state)?;
        guide.regularized_steps = super::load_count("exid.regularized_steps", state)?;
        guide.mc_checks = super::load_count("exid.mc_checks", state)?;
        Ok(())
    }

    fn streams(&self) -> serde_json::Value {
        serde_json::json!({ "dropout_masks": super::stream_json(&self.guide.dropout_masks) })
    }

    fn load_streams(&mut self, streams: &serde_json::Value) -> Result<()> {
        self.guide.dropout_masks = super::stream_from(streams, "dropout_masks")?;
        Ok(())
    }

    fn take_events(&mut self) -> Vec<serde_json::Value> {
        std::mem::take(&mut self.guide.events)
    }
}
