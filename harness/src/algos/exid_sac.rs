//! Continuous ExID (the actor-critic extension of Gangopadhyay et al., IEEE TAI 2025, §"continuous
//! actions"; paper Eqs. 4 and 7): CQL-SAC (see `cql_sac`) with the knowledge regulariser on the
//! batch states the rules cover, s ⊨ D, and a teacher actor π_t distilled from continuous rules.
//!
//! 1. a_π = tanh(μ(s)) (the actor's deterministic action), a_t = π_t(s) clamped to the action box;
//!    both in [−1, 1]^d. Mismatch set M = {s ⊨ D : max_i |a_π,i − a_t,i| > `tolerance`}.
//! 2. L_r = c · mean_M Σ_k [Q_k(s, a_π) − Q_k(s, a_t)]², Q_k(s, a_t) a stop-gradient target
//!    (`detach_teacher_q`), 0 when M is empty.
//! 3. Critic loss L_CQL-SAC + λ·L_r; the actor's and temperature's steps are CQL-SAC's.
//! 4. The gate of the discrete ExID (see `exid`): warm start; then with μ_t = mean_M min_k Q(s,a_t)
//!    and μ_s = mean_M min_k Q(s,a_π): μ_t ≥ μ_s → apply L_r; else at the unit's first
//!    `checks_per_unit` steps every `update_every` units, MC dropout on Q₁'s last hidden layer:
//!    if Var_T Q₁(s,a_π) < Var_T Q₁(s,a_t) on M, update the teacher toward the actor on M (Eq. 7,
//!    here a squared error in action space, since both policies are deterministic at evaluation)
//!    and skip L_r; otherwise apply it. Outside the check steps L_r is skipped, or applied with
//!    `regularize_when_critic_prefers_own`, as in the discrete ExID: the decision is `gate.rs`'s.
//!
//! With λ = 0 the critic and actor updates are CQL-SAC's bit for bit (the regulariser draws no
//! random numbers from CQL-SAC's streams).
//!
//! Unlike the discrete gate's, the mean-Q test can pass here (a_π is the actor's action, not an
//! argmax of Q). Every run counts, as the discrete ExID does, the steps that applied L_r
//! (`regularized_steps`, final.json's counters; `regularizer_applied` per log interval) and the
//! MC-dropout checks (`mc_checks`).
//!
//! Seeds pack (`ExidSacPack`, the fair protocol's `--seeds` and sweeps): one stacked CQL-SAC, and
//! per seed a `Guide` (rules, teacher, gate, MC-dropout stream, counters) deciding on its slices.

use std::collections::BTreeMap;

use anyhow::Result;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use super::cql_sac::{CqlSac, CqlSacConfig};
use super::exid::masked_mean;
use super::gate::{self, GateConfig};
use super::pack::{self, Pack, Stack};
use super::sac::Space;
use super::teacher::Teacher;
use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::knowledge::Program;
use crate::nets::Mlp;
use crate::nets::adam::Adam;
use crate::nets::stack::StackedMlp;

/// Unknown fields are refused by `algos::parse_config` (serde cannot deny them past `flatten`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct ExidSacConfig {
    /// The CQL-SAC base (its defaults).
    pub base: CqlSacConfig,
    /// Regulariser weight λ. Default 0.5 (the discrete classic-control setting).
    pub lambda: f64,
    /// Treat Q(s, a_t) as a stop-gradient target. Default true (the form the authors' rebuttal
    /// states; the discrete learner's default is now their code's form, see `exid.rs`).
    pub detach_teacher_q: bool,
    /// c in L_r. Default 1.
    pub regularizer_factor: f64,
    /// Disagreement (in [−1, 1] units, per dimension) that puts a covered state in M. Default 0.1
    /// (5% of the learner's action box; `exid teacher` states its agreement within 5% of the range
    /// its data's actions span, the box less its margins).
    pub tolerance: f64,
    /// The gate's schedule, MC-dropout check and teacher refinement (`gate.rs`), written flat;
    /// defaults the authors' discrete ones but the teacher's learning rate, 1e-4.
    #[serde(flatten)]
    pub gate: GateConfig,
}

