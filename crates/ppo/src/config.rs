//! Trainer configuration, laid out like an ML-Agents trainer section.
//!
//! The keys and their nesting follow ML-Agents' trainer configuration (`hyperparameters`,
//! `network_settings`, `reward_signals`, `behavioral_cloning`, `max_steps`, `time_horizon`), so an
//! ML-Agents YAML section converted to JSON or TOML deserialises directly; keys this crate does not
//! use (`trainer_type`, `summary_freq`, …) are ignored. Every missing key takes its default, and the
//! defaults are the settings of the original studies (PARAMETERS.md, "The studies as the original
//! trainer ran them": batch 64, buffer 1024, lr 3e-4 linear, β 1e-3, ε 0.2, λ 0.98, 3 epochs,
//! normalize false, policy 3 × 128, value 2 × 128, γ 0.99, horizon 128, 1e6 steps).

use crate::nn::Activation;

/// How a hyperparameter changes over `max_steps` (ML-Agents' `*_schedule`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum Schedule {
    /// Linear decay from the initial value to a floor at `max_steps` (ML-Agents' default).
    #[default]
    Linear,
    /// Constant.
    Constant,
}

impl Schedule {
    /// The value at `step` of `max_steps`: for [`Schedule::Linear`]
    /// `v = (v0 − floor)·(1 − min(step/max_steps, 1)) + floor`, ML-Agents' `DecayedValue` with power 1.
    pub fn value(self, initial: f32, floor: f32, step: u64, max_steps: u64) -> f32 {
        match self {
            Schedule::Constant => initial,
            Schedule::Linear => {
                let frac = if max_steps == 0 {
                    1.0
                } else {
                    (step as f64 / max_steps as f64).min(1.0)
                };
                ((initial - floor) as f64 * (1.0 - frac) + floor as f64) as f32
            }
        }
    }
}

/// ML-Agents' `hyperparameters` block for PPO.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default))]
pub struct Hyperparameters {
    /// Experiences per gradient step (minibatch size), 64.
    pub batch_size: usize,
    /// Experiences collected (over all agents) before an update, 1024.
    pub buffer_size: usize,
    /// Initial Adam learning rate, 3e-4.
    pub learning_rate: f32,
    /// Entropy-bonus strength β, 1e-3.
    pub beta: f32,
    /// Clipping range ε of the surrogate and of the value estimate, 0.2.
    pub epsilon: f32,
    /// GAE λ, 0.98 (ML-Agents' key is spelt `lambd`).
    pub lambd: f32,
    /// Passes over the buffer per update, 3.
    pub num_epoch: usize,
    /// Learning-rate schedule (linear to 1e-10 over `max_steps`).
    pub learning_rate_schedule: Schedule,
    /// β schedule (linear to 1e-5).
    pub beta_schedule: Schedule,
    /// ε schedule (linear to 0.1).
    pub epsilon_schedule: Schedule,
}

impl Default for Hyperparameters {
    fn default() -> Self {
        Hyperparameters {
            batch_size: 64,
            buffer_size: 1024,
            learning_rate: 3e-4,
            beta: 1e-3,
            epsilon: 0.2,
            lambd: 0.98,
            num_epoch: 3,
            learning_rate_schedule: Schedule::Linear,
            beta_schedule: Schedule::Linear,
            epsilon_schedule: Schedule::Linear,
        }
    }
}

/// ML-Agents' `network_settings` block (for the policy; [`PpoConfig::value_network`] for the critic).
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default))]
pub struct NetworkSettings {
    /// Running normalisation of observations (clipped to ±5 standard deviations), false.
    pub normalize: bool,
    /// Width of every hidden layer, 128.
    pub hidden_units: usize,
    /// Number of hidden layers, 3 for the policy.
    pub num_layers: usize,
    /// Hidden activation (an extension; ML-Agents always uses Swish).
    pub activation: Activation,
}

impl Default for NetworkSettings {
    fn default() -> Self {
        NetworkSettings {
            normalize: false,
            hidden_units: 128,
            num_layers: 3,
            activation: Activation::Swish,
        }
    }
}

/// The extrinsic (environment) reward signal.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default))]
pub struct ExtrinsicSettings {
    /// Discount γ of this signal, 0.99.
    pub gamma: f32,
    /// Reward multiplier, 1.0.
    pub strength: f32,
}

impl Default for ExtrinsicSettings {
    fn default() -> Self {
        ExtrinsicSettings {
            gamma: 0.99,
            strength: 1.0,
        }
    }
}

