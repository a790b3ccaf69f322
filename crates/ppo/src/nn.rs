//! The multi-layer perceptron, its optimiser and initialisation.
//!
//! Layers compute `Y = act(X·W + b)` on row-major batches (`X` is `batch × in`, `W` is `in × out`).
//! The products go through module `gemm`: AVX-512F or AVX2 + FMA kernels for `X·W` and `δ·Wᵀ`
//! where the CPU has them, matrixmultiply's `sgemm` otherwise, with the same results on every CPU with FMA.
//! Gradients are written by hand and checked against finite differences in the tests.

use crate::gemm::{Layout, Operands, Update, matmul};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

/// A differentiable function of a batch of rows with trainable `f32` parameters.
///
/// The crate's policy, value, discriminator and curiosity networks are [`Mlp`]s; this trait is the
/// seam another backend would implement. Only three methods are required.
pub trait Network {
    /// Computes the outputs of `batch` input rows (`input.len() == batch * input_dim`) and keeps
    /// what [`Network::backward`] needs. Returns `batch * output_dim` values, row-major.
    ///
    /// # Panics
    /// If `input.len() != batch * input_dim` (a programming error, like an out-of-range index).
    fn forward(&mut self, input: &[f32], batch: usize) -> &[f32];

    /// Back-propagates `grad_output` (∂loss/∂output of the last forward, same shape as its output),
    /// **adds** ∂loss/∂θ into the gradient buffer and returns ∂loss/∂input (`batch * input_dim`).
    ///
    /// # Panics
    /// If `grad_output` does not have the shape of the last forward's output.
    fn backward(&mut self, grad_output: &[f32]) -> &[f32];

    /// The flat parameter vector and its gradient accumulator (same length).
    fn parameters_and_gradients(&mut self) -> (&mut [f32], &mut [f32]);

    /// Sets the accumulated gradient to zero.
    fn zero_grad(&mut self) {
        self.parameters_and_gradients().1.fill(0.0);
    }
}

/// Element-wise activation of a layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum Activation {
    /// `f(x) = x` (the output layer of every network here).
    Identity,
    /// `f(x) = max(x, 0)`.
    Relu,
    /// `f(x) = tanh(x)`.
    Tanh,
    /// Swish / SiLU, `f(x) = x·σ(x)`, the activation ML-Agents' network bodies use.
    #[default]
    Swish,
}

/// `tanh` as a rational function (the 13/6 minimax approximation Eigen uses for `f32`), clamped
/// to ±7.9053 where it reaches ±1 in `f32`. The profile of a small-network training run showed
/// glibc's `tanhf` taking over two thirds of the time; this form has no branches or library calls,
/// vectorises, and stays within a few `f32` ulps of `tanh` (checked in the tests).
#[inline]
pub fn fast_tanh(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    let x = x.clamp(-CLAMP, CLAMP);
    let x2 = x * x;
    let mut p = x2 * -2.760_768_5e-16 + 2.000_188e-13;
    p = x2 * p + -8.604_672e-11;
    p = x2 * p + 5.122_297e-8;
    p = x2 * p + 1.485_722_4e-5;
    p = x2 * p + 6.372_619_3e-4;
    p = x2 * p + 4.893_524_6e-3;
    p *= x;
    let mut q = x2 * 1.198_258_4e-6 + 1.185_347_1e-4;
    q = x2 * q + 2.268_434_6e-3;
    q = x2 * q + 4.893_525e-3;
    p / q
}

/// The logistic function `σ(x) = ½ + ½·tanh(x/2)`, through [`fast_tanh`].
#[inline]
pub fn sigmoid(x: f32) -> f32 {
    0.5 + 0.5 * fast_tanh(0.5 * x)
}