impl Default for ExidSacConfig {
    fn default() -> Self {
        ExidSacConfig {
            base: CqlSacConfig::default(),
            lambda: 0.5,
            detach_teacher_q: true,
            regularizer_factor: 1.0,
            tolerance: 0.1,
            gate: GateConfig { teacher_lr: 1e-4, ..GateConfig::authors() },
        }
    }
}

/// ExID's side of one seed beside its CQL-SAC: the rules, the teacher and its refinements, the
/// gate's MC-dropout stream and counters. A pack of seeds (`ExidSacPack`) keeps one per seed.
struct Guide {
    rules: Program,
    teacher: Teacher,
    teacher_optimizer: Adam,
    dropout_masks: rand_pcg::Pcg64,
    config: ExidSacConfig,
    teacher_updates: u64,
    /// Steps that applied L_r, and MC-dropout checks run (as the discrete ExID's, see `exid`).
    regularized_steps: u64,
    mc_checks: u64,
    events: Vec<serde_json::Value>,
}

/// One seed's step beside the critic's: M's indicator and share of covered states, L_r, and
/// whether the gate applies it.
struct Regularized {
    covered: Tensor,
    mismatch: Tensor,
    value: Tensor,
    apply: bool,
}

/// The forwards of one seed's update that the regulariser and the gate read: standardised states,
/// a_π and a_t in [−1, 1], and the twin critics' values at both (with gradient where L_r needs it).
struct Forwards<'a> {
    states: &'a Tensor,
    policy: &'a Tensor,
    taught: &'a Tensor,
    q_policy: (&'a Tensor, &'a Tensor),
    q_teacher: (&'a Tensor, &'a Tensor),
}

impl Guide {
    fn teacher_unit(&self, space: &Space, observations: &Tensor) -> Tensor {
        space.to_unit(&self.teacher.forward(observations))
    }

    /// L_r on the seed's batch and the gate's decision (`q1`: the seed's first critic, for the
    /// MC-dropout check; `space`: the action box).
    fn regularize(&mut self, batch: &Batch, covered: Tensor, f: Forwards, q1: &Mlp, space: &Space, progress: Progress) -> Regularized {
        let disagree = (f.policy - f.taught).abs().amax([1], false).gt(self.config.tolerance).to_kind(Kind::Float);
        let mismatch = &covered * disagree;
        let (t1, t2) = if self.config.detach_teacher_q { (f.q_teacher.0.detach(), f.q_teacher.1.detach()) } else { (f.q_teacher.0.shallow_clone(), f.q_teacher.1.shallow_clone()) };
        let q_policy = f.q_policy.0.minimum(f.q_policy.1).detach();
        let q_teacher = t1.minimum(&t2).detach();
        let value = regularizer(f.q_policy, (&t1, &t2), &mismatch, self.config.regularizer_factor);
        let apply = self.gate(batch, f.states, (f.policy, &q_policy), (f.taught, &q_teacher), &mismatch, q1, space, progress);
        self.regularized_steps += apply as u64;
        Regularized { covered, mismatch, value, apply }
    }

