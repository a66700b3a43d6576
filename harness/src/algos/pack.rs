//! Packs: the seeds of one cell trained in one process, stepping together. A stackable learner
//! ([`Stack`]) trains its K seeds as one learner whose every tensor has a leading seed axis
//! (`nets::stack`), each seed on its own minibatch with its own losses and Adam moments, so every
//! seed computes the bits it computes alone (`tests/pack.rs`); a run of one seed is a pack of one
//! ([`Solo`]).
//!
//! Each seed keeps a member learner of its own, shaped as a single run's: the seed's state is
//! copied into it from the stack whenever the run loop evaluates, checkpoints or restores that
//! seed, so evaluations and checkpoints are a single run's by construction.

use std::collections::BTreeMap;

use anyhow::{Context, Result};
use rand::RngExt;
use tch::Tensor;

use super::{Learner, Progress, Stats};
use crate::data::batch::Batch;

/// A learner whose seeds can stack. Its stacked form reports every statistic per seed ([K]);
/// its random streams, if it has any, are the seeds' own, as a JSON list of what each seed's
/// learner writes (REM's mixtures); it keeps no events or counters. A learner with those packs
/// by a [`Pack`] of its own that stacks only its critic (`exid::ExidPack`).
pub trait Stack: Learner + Sized {
    type Stacked: Learner;

    /// A learner of `seeds` stacked copies of this one's shape, under the same names (its values
    /// are set from the members' states).
    fn stacked(&self, seeds: i64) -> Self::Stacked;
}

/// One named random stream of a learner per seed it trains: one in a single run, one per seed in
/// a stack, whose streams (`Learner::streams`) are then the list of what each seed's learner
/// writes under the same name (the pack hands seed k its entry).
pub struct SeedStreams {
    name: &'static str,
    streams: Vec<rand_pcg::Pcg64>,
    stacked: bool,
}

impl SeedStreams {
    pub fn single(name: &'static str, stream: rand_pcg::Pcg64) -> SeedStreams {
        SeedStreams { name, streams: vec![stream], stacked: false }
    }

    /// The streams of a stack of `seeds` (placeholders until the pack loads the members' own).
    pub fn stacked(&self, seeds: i64) -> SeedStreams {
        SeedStreams { name: self.name, streams: vec![self.streams[0].clone(); seeds as usize], stacked: true }
    }

    /// `per_seed` uniform draws in [0, 1) from each seed's stream, seed after seed.
    pub fn uniforms(&mut self, per_seed: usize) -> Vec<f32> {
        self.streams.iter_mut().flat_map(|stream| (0..per_seed).map(|_| stream.random::<f32>()).collect::<Vec<_>>()).collect()
    }

    /// Uniform draws in [0, 1) passed through `map`, shaped `shape` (a stack's shape leads with the
    /// seed axis), each seed's from its own stream.
    pub fn uniform_tensor(&mut self, shape: &[i64], map: impl Fn(f32) -> f32) -> Tensor {
        let per_seed = shape[self.stacked as usize..].iter().product::<i64>() as usize;
        Tensor::from_slice(&self.uniforms(per_seed).into_iter().map(map).collect::<Vec<_>>()).view(shape)
    }

    /// Whether these are a stack's (draws then carry a leading seed axis).
    pub fn is_stacked(&self) -> bool {
        self.stacked
    }

    pub fn json(&self) -> serde_json::Value {
        let each = |stream| serde_json::json!({ self.name: super::stream_json(stream) });
        if self.stacked { self.streams.iter().map(each).collect() } else { each(&self.streams[0]) }
    }

    pub fn load(&mut self, streams: &serde_json::Value) -> Result<()> {
        if self.stacked {
            let seeds = streams.as_array().filter(|seeds| seeds.len() == self.streams.len()).context("a stack's random streams are one per seed")?;
            self.streams = seeds.iter().map(|seed| super::stream_from(seed, self.name)).collect::<Result<_>>()?;
        } else {
            self.streams = vec![super::stream_from(streams, self.name)?];
        }
        Ok(())
    }
}

impl crate::nets::Normal for SeedStreams {
    fn normal(&mut self, shape: &[i64], std: f64) -> Tensor {
        if !self.stacked {
            return crate::nets::normal(&mut self.streams[0], shape, std);
        }
        let per_seed: Vec<Tensor> = self.streams.iter_mut().map(|stream| crate::nets::normal(stream, &shape[1..], std)).collect();
        Tensor::stack(&per_seed, 0)
    }
}