impl Activation {
    /// Writes `f(pre)` into `out`. For Swish, `pre` is then overwritten with `σ(pre)`, all that
    /// the derivative needs besides `out` (saves recomputing the sigmoid in the backward pass).
    fn apply(self, pre: &mut [f32], out: &mut [f32]) {
        match self {
            Activation::Identity => out.copy_from_slice(pre),
            Activation::Relu => out
                .iter_mut()
                .zip(pre.iter())
                .for_each(|(o, &x)| *o = x.max(0.0)),
            Activation::Tanh => out
                .iter_mut()
                .zip(pre.iter())
                .for_each(|(o, &x)| *o = fast_tanh(x)),
            Activation::Swish => out.iter_mut().zip(pre).for_each(|(o, x)| {
                let s = sigmoid(*x);
                *o = *x * s;
                *x = s;
            }),
        }
    }

    /// Multiplies `grad` by `f'(pre)` given what [`Activation::apply`] left in `pre` and `out`.
    fn backward(self, pre: &[f32], out: &[f32], grad: &mut [f32]) {
        match self {
            Activation::Identity => {}
            Activation::Relu => grad.iter_mut().zip(pre).for_each(|(g, &x)| {
                if x <= 0.0 {
                    *g = 0.0;
                }
            }),
            Activation::Tanh => grad
                .iter_mut()
                .zip(out)
                .for_each(|(g, &y)| *g *= 1.0 - y * y),
            // d/dx x·σ(x) = σ + x·σ·(1 − σ) = σ + y·(1 − σ), with σ stored in `pre`.
            Activation::Swish => grad
                .iter_mut()
                .zip(pre.iter().zip(out))
                .for_each(|(g, (&s, &y))| *g *= s + y * (1.0 - s)),
        }
    }
}

/// The serialisable description of an [`Mlp`]: layer sizes, activations and parameters.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct MlpData {
    /// Layer widths, input first and output last (at least two entries).
    pub sizes: Vec<usize>,
    /// Activation of every hidden layer.
    pub hidden_activation: Activation,
    /// Activation of the output layer.
    pub output_activation: Activation,
    /// Flat parameters: for each layer its `in × out` row-major weights, then its `out` biases.
    pub params: Vec<f32>,
}

/// Why an [`MlpData`] does not describe a network.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum MlpError {
    /// Fewer than two sizes, a zero width, or widths whose parameter count overflows a `usize`.
    #[error(
        "layer sizes {0:?} need at least an input and an output, all non-zero, with a parameter count that fits a usize"
    )]
    BadSizes(Vec<usize>),
    /// The parameter vector's length does not match the layer sizes.
    #[error("layer sizes need {expected} parameters, found {found}")]
    ParamCount {
        /// Parameters the sizes imply.
        expected: usize,
        /// Parameters given.
        found: usize,
    },
    /// A parameter is NaN or infinite.
    #[error("parameter {0} is not finite")]
    NonFinite(usize),
}

/// A fully connected network with hand-written forward and backward passes.
///
/// Work buffers grow to the largest batch seen and are then reused, so steady-state training
/// allocates nothing.
#[derive(Debug, Clone)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(try_from = "MlpData", into = "MlpData"))]
pub struct Mlp {
    sizes: Vec<usize>,
    hidden_activation: Activation,
    output_activation: Activation,
    params: Vec<f32>,
    grads: Vec<f32>,
    /// Offset of each layer's weights in `params`; its biases follow at `offset + in * out`.
    offsets: Vec<usize>,
    batch: usize,
    /// `acts[0]` is the input, `acts[l + 1]` the output of layer `l`.
    acts: Vec<Vec<f32>>,
    pres: Vec<Vec<f32>>,
    delta: Vec<f32>,
    delta_prev: Vec<f32>,
    /// The products' packed copy of their right operand.
    pack: Vec<f32>,
}

/// The parameters of a network of `sizes` (weights and biases), or `None` where the count does
/// not fit a `usize` (a damaged file's sizes).
fn param_count(sizes: &[usize]) -> Option<usize> {
    sizes.windows(2).try_fold(0usize, |total, w| {
        w[0].checked_mul(w[1])?
            .checked_add(w[1])?
            .checked_add(total)
    })
}

impl TryFrom<MlpData> for Mlp {
    type Error = MlpError;
    fn try_from(data: MlpData) -> Result<Self, MlpError> {
        Mlp::from_data(data)
    }
}