    /// Whether to apply L_r this step (false when the teacher was updated instead, or skipped).
    /// `q_policy` and `q_teacher`: min_k Q_k(s, a_π) and min_k Q_k(s, a_t) of the update's own
    /// forwards, detached.
    #[allow(clippy::too_many_arguments)]
    fn gate(&mut self, batch: &Batch, states: &Tensor, (policy, q_policy): (&Tensor, &Tensor), (taught, q_teacher): (&Tensor, &Tensor), mismatch: &Tensor, q1: &Mlp, space: &Space, progress: Progress) -> bool {
        let c = &self.config;
        let count = f64::try_from(mismatch.sum(Kind::Float)).unwrap_or(0.0);
        let means = || (masked_mean(q_policy, mismatch), masked_mean(q_teacher, mismatch));
        let (mu_critic, mu_teacher) = match gate::before_check(&c.gate, progress, count, means) {
            gate::Before::Decided(apply) => return apply,
            gate::Before::Check { mu_critic, mu_teacher } => (mu_critic, mu_teacher),
        };
        self.mc_checks += 1;
        let variance = |actions: &Tensor, rng: &mut rand_pcg::Pcg64| {
            let input = Tensor::cat(&[states, actions], 1);
            let passes = tch::no_grad(|| q1.mc_dropout(&input, c.gate.dropout, c.gate.mc_passes, rng)).squeeze_dim(2);
            masked_mean(&passes.var_dim([0].as_slice(), true, false), mismatch)
        };
        let var_critic = variance(policy, &mut self.dropout_masks);
        let var_teacher = variance(taught, &mut self.dropout_masks);
        if gate::after_check(var_critic, var_teacher) {
            return true;
        }
        // The critic is better and confident: move the teacher toward the actor on M.
        let target = space.from_unit(policy).detach();
        let per_state = (self.teacher.forward(&batch.observations) - target).square().sum_dim_intlist([1].as_slice(), false, Kind::Float);
        let loss = (per_state * mismatch).sum(Kind::Float) / count.max(1.0);
        self.teacher_optimizer.zero_grad();
        loss.backward();
        self.teacher_optimizer.clip_grad_norm(c.gate.teacher_clip);
        self.teacher_optimizer.step();
        self.teacher_updates += 1;
        self.events.push(serde_json::json!({
            "event": "teacher_update", "step": progress.step, "unit": progress.unit, "mismatch": count,
            "mu_critic": mu_critic, "mu_teacher": mu_teacher, "var_critic": var_critic, "var_teacher": var_teacher,
            "teacher_loss": loss.double_value(&[]),
        }));
        false
    }

    /// ExID's statistics of a step, after CQL-SAC's.
    fn stats(&self, step: &Regularized) -> Stats {
        vec![
            ("regularizer", step.value.detach()),
            ("regularizer_applied", Tensor::from(if step.apply { 1.0f32 } else { 0.0 })),
            ("covered_share", step.covered.mean(Kind::Float)),
            ("mismatch_share", step.mismatch.mean(Kind::Float)),
            ("teacher_updates", Tensor::from(self.teacher_updates as f32)),
            ("mc_checks", Tensor::from(self.mc_checks as f32)),
        ]
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        vec![("teacher_updates", self.teacher_updates), ("regularized_steps", self.regularized_steps), ("mc_checks", self.mc_checks)]
    }
}

pub struct ExidSac {
    cql: CqlSac,
    guide: Guide,
}

impl ExidSac {
    pub fn new(mut spec: Spec, config: &ExidSacConfig) -> Result<ExidSac> {
        let knowledge = spec.knowledge.take().ok_or_else(|| crate::input_error!("exid-sac needs domain knowledge: a teacher (--teacher DIR, made by `exid teacher` from continuous rules)"))?;
        let cql = CqlSac::new(&spec, &config.base)?;
        let teacher_optimizer = Adam::new(&knowledge.teacher.store, config.gate.teacher_lr);
        let guide = Guide {
            rules: knowledge.rules,
            teacher: knowledge.teacher,
            teacher_optimizer,
            dropout_masks: crate::seed::rng(spec.seed, "exid-mc-dropout"),
            config: config.clone(),
            teacher_updates: 0,
            regularized_steps: 0,
            mc_checks: 0,
            events: Vec::new(),
        };
        Ok(ExidSac { cql, guide })
    }
}

/// L_r = c · mean_M Σ_k [Q_k(s, a_π) − Q_k(s, a_t)]² over the twin critics k (0 when M is
/// empty); `mismatch` is M's 0/1 indicator per batch state; every tensor is [batch].
pub fn regularizer((p1, p2): (&Tensor, &Tensor), (t1, t2): (&Tensor, &Tensor), mismatch: &Tensor, factor: f64) -> Tensor {
    let per_state = (p1 - t1).square() + (p2 - t2).square();
    (per_state * mismatch).sum(Kind::Float) / mismatch.sum(Kind::Float).clamp_min(1.0) * factor
}

