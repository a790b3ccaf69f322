//! The inference-side policy: observation normaliser, actor network and categorical heads.

use crate::heads::ActionBranches;
use crate::nn::{Mlp, Network};
use rand::Rng;

/// Running observation normalisation as ML-Agents does it: mean and variance are updated with
/// every batch of experience (Chan et al.'s parallel algorithm), starting from mean 0, variance 1
/// and one pseudo-step, and observations are mapped to `clip((x − μ)/σ, −5, 5)`.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(try_from = "NormalizerRecord")
)]
pub struct ObsNormalizer {
    mean: Vec<f64>,
    /// Sum of squared deviations (ML-Agents' `running_variance`).
    m2: Vec<f64>,
    count: f64,
    /// `f32` mean and `1/σ`, refreshed after each update for the hot path.
    mean_f32: Vec<f32>,
    inv_std: Vec<f32>,
}

/// An [`ObsNormalizer`] as read back, before its statistics are checked.
#[cfg(feature = "serde")]
#[derive(serde::Deserialize)]
struct NormalizerRecord {
    mean: Vec<f64>,
    m2: Vec<f64>,
    count: f64,
    mean_f32: Vec<f32>,
    inv_std: Vec<f32>,
}

#[cfg(feature = "serde")]
impl TryFrom<NormalizerRecord> for ObsNormalizer {
    type Error = ShapeError;

    fn try_from(r: NormalizerRecord) -> Result<Self, ShapeError> {
        let n = ObsNormalizer {
            mean: r.mean,
            m2: r.m2,
            count: r.count,
            mean_f32: r.mean_f32,
            inv_std: r.inv_std,
        };
        n.check()?;
        Ok(n)
    }
}

/// The clip ML-Agents applies to normalised observations, ±5.
pub const NORMALIZATION_CLIP: f32 = 5.0;

impl ObsNormalizer {
    /// The initial state for `dim` observations.
    pub fn new(dim: usize) -> Self {
        ObsNormalizer {
            mean: vec![0.0; dim],
            m2: vec![1.0; dim],
            count: 1.0,
            mean_f32: vec![0.0; dim],
            inv_std: vec![1.0; dim],
        }
    }

    /// Observation width.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Current mean.
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }

    /// Checks that every statistic has one value per input and is finite (as every update
    /// leaves them; a damaged file may not).
    fn check(&self) -> Result<(), ShapeError> {
        let d = self.dim();
        let finite = |values: &[f64]| values.iter().all(|v| v.is_finite());
        let finite_f32 = |values: &[f32]| values.iter().all(|v| v.is_finite());
        if self.m2.len() != d || !finite(&self.m2) || self.m2.iter().any(|&m| m < 0.0) {
            return Err(ShapeError::Normalizer("sum of squared deviations"));
        }
        if !finite(&self.mean) {
            return Err(ShapeError::Normalizer("mean"));
        }
        if !(self.count.is_finite() && self.count > 0.0) {
            return Err(ShapeError::Normalizer("count"));
        }
        if self.mean_f32.len() != d || !finite_f32(&self.mean_f32) {
            return Err(ShapeError::Normalizer("f32 mean"));
        }
        if self.inv_std.len() != d || !finite_f32(&self.inv_std) {
            return Err(ShapeError::Normalizer("inverse standard deviation"));
        }
        Ok(())
    }

    /// The `f32` mean and inverse standard deviation that [`normalize`](Self::normalize) uses.
    pub fn f32_parameters(&self) -> (&[f32], &[f32]) {
        (&self.mean_f32, &self.inv_std)
    }

    /// Current variance `m2 / count`.
    pub fn variance(&self) -> Vec<f64> {
        self.m2.iter().map(|m| m / self.count).collect()
    }

    /// Folds a batch of rows (`rows.len()` a multiple of the width) into the statistics:
    /// `μ' = μ + Σ(x − μ)/n'`, `M2' = M2 + Σ(x − μ')(x − μ)`, as ML-Agents' `update_normalization`.
    pub fn update(&mut self, rows: &[f32]) {
        let d = self.dim();
        if d == 0 {
            return;
        }
        let n = rows.len() / d;
        if n == 0 {
            return;
        }
        let total = self.count + n as f64;
        for j in 0..d {
            let old = self.mean[j];
            let sum: f64 = rows.chunks_exact(d).map(|r| r[j] as f64 - old).sum();
            let new = old + sum / total;
            let m2: f64 = rows
                .chunks_exact(d)
                .map(|r| (r[j] as f64 - new) * (r[j] as f64 - old))
                .sum();
            self.mean[j] = new;
            self.m2[j] += m2;
        }
        self.count = total;
        for j in 0..d {
            self.mean_f32[j] = self.mean[j] as f32;
            self.inv_std[j] = (1.0 / (self.m2[j] / self.count).sqrt().max(1e-8)) as f32;
        }
    }

    /// Normalises rows from `input` into `out` (same length; whole rows of the shorter are
    /// written, and nothing for a normaliser of width zero).
    pub fn normalize(&self, input: &[f32], out: &mut [f32]) {
        let d = self.dim();
        if d == 0 {
            return;
        }
        for (ri, ro) in input.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
            for j in 0..d {
                ro[j] = ((ri[j] - self.mean_f32[j]) * self.inv_std[j])
                    .clamp(-NORMALIZATION_CLIP, NORMALIZATION_CLIP);
            }
        }
    }
}

