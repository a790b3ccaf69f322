//! Categorical action heads and the losses written on their logits.
//!
//! A multi-discrete action is a tuple of independent categorical branches, as in ML-Agents: the
//! policy network outputs the concatenated logits of every branch, the joint log-probability is the
//! sum of the branches' log-probabilities and the entropy is the sum of their entropies.
//! Every loss here returns its mean over the batch and writes ∂loss/∂input into a gradient buffer;
//! the tests check each against finite differences.

use rand::Rng;

/// The sizes of the discrete action branches (e.g. `[2]` for CartPole, `[2, 3]` for
/// throttle {0.5, 1.0} × steer {−1, 0, 1}).
#[derive(Debug, Clone, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(try_from = "Vec<usize>", into = "Vec<usize>"))]
pub struct ActionBranches {
    sizes: Vec<usize>,
    total: usize,
}

/// An empty branch list or a branch with no choices.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("action branches {0:?} must be non-empty with at least one choice each")]
pub struct BranchError(pub Vec<usize>);

impl TryFrom<Vec<usize>> for ActionBranches {
    type Error = BranchError;
    fn try_from(sizes: Vec<usize>) -> Result<Self, BranchError> {
        ActionBranches::new(sizes)
    }
}

impl From<ActionBranches> for Vec<usize> {
    fn from(b: ActionBranches) -> Self {
        b.sizes
    }
}

impl ActionBranches {
    /// Validates the branch sizes.
    ///
    /// # Errors
    /// [`BranchError`] if `sizes` is empty or contains a zero.
    pub fn new(sizes: Vec<usize>) -> Result<Self, BranchError> {
        if sizes.is_empty() || sizes.contains(&0) {
            return Err(BranchError(sizes));
        }
        let total = sizes.iter().sum();
        Ok(ActionBranches { sizes, total })
    }

    /// Number of branches (actions per agent).
    pub fn len(&self) -> usize {
        self.sizes.len()
    }

    /// Always false: a validated list has at least one branch.
    pub fn is_empty(&self) -> bool {
        self.sizes.is_empty()
    }

    /// Choices per branch.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    /// Total logits per agent (sum of the branch sizes).
    pub fn total(&self) -> usize {
        self.total
    }

    /// Whether every action of a row `actions` (one per branch) is in range.
    pub fn valid(&self, actions: &[usize]) -> bool {
        actions.len() == self.sizes.len() && actions.iter().zip(&self.sizes).all(|(a, n)| a < n)
    }

    /// Writes the per-branch softmax of one agent's logits into `probs` and returns nothing;
    /// `probs.len() == self.total()`.
    ///
    /// # Panics
    /// If `logits` or `probs` is shorter than [`ActionBranches::total`].
    pub fn softmax(&self, logits: &[f32], probs: &mut [f32]) {
        let mut start = 0;
        for &n in &self.sizes {
            let z = &logits[start..start + n];
            let p = &mut probs[start..start + n];
            let max = z.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let mut sum = 0.0;
            for (pi, &zi) in p.iter_mut().zip(z) {
                *pi = (zi - max).exp();
                sum += *pi;
            }
            p.iter_mut().for_each(|x| *x /= sum);
            start += n;
        }
    }

    /// Samples one action per branch from one agent's logits and returns the joint
    /// log-probability. `probs` is scratch of length [`ActionBranches::total`].
    ///
    /// # Panics
    /// If `logits` or `probs` is shorter than [`ActionBranches::total`], or `actions` than the
    /// branch count.
    pub fn sample<R: Rng + ?Sized>(
        &self,
        logits: &[f32],
        actions: &mut [usize],
        probs: &mut [f32],
        rng: &mut R,
    ) -> f32 {
        self.softmax(logits, probs);
        let mut start = 0;
        let mut logp = 0.0;
        for (b, &n) in self.sizes.iter().enumerate() {
            let p = &probs[start..start + n];
            let u: f32 = rng.random();
            let mut acc = 0.0;
            let mut choice = n - 1;
            for (k, &pk) in p.iter().enumerate() {
                acc += pk;
                if u < acc {
                    choice = k;
                    break;
                }
            }
            actions[b] = choice;
            logp += p[choice].max(1e-30).ln();
            start += n;
        }
        logp
    }

