//! Networks shared by every learner: the MLP of the ExID and Schweighofer et al. code
//! (Linear–SELU blocks, Kaiming-normal fan-in weights, zero biases), target-network copies,
//! and the Huber loss.
//!
//! Randomness never comes from libtorch's global generator, which every thread of a process
//! shares: weights, minibatch indices and dropout masks are drawn from the caller's own seeded
//! stream, so two learners in one process (tests, a library user) stay reproducible.

pub mod adam;
pub mod stack;

use rand::{Rng, RngExt};
use rand_distr::StandardNormal;
use tch::nn::{self, Module};
use tch::{Kind, Tensor};

/// Keep freed memory in the process's heap. glibc hands blocks above its mmap threshold back to
/// the kernel as soon as they are freed, so every temporary tensor the size of a 256×256 layer
/// would cost fresh page faults at every update (measured: several percent of an update in the
/// kernel). Called once at start-up, before any allocation of that size.
pub fn keep_freed_memory() {
    // SAFETY: mallopt only adjusts allocator parameters; 32 MiB is glibc's largest mmap threshold.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
    }
}

/// The activation between an MLP's layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// SELU: the discrete ExID and Schweighofer et al. networks.
    Selu,
    /// ReLU: the SAC-family networks of the continuous extension.
    Relu,
}

/// An MLP with an optional dropout before the output layer (active only in MC-dropout passes,
/// never in ordinary forwards).
#[derive(Debug)]
pub struct Mlp {
    hidden: Vec<nn::Linear>,
    output: nn::Linear,
    activation: Activation,
}

impl Mlp {
    /// `inputs → hidden[0] → … → outputs`, SELU between layers, weights from `rng`.
    pub fn new(path: &nn::Path, inputs: i64, hidden: &[i64], outputs: i64, rng: &mut impl Rng) -> Mlp {
        Mlp::with_activation(path, inputs, hidden, outputs, Activation::Selu, rng)
    }

    /// As [`Mlp::new`] with another activation (Kaiming-normal weights with ReLU's gain √2 for ReLU).
    pub fn with_activation(path: &nn::Path, inputs: i64, hidden: &[i64], outputs: i64, activation: Activation, rng: &mut impl Rng) -> Mlp {
        let gain = match activation {
            Activation::Selu => 1.0,
            Activation::Relu => 2f64.sqrt(),
        };
        let mut layers = Vec::new();
        let mut width = inputs;
        for (index, &size) in hidden.iter().enumerate() {
            layers.push(linear(&(path / format!("hidden{index}")), width, size, gain, rng));
            width = size;
        }
        Mlp { hidden: layers, output: linear(&(path / "output"), width, outputs, 1.0, rng), activation }
    }

    /// The last hidden layer's activations (the features the output layer reads).
    pub fn features(&self, input: &Tensor) -> Tensor {
        self.hidden.iter().fold(input.shallow_clone(), |x, layer| match self.activation {
            Activation::Selu => layer.forward(&x).selu(),
            Activation::Relu => layer.forward(&x).relu(),
        })
    }

    pub fn head(&self, features: &Tensor) -> Tensor {
        self.output.forward(features)
    }

    /// `passes` stochastic forwards with (inverted) dropout `p` on the last hidden layer (MC
    /// dropout, Gal & Ghahramani 2016), masks drawn from `rng`: [passes, B, outputs]. The hidden
    /// features are computed once; only the output layer runs per pass.
    pub fn mc_dropout(&self, input: &Tensor, p: f64, passes: i64, rng: &mut impl Rng) -> Tensor {
        let features = self.features(input).unsqueeze(0);
        let mut size = features.size();
        size[0] = passes;
        let count = size.iter().product::<i64>() as usize;
        let scale = (1.0 / (1.0 - p)) as f32;
        let keep: Vec<f32> = (0..count).map(|_| if rng.random::<f64>() < p { 0.0 } else { scale }).collect();
        let mask = Tensor::from_slice(&keep).view(size.as_slice());
        self.head(&(features * mask))
    }
}

impl Module for Mlp {
    fn forward(&self, input: &Tensor) -> Tensor {
        self.head(&self.features(input))
    }
}

/// Kaiming-normal (fan-in, gain for linear layers) weights and zero biases, as both reference
/// codebases initialise their SELU networks.
fn linear(path: &nn::Path, inputs: i64, outputs: i64, gain: f64, rng: &mut impl Rng) -> nn::Linear {
    let config = nn::LinearConfig { ws_init: nn::Init::Const(0.0), bs_init: Some(nn::Init::Const(0.0)), bias: true };
    let mut layer = nn::linear(path, inputs, outputs, config);
    let std = gain * (1.0 / inputs as f64).sqrt();
    let weights = normal(rng, &[outputs, inputs], std);
    tch::no_grad(|| layer.ws.copy_(&weights));
    layer
}

