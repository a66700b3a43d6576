//! Acting with a trained learner: its greedy action, and the "+DK" ensemble of the ExID paper's
//! baselines (the rule's action wherever the rules fire, the agent's own greedy action elsewhere).

use crate::algos::Learner;
use crate::envs::{Action, Policy};
use crate::knowledge::{Prescribed, Program};

pub struct Greedy<'a> {
    pub learner: &'a dyn Learner,
}

impl Policy for Greedy<'_> {
    fn act(&mut self, observation: &[f32]) -> Action {
        let scores = tch::no_grad(|| self.learner.action_scores(&tch::Tensor::from_slice(observation).unsqueeze(0)));
        Action::Discrete(scores.argmax(1, false).int64_value(&[0]))
    }
}

pub struct WithKnowledge<'a> {
    pub rules: &'a Program,
    pub agent: Greedy<'a>,
    pub seen: u64,
    pub ruled: u64,
}

impl Policy for WithKnowledge<'_> {
    fn act(&mut self, observation: &[f32]) -> Action {
        self.seen += 1;
        match self.rules.interpret(observation) {
            Some(Prescribed::Discrete(action)) => {
                self.ruled += 1;
                Action::Discrete(action)
            }
            Some(Prescribed::Continuous(values)) => {
                self.ruled += 1;
                Action::Continuous(values)
            }
            None => self.agent.act(observation),
        }
    }
}
