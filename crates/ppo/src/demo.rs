//! Demonstrations: recorded observation/action/reward/done sequences of any driver.
//!
//! # File format (version 1)
//!
//! A JSON object (with the `serde` feature):
//!
//! ```json
//! {
//!   "format": "av-ppo-demonstrations",
//!   "version": 1,
//!   "obs_dim": 3,
//!   "action_branches": [2, 3],
//!   "observations": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
//!   "actions": [1, 2, 0, 1],
//!   "rewards": [0.0, 1.0],
//!   "dones": [false, true]
//! }
//! ```
//!
//! `observations` holds `steps × obs_dim` raw (unnormalised) values row-major, `actions`
//! `steps × branches` indices (one per branch, each below its branch size), `rewards` and `dones`
//! one value per step; `dones[t]` marks the last step of an episode. The loader reports a wrong
//! shape, an out-of-range action, a non-finite value, a truncated file or a foreign format as a
//! typed [`DemoError`].

use crate::heads::ActionBranches;

/// The `format` tag of a demonstrations file.
pub const DEMO_FORMAT: &str = "av-ppo-demonstrations";
/// The version this crate writes and reads.
pub const DEMO_VERSION: u32 = 1;

/// A validated set of demonstrations. With the `serde` feature, reading one back (on its own or
/// inside a checkpoint) validates it as [`Demonstrations::new`] does.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(try_from = "DemoParts"))]
pub struct Demonstrations {
    obs_dim: usize,
    branches: ActionBranches,
    observations: Vec<f32>,
    actions: Vec<usize>,
    rewards: Vec<f32>,
    dones: Vec<bool>,
}

/// What saved [`Demonstrations`] hold, before [`Demonstrations::new`] checks them.
#[cfg(feature = "serde")]
#[derive(serde::Deserialize)]
struct DemoParts {
    obs_dim: usize,
    branches: ActionBranches,
    observations: Vec<f32>,
    actions: Vec<usize>,
    rewards: Vec<f32>,
    dones: Vec<bool>,
}

#[cfg(feature = "serde")]
impl TryFrom<DemoParts> for Demonstrations {
    type Error = DemoError;

    fn try_from(p: DemoParts) -> Result<Self, DemoError> {
        Self::new(
            p.obs_dim,
            p.branches,
            p.observations,
            p.actions,
            p.rewards,
            p.dones,
        )
    }
}

/// What is wrong with a demonstrations file or buffer.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DemoError {
    /// The file could not be read or written.
    #[error("demonstrations file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file ends early.
    #[error("demonstrations file is truncated: {0}")]
    Truncated(String),
    /// The file is not valid JSON of the expected layout.
    #[error("demonstrations file is malformed: {0}")]
    Malformed(String),
    /// The file is some other format or version.
    #[error(
        "expected format `{DEMO_FORMAT}` version {DEMO_VERSION}, found `{format}` version {version}"
    )]
    UnsupportedFormat {
        /// Format tag found.
        format: String,
        /// Version found.
        version: u32,
    },
    /// A field's length does not match the step count.
    #[error("`{field}` has {found} values, expected {expected}")]
    WrongShape {
        /// The field.
        field: &'static str,
        /// Values needed.
        expected: usize,
        /// Values found.
        found: usize,
    },
    /// An action index is not below its branch size.
    #[error("step {step}, branch {branch}: action {action} is not below {size}")]
    ActionOutOfRange {
        /// Step index.
        step: usize,
        /// Branch index.
        branch: usize,
        /// The action.
        action: usize,
        /// The branch size.
        size: usize,
    },
    /// An observation or reward is NaN or infinite.
    #[error("step {step}: non-finite {field}")]
    NonFinite {
        /// Step index.
        step: usize,
        /// `"observation"` or `"reward"`.
        field: &'static str,
    },
    /// The branch list is empty or has a zero-sized branch.
    #[error(transparent)]
    Branches(#[from] crate::heads::BranchError),
    /// The demonstrations do not fit the trainer's observation and action spaces.
    #[error(
        "demonstrations have obs_dim {found_obs} and branches {found_branches:?}, the trainer {expected_obs} and {expected_branches:?}"
    )]
    Mismatch {
        /// The trainer's observation width.
        expected_obs: usize,
        /// The demonstrations' observation width.
        found_obs: usize,
        /// The trainer's branches.
        expected_branches: Vec<usize>,
        /// The demonstrations' branches.
        found_branches: Vec<usize>,
    },
    /// There are no steps.
    #[error("demonstrations are empty")]
    Empty,
}