impl From<Mlp> for MlpData {
    fn from(mlp: Mlp) -> Self {
        mlp.to_data()
    }
}

impl Mlp {
    /// A network with orthogonally initialised weights (gain `√2` on hidden layers, `output_gain`
    /// on the last) and zero biases.
    ///
    /// # Errors
    /// [`MlpError::BadSizes`] if `sizes` has fewer than two entries or a zero.
    pub fn new<R: Rng + ?Sized>(
        sizes: &[usize],
        hidden_activation: Activation,
        output_activation: Activation,
        output_gain: f32,
        rng: &mut R,
    ) -> Result<Self, MlpError> {
        let count = param_count(sizes).filter(|_| sizes.len() >= 2 && !sizes.contains(&0));
        let Some(count) = count else {
            return Err(MlpError::BadSizes(sizes.to_vec()));
        };
        let mut params = vec![0.0; count];
        let mut offset = 0;
        let layers = sizes.len() - 1;
        for (l, w) in sizes.windows(2).enumerate() {
            let gain = if l + 1 == layers {
                output_gain
            } else {
                std::f32::consts::SQRT_2
            };
            orthogonal_init(
                &mut params[offset..offset + w[0] * w[1]],
                w[0],
                w[1],
                gain,
                rng,
            );
            offset += w[0] * w[1] + w[1];
        }
        Mlp::from_data(MlpData {
            sizes: sizes.to_vec(),
            hidden_activation,
            output_activation,
            params,
        })
    }

    /// Rebuilds a network from its description.
    ///
    /// # Errors
    /// [`MlpError`] if the sizes are unusable, the parameter count is wrong or a parameter is not finite.
    pub fn from_data(data: MlpData) -> Result<Self, MlpError> {
        let MlpData {
            sizes,
            hidden_activation,
            output_activation,
            params,
        } = data;
        let expected = param_count(&sizes).filter(|_| sizes.len() >= 2 && !sizes.contains(&0));
        let Some(expected) = expected else {
            return Err(MlpError::BadSizes(sizes));
        };
        if params.len() != expected {
            return Err(MlpError::ParamCount {
                expected,
                found: params.len(),
            });
        }
        if let Some(i) = params.iter().position(|p| !p.is_finite()) {
            return Err(MlpError::NonFinite(i));
        }
        let mut offsets = Vec::with_capacity(sizes.len() - 1);
        let mut offset = 0;
        for w in sizes.windows(2) {
            offsets.push(offset);
            offset += w[0] * w[1] + w[1];
        }
        Ok(Mlp {
            grads: vec![0.0; params.len()],
            acts: vec![Vec::new(); sizes.len()],
            pres: vec![Vec::new(); sizes.len() - 1],
            sizes,
            hidden_activation,
            output_activation,
            params,
            offsets,
            batch: 0,
            delta: Vec::new(),
            delta_prev: Vec::new(),
            pack: Vec::new(),
        })
    }

    /// The serialisable description (sizes, activations, parameters).
    pub fn to_data(&self) -> MlpData {
        MlpData {
            sizes: self.sizes.clone(),
            hidden_activation: self.hidden_activation,
            output_activation: self.output_activation,
            params: self.params.clone(),
        }
    }

    /// Width of the input.
    pub fn input_dim(&self) -> usize {
        self.sizes[0]
    }

    /// Width of the output.
    pub fn output_dim(&self) -> usize {
        *self.sizes.last().unwrap_or(&0)
    }

    /// Layer widths, input first.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    /// The flat parameters.
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// The accumulated gradient.
    pub fn grads(&self) -> &[f32] {
        &self.grads
    }

    /// Layer `l`'s weights (`in × out`, row-major), biases (`out`) and activation, or `None` past
    /// the last layer.
    pub fn layer(&self, l: usize) -> Option<(&[f32], &[f32], Activation)> {
        let (&inputs, &outputs) = (self.sizes.get(l)?, self.sizes.get(l + 1)?);
        let weights = self.offsets[l];
        let biases = weights + inputs * outputs;
        let activation = if l + 2 == self.sizes.len() {
            self.output_activation
        } else {
            self.hidden_activation
        };
        Some((
            &self.params[weights..biases],
            &self.params[biases..biases + outputs],
            activation,
        ))
    }