/// A trained policy on its own: what a deployment needs to act (see [`crate::Trainer::policy`] and,
/// with the `serde` feature, `Policy::save` / `Policy::load`). A deserialised policy is checked
/// as [`Policy::new`] checks its parts.
#[derive(Debug, Clone)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(try_from = "PolicyRecord")
)]
pub struct Policy {
    obs_dim: usize,
    branches: ActionBranches,
    actor: Mlp,
    normalizer: Option<ObsNormalizer>,
    #[cfg_attr(feature = "serde", serde(skip))]
    scratch_obs: Vec<f32>,
    #[cfg_attr(feature = "serde", serde(skip))]
    scratch_probs: Vec<f32>,
}

/// A [`Policy`] as read back, before [`Policy::new`] checks that its parts fit.
#[cfg(feature = "serde")]
#[derive(serde::Deserialize)]
struct PolicyRecord {
    obs_dim: usize,
    branches: ActionBranches,
    actor: Mlp,
    normalizer: Option<ObsNormalizer>,
}

#[cfg(feature = "serde")]
impl TryFrom<PolicyRecord> for Policy {
    type Error = ShapeError;

    fn try_from(r: PolicyRecord) -> Result<Self, ShapeError> {
        Policy::new(r.obs_dim, r.branches, r.actor, r.normalizer)
    }
}

/// Why a policy cannot act on the given buffers.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ShapeError {
    /// A buffer has the wrong length.
    #[error("{what} has {found} values, expected {expected}")]
    Length {
        /// Which buffer.
        what: &'static str,
        /// Required length.
        expected: usize,
        /// Given length.
        found: usize,
    },
    /// An observation is NaN or infinite.
    #[error("observation value {index} is not finite")]
    NonFinite {
        /// Index in the flat buffer.
        index: usize,
    },
    /// A reward is NaN or infinite.
    #[error("the reward of agent {agent} is not finite")]
    NonFiniteReward {
        /// The agent's row.
        agent: usize,
    },
    /// The normaliser's statistics disagree in length or are not finite (a damaged policy
    /// file): which of them.
    #[error("the observation normaliser's {0} is malformed")]
    Normalizer(&'static str),
}