impl Demonstrations {
    /// Validates flat buffers of `steps` steps.
    ///
    /// # Errors
    /// [`DemoError`] for a wrong shape, an action out of range or a non-finite value.
    pub fn new(
        obs_dim: usize,
        branches: ActionBranches,
        observations: Vec<f32>,
        actions: Vec<usize>,
        rewards: Vec<f32>,
        dones: Vec<bool>,
    ) -> Result<Self, DemoError> {
        let steps = rewards.len();
        if steps == 0 {
            return Err(DemoError::Empty);
        }
        let shape = |field, expected, found| {
            if expected == found {
                Ok(())
            } else {
                Err(DemoError::WrongShape {
                    field,
                    expected,
                    found,
                })
            }
        };
        // A width so large that the product overflows cannot match any buffer.
        let cells = |width: usize| steps.saturating_mul(width);
        shape("observations", cells(obs_dim), observations.len())?;
        shape("actions", cells(branches.len()), actions.len())?;
        shape("dones", steps, dones.len())?;
        let nb = branches.len();
        for step in 0..steps {
            for (branch, &size) in branches.sizes().iter().enumerate() {
                let action = actions[step * nb + branch];
                if action >= size {
                    return Err(DemoError::ActionOutOfRange {
                        step,
                        branch,
                        action,
                        size,
                    });
                }
            }
            if observations[step * obs_dim..(step + 1) * obs_dim]
                .iter()
                .any(|x| !x.is_finite())
            {
                return Err(DemoError::NonFinite {
                    step,
                    field: "observation",
                });
            }
            if !rewards[step].is_finite() {
                return Err(DemoError::NonFinite {
                    step,
                    field: "reward",
                });
            }
        }
        Ok(Demonstrations {
            obs_dim,
            branches,
            observations,
            actions,
            rewards,
            dones,
        })
    }

    /// Number of steps.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Always false for a validated set.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action branches.
    pub fn branches(&self) -> &ActionBranches {
        &self.branches
    }

    /// All observations, row-major.
    pub fn observations(&self) -> &[f32] {
        &self.observations
    }

    /// All actions, one per branch per step.
    pub fn actions(&self) -> &[usize] {
        &self.actions
    }

    /// Rewards per step.
    pub fn rewards(&self) -> &[f32] {
        &self.rewards
    }

    /// Episode ends per step.
    pub fn dones(&self) -> &[bool] {
        &self.dones
    }

    /// Checks that the demonstrations fit a trainer's spaces.
    ///
    /// # Errors
    /// [`DemoError::Mismatch`] if they do not.
    pub fn check_fits(&self, obs_dim: usize, branches: &ActionBranches) -> Result<(), DemoError> {
        if self.obs_dim != obs_dim || &self.branches != branches {
            return Err(DemoError::Mismatch {
                expected_obs: obs_dim,
                found_obs: self.obs_dim,
                expected_branches: branches.sizes().to_vec(),
                found_branches: self.branches.sizes().to_vec(),
            });
        }
        Ok(())
    }
}

/// Records demonstrations step by step from any driver (a human, a scripted controller, a policy).
#[derive(Debug, Clone)]
pub struct DemoRecorder {
    obs_dim: usize,
    branches: ActionBranches,
    observations: Vec<f32>,
    actions: Vec<usize>,
    rewards: Vec<f32>,
    dones: Vec<bool>,
}

impl DemoRecorder {
    /// An empty recording for these spaces.
    pub fn new(obs_dim: usize, branches: ActionBranches) -> Self {
        DemoRecorder {
            obs_dim,
            branches,
            observations: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            dones: Vec::new(),
        }
    }

    /// Appends one step (the observation the driver saw, the action it took, the reward it got and
    /// whether the episode ended).
    ///
    /// # Errors
    /// [`DemoError::WrongShape`] if `obs` or `action` has the wrong length.
    pub fn push(
        &mut self,
        obs: &[f32],
        action: &[usize],
        reward: f32,
        done: bool,
    ) -> Result<(), DemoError> {
        if obs.len() != self.obs_dim {
            return Err(DemoError::WrongShape {
                field: "observations",
                expected: self.obs_dim,
                found: obs.len(),
            });
        }
        if action.len() != self.branches.len() {
            return Err(DemoError::WrongShape {
                field: "actions",
                expected: self.branches.len(),
                found: action.len(),
            });
        }
        self.observations.extend_from_slice(obs);
        self.actions.extend_from_slice(action);
        self.rewards.push(reward);
        self.dones.push(done);
        Ok(())
    }

    /// Steps recorded so far.
    pub fn len(&self) -> usize {
        self.dones.len()
    }

    /// Whether nothing has been recorded.
    pub fn is_empty(&self) -> bool {
        self.dones.is_empty()
    }

