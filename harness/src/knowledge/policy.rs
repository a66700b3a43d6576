//! A rule set acting alone: the rule's action where it fires, a fallback elsewhere. This is how a
//! user learns how good the knowledge is before training with it.

use crate::envs::{Action, Policy, Space};

use super::{Prescribed, Program};

/// What to do where no rule fires.
#[derive(Debug, Clone)]
pub enum Fallback {
    /// A uniformly random action from exid's seeded RNG.
    Random(Space, rand_pcg::Pcg64),
    /// Always this action.
    Fixed(Action),
}

pub struct RulePolicy {
    pub program: Program,
    pub fallback: Fallback,
    /// States seen and states where a rule fired (the coverage of the visited states).
    pub seen: u64,
    pub covered: u64,
}

impl RulePolicy {
    pub fn new(program: Program, fallback: Fallback) -> RulePolicy {
        RulePolicy { program, fallback, seen: 0, covered: 0 }
    }

    pub fn coverage(&self) -> f64 {
        self.covered as f64 / self.seen.max(1) as f64
    }
}

impl Policy for RulePolicy {
    fn act(&mut self, observation: &[f32]) -> Action {
        self.seen += 1;
        match self.program.interpret(observation) {
            Some(prescribed) => {
                self.covered += 1;
                match prescribed {
                    Prescribed::Discrete(action) => Action::Discrete(action),
                    Prescribed::Continuous(values) => Action::Continuous(values),
                }
            }
            None => match &mut self.fallback {
                Fallback::Random(space, rng) => space.sample(rng),
                Fallback::Fixed(action) => action.clone(),
            },
        }
    }
}