    /// The most probable action of each branch.
    ///
    /// # Panics
    /// If `logits` is shorter than [`ActionBranches::total`], or `actions` than the branch
    /// count.
    pub fn greedy(&self, logits: &[f32], actions: &mut [usize]) {
        let mut start = 0;
        for (b, &n) in self.sizes.iter().enumerate() {
            let z = &logits[start..start + n];
            let mut best = 0;
            for k in 1..n {
                if z[k] > z[best] {
                    best = k;
                }
            }
            actions[b] = best;
            start += n;
        }
    }

    /// Joint log-probability `Σ_b log p_b(a_b)` and entropy `Σ_b H_b` of one agent's logits;
    /// `probs` is scratch.
    ///
    /// # Panics
    /// If a buffer is shorter than stated or an action is outside its branch (check with
    /// [`ActionBranches::valid`]).
    pub fn log_prob_entropy(
        &self,
        logits: &[f32],
        actions: &[usize],
        probs: &mut [f32],
    ) -> (f32, f32) {
        self.softmax(logits, probs);
        let mut start = 0;
        let (mut logp, mut ent) = (0.0, 0.0);
        for (b, &n) in self.sizes.iter().enumerate() {
            let p = &probs[start..start + n];
            logp += p[actions[b]].max(1e-30).ln();
            ent -= p
                .iter()
                .map(|&x| if x > 0.0 { x * x.ln() } else { 0.0 })
                .sum::<f32>();
            start += n;
        }
        (logp, ent)
    }
}

/// Statistics of one evaluation of the clipped-surrogate loss.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SurrogateStats {
    /// Mean clipped-surrogate loss `−min(r·A, clip(r, 1−ε, 1+ε)·A)`.
    pub policy_loss: f32,
    /// Mean entropy (summed over branches).
    pub entropy: f32,
    /// Mean approximate KL divergence `(r − 1) − ln r` (Schulman's low-variance estimator).
    pub approx_kl: f32,
    /// Fraction of samples with `|r − 1| > ε`.
    pub clip_fraction: f32,
}

/// The PPO policy objective on a batch (Schulman et al. 2017, eq. 7, plus an entropy bonus):
///
/// `L = mean_i [ −min(r_i·A_i, clip(r_i, 1−ε, 1+ε)·A_i) − β·H_i ]`, `r_i = exp(log π(a_i|s_i) − log π_old)`.
///
/// `logits` is `batch × total`, `actions` `batch × branches`; writes ∂L/∂logits into `grad`.
/// `probs` is scratch of length `total`.
///
/// # Panics
/// If a buffer is shorter than stated, an action is outside its branch, or `epsilon` is negative
/// or NaN (`PpoConfig` validation refuses such settings).
#[allow(clippy::too_many_arguments)]
pub fn clipped_surrogate(
    branches: &ActionBranches,
    logits: &[f32],
    actions: &[usize],
    old_log_probs: &[f32],
    advantages: &[f32],
    epsilon: f32,
    beta: f32,
    grad: &mut [f32],
    probs: &mut [f32],
) -> SurrogateStats {
    let total = branches.total();
    let nb = branches.len();
    let batch = old_log_probs.len();
    let inv = 1.0 / batch as f32;
    let mut stats = SurrogateStats::default();
    for i in 0..batch {
        let z = &logits[i * total..(i + 1) * total];
        let a = &actions[i * nb..(i + 1) * nb];
        let (logp, ent) = branches.log_prob_entropy(z, a, probs);
        let log_ratio = logp - old_log_probs[i];
        let ratio = log_ratio.exp();
        let adv = advantages[i];
        let unclipped = ratio * adv;
        let clipped = ratio.clamp(1.0 - epsilon, 1.0 + epsilon) * adv;
        let (surrogate, d_logp) = if unclipped <= clipped {
            (unclipped, -adv * ratio)
        } else {
            (clipped, 0.0)
        };
        stats.policy_loss -= surrogate * inv;
        stats.entropy += ent * inv;
        stats.approx_kl += ((ratio - 1.0) - log_ratio) * inv;
        if (ratio - 1.0).abs() > epsilon {
            stats.clip_fraction += inv;
        }
        // ∂ log p_b(a)/∂z_j = 1[j = a] − p_j;  ∂H_b/∂z_j = −p_j (ln p_j + H_b).
        let g = &mut grad[i * total..(i + 1) * total];
        let mut start = 0;
        for (b, &n) in branches.sizes().iter().enumerate() {
            let p = &probs[start..start + n];
            let h_b: f32 = -p
                .iter()
                .map(|&x| if x > 0.0 { x * x.ln() } else { 0.0 })
                .sum::<f32>();
            for j in 0..n {
                let onehot = if j == a[b] { 1.0 } else { 0.0 };
                let d_ent = -p[j] * (p[j].max(1e-30).ln() + h_b);
                g[start + j] = (d_logp * (onehot - p[j]) - beta * d_ent) * inv;
            }
            start += n;
        }
    }
    stats
}