    /// Pre-activations of layer `layer` from the last forward pass (`batch × width`); for Swish
    /// layers the buffer holds `σ(pre)` instead.
    #[cfg(test)]
    fn pre_activations(&self, layer: usize) -> &[f32] {
        let n = self.batch * self.sizes[layer + 1];
        &self.pres[layer][..n]
    }

    fn activation_of(&self, layer: usize) -> Activation {
        if layer + 2 == self.sizes.len() {
            self.output_activation
        } else {
            self.hidden_activation
        }
    }
}

fn grow(buf: &mut Vec<f32>, n: usize) {
    if buf.len() < n {
        buf.resize(n, 0.0);
    }
}

impl Network for Mlp {
    fn forward(&mut self, input: &[f32], batch: usize) -> &[f32] {
        let in_dim = self.sizes[0];
        assert_eq!(
            input.len(),
            batch * in_dim,
            "Mlp::forward: input has {} values, expected batch {batch} × {in_dim}",
            input.len()
        );
        self.batch = batch;
        grow(&mut self.acts[0], batch * in_dim);
        self.acts[0][..batch * in_dim].copy_from_slice(input);
        for l in 0..self.sizes.len() - 1 {
            let (i, o) = (self.sizes[l], self.sizes[l + 1]);
            let (wo, bo) = (self.offsets[l], self.offsets[l] + i * o);
            grow(&mut self.pres[l], batch * o);
            let bias = &self.params[bo..bo + o];
            let pre = &mut self.pres[l][..batch * o];
            for row in pre.chunks_exact_mut(o) {
                row.copy_from_slice(bias);
            }
            let ops = Operands {
                a: &self.acts[l],
                a_layout: Layout::RowMajor,
                b: &self.params[wo..wo + i * o],
                b_layout: Layout::RowMajor,
                m: batch,
                k: i,
                n: o,
            };
            matmul(ops, pre, Update::Accumulate, &mut self.pack);
            let act = self.activation_of(l);
            let out = &mut self.acts[l + 1];
            grow(out, batch * o);
            act.apply(&mut self.pres[l][..batch * o], &mut out[..batch * o]);
        }
        let last = self.sizes.len() - 1;
        &self.acts[last][..batch * self.sizes[last]]
    }

    fn backward(&mut self, grad_output: &[f32]) -> &[f32] {
        self.backward_impl(grad_output, true);
        &self.delta[..self.batch * self.sizes[0]]
    }

    fn parameters_and_gradients(&mut self) -> (&mut [f32], &mut [f32]) {
        (&mut self.params, &mut self.grads)
    }
}

impl Mlp {
    /// [`Network::backward`] without the input gradient (saves the first layer's `δ·Wᵀ` product
    /// when the input is data, not a variable).
    pub fn backward_params_only(&mut self, grad_output: &[f32]) {
        self.backward_impl(grad_output, false);
    }

