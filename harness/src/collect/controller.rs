//! The behaviour family for simglucose: a basal-rate controller around the patient's own
//! steady-state basal rate, at three noise levels. A uniform random policy over the pump's range
//! (0–30 U/min) overdoses within about 30 steps; these stay near what a clinician would set.
//!
//! Dose: basal × clip(1 + (g − 120)/80 + (g − g_prev)/20, 0, 5), where g is the newest CGM
//! reading (cgm_0) and g_prev the previous one (cgm_1): one extra basal per 80 mg/dL above 120,
//! one per 20 mg/dL of rise in 3 minutes, nothing when glucose is low and falling.
//! - `expert`: the controller;
//! - `noisy`: the controller's dose times a log-normal factor (σ = 0.5);
//! - `random`: uniform in [0, 3 × basal].

use rand::RngExt;
use rand_distr::{Distribution, LogNormal};
use serde::Serialize;

use crate::envs::{Action, Policy};

#[derive(Debug, Clone, Copy, Serialize)]
pub enum Variant {
    Expert,
    Noisy,
    Random,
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