    /// Drops the steps of the episode under way (those after the last step pushed with `done`),
    /// as a demonstrator throws away a botched attempt, and returns how many were dropped.
    ///
    /// ```
    /// use av_ppo::demo::DemoRecorder;
    /// use av_ppo::heads::ActionBranches;
    ///
    /// let mut recorder = DemoRecorder::new(1, ActionBranches::new(vec![2]).unwrap());
    /// recorder.push(&[0.0], &[1], 1.0, true).unwrap(); // a clean episode
    /// recorder.push(&[0.5], &[0], 0.0, false).unwrap(); // an attempt that goes wrong
    /// recorder.push(&[0.9], &[0], -1.0, false).unwrap();
    /// assert_eq!(recorder.discard_episode(), 2);
    /// assert_eq!(recorder.len(), 1);
    /// ```
    pub fn discard_episode(&mut self) -> usize {
        let keep = self
            .dones
            .iter()
            .rposition(|&d| d)
            .map_or(0, |last| last + 1);
        let dropped = self.dones.len() - keep;
        self.observations.truncate(keep * self.obs_dim);
        self.actions.truncate(keep * self.branches.len());
        self.rewards.truncate(keep);
        self.dones.truncate(keep);
        dropped
    }

    /// Validates and returns the recording.
    ///
    /// # Errors
    /// [`DemoError`] as [`Demonstrations::new`].
    pub fn finish(self) -> Result<Demonstrations, DemoError> {
        Demonstrations::new(
            self.obs_dim,
            self.branches,
            self.observations,
            self.actions,
            self.rewards,
            self.dones,
        )
    }
}

#[cfg(feature = "serde")]
mod file {
    use super::*;

    #[derive(serde::Serialize, serde::Deserialize)]
    struct DemoFile {
        format: String,
        version: u32,
        obs_dim: usize,
        action_branches: Vec<usize>,
        observations: Vec<f32>,
        actions: Vec<usize>,
        rewards: Vec<f32>,
        dones: Vec<bool>,
    }

    #[derive(serde::Deserialize)]
    struct Header {
        format: String,
        version: u32,
    }

    fn json_error(e: serde_json::Error) -> DemoError {
        if e.is_eof() {
            DemoError::Truncated(e.to_string())
        } else {
            DemoError::Malformed(e.to_string())
        }
    }

    impl Demonstrations {
        /// The file's JSON text.
        pub fn to_json(&self) -> String {
            let file = DemoFile {
                format: DEMO_FORMAT.to_string(),
                version: DEMO_VERSION,
                obs_dim: self.obs_dim,
                action_branches: self.branches.sizes().to_vec(),
                observations: self.observations.clone(),
                actions: self.actions.clone(),
                rewards: self.rewards.clone(),
                dones: self.dones.clone(),
            };
            serde_json::to_string(&file).expect("plain data serialises")
        }

        /// Parses and validates the file's JSON text.
        ///
        /// # Errors
        /// [`DemoError`] naming what is wrong.
        pub fn from_json(text: &str) -> Result<Self, DemoError> {
            let header: Header = serde_json::from_str(text).map_err(json_error)?;
            if header.format != DEMO_FORMAT || header.version != DEMO_VERSION {
                return Err(DemoError::UnsupportedFormat {
                    format: header.format,
                    version: header.version,
                });
            }
            let f: DemoFile = serde_json::from_str(text).map_err(json_error)?;
            Demonstrations::new(
                f.obs_dim,
                ActionBranches::new(f.action_branches)?,
                f.observations,
                f.actions,
                f.rewards,
                f.dones,
            )
        }

        /// Reads and validates a demonstrations file.
        ///
        /// # Errors
        /// [`DemoError`] naming what is wrong.
        pub fn load(path: impl AsRef<std::path::Path>) -> Result<Self, DemoError> {
            let path = path.as_ref();
            let text = std::fs::read_to_string(path).map_err(|source| DemoError::Io {
                path: path.display().to_string(),
                source,
            })?;
            Self::from_json(&text)
        }