impl Policy {
    /// Assembles a policy; `actor` maps `obs_dim` inputs to `branches.total()` logits.
    ///
    /// # Errors
    /// [`ShapeError::Length`] if the network's widths do not fit, [`ShapeError::Normalizer`] if
    /// the normaliser's statistics are malformed.
    pub fn new(
        obs_dim: usize,
        branches: ActionBranches,
        actor: Mlp,
        normalizer: Option<ObsNormalizer>,
    ) -> Result<Self, ShapeError> {
        if actor.input_dim() != obs_dim {
            return Err(ShapeError::Length {
                what: "actor input",
                expected: obs_dim,
                found: actor.input_dim(),
            });
        }
        if actor.output_dim() != branches.total() {
            return Err(ShapeError::Length {
                what: "actor output",
                expected: branches.total(),
                found: actor.output_dim(),
            });
        }
        if let Some(n) = &normalizer {
            if n.dim() != obs_dim {
                return Err(ShapeError::Length {
                    what: "normaliser",
                    expected: obs_dim,
                    found: n.dim(),
                });
            }
            n.check()?;
        }
        Ok(Policy {
            obs_dim,
            branches,
            actor,
            normalizer,
            scratch_obs: Vec::new(),
            scratch_probs: Vec::new(),
        })
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action branches.
    pub fn branches(&self) -> &ActionBranches {
        &self.branches
    }

    /// The actor network.
    pub fn actor(&self) -> &Mlp {
        &self.actor
    }

    pub(crate) fn actor_mut(&mut self) -> &mut Mlp {
        &mut self.actor
    }

    /// The observation normaliser, if enabled.
    pub fn normalizer(&self) -> Option<&ObsNormalizer> {
        self.normalizer.as_ref()
    }

    pub(crate) fn normalizer_mut(&mut self) -> Option<&mut ObsNormalizer> {
        self.normalizer.as_mut()
    }

    /// Normalises `obs` into `out` (a copy if normalisation is off).
    ///
    /// # Panics
    /// Without a normaliser, if `obs` and `out` differ in length.
    pub fn normalize_into(&self, obs: &[f32], out: &mut [f32]) {
        match &self.normalizer {
            Some(n) => n.normalize(obs, out),
            None => out.copy_from_slice(obs),
        }
    }

    fn check(&self, obs: &[f32], actions: &[usize]) -> Result<usize, ShapeError> {
        if !obs.len().is_multiple_of(self.obs_dim.max(1)) || obs.is_empty() {
            return Err(ShapeError::Length {
                what: "observations",
                expected: self.obs_dim,
                found: obs.len(),
            });
        }
        let n = obs.len() / self.obs_dim;
        if actions.len() != n * self.branches.len() {
            return Err(ShapeError::Length {
                what: "actions",
                expected: n * self.branches.len(),
                found: actions.len(),
            });
        }
        if let Some(index) = obs.iter().position(|x| !x.is_finite()) {
            return Err(ShapeError::NonFinite { index });
        }
        Ok(n)
    }

    /// Samples actions (one per branch per agent) for a batch of raw observations
    /// (`obs.len() == n_agents * obs_dim`), writing each agent's joint log-probability into
    /// `log_probs` if given.
    ///
    /// # Errors
    /// [`ShapeError`] for mismatched buffers or non-finite observations.
    pub fn act<R: Rng + ?Sized>(
        &mut self,
        obs: &[f32],
        actions: &mut [usize],
        mut log_probs: Option<&mut [f32]>,
        rng: &mut R,
    ) -> Result<(), ShapeError> {
        let n = self.check(obs, actions)?;
        if let Some(lp) = &log_probs
            && lp.len() != n
        {
            return Err(ShapeError::Length {
                what: "log_probs",
                expected: n,
                found: lp.len(),
            });
        }
        let Policy {
            branches,
            actor,
            normalizer,
            scratch_obs,
            scratch_probs,
            ..
        } = self;
        let logits = forward_normalized(actor, normalizer.as_ref(), scratch_obs, obs, n);
        let (total, nb) = (branches.total(), branches.len());
        scratch_probs.resize(total, 0.0);
        for i in 0..n {
            let lp = branches.sample(
                &logits[i * total..(i + 1) * total],
                &mut actions[i * nb..(i + 1) * nb],
                scratch_probs,
                rng,
            );
            if let Some(out) = log_probs.as_deref_mut() {
                out[i] = lp;
            }
        }
        Ok(())
    }

    /// The most probable action of each branch for each agent (deterministic deployment).
    ///
    /// # Errors
    /// [`ShapeError`] for mismatched buffers or non-finite observations.
    pub fn act_greedy(&mut self, obs: &[f32], actions: &mut [usize]) -> Result<(), ShapeError> {
        let n = self.check(obs, actions)?;
        let Policy {
            branches,
            actor,
            normalizer,
            scratch_obs,
            ..
        } = self;
        let logits = forward_normalized(actor, normalizer.as_ref(), scratch_obs, obs, n);
        let (total, nb) = (branches.total(), branches.len());
        for i in 0..n {
            branches.greedy(
                &logits[i * total..(i + 1) * total],
                &mut actions[i * nb..(i + 1) * nb],
            );
        }
        Ok(())
    }
}

/// Normalises `obs` (`n` rows) into `scratch` and runs `actor` on it.
pub(crate) fn forward_normalized<'a>(
    actor: &'a mut Mlp,
    normalizer: Option<&ObsNormalizer>,
    scratch: &mut Vec<f32>,
    obs: &[f32],
    n: usize,
) -> &'a [f32] {
    if scratch.len() < obs.len() {
        scratch.resize(obs.len(), 0.0);
    }
    let buf = &mut scratch[..obs.len()];
    match normalizer {
        Some(norm) => norm.normalize(obs, buf),
        None => buf.copy_from_slice(obs),
    }
    actor.forward(buf, n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normaliser_tracks_mean_and_variance() {
        let mut n = ObsNormalizer::new(1);
        let data: Vec<f32> = (0..10_000).map(|i| 3.0 + (i % 7) as f32).collect();
        for chunk in data.chunks(100) {
            n.update(chunk);
        }
        let mean = data.iter().map(|&x| x as f64).sum::<f64>() / data.len() as f64;
        assert!((n.mean()[0] - mean).abs() < 1e-3);
        let var = data.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / data.len() as f64;
        assert!((n.variance()[0] - var).abs() / var < 1e-2);
        let mut out = [0.0];
        n.normalize(&[1e6], &mut out);
        assert_eq!(out[0], NORMALIZATION_CLIP);
    }

    /// A 3-input, one-branch-of-2 actor with a hidden layer of 4.
    fn small_actor() -> Mlp {
        use crate::nn::Activation;
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let (hidden, output) = (Activation::Swish, Activation::Identity);
        Mlp::new(&[3, 4, 2], hidden, output, 1.0, &mut rng).unwrap()
    }

    #[test]
    fn a_malformed_normaliser_is_refused_not_indexed() {
        let branches = ActionBranches::new(vec![2]).unwrap();
        let actor = small_actor();
        let fitted = {
            let mut n = ObsNormalizer::new(3);
            n.update(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
            n
        };
        let policy = |n: ObsNormalizer| Policy::new(3, branches.clone(), actor.clone(), Some(n));
        assert!(policy(fitted.clone()).is_ok());
        type Damage = fn(&mut ObsNormalizer);
        let damaged: [(Damage, &str); 5] = [
            (|n| n.mean_f32.truncate(2), "f32 mean"),
            (
                |n| n.inv_std[1] = f32::INFINITY,
                "inverse standard deviation",
            ),
            (|n| n.m2.push(1.0), "sum of squared deviations"),
            (|n| n.mean[0] = f64::NAN, "mean"),
            (|n| n.count = 0.0, "count"),
        ];
        for (damage, what) in damaged {
            let mut n = fitted.clone();
            damage(&mut n);
            match policy(n) {
                Err(ShapeError::Normalizer(found)) => assert_eq!(found, what),
                other => panic!("{what}: {other:?}"),
            }
        }
    }

    #[cfg(feature = "serde")]
    #[test]
    fn a_deserialised_policy_is_checked_as_new_checks_it() {
        let mut damaged = serde_json::to_value(ObsNormalizer::new(3)).unwrap();
        damaged["inv_std"].as_array_mut().unwrap().pop();
        let error = serde_json::from_value::<ObsNormalizer>(damaged).unwrap_err();
        assert!(
            error.to_string().contains("inverse standard deviation"),
            "{error}"
        );
        let branches = ActionBranches::new(vec![2]).unwrap();
        let normalizer = Some(ObsNormalizer::new(3));
        let policy = Policy::new(3, branches, small_actor(), normalizer).unwrap();
        let saved = serde_json::to_value(&policy).unwrap();
        let back: Policy = serde_json::from_value(saved.clone()).unwrap();
        assert_eq!(back.actor().params(), policy.actor().params());
        // A width the actor does not take: refused on reading, not divided by or indexed later.
        for obs_dim in [0, 4] {
            let mut damaged = saved.clone();
            damaged["obs_dim"] = serde_json::json!(obs_dim);
            let error = serde_json::from_value::<Policy>(damaged).unwrap_err();
            assert!(error.to_string().contains("actor input"), "{error}");
        }
    }
}
