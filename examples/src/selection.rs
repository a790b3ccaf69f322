//! Best-policy selection, shared by both studies' `train`: every `--select-every` steps (and at
//! the end) the policy is validated, and the best one so far is kept on disk as a policy file with
//! its score beside it, so that `eval` and `race` use it and a resumed run competes with it.
//!
//! A validation may also run on a thread of its own while training goes on
//! ([`BestPolicy::offer_in_background`]): the intersection study's PPO update is serial, so its
//! validations use the core the update leaves idle. Scores are still offered in the order the
//! policies were validated, so the kept policy is the one a serial run keeps.

use std::path::PathBuf;
use std::thread::JoinHandle;

use av_ppo::Policy;

use crate::{CliError, write_json};

/// A validation result that [`BestPolicy`] ranks, records and saves.
pub trait Score: Copy {
    /// Training steps of the validated policy.
    fn steps(&self) -> u64;

    /// Whether a policy scoring `self` may replace one scoring `best` (ties included: the later
    /// policy, trained longer, wins a tie).
    fn at_least_as_good_as(&self, best: &Self) -> bool;

    /// As JSON (the score file and `train.json`'s validations).
    fn to_json(&self) -> serde_json::Value;

    /// From [`to_json`](Self::to_json)'s form; `None` if `value` is not one.
    fn from_json(value: &serde_json::Value) -> Option<Self>;
}

/// The score saved in `path` (by [`BestPolicy`], or beside any policy file).
///
/// # Errors
/// A [`CliError`] naming `path` if it cannot be read or holds no score of this kind.
pub fn read_score<S: Score>(path: &std::path::Path) -> Result<S, CliError> {
    let text =
        std::fs::read_to_string(path).map_err(|e| CliError(format!("{}: {e}", path.display())))?;
    serde_json::from_str(&text)
        .ok()
        .and_then(|value| S::from_json(&value))
        .ok_or_else(|| CliError(format!("{}: not a validation score", path.display())))
}

/// The validation schedule, every score so far and the best policy of one trainer.
#[derive(Debug)]
pub struct BestPolicy<S: Score> {
    every: u64,
    next: u64,
    policy_file: PathBuf,
    score_file: PathBuf,
    best: Option<S>,
    history: Vec<S>,
    /// The thread validating a policy in the background; it hands back the policy and its score.
    pending: Option<JoinHandle<Result<(Policy, S), CliError>>>,
}

impl<S: Score> BestPolicy<S> {
    /// Selection every `every` steps (0: off) from `first_step` on, keeping the best policy in
    /// `policy_file` and its score in `score_file`. A `resume`d run competes with the score saved
    /// there; a fresh one deletes both files, so that an earlier run's best is never taken for
    /// this run's.
    pub fn new(
        every: u64,
        first_step: u64,
        policy_file: PathBuf,
        score_file: PathBuf,
        resume: bool,
    ) -> Self {
        let best = if resume {
            read_score(&score_file).ok()
        } else {
            let _ = std::fs::remove_file(&policy_file);
            let _ = std::fs::remove_file(&score_file);
            None
        };
        Self {
            every,
            next: first_step + every,
            policy_file,
            score_file,
            best,
            history: Vec::new(),
            pending: None,
        }
    }

    /// Whether a validation is due at `steps`.
    pub fn due(&self, steps: u64) -> bool {
        self.every > 0 && steps >= self.next
    }

    /// Whether the end-of-run validation at `steps` is still to do (selection is on and the last
    /// validation was not at `steps`).
    pub fn final_due(&self, steps: u64) -> bool {
        self.every > 0 && self.history.last().map(S::steps) != Some(steps)
    }

    /// Records `score` of `policy`, saves both if it is the best so far, and schedules the next
    /// validation. Returns whether `policy` became the best.
    ///
    /// # Errors
    /// A [`CliError`] naming the file that could not be written.
    pub fn offer(&mut self, policy: &Policy, score: S) -> Result<bool, CliError> {
        self.schedule_after(score.steps());
        self.history.push(score);
        if self
            .best
            .is_some_and(|best| !score.at_least_as_good_as(&best))
        {
            return Ok(false);
        }
        policy
            .save(&self.policy_file)
            .map_err(|e| CliError(format!("{}: {e}", self.policy_file.display())))?;
        write_json(&self.score_file, &score.to_json())?;
        self.best = Some(score);
        Ok(true)
    }

    /// Starts validating `policy`, trained for `steps`, with `validate` on a thread of its own,
    /// after offering the result of the validation already running, if any (so at most one runs,
    /// and scores are offered in order). The next validation is due an interval after `steps`.
    ///
    /// # Errors
    /// The previous validation's error, if it failed, or [`BestPolicy::offer`]'s.
    pub fn offer_in_background<F>(
        &mut self,
        policy: Policy,
        steps: u64,
        validate: F,
    ) -> Result<(), CliError>
    where
        F: FnOnce(&Policy) -> Result<S, CliError> + Send + 'static,
        S: Send + 'static,
    {
        self.settle()?;
        self.schedule_after(steps);
        let handle = std::thread::Builder::new()
            .name(format!("validation at {steps} steps"))
            .spawn(move || validate(&policy).map(|score| (policy, score)))
            .map_err(|e| CliError(format!("cannot start the validation thread: {e}")))?;
        self.pending = Some(handle);
        Ok(())
    }

    /// Waits for the background validation, if one is running, and offers its score.
    ///
    /// # Errors
    /// The validation's error, or [`BestPolicy::offer`]'s.
    pub fn settle(&mut self) -> Result<(), CliError> {
        let Some(handle) = self.pending.take() else {
            return Ok(());
        };
        let (policy, score) = handle
            .join()
            .map_err(|_| CliError("the validation thread panicked".into()))??;
        self.offer(&policy, score).map(|_| ())
    }

