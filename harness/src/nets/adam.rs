//! Adam (Kingma & Ba 2015) over a VarStore's trainable variables, with its state (moments and
//! step count) as tensors exid owns, so a checkpoint holds it and a resumed run continues exactly.
//! tch's optimizer keeps that state inside libtorch, out of reach of a checkpoint.
//!
//! The update follows PyTorch's `torch.optim.Adam` (no weight decay, no amsgrad) operation for
//! operation: m ← β₁m + (1−β₁)g; v ← β₂v + (1−β₂)g²; denom = √v / √(1−β₂ᵗ) + ε;
//! θ ← θ − (lr / (1−β₁ᵗ))·m / denom.

use std::collections::BTreeMap;

use tch::{Tensor, nn};

#[derive(Debug)]
pub struct Adam {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Trainable variables by name (sorted, so state tensors line up across save and load).
    params: Vec<(String, Tensor)>,
    first: Vec<Tensor>,
    second: Vec<Tensor>,
    pub step: i64,
}

impl Adam {
    /// PyTorch's defaults: β = (0.9, 0.999), ε = 1e-8.
    pub fn new(store: &nn::VarStore, lr: f64) -> Adam {
        let variables: BTreeMap<String, Tensor> = store.variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
        let params: Vec<(String, Tensor)> = variables.into_iter().collect();
        let first = params.iter().map(|(_, p)| p.zeros_like()).collect();
        let second = params.iter().map(|(_, p)| p.zeros_like()).collect();
        Adam { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, params, first, second, step: 0 }
    }

    pub fn zero_grad(&mut self) {
        for (_, p) in &mut self.params {
            let mut grad = p.grad();
            if grad.defined() {
                let _ = grad.zero_();
            }
        }
    }

    /// Scale gradients so their global L2 norm is at most `max` (as torch's clip_grad_norm_).
    pub fn clip_grad_norm(&mut self, max: f64) {
        tch::no_grad(|| {
            let grads: Vec<Tensor> = self.params.iter().map(|(_, p)| p.grad()).filter(|g| g.defined()).collect();
            let norms: Vec<Tensor> = grads.iter().map(|g| g.norm().unsqueeze(0)).collect();
            if norms.is_empty() {
                return;
            }
            let total = Tensor::cat(&norms, 0).norm();
            let scale = (Tensor::from(max) / (total + 1e-6)).clamp_max(1.0);
            for mut g in grads {
                let _ = g.g_mul_(&scale);
            }
        });
    }

    pub fn step(&mut self) {
        self.step += 1;
        let bias1 = 1.0 - self.beta1.powi(self.step as i32);
        let bias2 = 1.0 - self.beta2.powi(self.step as i32);
        tch::no_grad(|| {
            for (((_, param), m), v) in self.params.iter_mut().zip(&mut self.first).zip(&mut self.second) {
                let grad = param.grad();
                if !grad.defined() {
                    continue;
                }
                let _ = m.g_mul_scalar_(self.beta1).g_add_(&(&grad * (1.0 - self.beta1)));
                let _ = v.g_mul_scalar_(self.beta2).g_add_(&(&grad * &grad * (1.0 - self.beta2)));
                let denom = v.sqrt() / bias2.sqrt() + self.eps;
                let _ = param.g_sub_(&(&*m / denom * (self.lr / bias1)));
            }
        });
    }

    pub fn backward_step(&mut self, loss: &Tensor) {
        self.zero_grad();
        loss.backward();
        self.step();
    }

    /// The state as named tensors, for a checkpoint (prefix them to share a file).
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut state = vec![("step".to_string(), Tensor::from(self.step))];
        for (((name, _), m), v) in self.params.iter().zip(&self.first).zip(&self.second) {
            state.push((format!("m.{name}"), m.shallow_clone()));
            state.push((format!("v.{name}"), v.shallow_clone()));
        }
        state
    }

    /// Restore a state written by [`Adam::state`]; every moment must be present and shaped alike.
    pub fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> anyhow::Result<()> {
        let step = state.get("step").ok_or_else(|| anyhow::anyhow!("the optimizer state has no step count"))?;
        self.step = i64::try_from(step)?;
        for (((name, param), m), v) in self.params.iter().zip(&mut self.first).zip(&mut self.second) {
            for (prefix, slot) in [("m", &mut *m), ("v", &mut *v)] {
                let saved = state.get(&format!("{prefix}.{name}")).ok_or_else(|| anyhow::anyhow!("the optimizer state lacks {prefix}.{name}"))?;
                anyhow::ensure!(saved.size() == param.size(), "the optimizer state {prefix}.{name} has shape {:?}, expected {:?}", saved.size(), param.size());
                tch::no_grad(|| slot.copy_(saved));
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