impl Learner for ExidSac {
    fn update(&mut self, batch: &Batch, progress: Progress) -> Stats {
        let terms = self.cql.sac.critic_terms(batch);
        let penalty = self.cql.penalty(&terms, batch);
        let sac = &self.cql.sac;
        let covered = self.guide.rules.evaluate(&batch.observations).covered.to_kind(Kind::Float);
        let (policy, taught) = tch::no_grad(|| (sac.actor.deterministic(&terms.states), self.guide.teacher_unit(&sac.space, &batch.observations)));
        let (p1, p2) = sac.critic.q(&terms.states, &policy);
        let (t1, t2) = sac.critic.q(&terms.states, &taught);
        let forwards = Forwards { states: &terms.states, policy: &policy, taught: &taught, q_policy: (&p1, &p2), q_teacher: (&t1, &t2) };
        let step = self.guide.regularize(batch, covered, forwards, &sac.critic.q1, &sac.space, progress);
        let mut loss = self.cql.critic_loss(&terms, &penalty);
        if step.apply {
            loss = loss + &step.value * self.guide.config.lambda;
        }
        let sac = &mut self.cql.sac;
        sac.critic.step(&loss);
        sac.critic.update_targets();
        let (actor_loss, log_prob) = sac.actor_step(&terms.states);
        let mut stats = sac.stats(&terms, actor_loss, log_prob);
        stats.push(("cql_penalty", penalty.detach()));
        stats.extend(self.guide.stats(&step));
        stats
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        self.guide.counters()
    }

    super::acts_through!(cql.sac);

    fn state(&self) -> Vec<(String, Tensor)> {
        let mut state = self.cql.sac.state();
        state.extend(super::trained_state("teacher", &self.guide.teacher.store, &self.guide.teacher_optimizer));
        for (name, count) in self.counters() {
            state.push(super::count_state(&format!("exid.{name}"), count));
        }
        state
    }

    fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        let guide = &mut self.guide;
        self.cql.sac.load_state(state)?;
        super::load_trained("teacher", &mut guide.teacher.store, &mut guide.teacher_optimizer, state)?;
        guide.teacher_updates = super::load_count("exid.teacher_updates", state)?;
        guide.regularized_steps = super::load_count("exid.regularized_steps", state)?;
        guide.mc_checks = super::load_count("exid.mc_checks", state)?;
        Ok(())
    }

    fn streams(&self) -> serde_json::Value {
        let mut streams = self.cql.streams();
        streams["dropout_masks"] = super::stream_json(&self.guide.dropout_masks);
        streams
    }

    fn load_streams(&mut self, streams: &serde_json::Value) -> Result<()> {
        self.cql.load_streams(streams)?;
        self.guide.dropout_masks = super::stream_from(streams, "dropout_masks")?;
        Ok(())
    }

    fn take_events(&mut self) -> Vec<serde_json::Value> {
        std::mem::take(&mut self.guide.events)
    }
}

/// K seeds of continuous ExID as one pack: their CQL-SACs stacked (critics, actors, temperatures,
/// noise and proposal streams: `cql_sac`'s stack), their guides (rules, teachers and refinements,
/// gates, MC-dropout streams, counters, events) each its own, in the member learner of its seed.
/// Seed k's regulariser is computed on its slices of the stack's forwards and enters the summed
/// critic loss only where its own gate applies it, in the order a single run adds it, so every
/// seed computes the bits it computes alone (`tests/pack.rs`); its MC-dropout checks run on a
/// view of its slice of the stacked first critic.
pub struct ExidSacPack {
    /// The seeds' learners; the stack holds their CQL-SACs (their guides stay in them).
    seeds: pack::Members<ExidSac>,
    stack: CqlSac<StackedMlp>,
}

impl ExidSacPack {
    /// The pack of `members` (each built as its seed's single run builds it).
    pub fn new(members: Vec<ExidSac>) -> Result<ExidSacPack> {
        let seeds = pack::Members::new(members)?;
        let stack = seeds.first().cql.stacked(seeds.count() as i64);
        let mut pack = ExidSacPack { seeds, stack };
        pack.restack()?;
        Ok(pack)
    }
}

impl pack::Member for ExidSac {
    fn stacked_part(&self) -> &dyn Learner {
        &self.cql
    }

    fn stacked_part_mut(&mut self) -> &mut dyn Learner {
        &mut self.cql
    }
}

impl Pack for ExidSacPack {
    fn len(&self) -> usize {
        self.seeds.count()
    }