    fn backward_impl(&mut self, grad_output: &[f32], input_grad: bool) {
        let batch = self.batch;
        let layers = self.sizes.len() - 1;
        let out_dim = self.sizes[layers];
        assert_eq!(
            grad_output.len(),
            batch * out_dim,
            "Mlp::backward: gradient shape differs from the last forward's output"
        );
        grow(&mut self.delta, batch * out_dim);
        self.delta[..batch * out_dim].copy_from_slice(grad_output);
        for l in (0..layers).rev() {
            let (i, o) = (self.sizes[l], self.sizes[l + 1]);
            let (wo, bo) = (self.offsets[l], self.offsets[l] + i * o);
            let act = self.activation_of(l);
            act.backward(
                &self.pres[l][..batch * o],
                &self.acts[l + 1][..batch * o],
                &mut self.delta[..batch * o],
            );
            // dW += Xᵀ·δ
            let ops = Operands {
                a: &self.acts[l],
                a_layout: Layout::Transposed,
                b: &self.delta,
                b_layout: Layout::RowMajor,
                m: i,
                k: batch,
                n: o,
            };
            matmul(
                ops,
                &mut self.grads[wo..wo + i * o],
                Update::Accumulate,
                &mut self.pack,
            );
            let db = &mut self.grads[bo..bo + o];
            for row in self.delta[..batch * o].chunks_exact(o) {
                db.iter_mut().zip(row).for_each(|(g, &d)| *g += d);
            }
            if l == 0 && !input_grad {
                break;
            }
            // δ_prev = δ·Wᵀ
            grow(&mut self.delta_prev, batch * i);
            let ops = Operands {
                a: &self.delta,
                a_layout: Layout::RowMajor,
                b: &self.params[wo..wo + i * o],
                b_layout: Layout::Transposed,
                m: batch,
                k: o,
                n: i,
            };
            matmul(ops, &mut self.delta_prev, Update::Overwrite, &mut self.pack);
            std::mem::swap(&mut self.delta, &mut self.delta_prev);
        }
    }
}

/// Fills the `rows × cols` row-major matrix `w` with a scaled (semi-)orthogonal matrix: Gaussian
/// entries orthonormalised by modified Gram–Schmidt, then multiplied by `gain` (Saxe et al. 2014;
/// the initialisation PPO implementations use).
///
/// # Panics
/// If `w` holds fewer than `rows × cols` values.
pub fn orthogonal_init<R: Rng + ?Sized>(
    w: &mut [f32],
    rows: usize,
    cols: usize,
    gain: f32,
    rng: &mut R,
) {
    // Orthonormalise the `k` vectors of length `n` (n >= k), then lay them out as rows or columns.
    let (n, k) = if rows >= cols {
        (rows, cols)
    } else {
        (cols, rows)
    };
    let mut q: Vec<f64> = (0..n * k)
        .map(|_| StandardNormal.sample(&mut *rng))
        .collect();
    for j in 0..k {
        for p in 0..j {
            let dot: f64 = (0..n).map(|r| q[j * n + r] * q[p * n + r]).sum();
            for r in 0..n {
                q[j * n + r] -= dot * q[p * n + r];
            }
        }
        let norm: f64 = (0..n).map(|r| q[j * n + r].powi(2)).sum::<f64>().sqrt();
        let norm = if norm > 1e-12 { norm } else { 1.0 };
        for r in 0..n {
            q[j * n + r] /= norm;
        }
    }
    for r in 0..rows {
        for c in 0..cols {
            // vector index j, component index t
            let (j, t) = if rows >= cols { (c, r) } else { (r, c) };
            w[r * cols + c] = (q[j * n + t] * gain as f64) as f32;
        }
    }
}

/// Adam (Kingma & Ba 2015) with bias correction:
/// `m ← β₁m + (1−β₁)g`, `v ← β₂v + (1−β₂)g²`, `θ ← θ − lr·m̂/(√v̂ + ε)`.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(try_from = "AdamRecord")
)]
pub struct Adam {
    m: Vec<f32>,
    v: Vec<f32>,
    t: u64,
    /// First-moment decay β₁ (0.9).
    pub beta1: f32,
    /// Second-moment decay β₂ (0.999).
    pub beta2: f32,
    /// Denominator guard ε (1e-8, PyTorch's default as ML-Agents uses).
    pub eps: f32,
}

/// An [`Adam`] state as read back, before its moments are checked to be as long as each other.
#[cfg(feature = "serde")]
#[derive(serde::Deserialize)]
struct AdamRecord {
    m: Vec<f32>,
    v: Vec<f32>,
    t: u64,
    beta1: f32,
    beta2: f32,
    eps: f32,
}

#[cfg(feature = "serde")]
impl TryFrom<AdamRecord> for Adam {
    type Error = String;

