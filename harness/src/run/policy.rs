//! Acting with a trained learner: its greedy action, and the "+DK" ensemble of the ExID paper's
//! baselines (the rule's action wherever the rules fire, the agent's own greedy action elsewhere);
//! both for a pack's seeds side by side.

use tch::Tensor;

use crate::algos::Learner;
use crate::algos::pack::Pack;
use crate::envs::{Action, Policy};
use crate::eval::SideBySide;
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

/// The action the rules prescribe.
fn ruled_action(prescribed: Prescribed) -> Action {
    match prescribed {
        Prescribed::Discrete(action) => Action::Discrete(action),
        Prescribed::Continuous(values) => Action::Continuous(values),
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
            Some(prescribed) => {
                self.ruled += 1;
                ruled_action(prescribed)
            }
            None => self.agent.act(observation),
        }
    }
}

/// The greedy policies of a pack's seeds, one environment per seed, side by side; with `rules`,
/// each seed's "+DK" ensemble. Discrete actions come from one batched forward of the pack
/// (`Pack::greedy_actions`) while more than half of the seeds act, else (and for continuous
/// actions, see there why) from each acting seed's member learner.
/// Where the rules fire the agent's action is not used, so computing it changes nothing: acting
/// is a pure function of the weights.
pub struct PackPolicy<'a> {
    pub pack: &'a mut dyn Pack,
    pub discrete: bool,
    pub rules: Option<&'a Program>,
    /// Per seed: the states acted on, and those where the rules chose the action.
    pub seen: Vec<u64>,
    pub ruled: Vec<u64>,
}

impl<'a> PackPolicy<'a> {
    pub fn new(pack: &'a mut dyn Pack, discrete: bool, rules: Option<&'a Program>) -> PackPolicy<'a> {
        let seeds = pack.len();
        PackPolicy { pack, discrete, rules, seen: vec![0; seeds], ruled: vec![0; seeds] }
    }
}

impl SideBySide for PackPolicy<'_> {
    fn act(&mut self, observations: &[Vec<f32>], live: &[bool]) -> anyhow::Result<Vec<Option<Action>>> {
        let mut actions: Vec<Option<Action>> = vec![None; observations.len()];
        let mut agent = vec![false; observations.len()];
        for k in (0..observations.len()).filter(|&k| live[k]) {
            self.seen[k] += 1;
            actions[k] = self.rules.and_then(|rules| rules.interpret(&observations[k])).map(ruled_action);
            self.ruled[k] += u64::from(actions[k].is_some());
            agent[k] = actions[k].is_none();
        }
        if !agent.contains(&true) {
            return Ok(actions);
        }
        // A stack's forward reads every seed's weights: worth it while most seeds act, not for the
        // last seeds still running their episodes (measured in `exid bench pack`).
        if self.discrete && 2 * agent.iter().filter(|&&a| a).count() > observations.len() {
            let dims = observations[0].len() as i64;
            let rows: Vec<f32> = observations.concat();
            let states = Tensor::from_slice(&rows).view([observations.len() as i64, 1, dims]);
            let chosen = Vec::<i64>::try_from(tch::no_grad(|| self.pack.greedy_actions(&states))?.view([-1]))?;
            for k in (0..observations.len()).filter(|&k| agent[k]) {
                actions[k] = Some(Action::Discrete(chosen[k]));
            }
        } else {
            for k in (0..observations.len()).filter(|&k| agent[k]) {
                actions[k] = Some(Greedy { learner: &*self.pack.member(k)? }.act(&observations[k]));
            }
        }
        Ok(actions)
    }
}