/// Mean cross-entropy of the policy on expert actions, `L = −mean_i Σ_b log p_b(a_i,b | s_i)`,
/// summed over the branches (as ML-Agents' curiosity inverse loss is; its behavioural-cloning
/// loss averages over the branches instead, so `bc_loss` here is the branch count times
/// ML-Agents', and so is its gradient before Adam's normalisation). Writes ∂L/∂logits into `grad`.
///
/// # Panics
/// If a buffer is shorter than stated or an action is outside its branch.
pub fn cross_entropy(
    branches: &ActionBranches,
    logits: &[f32],
    actions: &[usize],
    grad: &mut [f32],
    probs: &mut [f32],
) -> f32 {
    let total = branches.total();
    let nb = branches.len();
    let batch = actions.len() / nb;
    let inv = 1.0 / batch as f32;
    let mut loss = 0.0;
    for i in 0..batch {
        let z = &logits[i * total..(i + 1) * total];
        let a = &actions[i * nb..(i + 1) * nb];
        branches.softmax(z, probs);
        let g = &mut grad[i * total..(i + 1) * total];
        let mut start = 0;
        for (b, &n) in branches.sizes().iter().enumerate() {
            loss -= probs[start + a[b]].max(1e-30).ln() * inv;
            for j in 0..n {
                let onehot = if j == a[b] { 1.0 } else { 0.0 };
                g[start + j] = (probs[start + j] - onehot) * inv;
            }
            start += n;
        }
    }
    loss
}