    fn try_from(r: AdamRecord) -> Result<Self, String> {
        if r.m.len() != r.v.len() {
            return Err(format!(
                "Adam's moments differ in length ({} and {})",
                r.m.len(),
                r.v.len()
            ));
        }
        Ok(Adam {
            m: r.m,
            v: r.v,
            t: r.t,
            beta1: r.beta1,
            beta2: r.beta2,
            eps: r.eps,
        })
    }
}

impl Adam {
    /// Optimiser state for `n` parameters with the usual constants.
    pub fn new(n: usize) -> Self {
        Adam {
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }

    /// Number of parameters this state is for.
    pub fn len(&self) -> usize {
        self.m.len()
    }

    /// Whether both moments hold `params` entries (a check of a deserialised optimiser).
    pub(crate) fn fits(&self, params: usize) -> bool {
        self.m.len() == params && self.v.len() == params
    }

    /// Whether the state is for zero parameters.
    pub fn is_empty(&self) -> bool {
        self.m.is_empty()
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// One update of `params` from `grads` at learning rate `lr`.
    ///
    /// # Panics
    /// In debug builds, if `params` is not as long as the optimiser's moments (built for it with
    /// [`Adam::new`]); in release builds only the common prefix is updated.
    pub fn step(&mut self, params: &mut [f32], grads: &[f32], lr: f32) {
        debug_assert_eq!(params.len(), self.m.len());
        self.t += 1;
        let t = self.t as i32;
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2 = 1.0 - self.beta2.powi(t);
        let step = lr / bc1;
        let inv_bc2_sqrt = 1.0 / bc2.sqrt();
        let (b1, b2, eps) = (self.beta1, self.beta2, self.eps);
        // Equal-length slices and plain indexing let the loop vectorise (sqrt and div included).
        let n = params.len().min(grads.len()).min(self.m.len());
        let (p, g) = (&mut params[..n], &grads[..n]);
        let (m, v) = (&mut self.m[..n], &mut self.v[..n]);
        for i in 0..n {
            let gi = g[i];
            let mi = b1 * m[i] + (1.0 - b1) * gi;
            let vi = b2 * v[i] + (1.0 - b2) * gi * gi;
            m[i] = mi;
            v[i] = vi;
            p[i] -= step * mi / (vi.sqrt() * inv_bc2_sqrt + eps);
        }
    }

    /// Convenience: an Adam step of a network from its accumulated gradient.
    pub fn step_network<N: Network + ?Sized>(&mut self, net: &mut N, lr: f32) {
        let (p, g) = net.parameters_and_gradients();
        self.step(p, g, lr);
    }
}

/// Global gradient-norm clipping across several gradient buffers: if `‖g‖₂ > max_norm`, every
/// gradient is scaled by `max_norm / ‖g‖₂`. Returns the norm before clipping.
pub fn clip_global_norm(grads: &mut [&mut [f32]], max_norm: f32) -> f32 {
    let sq: f64 = grads
        .iter()
        .flat_map(|g| g.iter())
        .map(|&x| (x as f64) * (x as f64))
        .sum();
    let norm = sq.sqrt() as f32;
    if norm > max_norm && norm > 0.0 {
        let scale = max_norm / norm;
        for g in grads.iter_mut() {
            g.iter_mut().for_each(|x| *x *= scale);
        }
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn loss(out: &[f32], w: &[f32]) -> f64 {
        out.iter().zip(w).map(|(&o, &w)| (o * w) as f64).sum()
    }

    /// Relu kinks make a central difference meaningless when a pre-activation changes sign.
    fn kink_pattern(net: &Mlp) -> Vec<bool> {
        (0..net.sizes.len() - 1)
            .flat_map(|l| net.pre_activations(l).iter().map(|&x| x > 0.0))
            .collect()
    }

    fn check_gradients(net: &mut Mlp, x: &[f32], batch: usize, w: &[f32]) {
        net.zero_grad();
        net.forward(x, batch);
        let base = kink_pattern(net);
        let gin = net.backward(w).to_vec();
        let gparams = net.grads.clone();
        let eps = 1e-2f32;
        let tol = |a: f64, b: f64| (a - b).abs() <= 2e-2 * a.abs().max(b.abs()) + 2e-3;
        for k in 0..net.params.len() {
            let orig = net.params[k];
            net.params[k] = orig + eps;
            let lp = loss(net.forward(x, batch), w);
            let kp = kink_pattern(net);
            net.params[k] = orig - eps;
            let lm = loss(net.forward(x, batch), w);
            let km = kink_pattern(net);
            net.params[k] = orig;
            if kp != base || km != base {
                continue;
            }
            let fd = (lp - lm) / (2.0 * eps as f64);
            assert!(
                tol(fd, gparams[k] as f64),
                "param {k}: fd {fd} vs {}",
                gparams[k]
            );
        }
        let mut xx = x.to_vec();
        for k in 0..xx.len() {
            let orig = xx[k];
            xx[k] = orig + eps;
            let lp = loss(net.forward(&xx, batch), w);
            let kp = kink_pattern(net);
            xx[k] = orig - eps;
            let lm = loss(net.forward(&xx, batch), w);
            let km = kink_pattern(net);
            xx[k] = orig;
            if kp != base || km != base {
                continue;
            }
            let fd = (lp - lm) / (2.0 * eps as f64);
            assert!(tol(fd, gin[k] as f64), "input {k}: fd {fd} vs {}", gin[k]);
        }
    }

    fn act_strategy() -> impl Strategy<Value = Activation> {
        prop_oneof![
            Just(Activation::Identity),
            Just(Activation::Relu),
            Just(Activation::Tanh),
            Just(Activation::Swish)
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn mlp_gradients_match_finite_differences(
            sizes in prop::collection::vec(1usize..6, 2..5),
            hidden in act_strategy(),
            output in act_strategy(),
            batch in 1usize..4,
            seed in any::<u64>(),
        ) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut net = Mlp::new(&sizes, hidden, output, 1.0, &mut rng).unwrap();
            let x: Vec<f32> = (0..batch * sizes[0]).map(|_| rng.random_range(-1.5..1.5)).collect();
            let w: Vec<f32> = (0..batch * sizes[sizes.len() - 1]).map(|_| rng.random_range(-1.0..1.0)).collect();
            check_gradients(&mut net, &x, batch, &w);
        }

        /// The trainers drop the input gradient wherever the input is data; the parameter
        /// gradient must be the full backward pass's, bit for bit.
        #[test]
        fn params_only_backward_gives_the_full_parameter_gradient(
            sizes in prop::collection::vec(1usize..40, 2..5),
            batch in 1usize..70,
            seed in any::<u64>(),
        ) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut net = Mlp::new(&sizes, Activation::Swish, Activation::Identity, 1.0, &mut rng).unwrap();
            let x: Vec<f32> = (0..batch * sizes[0]).map(|_| rng.random_range(-1.5..1.5)).collect();
            let w: Vec<f32> = (0..batch * sizes[sizes.len() - 1]).map(|_| rng.random_range(-1.0..1.0)).collect();
            net.forward(&x, batch);
            net.backward(&w);
            let full = net.grads.clone();
            net.zero_grad();
            net.forward(&x, batch);
            net.backward_params_only(&w);
            prop_assert!(full.iter().zip(&net.grads).all(|(a, b)| a.to_bits() == b.to_bits()));
        }

        #[test]
        fn orthogonal_init_has_orthonormal_short_side(rows in 1usize..12, cols in 1usize..12, seed in any::<u64>()) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut w = vec![0.0; rows * cols];
            orthogonal_init(&mut w, rows, cols, 1.0, &mut rng);
            // WᵀW = I if rows >= cols, W·Wᵀ = I otherwise.
            let k = rows.min(cols);
            for a in 0..k {
                for b in 0..k {
                    let dot: f32 = if rows >= cols {
                        (0..rows).map(|r| w[r * cols + a] * w[r * cols + b]).sum()
                    } else {
                        (0..cols).map(|c| w[a * cols + c] * w[b * cols + c]).sum()
                    };
                    let want = if a == b { 1.0 } else { 0.0 };
                    prop_assert!((dot - want).abs() < 1e-4);
                }
            }
        }
    }

    #[test]
    fn each_layer_reads_its_own_slice_of_the_parameters() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut data = Mlp::new(
            &[3, 4, 2],
            Activation::Relu,
            Activation::Tanh,
            1.0,
            &mut rng,
        )
        .unwrap()
        .to_data();
        for (i, p) in data.params.iter_mut().enumerate() {
            *p = i as f32;
        }
        let net = Mlp::from_data(data).unwrap();
        let (w0, b0, a0) = net.layer(0).unwrap();
        assert_eq!(
            (w0.len(), b0, a0),
            (12, &[12.0, 13.0, 14.0, 15.0][..], Activation::Relu)
        );
        assert_eq!(w0[0], 0.0);
        let (w1, b1, a1) = net.layer(1).unwrap();
        assert_eq!(
            (w1[0], w1.len(), b1, a1),
            (16.0, 8, &[24.0, 25.0][..], Activation::Tanh)
        );
        assert!(net.layer(2).is_none());
    }