    /// Moves the next validation to the first interval after `steps`.
    fn schedule_after(&mut self, steps: u64) {
        while self.every > 0 && self.next <= steps {
            self.next += self.every;
        }
    }

    /// The best score so far (a resumed run's saved one included).
    pub fn best(&self) -> Option<S> {
        self.best
    }

    /// Every score of this run (since a resume), in order.
    pub fn history(&self) -> &[S] {
        &self.history
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use av_ppo::{EnvSpec, PpoConfig, Trainer, heads::ActionBranches};
    use rand::SeedableRng;

    #[derive(Debug, Clone, Copy, PartialEq)]
    struct Rate {
        steps: u64,
        success: f64,
    }

    impl Score for Rate {
        fn steps(&self) -> u64 {
            self.steps
        }
        fn at_least_as_good_as(&self, best: &Self) -> bool {
            self.success >= best.success
        }
        fn to_json(&self) -> serde_json::Value {
            serde_json::json!({ "steps": self.steps, "success": self.success })
        }
        fn from_json(value: &serde_json::Value) -> Option<Self> {
            Some(Self {
                steps: value["steps"].as_u64()?,
                success: value["success"].as_f64()?,
            })
        }
    }

    /// A trainer whose policy the selections save.
    fn tiny_trainer() -> Trainer {
        let spec = EnvSpec {
            obs_dim: 3,
            branches: ActionBranches::new(vec![2]).unwrap(),
            n_agents: 1,
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        Trainer::new(PpoConfig::default(), spec, None, &mut rng).unwrap()
    }

    #[test]
    fn keeps_the_best_schedules_validations_and_resumes_against_the_saved_best() {
        let dir = std::env::temp_dir().join(format!("av-selection-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (policy_file, score_file) = (dir.join("best.json"), dir.join("best_score.json"));
        std::fs::write(&policy_file, "left by an earlier run").unwrap();
        std::fs::write(&score_file, r#"{"steps": 900, "success": 1.0}"#).unwrap();
        let trainer = tiny_trainer();
        let policy = trainer.policy();

        let mut selection =
            BestPolicy::<Rate>::new(100, 0, policy_file.clone(), score_file.clone(), false);
        assert!(
            !policy_file.exists() && !score_file.exists(),
            "a fresh run forgets an earlier best"
        );
        assert_eq!(selection.best(), None);
        assert!(!selection.due(99) && selection.due(100));
        let rate = |steps, success| Rate { steps, success };
        assert!(selection.offer(policy, rate(100, 0.5)).unwrap());
        // Validated late (at 250): the next one is due at 300, not 200.
        assert!(!selection.offer(policy, rate(250, 0.4)).unwrap());
        assert!(!selection.due(299) && selection.due(300));
        // A tie goes to the later policy.
        assert!(selection.offer(policy, rate(300, 0.5)).unwrap());
        assert_eq!(selection.best(), Some(rate(300, 0.5)));
        assert_eq!(selection.history().len(), 3);
        assert!(!selection.final_due(300) && selection.final_due(350));
        assert!(policy_file.exists());

        let resumed = BestPolicy::<Rate>::new(100, 300, policy_file, score_file, true);
        assert_eq!(resumed.best(), Some(rate(300, 0.5)));
        assert!(resumed.history().is_empty() && resumed.due(400) && !resumed.due(399));
        let off = BestPolicy::<Rate>::new(0, 0, dir.join("a"), dir.join("b"), false);
        assert!(!off.due(1_000_000) && !off.final_due(1_000_000));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn background_validations_are_offered_in_order_and_schedule_at_once() {
        let dir = std::env::temp_dir().join(format!("av-selection-bg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (policy_file, score_file) = (dir.join("best.json"), dir.join("best_score.json"));
        let trainer = tiny_trainer();
        let mut selection =
            BestPolicy::<Rate>::new(100, 0, policy_file.clone(), score_file.clone(), false);
        let rate = |steps, success| Rate { steps, success };
        // The first validation is slow: its score must still be offered before the second's.
        let started = |steps: u64, success: f64, delay_ms: u64| {
            move |_: &Policy| {
                std::thread::sleep(std::time::Duration::from_millis(delay_ms));
                Ok(Rate { steps, success })
            }
        };
        let policy = trainer.policy().clone();
        selection
            .offer_in_background(policy.clone(), 100, started(100, 0.7, 50))
            .unwrap();
        assert!(
            !selection.due(150) && selection.due(200),
            "the next validation is due an interval after the running one"
        );
        assert!(
            selection.history().is_empty(),
            "nothing offered before it ends"
        );
        selection
            .offer_in_background(policy.clone(), 200, started(200, 0.7, 0))
            .unwrap();
        assert_eq!(selection.history(), &[rate(100, 0.7)]);
        selection.settle().unwrap();
        assert_eq!(selection.history(), &[rate(100, 0.7), rate(200, 0.7)]);
        assert_eq!(
            selection.best(),
            Some(rate(200, 0.7)),
            "a tie goes to the later policy"
        );
        selection.settle().unwrap();
        assert_eq!(selection.history().len(), 2, "settling twice offers once");
        assert!(!selection.final_due(200) && selection.final_due(250));

        selection
            .offer_in_background(policy, 300, |_: &Policy| {
                Err(CliError("validation failed".into()))
            })
            .unwrap();
        let error = selection.settle().unwrap_err();
        assert!(error.0.contains("validation failed"), "{error}");
        assert_eq!(selection.best(), Some(rate(200, 0.7)));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
