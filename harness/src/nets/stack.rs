//! K networks of one shape trained as one: every weight gains a leading seed axis ([K, out, in])
//! and each layer is one batched product (`baddbmm`) over [K, B, in] inputs, so every libtorch
//! call does the work of K seeds for one call's overhead (an update of a 3×256 network at batch
//! 32 costs mostly that overhead, `results/bench.md`).
//!
//! Bit for bit: a slice of `baddbmm` equals `addmm` on that slice, its gradients equal each
//! seed's own, elementwise kernels (SELU, Adam's arithmetic) do not depend on where an element
//! lies in its buffer, and reductions along the last axis equal the whole-tensor reductions of
//! one seed (the loss helpers of `nets` reduce along it). The tests below check the products and
//! their gradients; `tests/pack.rs` checks whole runs.

use tch::nn::{self, Module};
use tch::Tensor;

use super::{Activation, Mlp};

/// The stack of K [`Mlp`]s: the same variable names as one, each with a leading seed axis.
#[derive(Debug)]
pub struct StackedMlp {
    /// (weight [K, out, in], bias [K, out]) of each hidden layer.
    hidden: Vec<(Tensor, Tensor)>,
    output: (Tensor, Tensor),
    activation: Activation,
}

impl StackedMlp {
    /// `seeds` networks shaped as `like`, under `path` as `like` is under its own; zero-valued
    /// (a stack takes its values from its members' states).
    pub fn like(path: &nn::Path, like: &Mlp, seeds: i64) -> StackedMlp {
        let layer = |path: nn::Path, linear: &nn::Linear| {
            let shape = linear.ws.size();
            let weight = path.zeros("weight", &[seeds, shape[0], shape[1]]);
            let bias = path.zeros("bias", &[seeds, shape[0]]);
            (weight, bias)
        };
        let hidden = like.hidden.iter().enumerate().map(|(index, linear)| layer(path / format!("hidden{index}"), linear)).collect();
        StackedMlp { hidden, output: layer(path / "output", &like.output), activation: like.activation }
    }

    pub fn features(&self, input: &Tensor) -> Tensor {
        self.hidden.iter().fold(input.shallow_clone(), |x, layer| match self.activation {
            Activation::Selu => linear(&x, layer).selu(),
            Activation::Relu => linear(&x, layer).relu(),
        })
    }

    pub fn head(&self, features: &Tensor) -> Tensor {
        linear(features, &self.output)
    }

    /// Seed k's network as an [`Mlp`] whose weights are views of the stack's (no copy): what
    /// seed k computes alone, for a step of one seed only (ExID's MC-dropout checks).
    pub fn member(&self, k: i64) -> Mlp {
        let layer = |(weight, bias): &(Tensor, Tensor)| nn::Linear { ws: weight.get(k), bs: Some(bias.get(k)) };
        Mlp { hidden: self.hidden.iter().map(layer).collect(), output: layer(&self.output), activation: self.activation }
    }
}

impl Module for StackedMlp {
    /// [K, B, in] → [K, B, out].
    fn forward(&self, input: &Tensor) -> Tensor {
        self.head(&self.features(input))
    }
}

/// x·Wᵀ + b for every seed at once: [K, B, in] → [K, B, out].
fn linear(input: &Tensor, (weight, bias): &(Tensor, Tensor)) -> Tensor {
    bias.unsqueeze(1).baddbmm(input, &weight.transpose(1, 2), 1, 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// K networks, their stack holding the same weights, and K inputs.
    fn problem(seeds: i64, batch: i64) -> (Vec<(nn::VarStore, Mlp)>, nn::VarStore, StackedMlp, Vec<Tensor>) {
        let singles: Vec<(nn::VarStore, Mlp)> = (0..seeds)
            .map(|seed| {
                let store = nn::VarStore::new(Device::Cpu);
                let net = Mlp::new(&(store.root() / "q"), 4, &[256, 256, 256], 3, &mut crate::seed::rng(seed as u64, "stack-test"));
                (store, net)
            })
            .collect();
        let stacked_store = nn::VarStore::new(Device::Cpu);
        let stacked = StackedMlp::like(&(stacked_store.root() / "q"), &singles[0].1, seeds);
        tch::no_grad(|| {
            for (name, mut variable) in stacked_store.variables() {
                let members: Vec<Tensor> = singles.iter().map(|(store, _)| store.variables()[&name].shallow_clone()).collect();
                variable.copy_(&Tensor::stack(&members, 0));
            }
        });
        let mut rng = crate::seed::rng(99, "stack-test-inputs");
        let inputs = (0..seeds).map(|_| super::super::normal(&mut rng, &[batch, 4], 1.0)).collect();
        (singles, stacked_store, stacked, inputs)
    }

    #[test]
    fn a_members_view_computes_what_the_seed_computes_alone() {
        let (singles, _store, stacked, inputs) = problem(3, 32);
        for (k, ((_, net), input)) in singles.iter().zip(&inputs).enumerate() {
            let member = stacked.member(k as i64);
            assert!(member.forward(input).equal(&net.forward(input)), "seed {k}: outputs differ");
            let draws = |net: &Mlp| net.mc_dropout(input, 0.1, 4, &mut crate::seed::rng(5, "member-test"));
            assert!(tch::no_grad(|| draws(&member).equal(&draws(net))), "seed {k}: MC-dropout passes differ");
        }
    }

    #[test]
    fn a_stack_computes_each_seeds_outputs_and_gradients_bit_for_bit() {
        for batch in [1, 32, 100] {
            let (singles, stacked_store, stacked, inputs) = problem(5, batch);
            let outputs = stacked.forward(&Tensor::stack(&inputs, 0));
            // A loss per seed through the helpers the learners use, summed over seeds.
            let targets = outputs.detach().sin();
            super::super::huber(&outputs, &targets).mean_dim([-1i64].as_slice(), false, Kind::Float).sum(Kind::Float).backward();
            for (k, ((store, net), input)) in singles.iter().zip(&inputs).enumerate() {
                let output = net.forward(input);
                assert!(output.equal(&outputs.get(k as i64)), "seed {k}, batch {batch}: outputs differ");
                let target = output.detach().sin();
                super::super::huber(&output, &target).mean(Kind::Float).backward();
                for (name, variable) in store.variables() {
                    let stacked_grad = stacked_store.variables()[&name].grad().get(k as i64);
                    assert!(variable.grad().equal(&stacked_grad), "seed {k}, batch {batch}: the gradient of {name} differs");
                }
            }
        }
    }
}