    #[test]
    fn fast_tanh_and_sigmoid_are_accurate() {
        let mut worst_t = 0.0f64;
        let mut worst_s = 0.0f64;
        for i in -200_000..=200_000 {
            let x = i as f32 * 1e-4;
            worst_t = worst_t.max((fast_tanh(x) as f64 - (x as f64).tanh()).abs());
            let s = 1.0 / (1.0 + (-(x as f64)).exp());
            worst_s = worst_s.max((sigmoid(x) as f64 - s).abs());
        }
        assert!(worst_t < 2e-6, "tanh error {worst_t}");
        assert!(worst_s < 2e-6, "sigmoid error {worst_s}");
        assert_eq!(fast_tanh(100.0), 1.0);
        assert_eq!(fast_tanh(-100.0), -1.0);
    }

    #[test]
    fn gradients_accumulate_over_calls() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut net = Mlp::new(
            &[3, 4, 2],
            Activation::Tanh,
            Activation::Identity,
            1.0,
            &mut rng,
        )
        .unwrap();
        let x = [0.1, -0.2, 0.3];
        net.forward(&x, 1);
        net.backward(&[1.0, -1.0]);
        let once = net.grads.clone();
        net.forward(&x, 1);
        net.backward(&[1.0, -1.0]);
        for (a, b) in once.iter().zip(&net.grads) {
            assert!((2.0 * a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn adam_minimises_a_quadratic() {
        let mut p = vec![3.0f32, -2.0];
        let mut adam = Adam::new(2);
        for _ in 0..2000 {
            let g: Vec<f32> = p.iter().map(|x| 2.0 * x).collect();
            adam.step(&mut p, &g, 1e-2);
        }
        assert!(p.iter().all(|x| x.abs() < 1e-2), "{p:?}");
    }

    #[test]
    fn clipping_scales_to_the_bound() {
        let mut a = vec![3.0f32];
        let mut b = vec![4.0f32];
        let n = clip_global_norm(&mut [&mut a, &mut b], 1.0);
        assert!((n - 5.0).abs() < 1e-6);
        assert!((a[0] - 0.6).abs() < 1e-6 && (b[0] - 0.8).abs() < 1e-6);
    }

    #[test]
    fn bad_data_is_rejected() {
        let data = MlpData {
            sizes: vec![2, 2],
            hidden_activation: Activation::Relu,
            output_activation: Activation::Identity,
            params: vec![0.0; 5],
        };
        assert_eq!(
            Mlp::from_data(data).unwrap_err(),
            MlpError::ParamCount {
                expected: 6,
                found: 5
            }
        );
        // Widths whose product overflows (a damaged file) used to wrap round to a small count.
        let sizes = vec![1 << 63, 2, 1];
        let huge = MlpData {
            sizes: sizes.clone(),
            hidden_activation: Activation::Relu,
            output_activation: Activation::Identity,
            params: vec![0.0; 5],
        };
        assert_eq!(Mlp::from_data(huge).unwrap_err(), MlpError::BadSizes(sizes));
    }
}