        /// Writes the demonstrations atomically (temporary file, then rename).
        ///
        /// # Errors
        /// [`DemoError::Io`] if the file cannot be written.
        pub fn save(&self, path: impl AsRef<std::path::Path>) -> Result<(), DemoError> {
            let path = path.as_ref();
            crate::checkpoint::write_atomic(path, self.to_json().as_bytes()).map_err(|source| {
                DemoError::Io {
                    path: path.display().to_string(),
                    source,
                }
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(feature = "serde")]
    fn sample() -> Demonstrations {
        let mut r = DemoRecorder::new(2, ActionBranches::new(vec![2, 3]).unwrap());
        r.push(&[0.1, 0.2], &[1, 2], 0.0, false).unwrap();
        r.push(&[0.3, 0.4], &[0, 1], 1.0, true).unwrap();
        r.finish().unwrap()
    }

    #[test]
    fn discarding_drops_only_the_unfinished_episode() {
        let mut r = DemoRecorder::new(2, ActionBranches::new(vec![2, 3]).unwrap());
        assert_eq!(r.discard_episode(), 0, "nothing to drop");
        r.push(&[0.7, 0.8], &[1, 0], 0.5, false).unwrap();
        assert_eq!(
            r.discard_episode(),
            1,
            "no episode ended yet: all of it goes"
        );
        assert!(r.is_empty());
        r.push(&[0.1, 0.2], &[1, 2], 0.0, false).unwrap();
        r.push(&[0.3, 0.4], &[0, 1], 1.0, true).unwrap();
        assert_eq!(r.discard_episode(), 0, "a finished episode stays");
        r.push(&[0.5, 0.6], &[1, 1], -1.0, false).unwrap();
        r.push(&[0.9, 1.0], &[0, 0], -1.0, false).unwrap();
        assert_eq!(r.discard_episode(), 2);
        let d = r.finish().unwrap();
        let kept = Demonstrations::new(
            2,
            ActionBranches::new(vec![2, 3]).unwrap(),
            vec![0.1, 0.2, 0.3, 0.4],
            vec![1, 2, 0, 1],
            vec![0.0, 1.0],
            vec![false, true],
        )
        .unwrap();
        assert_eq!(d, kept);
    }

    #[test]
    fn an_observation_width_that_overflows_is_a_wrong_shape() {
        let e = Demonstrations::new(
            usize::MAX / 2 + 1,
            ActionBranches::new(vec![2]).unwrap(),
            vec![],
            vec![0, 1],
            vec![0.0; 2],
            vec![false; 2],
        );
        assert!(
            matches!(
                e,
                Err(DemoError::WrongShape {
                    field: "observations",
                    expected: usize::MAX,
                    found: 0
                })
            ),
            "{e:?}"
        );
    }

    #[cfg(feature = "serde")]
    #[test]
    fn demonstrations_read_back_directly_are_validated() {
        let saved = serde_json::to_value(sample()).unwrap();
        assert_eq!(
            serde_json::from_value::<Demonstrations>(saved.clone()).unwrap(),
            sample()
        );
        let mut empty = saved.clone();
        for field in ["observations", "actions", "rewards", "dones"] {
            empty[field] = serde_json::json!([]);
        }
        let e = serde_json::from_value::<Demonstrations>(empty).unwrap_err();
        assert!(e.to_string().contains("empty"), "{e}");
        let mut wide = saved;
        wide["actions"][0] = serde_json::json!(7);
        let e = serde_json::from_value::<Demonstrations>(wide).unwrap_err();
        assert!(e.to_string().contains('7'), "{e}");
    }

    #[test]
    fn bad_shapes_and_actions_are_typed_errors() {
        let br = ActionBranches::new(vec![2]).unwrap();
        let e = Demonstrations::new(
            2,
            br.clone(),
            vec![0.0; 3],
            vec![0, 1],
            vec![0.0; 2],
            vec![false; 2],
        );
        assert!(matches!(
            e,
            Err(DemoError::WrongShape {
                field: "observations",
                expected: 4,
                found: 3
            })
        ));
        let e = Demonstrations::new(
            2,
            br,
            vec![0.0; 4],
            vec![0, 2],
            vec![0.0; 2],
            vec![false; 2],
        );
        assert!(matches!(
            e,
            Err(DemoError::ActionOutOfRange {
                step: 1,
                action: 2,
                ..
            })
        ));
    }

    #[cfg(feature = "serde")]
    #[test]
    fn file_round_trips_and_truncation_is_detected() {
        let d = sample();
        let text = d.to_json();
        assert_eq!(Demonstrations::from_json(&text).unwrap(), d);
        let cut = &text[..text.len() / 2];
        assert!(matches!(
            Demonstrations::from_json(cut),
            Err(DemoError::Truncated(_))
        ));
        let foreign = text.replace(DEMO_FORMAT, "something-else");
        assert!(matches!(
            Demonstrations::from_json(&foreign),
            Err(DemoError::UnsupportedFormat { .. })
        ));
        let wrong = text.replace("\"rewards\":[0.0,1.0]", "\"rewards\":[0.0]");
        assert!(matches!(
            Demonstrations::from_json(&wrong),
            Err(DemoError::WrongShape { .. })
        ));
    }
}