/// A learner's named streams (each a [`SeedStreams`]) as its `Learner::streams` JSON: one object
/// naming every stream in a single run, a list of such objects (one per seed) in a stack.
pub fn streams_json(streams: &[&SeedStreams]) -> serde_json::Value {
    let merge = |objects: Vec<serde_json::Value>| {
        let mut merged = serde_json::Map::new();
        for object in objects {
            if let serde_json::Value::Object(entries) = object {
                merged.extend(entries);
            }
        }
        serde_json::Value::Object(merged)
    };
    let each: Vec<serde_json::Value> = streams.iter().map(|stream| stream.json()).collect();
    match each.first() {
        Some(serde_json::Value::Array(first)) => {
            (0..first.len()).map(|k| merge(each.iter().map(|seeds| seeds[k].clone()).collect())).collect()
        }
        _ => merge(each),
    }
}

/// The learners of K runs, stepped together.
pub trait Pack {
    fn len(&self) -> usize;

    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// One gradient step of every seed, seed k on `batches[k]`: each seed's statistics.
    fn update(&mut self, batches: &[Batch], progress: Progress) -> Vec<Stats>;

    /// Seed k's learner, holding the seed's current state: to evaluate, check, checkpoint or
    /// restore it (after a restore, [`Pack::restack`]).
    fn member(&mut self, k: usize) -> Result<&mut dyn Learner>;

    /// Take the members' states back into the pack (after checkpoints were restored into them).
    fn restack(&mut self) -> Result<()>;

    /// Seed k's events since the last call (see [`Learner::take_events`]).
    fn take_events(&mut self, k: usize) -> Vec<serde_json::Value>;

    /// Every seed's greedy discrete action for its rows of `states` ([K, B, d]): i64 [K, B], seed
    /// k's what its member learner chooses for `states[k]` alone. A stack answers with one
    /// batched forward; by default each member acts in turn. (For continuous actions the run loop
    /// asks the members: a stack's final tanh over K·dims values takes ATen's vectorised path
    /// where one seed's few values take the scalar one, and the two differ in the last bit.)
    fn greedy_actions(&mut self, states: &Tensor) -> Result<Tensor> {
        let actions = (0..self.len()).map(|k| Ok(self.member(k)?.act(&states.get(k as i64)))).collect::<Result<Vec<_>>>()?;
        Ok(Tensor::stack(&actions, 0))
    }
}

/// One run's learner as a pack of one.
pub struct Solo<'a>(pub &'a mut dyn Learner);

impl Pack for Solo<'_> {
    fn len(&self) -> usize {
        1
    }

    fn update(&mut self, batches: &[Batch], progress: Progress) -> Vec<Stats> {
        batches.iter().map(|batch| self.0.update(batch, progress)).collect()
    }

    fn member(&mut self, _k: usize) -> Result<&mut dyn Learner> {
        Ok(&mut *self.0)
    }

    fn restack(&mut self) -> Result<()> {
        Ok(())
    }

    fn take_events(&mut self, _k: usize) -> Vec<serde_json::Value> {
        self.0.take_events()
    }
}

/// A pack's member learner: the part of it that the pack's stack holds for its seed (all of a
/// stackable learner; ExID's critic, its guide staying in the member).
pub trait Member {
    fn stacked_part(&self) -> &dyn Learner;
    fn stacked_part_mut(&mut self) -> &mut dyn Learner;
}

impl<L: Stack> Member for L {
    fn stacked_part(&self) -> &dyn Learner {
        self
    }

    fn stacked_part_mut(&mut self) -> &mut dyn Learner {
        self
    }
}

/// The seeds of a pack: each seed's member learner, and whether its stacked part holds the
/// stack's current state of its seed. A stacked update leaves every member behind
/// ([`Members::behind`]); a member is brought up to date only when the run loop asks for it
/// ([`Members::current`]), to evaluate, check or checkpoint that seed.
pub struct Members<M> {
    pub members: Vec<M>,
    synced: Vec<bool>,
}

impl<M: Member> Members<M> {
    pub fn new(members: Vec<M>) -> Result<Members<M>> {
        anyhow::ensure!(!members.is_empty(), "a pack needs at least one seed");
        let synced = vec![true; members.len()];
        Ok(Members { members, synced })
    }

    /// How many seeds.
    pub fn count(&self) -> usize {
        self.members.len()
    }

    pub fn first(&self) -> &M {
        &self.members[0]
    }

    /// After a step of the stack: no member holds its seed's current state.
    pub fn behind(&mut self) {
        self.synced.fill(false);
    }

    /// Seed k's member, its stacked part copied out of `stack` first if it is behind.
    pub fn current(&mut self, k: usize, stack: &dyn Learner) -> Result<&mut M> {
        if !self.synced[k] {
            copy_out(stack, k, self.members[k].stacked_part_mut())?;
            self.synced[k] = true;
        }
        Ok(&mut self.members[k])
    }

    /// Take the members' stacked parts into `stack` (at the start, and after checkpoints were
    /// restored into the members).
    pub fn restack(&mut self, stack: &mut dyn Learner) -> Result<()> {
        stack_into(stack, &self.members.iter().map(Member::stacked_part).collect::<Vec<_>>())?;
        self.synced.fill(true);
        Ok(())
    }
}

