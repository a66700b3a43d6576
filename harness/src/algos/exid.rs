//! ExID (Gangopadhyay et al., "ExID: Offline RL with Intuitive Expert Insights in Limited-Data
//! Settings"; arXiv 2406.07041; IEEE TAI 2025). Reference: the authors' code, sony/EXID.
//!
//! A discrete CQL critic Q_θ (see `cql`) regularised toward a teacher π_t (a network distilled from
//! domain-knowledge rules D, see `teacher`) on the batch states the rules cover, s ⊨ D:
//!
//! 1. a_s = argmax_a Q_θ(s,a) (critic), a_t = argmax_a π_t(a|s) (teacher);
//!    mismatch set M = {s ⊨ D : a_s ≠ a_t}.
//! 2. L_r = c · mean_M [Q_θ(s,a_s) − Q_θ(s,a_t)]², with Q_θ(s,a_t) a stop-gradient target
//!    (`detach_teacher_q`, the rebuttal's `.detach()`); 0 when M is empty.
//! 3. L = L_TD + α·L_CQL + λ·L_r.
//! 4. Warm start: for the first `warm_start` units L_r always applies. After it, with
//!    μ_t = mean_M Q(s,a_t) and μ_s = mean_M Q(s,a_s):
//!    - μ_t ≥ μ_s: apply L_r;
//!    - μ_t < μ_s (the critic prefers its own actions): at the first `checks_per_unit` gradient
//!      steps of every `update_every`-th unit, estimate uncertainty by MC dropout (T passes, dropout
//!      p on the critic's last hidden layer): var_s = mean_M Var_T Q(s,a_s), var_t likewise. If
//!      var_s < var_t the critic is confidently better: update the teacher on M by cross-entropy
//!      toward softmax(Q_θ(s,·)) (detached), lr `teacher_lr`, gradient norm clipped to
//!      `teacher_clip`, and skip L_r this step; otherwise apply L_r. At other steps skip L_r.
//!
//! A unit is an evaluation episode in the authors' interleaved protocol and `unit_steps` gradient
//! steps in the fair one (the training loop says which).
//!
//! Deviations and their switches (the authors' choice is the faithful setting):
//! 1. `detach_teacher_q = true` (authors' code: false, gradient into both terms);
//! 2. `regularizer_factor = 1` (authors' code: 2, i.e. 2·mean_M);
//! 3. `regularize_when_critic_prefers_own = false` (authors' code: true for MountainCar only);
//! 4. network initialisation changes with the run seed (the authors reseed inside constructors).
//! With λ = 0 the critic's updates are those of CQL bit for bit (same streams, same losses + 0).

use std::collections::BTreeMap;

use anyhow::Result;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use super::cql::{Cql, CqlConfig};
use super::teacher::Teacher;
use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::knowledge::Program;
use crate::nets::{self, adam::Adam};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ExidConfig {
    /// Critic Adam learning rate. Default 1e-3 (authors, CartPole; environments set their own).
    pub lr: f64,
    /// Discount γ. Default 0.99 (authors).
    pub gamma: f64,
    /// Gradient steps between hard target copies. Default 100 (authors).
    pub target_every: u64,
    /// CQL weight α. Default 0.1 (authors).
    pub alpha: f64,
    /// Critic hidden widths. Default [256, 256, 256] (authors).
    pub hidden: Vec<i64>,
    /// Regulariser weight λ. Default 0.5 (authors, classic control; MiniGrid 0.1).
    pub lambda: f64,
    /// Treat Q(s, a_t) as a stop-gradient target. Default true (paper, rebuttal); authors' code false.
    pub detach_teacher_q: bool,
    /// c in L_r = c·mean_M[…]². Default 1 (paper); authors' code 2.
    pub regularizer_factor: f64,
    /// Units of unconditional regularisation. Default 30 (authors; CartPole replay 40).
    pub warm_start: u64,
    /// Every this many units, check uncertainty. Default 15 (authors; CartPole replay 30).
    pub update_every: u64,
    /// Gradient steps of a checked unit that run the check. Default 2 (authors).
    pub checks_per_unit: u64,
    /// MC-dropout rate p on the critic's last hidden layer. Default 0.5 (authors).
    pub dropout: f64,
    /// MC-dropout passes T. Default 10 (authors).
    pub mc_passes: i64,
    /// Teacher learning rate tlr. Default 1e-2 (authors, CartPole; environments set their own).
    pub teacher_lr: f64,
    /// Gradient-norm clip of teacher updates. Default 1.0 (authors).
    pub teacher_clip: f64,
    /// Keep L_r on when the critic prefers its own actions. Default false; authors: MountainCar.
    pub regularize_when_critic_prefers_own: bool,
}