/// GAIL reward signal (`reward_signals.gail`). Defaults are the racing study's (strength 0.01,
/// encoding 128 × 2 layers).
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default))]
pub struct GailSettings {
    /// Discount γ of this signal, 0.99.
    pub gamma: f32,
    /// Reward multiplier, 0.01 (racing study).
    pub strength: f32,
    /// Width of the discriminator's hidden layers, 128.
    pub encoding_size: usize,
    /// Hidden layers of the discriminator, 2.
    pub num_layers: usize,
    /// Discriminator Adam learning rate, 3e-4.
    pub learning_rate: f32,
    /// Whether the discriminator also sees the (one-hot) actions, false as in ML-Agents.
    pub use_actions: bool,
    /// Weight of the gradient penalty `(‖∇ₓD‖ − 1)²` on interpolated samples, 10 as in ML-Agents.
    pub gradient_penalty_weight: f32,
    /// How many leading observation values the discriminator sees; `None` (the default, as in
    /// ML-Agents) for all of them. For inputs the demonstrations cannot show, such as another
    /// car's position in demonstrations driven alone: seen by the discriminator they tell expert
    /// from policy by themselves, and the GAIL reward then punishes every state in which they are
    /// set, whatever the car does.
    pub observed_inputs: Option<usize>,
}

impl Default for GailSettings {
    fn default() -> Self {
        GailSettings {
            gamma: 0.99,
            strength: 0.01,
            encoding_size: 128,
            num_layers: 2,
            learning_rate: 3e-4,
            use_actions: false,
            gradient_penalty_weight: 10.0,
            observed_inputs: None,
        }
    }
}

/// Curiosity (ICM) reward signal (`reward_signals.curiosity`). Defaults are the racing study's
/// (strength 0.02, encoding 256 × 2 layers).
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default))]
pub struct CuriositySettings {
    /// Discount γ of this signal, 0.99.
    pub gamma: f32,
    /// Reward multiplier, 0.02 (racing study).
    pub strength: f32,
    /// Width of the encoder (and of the forward/inverse models' hidden layer), 256.
    pub encoding_size: usize,
    /// Hidden layers of the encoder, 2.
    pub num_layers: usize,
    /// ICM Adam learning rate, 3e-4.
    pub learning_rate: f32,
}

impl Default for CuriositySettings {
    fn default() -> Self {
        CuriositySettings {
            gamma: 0.99,
            strength: 0.02,
            encoding_size: 256,
            num_layers: 2,
            learning_rate: 3e-4,
        }
    }
}

/// ML-Agents' `reward_signals` block. Each signal has its own value head and γ; the advantages of
/// the signals are averaged, as ML-Agents does.
#[derive(Debug, Clone, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default))]
pub struct RewardSignals {
    /// The environment's reward (always present).
    pub extrinsic: ExtrinsicSettings,
    /// GAIL, if enabled (needs demonstrations).
    pub gail: Option<GailSettings>,
    /// Curiosity, if enabled.
    pub curiosity: Option<CuriositySettings>,
}

/// ML-Agents' `behavioral_cloning` block: a supervised loss on demonstrations inside the PPO update.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default))]
pub struct BehavioralCloningSettings {
    /// Strength, 0.5 (racing study). As in ML-Agents it scales BC's learning rate relative to the policy's.
    pub strength: f32,
    /// Steps over which the strength decays linearly to zero; 0 keeps it constant (ML-Agents' default).
    #[cfg_attr(feature = "serde", serde(deserialize_with = "steps_from_number"))]
    pub steps: u64,
    /// Minibatch size; 0 means the PPO `batch_size` (the racing study used the PPO batch settings).
    pub batch_size: usize,
    /// Passes per update; 0 means the PPO `num_epoch`.
    pub num_epoch: usize,
    /// Demonstration samples per update and epoch; 0 means all of them.
    pub samples_per_update: usize,
}

impl Default for BehavioralCloningSettings {
    fn default() -> Self {
        BehavioralCloningSettings {
            strength: 0.5,
            steps: 0,
            batch_size: 0,
            num_epoch: 0,
            samples_per_update: 0,
        }
    }
}