/// K seeds of a stackable learner as one.
pub struct Stacked<L: Stack> {
    seeds: Members<L>,
    stack: L::Stacked,
}

impl<L: Stack> Stacked<L> {
    /// The stack of `members` (each built as its seed's single run builds it).
    pub fn new(members: Vec<L>) -> Result<Stacked<L>> {
        let seeds = Members::new(members)?;
        let stack = seeds.first().stacked(seeds.count() as i64);
        let mut pack = Stacked { seeds, stack };
        pack.restack()?;
        Ok(pack)
    }
}

impl<L: Stack> Pack for Stacked<L> {
    fn len(&self) -> usize {
        self.seeds.count()
    }

    fn update(&mut self, batches: &[Batch], progress: Progress) -> Vec<Stats> {
        let stats = self.stack.update(&stack_batches(batches), progress);
        self.seeds.behind();
        (0..batches.len() as i64)
            .map(|k| stats.iter().map(|(name, value)| (*name, seed_value(value, k as usize))).collect())
            .collect()
    }

    fn member(&mut self, k: usize) -> Result<&mut dyn Learner> {
        Ok(self.seeds.current(k, &self.stack)?)
    }

    fn restack(&mut self) -> Result<()> {
        self.seeds.restack(&mut self.stack)
    }

    fn take_events(&mut self, _k: usize) -> Vec<serde_json::Value> {
        Vec::new()
    }

    fn greedy_actions(&mut self, states: &Tensor) -> Result<Tensor> {
        Ok(self.stack.act(states))
    }
}

/// Copy seed k's state and random streams out of `stack` into `member`, a single run's learner
/// under the same names.
pub(super) fn copy_out(stack: &dyn Learner, k: usize, member: &mut dyn Learner) -> Result<()> {
    member.load_state(&seed_state(stack.state(), k)).context("copying a seed's state out of its pack")?;
    if let Some(streams) = stack.streams().as_array() {
        member.load_streams(&streams[k]).context("copying a seed's random streams out of its pack")?;
    }
    Ok(())
}

/// Take the seeds' states and random streams (each a single run's learner, seed after seed) into
/// `stack`.
pub(super) fn stack_into(stack: &mut dyn Learner, members: &[&dyn Learner]) -> Result<()> {
    let stacked = stack_states(members.iter().map(|member| member.state()).collect())?;
    stack.load_state(&stacked).context("stacking the seeds' states")?;
    let streams = members.iter().map(|member| member.streams()).collect();
    stack.load_streams(&streams).context("stacking the seeds' random streams")
}

/// Seed k's part of a stack's per-seed value ([K, …]); an empty one (a statistic not measured at
/// this step, a tensor a form does not use) is every seed's.
pub(super) fn seed_value(value: &Tensor, k: usize) -> Tensor {
    if value.numel() == 0 { value.shallow_clone() } else { value.get(k as i64) }
}

/// Seed k's part of a stack's state: every tensor's slice k; a count (0-dimensional) is every seed's.
pub(super) fn seed_state(state: Vec<(String, Tensor)>, k: usize) -> BTreeMap<String, Tensor> {
    state.into_iter().map(|(name, value)| (name, if value.dim() == 0 { value.shallow_clone() } else { value.get(k as i64) })).collect()
}

/// The seeds' states (each a single run's, under the same names) as one stack's.
pub(super) fn stack_states(states: Vec<Vec<(String, Tensor)>>) -> Result<BTreeMap<String, Tensor>> {
    let states: Vec<BTreeMap<String, Tensor>> = states.into_iter().map(|state| state.into_iter().collect()).collect();
    let mut stacked = BTreeMap::new();
    for (name, first) in states.first().context("a pack needs at least one seed")? {
        let values: Vec<&Tensor> = states.iter().map(|state| state.get(name).context("the seeds of a pack hold the same state")).collect::<Result<_>>()?;
        let value = if first.dim() == 0 {
            // Counts (gradient steps, Adam's step): the same for every seed of a pack.
            anyhow::ensure!(values.iter().all(|v| v.equal(first)), "the seeds of a pack stand at different counts of {name}");
            first.shallow_clone()
        } else {
            Tensor::stack(&values, 0)
        };
        stacked.insert(name.clone(), value);
    }
    Ok(stacked)
}

/// The seeds' minibatches as one, each column with a leading seed axis.
pub(super) fn stack_batches(batches: &[Batch]) -> Batch {
    let column = |pick: fn(&Batch) -> &Tensor| Tensor::stack(&batches.iter().map(pick).collect::<Vec<_>>(), 0);
    Batch {
        observations: column(|b| &b.observations),
        actions: column(|b| &b.actions),
        rewards: column(|b| &b.rewards),
        next_observations: column(|b| &b.next_observations),
        terminated: column(|b| &b.terminated),
        index: column(|b| &b.index),
        source: batches[0].source.shallow_clone(),
    }
}
