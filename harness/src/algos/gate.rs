//! ExID's gate: on which steps the regulariser L_r applies and when the teacher is refined
//! instead, as the authors' code decides it. One decision for the discrete learner
//! (`exid.rs`) and the continuous one (`exid_sac.rs`), which compute its inputs from their own
//! critics: M, the covered states where critic and teacher disagree; μ, the mean Q over M of the
//! critic's and of the teacher's actions; σ², the MC-dropout variances of those Q values.
//!
//! 1. During the warm start, or when M is empty: apply L_r.
//! 2. μ_teacher ≥ μ_critic (the teacher's actions look at least as good): apply L_r. The critic's
//!    own action maximises (discrete) or is trained to maximise (continuous) the Q it is scored
//!    by, so after the warm start this rarely or never holds: see `exid.rs`'s header.
//! 3. Otherwise, outside the check steps (the first `checks_per_unit` steps of every
//!    `update_every`-th unit after the warm start): `regularize_when_critic_prefers_own`
//!    (authors' code: true for MountainCar only; `exid.rs` says what it does elsewhere).
//! 4. At a check step: σ²_critic ≥ σ²_teacher (the critic is not more certain): apply L_r; else the
//!    critic is better and confident, and the teacher is moved toward it instead.

use serde::{Deserialize, Serialize};

use super::Progress;

/// The gate's settings, written flat in ExID's and ExID-SAC's configs; each learner states its
/// own defaults (they differ in the teacher's learning rate).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GateConfig {
    /// Units of unconditional regularisation (step 1). Authors: 30 (CartPole replay 40).
    pub warm_start: u64,
    /// Every this many units after the warm start, check uncertainty. Authors: 15 (CartPole replay 30).
    pub update_every: u64,
    /// Gradient steps of a checked unit that run the check. Authors: 2.
    pub checks_per_unit: u64,
    /// Keep L_r on when the critic prefers its own actions (step 3). Authors: MountainCar only.
    pub regularize_when_critic_prefers_own: bool,
    /// MC-dropout rate p on the critic's last hidden layer (step 4). Authors: 0.5.
    pub dropout: f64,
    /// MC-dropout passes T. Authors: 10.
    pub mc_passes: i64,
    /// Learning rate of the teacher's refinement (step 4's else-branch). Authors: 1e-2 (CartPole).
    pub teacher_lr: f64,
    /// Gradient-norm clip of teacher updates. Authors: 1.0.
    pub teacher_clip: f64,
}

impl GateConfig {
    /// The authors' settings (CartPole's teacher learning rate; environments set their own).
    pub fn authors() -> GateConfig {
        GateConfig { warm_start: 30, update_every: 15, checks_per_unit: 2, regularize_when_critic_prefers_own: false, dropout: 0.5, mc_passes: 10, teacher_lr: 1e-2, teacher_clip: 1.0 }
    }
}

/// What the gate decided before any MC-dropout pass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Before {
    /// Decided: apply L_r this step (true) or not.
    Decided(bool),
    /// A check step: run the MC-dropout passes and call [`after_check`]; the means it read, for
    /// the teacher-update event.
    Check { mu_critic: f64, mu_teacher: f64 },
}

/// Steps 1–3 of the gate, from |M| and `means`, the mean Q values over M of the critic's and the
/// teacher's actions, (μ_critic, μ_teacher): read only after step 1, which needs no Q.
pub fn before_check(schedule: &GateConfig, progress: Progress, mismatch_count: f64, means: impl FnOnce() -> (f64, f64)) -> Before {
    if progress.unit < schedule.warm_start || mismatch_count == 0.0 {
        return Before::Decided(true);
    }
    let (mu_critic, mu_teacher) = means();
    if mu_teacher >= mu_critic {
        return Before::Decided(true);
    }
    let due = (progress.unit - schedule.warm_start).is_multiple_of(schedule.update_every.max(1)) && progress.step_in_unit < schedule.checks_per_unit;
    if due { Before::Check { mu_critic, mu_teacher } } else { Before::Decided(schedule.regularize_when_critic_prefers_own) }
}

/// Step 4: true to apply L_r, false to refine the teacher instead.
pub fn after_check(var_critic: f64, var_teacher: f64) -> bool {
    var_critic >= var_teacher
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(unit: u64, step_in_unit: u64) -> Progress {
        Progress { step: unit * 100 + step_in_unit, unit, step_in_unit }
    }


    #[test]
    fn the_gate_follows_the_authors_steps() {
        let schedule = GateConfig::authors();
        // 1. Warm start and an empty M, decided without reading Q.
        assert_eq!(before_check(&schedule, at(29, 50), 5.0, || unreachable!("no Q is read in the warm start")), Before::Decided(true));
        assert_eq!(before_check(&schedule, at(29, 50), 5.0, || (2.0, 1.0)), Before::Decided(true));
        assert_eq!(before_check(&schedule, at(31, 0), 0.0, || (2.0, 1.0)), Before::Decided(true));
        // 2. The teacher's actions look at least as good.
        assert_eq!(before_check(&schedule, at(31, 0), 5.0, || (1.0, 1.0)), Before::Decided(true));
        // 3. The critic prefers its own, no check due: the switch decides.
        assert_eq!(before_check(&schedule, at(31, 0), 5.0, || (2.0, 1.0)), Before::Decided(false));
        let mountaincar = GateConfig { regularize_when_critic_prefers_own: true, ..schedule.clone() };
        assert_eq!(before_check(&mountaincar, at(31, 0), 5.0, || (2.0, 1.0)), Before::Decided(true));
        // Check steps: the first two steps of units 30, 45, 60, …
        assert_eq!(before_check(&schedule, at(30, 0), 5.0, || (2.0, 1.0)), Before::Check { mu_critic: 2.0, mu_teacher: 1.0 });
        assert_eq!(before_check(&schedule, at(45, 1), 5.0, || (2.0, 1.0)), Before::Check { mu_critic: 2.0, mu_teacher: 1.0 });
        assert_eq!(before_check(&schedule, at(45, 2), 5.0, || (2.0, 1.0)), Before::Decided(false));
        assert_eq!(before_check(&schedule, at(46, 0), 5.0, || (2.0, 1.0)), Before::Decided(false));
        // 4. After the check.
        assert!(after_check(0.5, 0.5) && after_check(0.6, 0.5));
        assert!(!after_check(0.4, 0.5), "a more certain critic refines the teacher instead");
    }
}