/// N(0, std²) values of the given shape from `rng`.
pub fn normal(rng: &mut impl Rng, shape: &[i64], std: f64) -> Tensor {
    let count = shape.iter().product::<i64>() as usize;
    let values: Vec<f32> = (0..count).map(|_| (rng.sample::<f64, _>(StandardNormal) * std) as f32).collect();
    Tensor::from_slice(&values).view(shape)
}

/// A source of Gaussian noise for a learner's sampling: one seed's stream, or the streams of a
/// stack's seeds (`algos::pack::SeedStreams`), each seed's slice drawn from its own.
pub trait Normal {
    /// N(0, std²) values shaped `shape` (a stack's shape leads with its seed axis).
    fn normal(&mut self, shape: &[i64], std: f64) -> Tensor;
}

impl Normal for rand_pcg::Pcg64 {
    fn normal(&mut self, shape: &[i64], std: f64) -> Tensor {
        normal(self, shape, std)
    }
}

/// `count` uniform indices in [0, high) from `rng`, as an i64 tensor (a minibatch's rows).
pub fn sample_indices(rng: &mut impl Rng, high: i64, count: i64) -> Tensor {
    let rows: Vec<i64> = (0..count).map(|_| rng.random_range(0..high)).collect();
    Tensor::from_slice(&rows)
}

/// Copy every variable of `source` into `target` (a hard target-network update).
pub fn hard_update(target: &mut nn::VarStore, source: &nn::VarStore) {
    target.copy(source).expect("target and source networks are built by the same code");
}

/// target ← τ·source + (1 − τ)·target (Polyak averaging).
pub fn soft_update(target: &mut nn::VarStore, source: &nn::VarStore, tau: f64) {
    let sources = source.variables();
    tch::no_grad(|| {
        for (name, mut variable) in target.variables() {
            let value = &sources[&name];
            let _ = variable.g_mul_scalar_(1.0 - tau).g_add_(&(value * tau));
        }
    });
}

// The helpers below work on the last axes, so that the same loss code serves one learner ([B]
// rows) and a stack of K seeds ([K, B] rows, see `stack`): reductions stay within a seed.

/// Huber loss (δ = 1), the mean over the batch (the last axis): smooth L1, as DQN uses. The
/// same bits as libtorch's mean reduction, its gradient included (tested in `stack`).
pub fn huber(prediction: &Tensor, target: &Tensor) -> Tensor {
    prediction.smooth_l1_loss(target, tch::Reduction::None, 1.0).mean_dim([-1i64].as_slice(), false, Kind::Float)
}

/// The mean over the batch (the last axis): one value per seed of a stack.
pub fn batch_mean(values: &Tensor) -> Tensor {
    values.mean_dim([-1i64].as_slice(), false, Kind::Float)
}

/// The mean over a batch of rows of `d` values each ([B, d] → a scalar, a stack's [K, B, d] → [K]).
pub fn rows_mean(values: &Tensor) -> Tensor {
    batch_mean(&values.flatten(-2, -1))
}

/// The largest entry of a batch of rows ([B, n] → a scalar, [K, B, n] → [K]).
pub fn batch_max(values: &Tensor) -> Tensor {
    values.flatten(-2, -1).amax([-1i64].as_slice(), false)
}

/// Q(s, a) for the actions taken: gather along the action axis.
pub fn q_taken(q: &Tensor, actions: &Tensor) -> Tensor {
    q.gather(-1, &actions.unsqueeze(-1), false).squeeze_dim(-1)
}

/// The entries of a per-row dataset column at a minibatch's row indices, shaped as the indices
/// ([B], or a stack's [K, B]).
pub fn rows_of(column: &Tensor, rows: &Tensor) -> Tensor {
    column.index_select(0, &rows.flatten(0, -1)).view_as(rows)
}

/// Greedy actions (i64 [B]).
pub fn greedy(q: &Tensor) -> Tensor {
    q.argmax(-1, false)
}

/// f32 states [B, d] from a slice of rows (boundary code: shapes checked here, not on the hot path).
pub fn states_tensor(rows: &[f32], dims: usize) -> Tensor {
    Tensor::from_slice(rows).view([(rows.len() / dims) as i64, dims as i64]).to_kind(Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn huber_matches_a_hand_computation() {
        let prediction = Tensor::from_slice(&[0.0f32, 0.0, 3.0]);
        let target = Tensor::from_slice(&[0.5f32, 2.0, 3.0]);
        // 0.5·0.5² = 0.125; |2| − 0.5 = 1.5; 0 → mean 1.625 / 3
        let loss = huber(&prediction, &target).double_value(&[]);
        assert!((loss - 1.625 / 3.0).abs() < 1e-7, "{loss}");
    }

    #[test]
    fn same_seed_same_weights_other_seed_other_weights() {
        let build = |seed| {
            let vs = nn::VarStore::new(tch::Device::Cpu);
            let net = Mlp::new(&vs.root(), 4, &[8, 8], 2, &mut crate::seed::rng(seed, "test"));
            net.forward(&Tensor::ones([1, 4], (Kind::Float, tch::Device::Cpu)))
        };
        assert!(build(1).equal(&build(1)));
        assert!(!build(1).equal(&build(2)));
    }
}
