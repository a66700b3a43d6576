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
        let action = tch::no_grad(|| self.learner.act(&tch::Tensor::from_slice(observation).unsqueeze(0)));
        match action.kind() {
            tch::Kind::Int64 => Action::Discrete(action.int64_value(&[0])),
            _ => Action::Continuous(Vec::<f32>::try_from(action.squeeze_dim(0).to_kind(tch::Kind::Float)).expect("a float action row")),
        }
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