/// The whole PPO trainer configuration.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default))]
pub struct PpoConfig {
    /// Optimisation settings.
    pub hyperparameters: Hyperparameters,
    /// Policy network (3 × 128 Swish by default).
    pub network_settings: NetworkSettings,
    /// Value network (2 × 128 Swish by default, one output per reward signal); its `normalize` is
    /// ignored (the policy's normaliser is shared).
    pub value_network: NetworkSettings,
    /// Reward signals.
    pub reward_signals: RewardSignals,
    /// Behavioural cloning, if enabled (needs demonstrations).
    pub behavioral_cloning: Option<BehavioralCloningSettings>,
    /// Agent-steps over which the schedules decay, 1e6. Accepts `1.0e6`-style floats, as
    /// ML-Agents YAML files write it.
    #[cfg_attr(feature = "serde", serde(deserialize_with = "steps_from_number"))]
    pub max_steps: u64,
    /// Steps after which an agent's trajectory is cut and bootstrapped from the value estimate, 128.
    pub time_horizon: usize,
    /// Extension: clip the value estimate as ML-Agents does (true).
    pub clip_value: bool,
    /// Extension: normalise advantages over the buffer as ML-Agents does (true).
    pub normalize_advantages: bool,
    /// Extension: global gradient-norm clip of each PPO minibatch step (none in ML-Agents).
    pub max_grad_norm: Option<f32>,
    /// Extension: split each minibatch's gradient into this many parts (1 or 2), computed in
    /// parallel with the `parallel` feature. Results depend on this value only, never on the
    /// feature or the machine, so seeded runs stay reproducible.
    pub gradient_threads: usize,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            hyperparameters: Hyperparameters::default(),
            network_settings: NetworkSettings::default(),
            value_network: NetworkSettings {
                num_layers: 2,
                ..NetworkSettings::default()
            },
            reward_signals: RewardSignals::default(),
            behavioral_cloning: None,
            max_steps: 1_000_000,
            time_horizon: 128,
            clip_value: true,
            normalize_advantages: true,
            max_grad_norm: None,
            gradient_threads: 1,
        }
    }
}

impl PpoConfig {
    /// The racing study's configuration: the defaults plus curiosity (0.02, 256 × 2), GAIL
    /// (0.01, 128 × 2) and behavioural cloning (0.5, PPO batch settings) (PARAMETERS.md).
    pub fn racing() -> Self {
        PpoConfig {
            reward_signals: RewardSignals {
                gail: Some(GailSettings::default()),
                curiosity: Some(CuriositySettings::default()),
                ..RewardSignals::default()
            },
            behavioral_cloning: Some(BehavioralCloningSettings::default()),
            ..PpoConfig::default()
        }
    }

    /// Checks that every setting is usable.
    ///
    /// # Errors
    /// [`ConfigError`] naming the first bad key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let h = &self.hyperparameters;
        let bad = |key: &'static str, why: &'static str| Err(ConfigError { key, why });
        if h.batch_size == 0 {
            return bad("hyperparameters.batch_size", "must be positive");
        }
        if h.buffer_size < h.batch_size {
            return bad("hyperparameters.buffer_size", "must be at least batch_size");
        }
        if !(h.learning_rate.is_finite() && h.learning_rate > 0.0) {
            return bad(
                "hyperparameters.learning_rate",
                "must be positive and finite",
            );
        }
        if !(h.beta.is_finite() && h.beta >= 0.0) {
            return bad("hyperparameters.beta", "must be non-negative and finite");
        }
        if !(h.epsilon.is_finite() && h.epsilon > 0.0) {
            return bad("hyperparameters.epsilon", "must be positive and finite");
        }
        if !(0.0..=1.0).contains(&h.lambd) {
            return bad("hyperparameters.lambd", "must be in [0, 1]");
        }
        if h.num_epoch == 0 {
            return bad("hyperparameters.num_epoch", "must be positive");
        }
        for (key, n) in [
            ("network_settings", &self.network_settings),
            ("value_network", &self.value_network),
        ] {
            if n.hidden_units == 0 && n.num_layers > 0 {
                let _ = key;
                return bad("hidden_units", "must be positive when num_layers > 0");
            }
        }
        if !(1..=2).contains(&self.gradient_threads) {
            return bad("gradient_threads", "must be 1 or 2");
        }
        if self.time_horizon == 0 {
            return bad("time_horizon", "must be positive");
        }
        let gamma_ok = |g: f32| (0.0..=1.0).contains(&g);
        if !gamma_ok(self.reward_signals.extrinsic.gamma) {
            return bad("reward_signals.extrinsic.gamma", "must be in [0, 1]");
        }
        if let Some(g) = &self.reward_signals.gail {
            if !gamma_ok(g.gamma) {
                return bad("reward_signals.gail.gamma", "must be in [0, 1]");
            }
            if g.encoding_size == 0 || g.learning_rate.is_nan() || g.learning_rate <= 0.0 {
                return bad(
                    "reward_signals.gail",
                    "encoding_size and learning_rate must be positive",
                );
            }
            if g.observed_inputs == Some(0) {
                return bad("reward_signals.gail.observed_inputs", "must be positive");
            }
        }
        if let Some(c) = &self.reward_signals.curiosity {
            if !gamma_ok(c.gamma) {
                return bad("reward_signals.curiosity.gamma", "must be in [0, 1]");
            }
            if c.encoding_size == 0 || c.learning_rate.is_nan() || c.learning_rate <= 0.0 {
                return bad(
                    "reward_signals.curiosity",
                    "encoding_size and learning_rate must be positive",
                );
            }
        }
        let strength_ok = |x: f32| x.is_finite() && x >= 0.0;
        if !strength_ok(self.reward_signals.extrinsic.strength) {
            return bad(
                "reward_signals.extrinsic.strength",
                "must be non-negative and finite",
            );
        }
        if let Some(g) = &self.reward_signals.gail
            && (!strength_ok(g.strength) || !strength_ok(g.gradient_penalty_weight))
        {
            return bad(
                "reward_signals.gail",
                "strength and gradient_penalty_weight must be non-negative and finite",
            );
        }
        if let Some(c) = &self.reward_signals.curiosity
            && !strength_ok(c.strength)
        {
            return bad(
                "reward_signals.curiosity.strength",
                "must be non-negative and finite",
            );
        }
        if let Some(b) = &self.behavioral_cloning
            && !strength_ok(b.strength)
        {
            return bad(
                "behavioral_cloning.strength",
                "must be non-negative and finite",
            );
        }
        if let Some(m) = self.max_grad_norm
            && (m.is_nan() || m <= 0.0)
        {
            return bad("max_grad_norm", "must be positive");
        }
        Ok(())
    }

    /// The reward signals in value-head order: extrinsic, then GAIL, then curiosity (if enabled),
    /// with their γ.
    pub fn signal_gammas(&self) -> Vec<f32> {
        let mut g = vec![self.reward_signals.extrinsic.gamma];
        if let Some(s) = &self.reward_signals.gail {
            g.push(s.gamma);
        }
        if let Some(s) = &self.reward_signals.curiosity {
            g.push(s.gamma);
        }
        g
    }
}