/// The value loss ML-Agents' PPO uses, averaged over samples and heads:
///
/// `L = mean max((R − V)², (R − V_clip)²)`, `V_clip = V_old + clip(V − V_old, −ε, ε)`;
/// with `clip == false` simply `mean (R − V)²`. Writes ∂L/∂V into `grad`.
///
/// # Panics
/// If a buffer is shorter than stated, or `epsilon` is negative or NaN with `clip`.
pub fn value_loss(
    values: &[f32],
    old_values: &[f32],
    returns: &[f32],
    epsilon: f32,
    clip: bool,
    grad: &mut [f32],
) -> f32 {
    let inv = 1.0 / values.len() as f32;
    let mut loss = 0.0;
    for k in 0..values.len() {
        let (v, r) = (values[k], returns[k]);
        let e = r - v;
        if clip {
            let delta = v - old_values[k];
            let vc = old_values[k] + delta.clamp(-epsilon, epsilon);
            let ec = r - vc;
            if e * e >= ec * ec {
                loss += e * e * inv;
                grad[k] = -2.0 * e * inv;
            } else {
                loss += ec * ec * inv;
                grad[k] = if delta.abs() < epsilon {
                    -2.0 * ec * inv
                } else {
                    0.0
                };
            }
        } else {
            loss += e * e * inv;
            grad[k] = -2.0 * e * inv;
        }
    }
    loss
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn fd_check(f: &dyn Fn(&[f32]) -> f32, x: &[f32], g: &[f32]) {
        let eps = 1e-3f32;
        let mut xx = x.to_vec();
        for k in 0..x.len() {
            xx[k] = x[k] + eps;
            let lp = f(&xx) as f64;
            xx[k] = x[k] - eps;
            let lm = f(&xx) as f64;
            xx[k] = x[k];
            let fd = (lp - lm) / (2.0 * eps as f64);
            let a = g[k] as f64;
            assert!(
                (fd - a).abs() <= 1e-2 * fd.abs().max(a.abs()) + 2e-3,
                "coord {k}: fd {fd} vs {a}"
            );
        }
    }

    fn setup() -> impl Strategy<Value = (Vec<usize>, usize, Vec<f32>, Vec<usize>, Vec<f32>)> {
        (prop::collection::vec(1usize..4, 1..3), 1usize..4).prop_flat_map(|(sizes, batch)| {
            let total: usize = sizes.iter().sum();
            let nb = sizes.len();
            let acts = sizes.iter().map(|&n| 0..n).collect::<Vec<_>>();
            (
                Just(sizes),
                Just(batch),
                prop::collection::vec(-2.0f32..2.0, batch * total),
                prop::collection::vec(acts, batch).prop_map(|v| v.concat()),
                prop::collection::vec(-2.0f32..2.0, batch * 2),
            )
                .prop_map(move |(s, b, z, a, extra)| {
                    let _ = nb;
                    (s, b, z, a, extra)
                })
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn surrogate_gradient_matches_fd((sizes, batch, logits, actions, extra) in setup()) {
            let br = ActionBranches::new(sizes).unwrap();
            let mut probs = vec![0.0; br.total()];
            // Old log-probabilities near the current ones so both clip regimes occur.
            let old: Vec<f32> = (0..batch).map(|i| {
                let z = &logits[i * br.total()..(i + 1) * br.total()];
                br.log_prob_entropy(z, &actions[i * br.len()..(i + 1) * br.len()], &mut probs).0 + 0.3 * extra[i]
            }).collect();
            let adv: Vec<f32> = extra[batch..].to_vec();
            let (eps, beta) = (0.2, 0.05);
            let mut grad = vec![0.0; logits.len()];
            clipped_surrogate(&br, &logits, &actions, &old, &adv, eps, beta, &mut grad, &mut probs);
            // Skip inputs on a clipping boundary, where the loss is not differentiable.
            for i in 0..batch {
                let z = &logits[i * br.total()..(i + 1) * br.total()];
                let lp = br.log_prob_entropy(z, &actions[i * br.len()..(i + 1) * br.len()], &mut probs).0;
                let r = (lp - old[i]).exp();
                prop_assume!((r - 1.0 - eps).abs() > 0.02 && (r - 1.0 + eps).abs() > 0.02);
            }
            let f = |z: &[f32]| {
                let mut g = vec![0.0; z.len()];
                let mut p = vec![0.0; br.total()];
                let s = clipped_surrogate(&br, z, &actions, &old, &adv, eps, beta, &mut g, &mut p);
                s.policy_loss - beta * s.entropy
            };
            fd_check(&f, &logits, &grad);
        }

        #[test]
        fn cross_entropy_gradient_matches_fd((sizes, _batch, logits, actions, _e) in setup()) {
            let br = ActionBranches::new(sizes).unwrap();
            let mut probs = vec![0.0; br.total()];
            let mut grad = vec![0.0; logits.len()];
            cross_entropy(&br, &logits, &actions, &mut grad, &mut probs);
            let f = |z: &[f32]| {
                let mut g = vec![0.0; z.len()];
                let mut p = vec![0.0; br.total()];
                cross_entropy(&br, z, &actions, &mut g, &mut p)
            };
            fd_check(&f, &logits, &grad);
        }

        #[test]
        fn value_loss_gradient_matches_fd(
            v in prop::collection::vec(-2.0f32..2.0, 1..6),
            seed_old in prop::collection::vec(-0.5f32..0.5, 6),
            seed_ret in prop::collection::vec(-2.0f32..2.0, 6),
            clip in any::<bool>(),
        ) {
            let n = v.len();
            let old: Vec<f32> = v.iter().zip(&seed_old).map(|(a, b)| a + b).collect();
            let ret = seed_ret[..n].to_vec();
            let eps = 0.2;
            for k in 0..n {
                let d = (v[k] - old[k]).abs();
                prop_assume!((d - eps).abs() > 0.01);
                let vc = old[k] + (v[k] - old[k]).clamp(-eps, eps);
                prop_assume!(((ret[k] - v[k]).powi(2) - (ret[k] - vc).powi(2)).abs() > 0.01);
            }
            let mut grad = vec![0.0; n];
            value_loss(&v, &old, &ret, eps, clip, &mut grad);
            let f = |x: &[f32]| { let mut g = vec![0.0; n]; value_loss(x, &old, &ret, eps, clip, &mut g) };
            fd_check(&f, &v, &grad);
        }
    }

    #[test]
    fn sampling_follows_the_softmax() {
        use rand::SeedableRng;
        let br = ActionBranches::new(vec![3]).unwrap();
        let logits = [0.0f32, 1.0, 2.0];
        let mut probs = [0.0; 3];
        br.softmax(&logits, &mut probs);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut counts = [0usize; 3];
        let mut a = [0usize];
        for _ in 0..20000 {
            br.sample(&logits, &mut a, &mut [0.0; 3], &mut rng);
            counts[a[0]] += 1;
        }
        for k in 0..3 {
            assert!((counts[k] as f32 / 20000.0 - probs[k]).abs() < 0.015);
        }
    }

    #[test]
    fn bad_branches_are_rejected() {
        assert!(ActionBranches::new(vec![]).is_err());
        assert!(ActionBranches::new(vec![2, 0]).is_err());
    }
}
