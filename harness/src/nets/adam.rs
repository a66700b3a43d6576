//! Adam (Kingma & Ba 2015) over a VarStore's trainable variables, with its state (moments and
//! step count) as tensors exid owns, so a checkpoint holds it and a resumed run continues exactly.
//! tch's optimizer keeps that state inside libtorch, out of reach of a checkpoint.
//!
//! The update is `torch.optim.Adam`'s (no weight decay, no amsgrad):
//! m ← β₁m + (1−β₁)g; v ← β₂v + (1−β₂)g²; denom = √v / √(1−β₂ᵗ) + ε; θ ← θ − (lr / (1−β₁ᵗ))·m / denom.
//!
//! Speed: the variables, their gradients and both moments each live in one flat buffer (the
//! variables and gradients are views into it), so a step is a handful of operations over all
//! parameters at once instead of a dozen per tensor: on small networks libtorch's per-operation
//! cost, not arithmetic, dominates an update.

use std::collections::BTreeMap;

use tch::{Kind, Tensor, nn};

#[derive(Debug)]
pub struct Adam {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Trainable variables by name (sorted, so state tensors line up across save and load),
    /// with their place in the flat buffers.
    params: Vec<(String, Slot)>,
    /// Every variable's values, gradients and moments, concatenated in `params` order.
    values: Tensor,
    grads: Tensor,
    first: Tensor,
    second: Tensor,
    pub step: i64,
}

#[derive(Debug, Clone)]
struct Slot {
    offset: i64,
    shape: Vec<i64>,
}

impl Slot {
    fn numel(&self) -> i64 {
        self.shape.iter().product()
    }

    fn of(&self, flat: &Tensor) -> Tensor {
        flat.narrow(0, self.offset, self.numel()).view(self.shape.as_slice())
    }
}

impl Adam {
    /// PyTorch's defaults: β = (0.9, 0.999), ε = 1e-8. Moves `store`'s trainable variables (and
    /// their gradients) into flat buffers; every holder of a variable sees the same values.
    pub fn new(store: &nn::VarStore, lr: f64) -> Adam {
        let variables: BTreeMap<String, Tensor> = store.variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
        let mut offset = 0;
        let mut params = Vec::new();
        let mut tensors = Vec::new();
        for (name, tensor) in variables {
            let slot = Slot { offset, shape: tensor.size() };
            offset += slot.numel();
            params.push((name, slot));
            tensors.push(tensor);
        }
        let options = (Kind::Float, store.device());
        let values = Tensor::zeros([offset], options);
        let grads = Tensor::zeros([offset], options);
        if !tensors.is_empty() {
            // Give every variable a gradient (one backward of their sum), so that autograd
            // accumulates into it in place from now on, then point values and gradients at the
            // flat buffers.
            let total = tensors.iter().map(|p| p.sum(Kind::Float)).reduce(|a, b| a + b).expect("non-empty");
            total.backward();
            for (param, (_, slot)) in tensors.iter_mut().zip(&params) {
                let flat_value = slot.of(&values);
                tch::no_grad(|| flat_value.shallow_clone().copy_(param));
                param.set_data(&flat_value);
                param.grad().set_data(&slot.of(&grads));
            }
        }
        Adam { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, params, values, first: grads.zeros_like(), second: grads.zeros_like(), grads, step: 0 }
    }

    pub fn zero_grad(&mut self) {
        let _ = self.grads.zero_();
    }

    /// Scale gradients so their global L2 norm is at most `max` (as torch's clip_grad_norm_).
    pub fn clip_grad_norm(&mut self, max: f64) {
        tch::no_grad(|| {
            let scale = (Tensor::from(max) / (self.grads.norm() + 1e-6)).clamp_max(1.0);
            let _ = self.grads.g_mul_(&scale);
        });
    }

    pub fn step(&mut self) {
        self.step += 1;
        let bias1 = 1.0 - self.beta1.powi(self.step as i32);
        let bias2 = 1.0 - self.beta2.powi(self.step as i32);
        tch::no_grad(|| {
            let _ = self.first.lerp_(&self.grads, 1.0 - self.beta1);
            let _ = self.second.g_mul_scalar_(self.beta2).addcmul_(&(&self.grads * (1.0 - self.beta2)), &self.grads);
            let mut denom = self.second.sqrt();
            let _ = denom.g_div_scalar_(bias2.sqrt()).g_add_scalar_(self.eps);
            let _ = self.values.addcdiv_(&(&self.first * (-self.lr / bias1)), &denom);
        });
    }