/// Reads a step count written as an integer or as an integral float (`5.0e5`).
#[cfg(feature = "serde")]
fn steps_from_number<'de, D: serde::Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
    use serde::Deserialize;
    let v = f64::deserialize(d)?;
    if v >= 0.0 && v.fract() == 0.0 && v <= 9_007_199_254_740_992.0 {
        Ok(v as u64)
    } else {
        Err(serde::de::Error::custom(format!(
            "step count {v} is not a non-negative integer"
        )))
    }
}

/// A configuration value that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("config key `{key}` {why}")]
#[non_exhaustive]
pub struct ConfigError {
    /// The offending key (dotted path).
    pub key: &'static str,
    /// What is wrong with it.
    pub why: &'static str,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_studies() {
        let c = PpoConfig::default();
        assert_eq!(c.hyperparameters.batch_size, 64);
        assert_eq!(c.hyperparameters.buffer_size, 1024);
        assert_eq!(c.hyperparameters.num_epoch, 3);
        assert_eq!(c.network_settings.num_layers, 3);
        assert_eq!(c.value_network.num_layers, 2);
        assert_eq!(c.time_horizon, 128);
        assert!(c.validate().is_ok());
        assert!(PpoConfig::racing().validate().is_ok());
    }

    #[test]
    fn linear_schedule_decays_to_floor() {
        let s = Schedule::Linear;
        assert_eq!(s.value(0.2, 0.1, 0, 100), 0.2);
        assert!((s.value(0.2, 0.1, 50, 100) - 0.15).abs() < 1e-7);
        assert!((s.value(0.2, 0.1, 500, 100) - 0.1).abs() < 1e-7);
    }

    #[test]
    fn bad_config_names_the_key() {
        let mut c = PpoConfig::default();
        c.hyperparameters.buffer_size = 10;
        assert_eq!(c.validate().unwrap_err().key, "hyperparameters.buffer_size");
    }

    #[cfg(feature = "serde")]
    #[test]
    fn ml_agents_keys_deserialise() {
        let json = r#"{"trainer_type":"ppo","hyperparameters":{"batch_size":128,"lambd":0.95},
            "network_settings":{"hidden_units":64},"max_steps":5.0e3,
            "reward_signals":{"extrinsic":{"gamma":0.9},"gail":{"strength":0.1}}}"#;
        let c: PpoConfig = serde_json::from_str(json).unwrap();
        assert_eq!(c.hyperparameters.batch_size, 128);
        assert_eq!(c.hyperparameters.buffer_size, 1024);
        assert_eq!(c.max_steps, 5000);
        assert_eq!(c.network_settings.hidden_units, 64);
        assert_eq!(c.reward_signals.gail.as_ref().unwrap().strength, 0.1);
        assert_eq!(c.signal_gammas(), vec![0.9, 0.99]);
    }
}