    fn update(&mut self, batches: &[Batch], progress: Progress) -> Vec<Stats> {
        let batch = pack::stack_batches(batches);
        let terms = self.stack.sac.critic_terms(&batch);
        let penalty = self.stack.penalty(&terms, &batch);
        let sac = &self.stack.sac;
        let covered: Vec<Tensor> = (self.seeds.members.iter().zip(batches)).map(|(member, batch)| member.guide.rules.evaluate(&batch.observations).covered.to_kind(Kind::Float)).collect();
        let (policy, taught) = tch::no_grad(|| {
            let taught: Vec<Tensor> = (self.seeds.members.iter().zip(batches)).map(|(member, batch)| member.guide.teacher_unit(&sac.space, &batch.observations)).collect();
            (sac.actor.deterministic(&terms.states), Tensor::stack(&taught, 0))
        });
        let (p1, p2) = sac.critic.q(&terms.states, &policy);
        let (t1, t2) = sac.critic.q(&terms.states, &taught);
        let steps: Vec<Regularized> = (self.seeds.members.iter_mut().zip(batches).zip(covered).enumerate())
            .map(|(k, ((member, batch), covered))| {
                let k = k as i64;
                let (states, policy, taught) = (terms.states.get(k), policy.get(k), taught.get(k));
                let (p1, p2, t1, t2) = (p1.get(k), p2.get(k), t1.get(k), t2.get(k));
                let forwards = Forwards { states: &states, policy: &policy, taught: &taught, q_policy: (&p1, &p2), q_teacher: (&t1, &t2) };
                member.guide.regularize(batch, covered, forwards, &sac.critic.q1.member(k), &sac.space, progress)
            })
            .collect();
        // The seeds' losses summed (each seed's slice of the gradient is its own loss's), with
        // L_r only for the seeds whose gate applies it, in the order a single run adds it.
        let lambda = self.seeds.first().guide.config.lambda;
        let mut loss = self.stack.critic_loss(&terms, &penalty).sum(Kind::Float);
        for step in steps.iter().filter(|step| step.apply) {
            loss = loss + &step.value * lambda;
        }
        let sac = &mut self.stack.sac;
        sac.critic.step(&loss);
        sac.critic.update_targets();
        let (actor_loss, log_prob) = sac.actor_step(&terms.states);
        let mut stacked_stats = sac.stats(&terms, actor_loss, log_prob);
        stacked_stats.push(("cql_penalty", penalty.detach()));
        self.seeds.behind();
        (steps.iter().zip(&self.seeds.members).enumerate())
            .map(|(k, (step, member))| {
                let mut stats: Stats = stacked_stats.iter().map(|(name, value)| (*name, pack::seed_value(value, k))).collect();
                stats.extend(member.guide.stats(step));
                stats
            })
            .collect()
    }

    fn member(&mut self, k: usize) -> Result<&mut dyn Learner> {
        Ok(self.seeds.current(k, &self.stack)?)
    }

    fn restack(&mut self) -> Result<()> {
        self.seeds.restack(&mut self.stack)
    }

    fn take_events(&mut self, k: usize) -> Vec<serde_json::Value> {
        std::mem::take(&mut self.seeds.members[k].guide.events)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three states, two in M: L_r = c · ((1−0)² + (2−0.5)² + (3−1)² + (−1−1)²) / 2 with
    /// c = 2: (1 + 2.25 + 4 + 4) / 2 · 2 = 11.25; the third state (not in M) adds nothing.
    #[test]
    fn the_regularizer_matches_a_hand_computed_value() {
        let column = |values: &[f32]| Tensor::from_slice(values);
        let (p1, p2) = (column(&[1.0, 3.0, 100.0]), column(&[2.0, -1.0, 100.0]));
        let (t1, t2) = (column(&[0.0, 1.0, 0.0]), column(&[0.5, 1.0, 0.0]));
        let mismatch = column(&[1.0, 1.0, 0.0]);
        let value = regularizer((&p1, &p2), (&t1, &t2), &mismatch, 2.0).double_value(&[]);
        assert!((value - 11.25).abs() < 1e-9, "{value}");
        let empty = column(&[0.0, 0.0, 0.0]);
        assert_eq!(regularizer((&p1, &p2), (&t1, &t2), &empty, 2.0).double_value(&[]), 0.0, "0 when M is empty");
    }
}