impl Default for ExidConfig {
    fn default() -> Self {
        ExidConfig {
            lr: 1e-3,
            gamma: 0.99,
            target_every: 100,
            alpha: 0.1,
            hidden: vec![256, 256, 256],
            lambda: 0.5,
            detach_teacher_q: true,
            regularizer_factor: 1.0,
            warm_start: 30,
            update_every: 15,
            checks_per_unit: 2,
            dropout: 0.5,
            mc_passes: 10,
            teacher_lr: 1e-2,
            teacher_clip: 1.0,
            regularize_when_critic_prefers_own: false,
        }
    }
}

impl ExidConfig {
    fn critic(&self) -> CqlConfig {
        CqlConfig { lr: self.lr, gamma: self.gamma, target_every: self.target_every, alpha: self.alpha, hidden: self.hidden.clone() }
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

/// L_r from the critic's Q(s,·) (with gradient), the coverage mask and the teacher's actions.
pub fn regularizer(q: &Tensor, covered: &Tensor, teacher_actions: &Tensor, detach_teacher_q: bool, factor: f64) -> Regularizer {
    let critic_actions = nets::greedy(&q.detach());
    let mismatch = covered.logical_and(&critic_actions.ne_tensor(teacher_actions)).to_kind(Kind::Float);
    let count = mismatch.sum(Kind::Float);
    let q_critic = nets::q_taken(q, &critic_actions);
    let q_teacher = nets::q_taken(q, teacher_actions);
    let q_teacher = if detach_teacher_q { q_teacher.detach() } else { q_teacher };
    let value = ((q_critic - q_teacher).square() * &mismatch).sum(Kind::Float) / count.clamp_min(1.0) * factor;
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

pub struct Exid {
    cql: Cql,
    rules: Program,
    teacher: Teacher,
    rows: Option<RowKnowledge>,
    teacher_optimizer: Adam,
    dropout_masks: rand_pcg::Pcg64,
    config: ExidConfig,
    teacher_updates: u64,
    events: Vec<serde_json::Value>,
}

impl Exid {
    pub fn new(mut spec: Spec, config: &ExidConfig) -> Result<Exid> {
        let Knowledge { rules, teacher } = spec
            .knowledge
            .take()
            .ok_or_else(|| crate::input_error!("exid needs domain knowledge: a teacher (--teacher DIR, made by `exid teacher`)"))?;
        let cql = Cql::new(&spec, &config.critic());
        let teacher_optimizer = Adam::new(&teacher.store, config.teacher_lr);
        Ok(Exid {
            cql,
            rules,
            teacher,
            rows: None,
            teacher_optimizer,
            dropout_masks: crate::seed::rng(spec.seed, "exid-mc-dropout"),
            config: config.clone(),
            teacher_updates: 0,
            events: Vec::new(),
        })
    }

    /// s ⊨ D and a_t for the batch, gathered from the per-row values of its dataset (made on first
    /// use and after every teacher update).
    pub fn knowledge_of(&mut self, batch: &Batch) -> (Tensor, Tensor) {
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

    /// Whether to apply L_r this step, and whether the teacher was updated instead.
    fn gate(&mut self, batch: &Batch, q: &Tensor, reg: &Regularizer, progress: Progress) -> bool {
        let c = &self.config;
        if progress.unit < c.warm_start || f64::try_from(&reg.mismatch_count).unwrap_or(0.0) == 0.0 {
            return true;
        }
        let q = q.detach();
        let mu_teacher = masked_mean(&nets::q_taken(&q, &reg.teacher_actions), &reg.mismatch);
        let mu_critic = masked_mean(&nets::q_taken(&q, &reg.critic_actions), &reg.mismatch);
        if mu_teacher >= mu_critic {
            return true;
        }
        let check_due = (progress.unit - c.warm_start) % c.update_every.max(1) == 0 && progress.step_in_unit < c.checks_per_unit;
        if !check_due {
            return c.regularize_when_critic_prefers_own;
        }
        let passes = tch::no_grad(|| self.cql.critic.net.mc_dropout(&batch.observations, c.dropout, c.mc_passes, &mut self.dropout_masks));
        let variance = |actions: &Tensor| {
            let chosen = passes.gather(2, &actions.view([1, -1, 1]).expand([c.mc_passes, -1, 1], false), false).squeeze_dim(2);
            masked_mean(&chosen.var_dim([0].as_slice(), true, false), &reg.mismatch)
        };
        let (var_critic, var_teacher) = (variance(&reg.critic_actions), variance(&reg.teacher_actions));
        if var_critic >= var_teacher {
            return true;
        }
        // The critic is better and confident: distil its Boltzmann policy into the teacher on M.
        let target = q.softmax(1, Kind::Float);
        let log_teacher = self.teacher.forward(&batch.observations).log_softmax(1, Kind::Float);
        let per_state = -(target * log_teacher).sum_dim_intlist([1].as_slice(), false, Kind::Float);
        let loss = (per_state * &reg.mismatch).sum(Kind::Float) / reg.mismatch.sum(Kind::Float).clamp_min(1.0);
        self.teacher_optimizer.zero_grad();
        loss.backward();
        self.teacher_optimizer.clip_grad_norm(c.teacher_clip);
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
}

impl Learner for Exid {
    fn update(&mut self, batch: &Batch, progress: Progress) -> Stats {
        let terms = self.cql.terms(batch);
        let (covered, teacher_actions) = self.knowledge_of(batch);
        let reg = regularizer(&terms.q, &covered, &teacher_actions, self.config.detach_teacher_q, self.config.regularizer_factor);
        let apply = self.gate(batch, &terms.q, &reg, progress);
        let mut loss = self.cql.loss(&terms);
        if apply {
            loss = loss + &reg.value * self.config.lambda;
        }
        self.cql.critic.step(&loss);
        let mut stats = Cql::stats(&terms, batch);
        stats.push(("regularizer", reg.value.detach()));
        stats.push(("regularizer_applied", Tensor::from(if apply { 1.0f32 } else { 0.0 })));
        stats.push(("covered_share", covered.to_kind(Kind::Float).mean(Kind::Float)));
        stats.push(("mismatch_share", reg.mismatch.mean(Kind::Float)));
        stats.push(("teacher_updates", Tensor::from(self.teacher_updates as f32)));
        stats
    }

    fn action_scores(&self, states: &Tensor) -> Tensor {
        self.cql.critic.q(states)
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        let mut state = self.cql.critic.state("critic");
        state.extend(super::store_state("teacher", &self.teacher.store));
        state.extend(super::optimizer_state("teacher.adam", &self.teacher_optimizer));
        state.push(("exid.teacher_updates".into(), Tensor::from(self.teacher_updates as i64)));
        state
    }

    fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        self.rows = None; // the teacher's weights are replaced
        self.cql.critic.load_state("critic", state)?;
        super::load_store("teacher", &mut self.teacher.store, state)?;
        super::load_optimizer("teacher.adam", &mut self.teacher_optimizer, state)?;
        let count = state.get("exid.teacher_updates").ok_or_else(|| anyhow::anyhow!("the checkpoint lacks exid.teacher_updates"))?;
        self.teacher_updates = i64::try_from(count)? as u64;
        Ok(())
    }

    fn streams(&self) -> serde_json::Value {
        serde_json::json!({ "dropout_masks": super::stream_json(&self.dropout_masks) })
    }

    fn load_streams(&mut self, streams: &serde_json::Value) -> Result<()> {
        self.dropout_masks = super::stream_from(streams, "dropout_masks")?;
        Ok(())
    }

    fn take_events(&mut self) -> Vec<serde_json::Value> {
        std::mem::take(&mut self.events)
    }
}