    pub fn backward_step(&mut self, loss: &Tensor) {
        self.zero_grad();
        loss.backward();
        self.step();
    }

    /// A step on a loss of one value per seed (a stack's [K]; a single run's: one value): their
    /// sum gives each seed's parameters its own loss's gradient.
    pub fn seeds_step(&mut self, loss: &Tensor) {
        self.backward_step(&loss.sum(Kind::Float));
    }

    /// The state as named tensors, for a checkpoint (prefix them to share a file).
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut state = vec![("step".to_string(), Tensor::from(self.step))];
        for (name, slot) in &self.params {
            state.push((format!("m.{name}"), slot.of(&self.first)));
            state.push((format!("v.{name}"), slot.of(&self.second)));
        }
        state
    }

    /// Restore a state written by [`Adam::state`]; every moment must be present and shaped alike.
    pub fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> anyhow::Result<()> {
        let step = state.get("step").ok_or_else(|| anyhow::anyhow!("the optimizer state has no step count"))?;
        self.step = i64::try_from(step)?;
        for (name, slot) in &self.params {
            for (prefix, flat) in [("m", &self.first), ("v", &self.second)] {
                let saved = state.get(&format!("{prefix}.{name}")).ok_or_else(|| anyhow::anyhow!("the optimizer state lacks {prefix}.{name}"))?;
                anyhow::ensure!(saved.size() == slot.shape, "the optimizer state {prefix}.{name} has shape {:?}, expected {:?}", saved.size(), slot.shape);
                tch::no_grad(|| slot.of(flat).copy_(saved));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::{Module, OptimizerConfig};

    fn problem(seed: u64) -> (nn::VarStore, crate::nets::Mlp, Tensor, Tensor) {
        let store = nn::VarStore::new(tch::Device::Cpu);
        let net = crate::nets::Mlp::new(&store.root(), 3, &[8], 2, &mut crate::seed::rng(seed, "adam-test"));
        let mut rng = crate::seed::rng(seed, "adam-data");
        (store, net, crate::nets::normal(&mut rng, &[16, 3], 1.0), crate::nets::normal(&mut rng, &[16, 2], 1.0))
    }

    #[test]
    fn matches_libtorch_adam() {
        let (ours_store, ours_net, x, y) = problem(1);
        let (theirs_store, theirs_net, _, _) = problem(1);
        let mut ours = Adam::new(&ours_store, 1e-2);
        let mut theirs = nn::Adam::default().build(&theirs_store, 1e-2).unwrap();
        for _ in 0..20 {
            ours.backward_step(&ours_net.forward(&x).mse_loss(&y, tch::Reduction::Mean));
            theirs.backward_step(&theirs_net.forward(&x).mse_loss(&y, tch::Reduction::Mean));
        }
        let a = ours_net.forward(&x);
        let b = theirs_net.forward(&x);
        let gap = f64::try_from((a - b).abs().max()).unwrap();
        assert!(gap < 1e-5, "after 20 steps the outputs differ by {gap}");
    }

    #[test]
    fn state_round_trip_continues_exactly() {
        let (store, net, x, y) = problem(2);
        let mut adam = Adam::new(&store, 1e-2);
        for _ in 0..5 {
            adam.backward_step(&net.forward(&x).mse_loss(&y, tch::Reduction::Mean));
        }
        let saved_state: BTreeMap<String, Tensor> = adam.state().into_iter().map(|(n, t)| (n, t.copy())).collect();
        let saved_params: Vec<(String, Tensor)> = store.variables().into_iter().map(|(n, t)| (n, t.copy())).collect();
        for _ in 0..5 {
            adam.backward_step(&net.forward(&x).mse_loss(&y, tch::Reduction::Mean));
        }
        let straight = net.forward(&x);

        let (resumed_store, resumed_net, _, _) = problem(3);
        tch::no_grad(|| {
            for (name, value) in &saved_params {
                resumed_store.variables().get_mut(name).expect("same layout").copy_(value);
            }
        });
        let mut resumed = Adam::new(&resumed_store, 1e-2);
        resumed.load_state(&saved_state).unwrap();
        for _ in 0..5 {
            resumed.backward_step(&resumed_net.forward(&x).mse_loss(&y, tch::Reduction::Mean));
        }
        assert!(resumed_net.forward(&x).equal(&straight), "resume from the state is bit-identical");
    }
}
