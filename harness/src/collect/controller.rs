//! Fixed behaviour controllers: environments whose data no learning agent makes. Each comes in
//! three variants, `expert`, `noisy` and `random`, for the dataset kinds of the same names.
//!
//! simglucose, the basal-rate controller around the patient's own steady-state basal rate. A
//! uniform random policy over the pump's range (0–30 U/min) overdoses within about 30 steps; these
//! stay near what a clinician would set. Dose: basal × clip(1 + (g − 120)/80 + (g − g_prev)/20,
//! 0, 5), where g is the newest CGM reading (cgm_0) and g_prev the previous one (cgm_1): one extra
//! basal per 80 mg/dL above 120, one per 20 mg/dL of rise in 3 minutes, nothing when glucose is
//! low and falling.
//! - `expert`: the controller; `noisy`: its dose times a log-normal factor (σ = 0.5);
//!   `random`: uniform in [0, 3 × basal].
//!
//! Sales Promotion, the reactivation heuristic (spec/salespromotion.md §11): if yesterday's gmv
//! (`gmv`, observation 5) is not above 0 (no order, and also on the first day), one coupon at 25 %
//! off, a = [−0.6, −1], so that the simulator's coupon rule forces an order and the reactivation
//! bonus pays; otherwise no coupon, a = [−1, −1]. Its mean return is about NeoRL-2's normalisation
//! maximum (604 against 602.2).
//! - `expert`: the heuristic; `noisy`: each day's action replaced by a uniform one with
//!   probability 0.2; `random`: uniform in [−1, 1]² (about the normalisation minimum).

use rand::RngExt;
use rand_distr::{Distribution, LogNormal};
use serde::Serialize;

use crate::envs::{Action, Policy};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Variant {
    Expert,
    Noisy,
    Random,
}

/// The fixed behaviours, as `behaviour` names them in a family's `[defaults.collect]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Behaviour {
    BasalController,
    Reactivation,
}

impl Behaviour {
    pub fn named(name: &str) -> Option<Behaviour> {
        match name {
            "basal-controller" => Some(Behaviour::BasalController),
            "reactivation-heuristic" => Some(Behaviour::Reactivation),
            _ => None,
        }
    }
}

pub struct BasalController {
    pub basal: f32,
    pub variant: Variant,
    pub rng: rand_pcg::Pcg64,
}

impl BasalController {
    pub const NOISE_SIGMA: f64 = 0.5;

    pub fn dose(basal: f32, cgm: f32, previous: f32) -> f32 {
        basal * (1.0 + (cgm - 120.0) / 80.0 + (cgm - previous) / 20.0).clamp(0.0, 5.0)
    }
}

impl Policy for BasalController {
    fn act(&mut self, observation: &[f32]) -> Action {
        let previous = observation.get(1).copied().unwrap_or(observation[0]);
        let dose = Self::dose(self.basal, observation[0], previous);
        let value = match self.variant {
            Variant::Expert => dose,
            Variant::Noisy => {
                let factor = LogNormal::new(0.0, Self::NOISE_SIGMA).expect("a positive sigma").sample(&mut self.rng);
                dose * factor as f32
            }
            Variant::Random => self.rng.random::<f32>() * 3.0 * self.basal,
        };
        Action::Continuous(vec![value])
    }
}

pub struct Reactivation {
    pub variant: Variant,
    pub rng: rand_pcg::Pcg64,
}

impl Reactivation {
    /// Observation 5 of Sales Promotion: the previous day's gmv.
    pub const GMV: usize = 5;
    pub const COUPON: [f32; 2] = [-0.6, -1.0];
    pub const NO_COUPON: [f32; 2] = [-1.0, -1.0];
    /// The share of the noisy variant's days that take a uniform action.
    pub const NOISY_SHARE: f64 = 0.2;

    pub fn heuristic(observation: &[f32]) -> [f32; 2] {
        if observation[Self::GMV] <= 0.0 { Self::COUPON } else { Self::NO_COUPON }
    }

    fn uniform(&mut self) -> [f32; 2] {
        [self.rng.random_range(-1.0..=1.0), self.rng.random_range(-1.0..=1.0)]
    }
}

impl Policy for Reactivation {
    fn act(&mut self, observation: &[f32]) -> Action {
        let action = match self.variant {
            Variant::Expert => Self::heuristic(observation),
            Variant::Noisy => match self.rng.random::<f64>() < Self::NOISY_SHARE {
                true => self.uniform(),
                false => Self::heuristic(observation),
            },
            Variant::Random => self.uniform(),
        };
        Action::Continuous(action.to_vec())
    }
}

/// One of the fixed controllers, as the collector and `exid eval --policy controller:KIND` use it.
pub enum Controller {
    Basal(BasalController),
    Reactivation(Reactivation),
}

impl Policy for Controller {
    fn act(&mut self, observation: &[f32]) -> Action {
        match self {
            Controller::Basal(c) => c.act(observation),
            Controller::Reactivation(c) => c.act(observation),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reactivation_heuristic_gives_a_coupon_after_a_day_without_gmv() {
        let mut expert = Reactivation { variant: Variant::Expert, rng: crate::seed::rng(1, "test") };
        let first_day = [100.0, 1.5, 20.0, 1.0, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(expert.act(&first_day), Action::Continuous(vec![-0.6, -1.0]));
        let after_an_order = [101.0, 1.5, 20.0, 2.0, 30.0, 45.0, 1.0, 0.0];
        assert_eq!(expert.act(&after_an_order), Action::Continuous(vec![-1.0, -1.0]));
        let mut noisy = Reactivation { variant: Variant::Noisy, rng: crate::seed::rng(1, "test") };
        let replaced = (0..10_000).filter(|_| noisy.act(&after_an_order) != Action::Continuous(vec![-1.0, -1.0])).count();
        assert!((1800..2200).contains(&replaced), "{replaced} of 10000 days replaced, expected about 2000");
    }
}
