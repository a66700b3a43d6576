//! K networks of one shape trained as one: every weight gains a leading seed axis ([K, out, in])
//! and each layer is one batched product (`baddbmm`) over [K, B, in] inputs, so every libtorch
//! call does the work of K seeds for one call's overhead (an update of a 3×256 network at batch
//! 32 costs mostly that overhead, `results/bench.md`).
//!
//! Bit for bit: for most layer shapes a slice of `baddbmm` equals `addmm` on that slice and its
//! gradients equal each seed's own; a layer of a shape where it does not (a one-output head, a
//! wide input at a large batch: checked once per shape, [`batches_exactly`]) runs each seed's own
//! product instead. Elementwise kernels (SELU, ReLU, Adam's arithmetic) do not depend on where an
//! element lies in its buffer, and reductions along the last axis equal the whole-tensor
//! reductions of one seed (the loss helpers of `nets` reduce along it). The tests below check the
//! products and their gradients; `tests/pack.rs` checks whole runs.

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
    exact: BatchedShapes,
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
        StackedMlp { hidden, output: layer(path / "output", &like.output), activation: like.activation, exact: BatchedShapes::default() }
    }

    pub fn features(&self, input: &Tensor) -> Tensor {
        self.hidden.iter().fold(input.shallow_clone(), |x, layer| match self.activation {
            Activation::Selu => linear(&x, layer, &self.exact).selu(),
            Activation::Relu => linear(&x, layer, &self.exact).relu(),
        })
    }

    pub fn head(&self, features: &Tensor) -> Tensor {
        linear(features, &self.output, &self.exact)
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

/// x·Wᵀ + b for every seed at once: [K, B, in] → [K, B, out]: one batched product where it
/// computes each seed's bits, else each seed's own product ([`batches_exactly`]).
fn linear(input: &Tensor, (weight, bias): &(Tensor, Tensor), exact: &BatchedShapes) -> Tensor {
    if exact.check(weight, input.size()[1]) {
        return bias.unsqueeze(1).baddbmm(input, &weight.transpose(1, 2), 1, 1);
    }
    let seeds: Vec<Tensor> = (0..weight.size()[0]).map(|k| input.get(k).linear(&weight.get(k), Some(bias.get(k)))).collect();
    Tensor::stack(&seeds, 0)
}

/// Which layer shapes (weight [K, out, in] at batch B) the batched product computes bit for bit as
/// each seed's own, found once per shape by [`batches_exactly`].
#[derive(Debug, Default)]
struct BatchedShapes(std::cell::RefCell<std::collections::HashMap<Vec<i64>, bool>>);

impl BatchedShapes {
    fn check(&self, weight: &Tensor, batch: i64) -> bool {
        let mut shape = weight.size();
        shape.push(batch);
        *self.0.borrow_mut().entry(shape).or_insert_with(|| batches_exactly(weight, batch))
    }
}

/// Whether `baddbmm` over K seeds gives each seed the bits of its own layer (`Tensor::linear`,
/// an `addmm`), forward and backward, at this weight shape and batch: a check on random values.
///
/// MKL picks its kernel (and so its order of summation) by the shape of a product: a one-seed
/// product with one output column runs as a matrix-vector product that the batched one does not
/// reproduce, and at batch 256 the first layer's weight gradient of a 10-wide input sums otherwise
/// (measured on the AMD EPYC); which shapes agree depends on MKL's code path, fixed under the
/// portable numerics (`MKL_CBWR`), so the check decides the same on every machine of that path.
/// Under that path the choice depends on shapes alone, so values of one draw stand for all.
fn batches_exactly(weight: &Tensor, batch: i64) -> bool {
    let size = weight.size();
    let (seeds, outputs, inputs) = (size[0], size[1], size[2]);
    let mut rng = crate::seed::rng(0, "stack-shape-check");
    let mut leaf = |shape: &[i64]| super::normal(&mut rng, shape, 1.0).set_requires_grad(true);
    let (x, w, b) = (leaf(&[seeds, batch, inputs]), leaf(&[seeds, outputs, inputs]), leaf(&[seeds, outputs]));
    let upstream = super::normal(&mut rng, &[seeds, batch, outputs], 1.0);
    tch::with_grad(|| {
        let batched = b.unsqueeze(1).baddbmm(&x, &w.transpose(1, 2), 1, 1);
        (&batched * &upstream).sum(tch::Kind::Float).backward();
        (0..seeds).all(|k| {
            let own = |t: &Tensor| t.get(k).detach().copy().set_requires_grad(true);
            let (xk, wk, bk) = (own(&x), own(&w), own(&b));
            let single = xk.linear(&wk, Some(&bk));
            (&single * upstream.get(k)).sum(tch::Kind::Float).backward();
            single.equal(&batched.get(k)) && xk.grad().equal(&x.grad().get(k)) && wk.grad().equal(&w.grad().get(k)) && bk.grad().equal(&b.grad().get(k))
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// K networks, their stack holding the same weights, and K inputs.
    fn problem(seeds: i64, batch: i64) -> (Vec<(nn::VarStore, Mlp)>, nn::VarStore, StackedMlp, Vec<Tensor>) {
        problem_of(seeds, batch, 4, 3, Activation::Selu)
    }

    fn problem_of(seeds: i64, batch: i64, inputs: i64, outputs: i64, activation: Activation) -> (Vec<(nn::VarStore, Mlp)>, nn::VarStore, StackedMlp, Vec<Tensor>) {
        let singles: Vec<(nn::VarStore, Mlp)> = (0..seeds)
            .map(|seed| {
                let store = nn::VarStore::new(Device::Cpu);
                let net = Mlp::with_activation(&(store.root() / "q"), inputs, &[256, 256, 256], outputs, activation, &mut crate::seed::rng(seed as u64, "stack-test"));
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
        let inputs = (0..seeds).map(|_| super::super::normal(&mut rng, &[batch, inputs], 1.0)).collect();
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
        // The discrete critics' shape, a continuous critic's (one output, where MKL's single
        // product is a matrix-vector one) and an actor's with a wide input (whose first layer's
        // weight gradient a batched product sums otherwise at batch 256).
        let shapes = [(4, 3, Activation::Selu), (7, 1, Activation::Relu), (12, 2, Activation::Relu)];
        for ((inputs, outputs, activation), batch) in shapes.into_iter().flat_map(|shape| [1, 32, 100, 256].map(|batch| (shape, batch))) {
            let (singles, stacked_store, stacked, inputs) = problem_of(5, batch, inputs, outputs, activation);
            let outputs = stacked.forward(&Tensor::stack(&inputs, 0));
            // A loss per seed through the helpers the learners use, summed over seeds.
            let targets = outputs.detach().sin();
            super::super::huber(&outputs, &targets).mean_dim([-1i64].as_slice(), false, Kind::Float).sum(Kind::Float).backward();
            for (k, ((store, net), input)) in singles.iter().zip(&inputs).enumerate() {
                let output = net.forward(input);
                assert!(output.equal(&outputs.get(k as i64)), "{activation:?} {}→{}, seed {k}, batch {batch}: outputs differ", input.size()[1], output.size()[1]);
                let target = output.detach().sin();
                super::super::huber(&output, &target).mean(Kind::Float).backward();
                for (name, variable) in store.variables() {
                    let stacked_grad = stacked_store.variables()[&name].grad().get(k as i64);
                    assert!(variable.grad().equal(&stacked_grad), "{activation:?} {}→{}, seed {k}, batch {batch}: the gradient of {name} differs", input.size()[1], output.size()[1]);
                }
            }
        }
    }
}
