//! Pieces of the competitive study (`racing` binary): track selection from the command line, the
//! single-car sessions of demonstration recording and solo deployment, the pure-pursuit baseline
//! and the head-to-head race tally.
//!
//! Demonstrations: the original recorded five laps of **manual** driving per car; here a scripted
//! driver stands in for the human: [`PurePursuit`] with Gaussian steer noise, a deliberately
//! sub-optimal line (wide in corners, late apex) and a cautious speed profile
//! ([`demo_driver_config`]), in the racing action space (the throttle level for its target speed,
//! chosen on the speed), so the demonstrations are in the policy's own action space.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use av_marl::{
    Actions, Info, ParallelEnv, PurePursuit, PurePursuitConfig, PursuitCommand, RacingConfig,
    RacingEnv, SpeedObservation, StepOutput, TrackSource,
};
use av_ppo::Policy;
use av_ppo::demo::{DemoRecorder, Demonstrations};
use av_ppo::heads::ActionBranches;
use av_scenario::{Pose2, Track};
use rand::{Rng, SeedableRng};
use serde_json::json;

use crate::CliError;
use crate::selection::Score;

/// Deadband on the normalised pure-pursuit steer below which the demonstration driver and the
/// scripted traffic steer straight (the racing action steers at full lock or not at all).
pub const STEER_DEADBAND: f64 = 0.1;

/// The deadband of the discretised reference driver ([`discretised_driver_config`]), wider than
/// the demonstrator's [`STEER_DEADBAND`]: with 0.1 its full-lock pulses build up a yaw oscillation
/// that puts it into the wall after gate I (4 times in 10 laps), and at 0.2 it laps Porto cleanly
/// with any of friction {0.27, 0.3} × speed preview {0.2, 0.3} s × shortest lookahead
/// {1.3, 1.5} m (measured with the vehicle model's whole-car yaw inertia; before that fix, with
/// 37 % more, 0.1 was clean). The demonstrator keeps 0.1: at 0.2 it laps in 11.4–11.8 s instead
/// of 11.2–11.4 s, and the demonstrations set the policies' pace (with 0.2, one car of four
/// trained lapped 1.065× the baseline); its laps that end in a wall are driven again.
pub const REFERENCE_STEER_DEADBAND: f64 = 0.2;

/// The track named by `--track`: `porto` (or nothing) for the embedded Porto map; a folder holding
/// `NAME_map.yaml` and `NAME_centerline.csv` (an f1tenth_racetracks track); a folder or a `.yaml`
/// file of a map_server map (its centerline is then `NAME_centerline.csv` beside it if present,
/// otherwise derived from the map).
///
/// # Errors
/// A [`CliError`] if the path does not exist or holds no map.
pub fn track_source(arg: Option<&str>) -> Result<TrackSource, CliError> {
    let arg = match arg {
        None => return Ok(TrackSource::Porto),
        Some(a) if a.eq_ignore_ascii_case("porto") => return Ok(TrackSource::Porto),
        Some(a) => a,
    };
    let path = PathBuf::from(arg);
    if path.is_file() {
        if path.extension().is_some_and(|e| e == "yaml" || e == "yml") {
            return Ok(map_files(&path));
        }
        return Err(CliError(format!(
            "`--track {arg}`: expected a map YAML file or a track folder"
        )));
    }
    if !path.is_dir() {
        return Err(CliError(format!(
            "`--track {arg}`: no such file or folder (give `porto`, a track folder or a map YAML)"
        )));
    }
    let mut yamls: Vec<PathBuf> = std::fs::read_dir(&path)
        .map_err(|e| CliError(format!("cannot read {}: {e}", path.display())))?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "yaml" || e == "yml"))
        .collect();
    yamls.sort();
    if let Some(map) = yamls.iter().find(|p| stem(p).ends_with("_map")) {
        let name = stem(map).trim_end_matches("_map").to_string();
        if path.join(format!("{name}_centerline.csv")).is_file() {
            return Ok(TrackSource::F1tenth { dir: path, name });
        }
    }
    match yamls.as_slice() {
        [] => Err(CliError(format!(
            "`--track {arg}`: the folder holds no map YAML file"
        ))),
        [map] => Ok(map_files(map)),
        _ => Err(CliError(format!(
            "`--track {arg}`: the folder holds several map YAML files; name one"
        ))),
    }
}

fn stem(path: &Path) -> String {
    path.file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned())
}

fn map_files(map_yaml: &Path) -> TrackSource {
    let name = stem(map_yaml);
    let base = name.trim_end_matches("_map");
    let dir = map_yaml.parent().unwrap_or(Path::new("."));
    let csv = dir.join(format!("{base}_centerline.csv"));
    TrackSource::Files {
        map_yaml: map_yaml.to_path_buf(),
        centerline_csv: csv.is_file().then_some(csv),
    }
}

/// Loads the track once, for every environment copy to share.
///
/// # Errors
/// A [`CliError`] naming the track and what is wrong with it.
pub fn load_track(source: &TrackSource) -> Result<Arc<Track>, CliError> {
    let label = match source {
        TrackSource::Porto => "porto".to_string(),
        TrackSource::F1tenth { dir, .. } => dir.display().to_string(),
        TrackSource::Files { map_yaml, .. } => map_yaml.display().to_string(),
    };
    source
        .load()
        .map(Arc::new)
        .map_err(|e| CliError(format!("track {label}: {e}")))
}

/// The settings of a single-car session of car `car` of the race `race`: one car, in that car's
/// grid slot (same phase shift behind the line and same side), so that demonstrations and solo
/// laps start where the car starts in the race. Without the training's top-speed governor
/// ([`RacingConfig::top_speed_range`]): a car alone runs at its own pace; nor the restarts
/// ahead of another car ([`RacingConfig::respawn_ahead`]), which need one; nor the training's
/// rewinds after a wall ([`RacingConfig::rewind_s`]): a session counts every crash from the grid.
pub fn solo_config(race: &RacingConfig, car: usize) -> RacingConfig {
    let (s, d) = race.start_grid().slot(car);
    RacingConfig {
        cars: 1,
        grid_first_s: s,
        grid_lateral_offset: d,
        top_speed_range: None,
        respawn_ahead: None,
        rewind_s: None,
        ..race.clone()
    }
}

/// The friction the demonstration driver's speed profile assumes (see [`demo_driver_config`]).
pub const DEMO_FRICTION: f64 = 0.33;

/// The demonstration driver: pure pursuit of the centerline with steer noise σ 0.05, a line 0.1 m
/// towards the outside in corners whose offset lags the curvature by 0.3 m (turns in late, apexes
/// late), and a speed profile for friction 0.33 (the tire's peak is 1.0; the tuned baseline runs
/// 0.45) held with the throttle levels of
/// [`PursuitCommand::discretize_on_speed`](av_marl::PursuitCommand) and a 0.2 s speed preview, as
/// a human pressing and releasing throttle keys would. It laps Porto in 11.2–11.4 s, slower
/// than the baseline (10.98 s), the discretised driver of [`discretised_driver_config`]
/// (10.98 s over its 3 laps with `train`'s seven throttle levels, 11.04 s with the paper's
/// three) and the tuned baseline (9.6 s). With the paper's levels its steer noise puts it into
/// a wall about once in 3.6 laps (23 times in the 12 sessions of seeds 0–5; once in 7 laps
/// before the vehicle model's yaw-inertia fix), with the seven levels in none of 160 laps
/// (seeds 0–15); [`record_demonstrations`] drives such a lap again.
///
/// The demonstrations set the policies' pace: behavioural cloning starts them there and PPO
/// improves on it only a little within 1M steps. Earlier versions were slower and held the
/// policies back: nearest-level throttle rounding crawled round in 13.3 s (the lowest level, 0.1,
/// about 2.3 m/s, nearly everywhere on Porto); friction 0.25 with σ 0.1 lapped in 12.0 s and gave
/// best laps 1.075× the baseline. Friction 0.3 with σ 0.1 hit the walls 2–3 times in 5 laps, and
/// σ 0.2 at racing speed runs into them often.
pub fn demo_driver_config() -> PurePursuitConfig {
    PurePursuitConfig {
        steer_noise: 0.05,
        throttle_noise: 0.0,
        corner_offset: 0.1,
        apex_delay: 0.3,
        friction: DEMO_FRICTION,
        speed_preview: 0.2,
        ..PurePursuitConfig::default()
    }
}

/// The discretised reference driver: the baseline's settings ([`PurePursuitConfig::default`]) with
/// a 0.2 s speed preview, through the racing action space with the throttle levels of
/// [`PursuitCommand::discretize_on_speed`](av_marl::PursuitCommand) on the car's true speed: what a
/// scripted driver achieves with the policy's actions (without the preview it brakes too late for
/// Porto's tight bends), steering straight below [`REFERENCE_STEER_DEADBAND`].
pub fn discretised_driver_config() -> PurePursuitConfig {
    PurePursuitConfig {
        speed_preview: 0.2,
        ..PurePursuitConfig::default()
    }
}

/// Caller-owned step buffers of one environment.
#[derive(Debug, Clone)]
pub struct Buffers {
    /// Observations after the last step.
    pub obs: Vec<f32>,
    /// Rewards of the last step.
    pub rewards: Vec<f32>,
    /// Terminated flags of the last step.
    pub terminated: Vec<bool>,
    /// Truncated flags of the last step.
    pub truncated: Vec<bool>,
    /// Final observations of the episodes that ended on the last step.
    pub final_obs: Vec<f32>,
    /// Per-agent information of the last step.
    pub infos: Vec<Info>,
}

impl Buffers {
    /// Buffers sized for `env`.
    pub fn new(env: &RacingEnv) -> Self {
        let (n, d) = (env.spec().n_agents(), env.spec().obs_dim());
        Self {
            obs: vec![0.0; n * d],
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            final_obs: vec![0.0; n * d],
            infos: vec![Info::default(); n],
        }
    }

    /// The buffers as one step's output.
    pub fn out(&mut self) -> StepOutput<'_> {
        StepOutput {
            observations: &mut self.obs,
            rewards: &mut self.rewards,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            final_observations: &mut self.final_obs,
            infos: &mut self.infos,
        }
    }
}

/// The racing action for `command` in `env`'s throttle and steer levels, the throttle a speed
/// controller on the car's speed `speed`
/// ([`PursuitCommand::discretize_on_speed`](av_marl::PursuitCommand)).
fn discrete_action(
    command: &PursuitCommand,
    speed: f64,
    env: &RacingEnv,
    deadband: f64,
) -> [usize; 2] {
    let config = env.config();
    command.discretize_on_speed(
        speed,
        &config.throttle_levels,
        env.drive_top_speed(),
        config.steer_levels,
        deadband,
    )
}

/// The command of `driver` for car `i` of `env`, from its true pose and its speed as `speed` reads
/// it; returns the speed too (the throttle level is chosen on it).
fn pursue<R: Rng + ?Sized>(
    driver: &mut PurePursuit,
    env: &RacingEnv,
    i: usize,
    speed: SpeedObservation,
    rng: Option<&mut R>,
) -> (av_marl::PursuitCommand, f64) {
    let car = env.cars()[i].car();
    let p = car.pose();
    let pose = Pose2::new(p.x, p.y, p.yaw);
    let v = car.speed(speed);
    let command = match rng {
        Some(rng) => driver.control_noisy(&pose, v, rng),
        None => driver.control(&pose, v),
    };
    (command, v)
}

/// Scripted traffic for training: in every copy of a training race, one car that no policy drives,
/// driven by the demonstration driver ([`demo_driver_config`]) at a slower pace, and put back,
/// at rest, a short gap ahead of a learning car ([`RacingEnv::restart_ahead`]) every
/// [`TRAFFIC_PERIOD_S`] of simulated time, so that the learners meet a slower car ahead all round
/// the track. The copies need [`RacingConfig::respawn_ahead`] (the gap) and the traffic car as
/// their last car, marked blind ([`RacingEnv::set_blind`]) so that no learner restarts in front
/// of it.
#[derive(Debug)]
pub struct Traffic {
    drivers: Vec<PurePursuit>,
    next_restart: Vec<f64>,
    rng: rand_chacha::ChaCha8Rng,
    actions: Vec<usize>,
}

/// How often, s of simulated time, [`Traffic`] puts its car back ahead of a learner.
pub const TRAFFIC_PERIOD_S: f64 = 10.0;

impl Traffic {
    /// Traffic for `copies` copies of a race on `track`, its drivers' speed profiles assuming
    /// frictions from `low` in the first copy to `high` in the last, evenly spread (the
    /// demonstrations' is [`DEMO_FRICTION`]; lower is slower; a single copy takes `low`), their
    /// noise from `seed`. In copies without [`RacingConfig::respawn_ahead`] (`train`'s start
    /// practice, its first copies) the car is never put back ahead of a learner: it starts from
    /// the grid with the others.
    ///
    /// # Errors
    /// A [`CliError`] if a driver cannot be built (a friction that is not positive, say).
    pub fn new(
        track: &Track,
        copies: usize,
        [low, high]: [f64; 2],
        seed: u64,
    ) -> Result<Self, CliError> {
        let drivers = (0..copies)
            .map(|copy| {
                let config = PurePursuitConfig {
                    friction: low + (high - low) * copy as f64 / (copies.max(2) - 1) as f64,
                    ..demo_driver_config()
                };
                PurePursuit::new(track.centerline(), config).map_err(CliError::new)
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            drivers,
            next_restart: vec![0.0; copies],
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed),
            actions: Vec::new(),
        })
    }

    /// Writes the traffic's actions into the batch of `policy`, the policy index of the traffic
    /// cars, before a step of `runner`; after the batch's episodes that ended (the driver starts
    /// afresh) and, every [`TRAFFIC_PERIOD_S`] in each copy, after putting the car back ahead of a
    /// learner.
    ///
    /// # Panics
    /// If the runner has not one copy per driver, or `policy` is not its policy.
    pub fn act(&mut self, runner: &mut av_marl::VecRunner<RacingEnv>, policy: usize) {
        let rows = runner.policy(policy).rows().to_vec();
        for (row, &(copy, car)) in rows.iter().enumerate() {
            let outputs = &runner.policy(policy).outputs;
            if outputs.terminated[row] || outputs.truncated[row] {
                self.drivers[copy].reset();
            }
            let env = &mut runner.envs_mut()[copy];
            if env.time() < self.next_restart[copy] - TRAFFIC_PERIOD_S {
                // A reset went back in time.
                self.next_restart[copy] = 0.0;
            }
            if env.time() >= self.next_restart[copy] {
                if env.restart_ahead(car) {
                    self.drivers[copy].reset();
                }
                self.next_restart[copy] = env.time() + TRAFFIC_PERIOD_S;
            }
        }
        self.actions.clear();
        for &(copy, car) in &rows {
            let env = &runner.envs()[copy];
            let (command, speed) = pursue(
                &mut self.drivers[copy],
                env,
                car,
                SpeedObservation::True,
                Some(&mut self.rng),
            );
            self.actions
                .extend(discrete_action(&command, speed, env, STEER_DEADBAND));
        }
        runner
            .policy_mut(policy)
            .discrete_actions
            .copy_from_slice(&self.actions);
    }
}

/// What a demonstration session produced.
#[derive(Debug, Clone)]
pub struct DemoSession {
    /// The recording.
    pub demos: Demonstrations,
    /// Lap times, s.
    pub lap_times: Vec<f64>,
    /// Collisions: each threw away the lap under way and restarted the car on its grid slot.
    pub collisions: usize,
    /// Steps thrown away with the crashed laps, the crash steps included.
    pub discarded_steps: usize,
}

/// Records `laps` laps of car `car` of the race `race` alone on `track`, driven by `driver` (the
/// noisy, sub-optimal, discretised pure-pursuit driver of [`demo_driver_config`], perhaps with a
/// speed profile of its own). Each step's
/// observation, action and reward is recorded; `done` marks each completed lap (the original's
/// one-lap episodes) and the last step. A lap that ends in a collision is not kept: its steps are
/// dropped, the car restarts on its grid slot and drives the lap again, so the recording holds
/// `laps` clean laps.
///
/// # Errors
/// A [`CliError`] if the environment or driver cannot be built, or if the laps are not done within
/// 120 s of simulated time per lap.
pub fn record_demonstrations<R: Rng + ?Sized>(
    track: &Arc<Track>,
    race: &RacingConfig,
    car: usize,
    laps: usize,
    seed: u64,
    driver: PurePursuitConfig,
    rng: &mut R,
) -> Result<DemoSession, CliError> {
    let max_time = 120.0 * laps.max(1) as f64;
    let config = RacingConfig {
        time_limit_s: max_time + 10.0,
        ..solo_config(race, car)
    };
    let mut env = RacingEnv::with_track(config, track.clone()).map_err(CliError::new)?;
    let mut driver = PurePursuit::new(track.centerline(), driver).map_err(CliError::new)?;
    let branches =
        ActionBranches::new(env.spec().action_space.branches().to_vec()).map_err(CliError::new)?;
    let d = env.spec().obs_dim();
    let mut recorder = DemoRecorder::new(d, branches);
    let mut b = Buffers::new(&env);
    env.reset(seed, &mut b.obs).map_err(CliError::new)?;
    let mut obs = vec![0.0f32; d];
    let mut collisions = 0;
    let mut discarded_steps = 0;
    // The laps kept, counted here: the environment also counts a lap that is completed in the
    // decision that ends in a crash, and that lap is thrown away.
    let mut lap_times = Vec::with_capacity(laps);
    while lap_times.len() < laps {
        if env.time() > max_time {
            return Err(CliError(format!(
                "car {car}: the demonstration driver did not finish {laps} clean laps in \
                 {max_time:.0} s ({} done, {collisions} collisions)",
                lap_times.len()
            )));
        }
        obs.copy_from_slice(&b.obs[..d]);
        let (command, speed) = pursue(
            &mut driver,
            &env,
            0,
            SpeedObservation::True,
            Some(&mut *rng),
        );
        let action = discrete_action(&command, speed, &env, STEER_DEADBAND);
        let laps_before = env.cars()[0].lap_times().len();
        env.step(Actions::discrete(&action), b.out())
            .map_err(CliError::new)?;
        if b.terminated[0] {
            // The lap under way is thrown away with the crash step, as a demonstrator re-drives a
            // botched lap: BC and GAIL would otherwise learn the approach to the wall as expert
            // driving.
            collisions += 1;
            discarded_steps += recorder.discard_episode() + 1;
            driver.reset();
            continue;
        }
        let times = env.cars()[0].lap_times();
        let lap_done = times.len() > laps_before;
        if lap_done {
            lap_times.push(times[times.len() - 1]);
        }
        let done = b.truncated[0] || lap_done;
        recorder
            .push(&obs, &action, b.rewards[0], done)
            .map_err(CliError::new)?;
    }
    Ok(DemoSession {
        demos: recorder.finish().map_err(CliError::new)?,
        lap_times,
        collisions,
        discarded_steps,
    })
}

/// The file of car `car`'s demonstrations in a demonstrations folder.
pub fn demo_path(dir: &Path, car: usize) -> PathBuf {
    dir.join(format!("demos_car{car}.json"))
}

/// The file of car `car`'s policy in a policies folder.
pub fn policy_path(dir: &Path, car: usize) -> PathBuf {
    dir.join(format!("policy_car{car}.json"))
}

/// The file of car `car`'s best validated policy in a run folder (see [`validate_alone`]).
pub fn best_policy_path(dir: &Path, car: usize) -> PathBuf {
    dir.join(format!("best_policy_car{car}.json"))
}

/// The file of the score of car `car`'s best validated policy in a run folder.
pub fn best_policy_score_path(dir: &Path, car: usize) -> PathBuf {
    dir.join(format!("best_policy_score_car{car}.json"))
}

/// How a policy drove in [`validate_alone`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Validation {
    /// Training steps of the policy.
    pub steps: u64,
    /// Laps asked for over all the validation sessions.
    pub laps: usize,
    /// Collisions over all the validation sessions.
    pub collisions: usize,
    /// Laps not completed within the time cap, over all the sessions.
    pub missing_laps: usize,
    /// Mean of the sessions' best laps, s (`f64::INFINITY` if a session completed none).
    pub best_lap_s: f64,
}

impl Validation {
    /// Whether the policy drove every lap without a collision.
    pub fn is_clean(&self) -> bool {
        self.collisions + self.missing_laps == 0
    }

    /// Collisions and missing laps per lap asked for (so that scores over different numbers of
    /// laps compare).
    fn faults_per_lap(&self) -> f64 {
        (self.collisions + self.missing_laps) as f64 / self.laps.max(1) as f64
    }
}

impl Score for Validation {
    fn steps(&self) -> u64 {
        self.steps
    }

    /// Fewer collisions and missing laps per lap asked for, then the faster best lap.
    fn at_least_as_good_as(&self, best: &Self) -> bool {
        (self.faults_per_lap(), self.best_lap_s) <= (best.faults_per_lap(), best.best_lap_s)
    }

    fn to_json(&self) -> serde_json::Value {
        json!({
            "steps": self.steps,
            "laps": self.laps,
            "collisions": self.collisions,
            "missing_laps": self.missing_laps,
            "best_lap_s": self.best_lap_s.is_finite().then(|| ms(self.best_lap_s)),
        })
    }

    /// `None` for a score without `laps`, saved by the two-session validation before scores
    /// recorded their laps (its counts were over 20 laps): a run resumed from one keeps its best
    /// from the next validation. A score with `laps` saved by the nine-session validation is
    /// read back: its faults compare per lap, its best lap is the mean over its own sessions.
    fn from_json(value: &serde_json::Value) -> Option<Self> {
        Some(Self {
            steps: value["steps"].as_u64()?,
            laps: value["laps"].as_u64()? as usize,
            collisions: value["collisions"].as_u64()? as usize,
            missing_laps: value["missing_laps"].as_u64()? as usize,
            best_lap_s: value["best_lap_s"].as_f64().unwrap_or(f64::INFINITY),
        })
    }
}

/// Seed of both greedy validation sessions' resets and of the first sampled session, the
/// others' following it (no race or training uses them).
const VALIDATION_SEED: u64 = 0x7a11_da7e;

/// Sampled sessions in each validation ([`validate_alone`]). Sampled driving crashes more often
/// than greedy driving: of the six cars that three default runs (seeds 0, 1, 3) kept, all clean
/// greedy alone, three crashed alone 6 to 11 times in 100 sampled laps. At 0.06 crashes per lap
/// one sampled session of 10 laps shows none 55 % of the time, eight (80 laps) 0.8 %.
pub const VALIDATION_SAMPLED_SESSIONS: u64 = 8;

/// Validates car `car`'s `policy` (trained for `steps`) alone on `track` for `laps` laps in
/// `2 +` [`VALIDATION_SAMPLED_SESSIONS`] sessions: greedy from its own grid slot (the session of
/// `race --solo` and the solo target), greedy from the *other* car's slot (1 m away along the
/// track, the other side of the line; greedy driving is deterministic, so this is one draw of
/// where a small difference leads), and [`VALIDATION_SAMPLED_SESSIONS`] sampling its actions
/// from its own slot with seeds of their own (the policy as it was trained, and as
/// `race --sample` and ML-Agents' inference drive it). Training's best-policy selection keeps
/// the policy with the fewest collisions and missing laps over all the sessions, then the
/// fastest best lap (averaged over the sessions).
///
/// Without the own-slot greedy session the selection could keep a policy that is clean and
/// fast in every session but that one: the defaults' seed 7 kept a car-1 policy that laps at
/// 1.062x the baseline greedy from its own slot, seed 11 one that hits the wall there four
/// times in 10 laps (examples/EXPERIMENTS.md).
///
/// # Errors
/// A [`CliError`] if the environment cannot be built or a step fails.
pub fn validate_alone(
    track: &Arc<Track>,
    race: &RacingConfig,
    policy: &Policy,
    car: usize,
    laps: usize,
    steps: u64,
) -> Result<Validation, CliError> {
    let max_time = 30.0 * laps as f64;
    let greedy = [car, (car + 1) % race.cars.max(2)].map(|slot| {
        (
            solo_config(race, slot),
            DeployOptions::default(),
            VALIDATION_SEED,
        )
    });
    let sampled = (0..VALIDATION_SAMPLED_SESSIONS).map(|k| {
        (
            solo_config(race, car),
            DeployOptions {
                sample: true,
                ..DeployOptions::default()
            },
            VALIDATION_SEED + k,
        )
    });
    let sessions: Vec<_> = greedy.into_iter().chain(sampled).collect();
    let mut validation = Validation {
        steps,
        laps: laps * sessions.len(),
        collisions: 0,
        missing_laps: 0,
        best_lap_s: 0.0,
    };
    let share = 1.0 / sessions.len() as f64;
    for (slot, options, seed) in sessions {
        let config = RacingConfig {
            time_limit_s: max_time + 10.0,
            ..slot
        };
        let mut env = RacingEnv::with_track(config, track.clone()).map_err(CliError::new)?;
        let mut policies = [policy.clone()];
        let result = deploy(&mut env, &mut policies, laps, max_time, seed, options)?;
        let record = &result.cars[0];
        validation.collisions += record.collisions();
        validation.missing_laps += laps.saturating_sub(record.lap_times.len());
        validation.best_lap_s += record.best_lap().unwrap_or(f64::INFINITY) * share;
    }
    Ok(validation)
}

/// `seconds` rounded to the millisecond (lap times are counted to the 0.01 s physics step; the
/// rounding only hides the sums' floating-point tails in the JSON summaries).
pub fn ms(seconds: f64) -> f64 {
    (seconds * 1000.0).round() / 1000.0
}

/// `value` rounded to 4 decimals, as the JSON summaries give ratios and interval bounds: more
/// digits than a lap-time ratio, an interval's resampling or its z resolve.
pub fn four_decimals(value: f64) -> f64 {
    (value * 1e4).round() / 1e4
}

/// [`ms`] of each time.
pub fn ms_all(seconds: &[f64]) -> Vec<f64> {
    seconds.iter().copied().map(ms).collect()
}

/// One collision of a session.
#[derive(Debug, Clone, PartialEq)]
pub struct Collision {
    /// Simulated time of the step it happened in, s.
    pub time_s: f64,
    /// With another car (else with a wall).
    pub opponent: bool,
    /// The last gate the car had passed in order in its episode (`None`: none yet, on its way
    /// from the grid to the line).
    pub after_gate: Option<String>,
}

/// Laps of one car in one session.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LapRecord {
    /// Lap times, s, in order.
    pub lap_times: Vec<f64>,
    /// Every collision, in order.
    pub collision_log: Vec<Collision>,
    /// Simulated time at which the car completed its last counted lap, s.
    pub finish_time_s: Option<f64>,
}

impl LapRecord {
    /// Collisions with a wall.
    pub fn wall_collisions(&self) -> usize {
        self.collision_log.iter().filter(|c| !c.opponent).count()
    }

    /// Collisions with another car.
    pub fn opponent_collisions(&self) -> usize {
        self.collision_log.iter().filter(|c| c.opponent).count()
    }

    /// The best lap, s.
    pub fn best_lap(&self) -> Option<f64> {
        self.lap_times.iter().copied().reduce(f64::min)
    }

    /// All collisions.
    pub fn collisions(&self) -> usize {
        self.collision_log.len()
    }

    /// The record as JSON.
    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "laps_completed": self.lap_times.len(),
            "lap_times_s": ms_all(&self.lap_times),
            "best_lap_s": self.best_lap().map(ms),
            "mean_lap_s": (!self.lap_times.is_empty())
                .then(|| ms(self.lap_times.iter().sum::<f64>() / self.lap_times.len() as f64)),
            "finish_time_s": self.finish_time_s.map(ms),
            "collisions": {
                "wall": self.wall_collisions(),
                "opponent": self.opponent_collisions(),
                "total": self.collisions(),
                "log": self.collision_log.iter().map(|c| json!({
                    "time_s": ms(c.time_s),
                    "with": if c.opponent { "opponent" } else { "wall" },
                    "after_gate": c.after_gate,
                })).collect::<Vec<_>>(),
            },
        })
    }

    /// Logs the collision that ended car `i`'s episode of `env` on the last step, if any.
    fn count_collision(&mut self, b: &Buffers, env: &RacingEnv, i: usize) {
        if !b.terminated[i] {
            return;
        }
        let stats = b.infos[i].episode.as_ref();
        let metric = |name| stats.and_then(|s| s.metric(name)).unwrap_or(0.0);
        // A one-lap episode also terminates, at the line, without a collision.
        if metric("collision") <= 0.0 {
            return;
        }
        let gates = env.track().checkpoints().gates();
        let passed = metric("checkpoints") as usize;
        self.collision_log.push(Collision {
            time_s: env.time(),
            // A termination without an opponent contact is a wall contact.
            opponent: metric("collision_opponent") > 0.0,
            after_gate: (passed > 0 && !gates.is_empty())
                .then(|| gates[(passed - 1) % gates.len()].name.clone()),
        });
    }
}

/// The pure-pursuit baseline: car 0 alone on `track`, following the centerline with `driver`'s
/// settings (the baseline is [`PurePursuitConfig::default`]) for `laps` laps (at most 60 s of
/// simulated time per lap), with continuous controls ([`RacingEnv::step_controls`]) from the
/// encoder speed or, with `discretized`, through the racing action space with the throttle level
/// chosen on the true speed ([`discretised_driver_config`]).
///
/// # Errors
/// A [`CliError`] if the environment or driver cannot be built.
pub fn pursuit_baseline(
    track: &Arc<Track>,
    race: &RacingConfig,
    laps: usize,
    driver: PurePursuitConfig,
    discretized: bool,
) -> Result<LapRecord, CliError> {
    let max_time = 60.0 * laps.max(1) as f64;
    let config = RacingConfig {
        time_limit_s: max_time + 10.0,
        ..solo_config(race, 0)
    };
    let mut env = RacingEnv::with_track(config, track.clone()).map_err(CliError::new)?;
    let mut driver = PurePursuit::new(track.centerline(), driver).map_err(CliError::new)?;
    let mut b = Buffers::new(&env);
    env.reset(0, &mut b.obs).map_err(CliError::new)?;
    let mut record = LapRecord::default();
    while env.cars()[0].lap_times().len() < laps && env.time() < max_time {
        let observed = if discretized {
            SpeedObservation::True
        } else {
            SpeedObservation::Encoder
        };
        let (command, speed) =
            pursue::<rand_chacha::ChaCha8Rng>(&mut driver, &env, 0, observed, None);
        if discretized {
            let action = discrete_action(&command, speed, &env, REFERENCE_STEER_DEADBAND);
            env.step(Actions::discrete(&action), b.out())
        } else {
            env.step_controls(&[[command.throttle, command.steer]], b.out())
        }
        .map_err(CliError::new)?;
        record.count_collision(&b, &env, 0);
        if b.terminated[0] {
            driver.reset();
        }
    }
    record.lap_times = env.cars()[0].lap_times().to_vec();
    record.finish_time_s = (record.lap_times.len() >= laps).then(|| env.time());
    Ok(record)
}

/// Friction coefficients and shortest lookaheads of the [`tuned_baseline`] search.
pub const TUNING_FRICTION: [f64; 5] = [0.3, 0.35, 0.4, 0.45, 0.5];
/// Shortest lookaheads, m, of the [`tuned_baseline`] search.
pub const TUNING_LOOKAHEAD: [f64; 3] = [1.0, 1.3, 1.6];

/// The continuous pure-pursuit baseline tuned for `track`: of the settings
/// [`TUNING_FRICTION`] × [`TUNING_LOOKAHEAD`] (the rest as [`PurePursuitConfig::default`]), the
/// one with the fastest best lap among those that drive `laps` laps without a collision **and**
/// stay clean with both neighbouring lookaheads (a setting that crashes when the lookahead moves
/// by 0.3 m is on the edge, not tuned). The default baseline is deliberately conservative (it must
/// work on every track); this is the stronger reference for one track. Returns the settings and
/// their record, or `None` if no setting qualifies.
///
/// # Errors
/// A [`CliError`] if an environment or driver cannot be built.
pub fn tuned_baseline(
    track: &Arc<Track>,
    race: &RacingConfig,
    laps: usize,
) -> Result<Option<(PurePursuitConfig, LapRecord)>, CliError> {
    let mut best: Option<(PurePursuitConfig, LapRecord)> = None;
    for friction in TUNING_FRICTION {
        let mut records = Vec::new();
        for lookahead_min in TUNING_LOOKAHEAD {
            let config = PurePursuitConfig {
                friction,
                lookahead_min,
                ..PurePursuitConfig::default()
            };
            let record = pursuit_baseline(track, race, laps, config, false)?;
            let clean = record.lap_times.len() >= laps && record.collisions() == 0;
            records.push((config, record, clean));
        }
        for k in 0..records.len() {
            let robust = records[k.saturating_sub(1)..(k + 2).min(records.len())]
                .iter()
                .all(|r| r.2);
            let (config, record, _) = &records[k];
            let faster = match (&best, record.best_lap()) {
                (_, None) => false,
                (None, Some(_)) => true,
                (Some((_, b)), Some(lap)) => b.best_lap().is_none_or(|bl| lap < bl),
            };
            if robust && faster {
                best = Some((*config, record.clone()));
            }
        }
    }
    Ok(best)
}

/// Checks that `policy` (loaded from `path`) is a racing policy for `env`.
///
/// # Errors
/// A [`CliError`] if its observation width or action branches differ (an intersection policy).
pub fn check_policy(policy: &Policy, env: &RacingEnv, path: &Path) -> Result<(), CliError> {
    let spec = env.spec();
    let branches = spec.action_space.branches();
    if policy.obs_dim() != spec.obs_dim() || policy.branches().sizes() != branches {
        return Err(CliError(format!(
            "{}: the policy observes {} values with action branches {:?}, a racing car gives {} \
             and takes {branches:?}: is it an intersection policy, or one trained with other \
             `--lidar-beams`, `--opponent-observation`, `--steer-levels` or `--throttle-levels` \
             (its run.json says)?",
            path.display(),
            policy.obs_dim(),
            policy.branches().sizes(),
            spec.obs_dim()
        )));
    }
    Ok(())
}

/// One car passing another by race distance (see [`deploy`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Overtake {
    /// Decision after which the order changed (0 = the first step).
    pub step: usize,
    /// Simulated time of that decision's end, s.
    pub time_s: f64,
    /// The car that moved ahead.
    pub car: usize,
    /// The car it passed.
    pub passed: usize,
    /// How long, s, the car then stayed ahead of the one it passed: until that car got back
    /// ahead, either of them restarted or finished, or the deployment ended (0: it fell back at
    /// the next decision).
    pub held_s: f64,
    /// The largest race-distance lead, m, over the passed car while it stayed ahead.
    pub max_lead_m: f64,
}

/// How closely a car followed the car directly ahead of it by race distance during a deployment
/// (see [`deploy`]): what tells a race without an overtake because the cars were never close
/// from one where the car behind was close and did not get by.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Following {
    /// The smallest race-distance gap to the car directly ahead, m (infinite if the car was never
    /// behind another one).
    pub closest_gap_m: f64,
    /// Time spent within [`CLOSE_GAP_M`] behind the car ahead, s.
    pub close_s: f64,
}

impl Default for Following {
    fn default() -> Self {
        Self {
            closest_gap_m: f64::INFINITY,
            close_s: 0.0,
        }
    }
}

/// Race-distance gap, m, within which a car counts as close behind another ([`Following`]): two
/// car lengths, the default grid's phase shift.
pub const CLOSE_GAP_M: f64 = 1.0;

/// How [`deploy`] chooses actions and what it keeps.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeployOptions {
    /// Sample the policies' actions (as ML-Agents' inference does) from a generator seeded with
    /// the deployment seed, instead of taking the most likely ones.
    pub sample: bool,
    /// Keep every car's pose after every decision ([`RaceResult::history`]).
    pub record_poses: bool,
}

/// A deployment of policies for `laps` laps.
#[derive(Debug, Clone, Default)]
pub struct RaceResult {
    /// Per car.
    pub cars: Vec<LapRecord>,
    /// Times the leader by race distance changed (a restart of the leader sending it behind
    /// included).
    pub leader_changes: usize,
    /// Simulated time of the whole deployment, s.
    pub time_s: f64,
    /// Whether every car completed its laps before the time cap.
    pub finished: bool,
    /// Every counted overtake, in order: a car going from behind another to ahead of it by race
    /// distance (see [`deploy`]), neither having just restarted.
    pub overtake_log: Vec<Overtake>,
    /// Per car, how closely it followed the car ahead (until it finished).
    pub following: Vec<Following>,
    /// With [`DeployOptions::record_poses`]: every car's pose at the start (entry 0) and after
    /// every decision; empty otherwise.
    pub history: Vec<Vec<Pose2>>,
    /// Race distance of every car at the same instants as [`history`](Self::history), m.
    pub distances: Vec<Vec<f64>>,
    /// The car furthest ahead by race distance when the deployment ended (laps included).
    pub final_leader: Option<usize>,
}

/// Whether a race, or a series of them, meets the study's head-to-head target: laps driven,
/// collisions in at most 5 % of them, and at least one overtake.
pub fn meets_race_target(collisions: usize, laps_driven: usize, overtakes: usize) -> bool {
    within_collision_target(collisions, laps_driven) && overtakes >= 1
}

/// Whether collisions stay within the study's head-to-head target: laps driven, and collisions
/// in at most 5 % of them (the target's other half is an overtake; [`meets_race_target`]).
pub fn within_collision_target(collisions: usize, laps_driven: usize) -> bool {
    laps_driven > 0 && 20 * collisions <= laps_driven
}

/// Draws of [`collisions_per_lap_interval`]'s bootstrap (and of [`bootstrap_sums`]'s).
pub const BOOTSTRAP_RESAMPLES: usize = 2000;

/// [`BOOTSTRAP_RESAMPLES`] draws of `races.len()` races from `races` with replacement, seeded by
/// `seed`, each given as the sum of its races' `(collisions, laps, overtakes)`: the resampling
/// of [`collisions_per_lap_interval`] and of the pair choice's chance of meeting the target.
/// Empty without races.
pub fn bootstrap_sums(
    races: &[(usize, usize, usize)],
    seed: u64,
) -> impl Iterator<Item = (usize, usize, usize)> + '_ {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let draws = if races.is_empty() {
        0
    } else {
        BOOTSTRAP_RESAMPLES
    };
    (0..draws).map(move |_| {
        (0..races.len())
            .map(|_| races[rng.random_range(0..races.len())])
            .fold((0, 0, 0), |(c, l, o), (dc, dl, d_o)| {
                (c + dc, l + dl, o + d_o)
            })
    })
}

/// A 95 % interval for a series' collisions per lap: a percentile bootstrap over its races,
/// given as `(collisions, laps driven)` per race. [`BOOTSTRAP_RESAMPLES`] times, as many races as
/// the series has are drawn with replacement and their collisions divided by their laps; the
/// interval is the 2.5th and 97.5th percentiles of those ratios. The unit is the race, not the
/// collision: a race's collisions cluster (a contact at the start, a crash repeated after every
/// restart), and an interval that counts them as independent events (Poisson) is too narrow.
/// Seeded: a series gives the same interval every time. `None` without races or without a lap
/// driven in any of them (there is nothing per lap to estimate).
pub fn collisions_per_lap_interval(races: &[(usize, usize)], seed: u64) -> Option<[f64; 2]> {
    if races.iter().all(|&(_, laps)| laps == 0) {
        return None;
    }
    let races: Vec<_> = races.iter().map(|&(c, l)| (c, l, 0)).collect();
    let mut ratios: Vec<f64> = bootstrap_sums(&races, seed)
        .map(|(collisions, laps, _)| collisions as f64 / laps.max(1) as f64)
        .collect();
    ratios.sort_by(f64::total_cmp);
    Some([percentile(&ratios, 0.025), percentile(&ratios, 0.975)])
}

/// The `q` quantile (in [0, 1]) of ascending, non-empty `sorted` values: the value at index
/// `round(q · (n − 1))`, so that of 2,000 draws 50 lie below the 2.5th percentile and 50 above
/// the 97.5th.
fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[(q * (sorted.len() - 1) as f64).round() as usize]
}

/// A 95 % Wilson score interval for a proportion of `successes` in `trials` independent trials
/// (here the share of a series' races with an overtake): with z = 1.96 and p = successes/trials,
/// (p + z²/2n ± z·√(p(1−p)/n + z²/4n²)) / (1 + z²/n). Unlike p ± z·√(p(1−p)/n) it does not
/// shrink to a point at 0 successes, which is where the races mostly are. `None` without trials or with more
/// successes than trials.
pub fn wilson_interval(successes: usize, trials: usize) -> Option<[f64; 2]> {
    if trials == 0 || successes > trials {
        return None;
    }
    const Z: f64 = 1.959_963_984_540_054;
    let n = trials as f64;
    let p = successes as f64 / n;
    let z2 = Z * Z;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = Z * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / (1.0 + z2 / n);
    // At 0 (or all) successes the bound is 0 (or 1) exactly, which rounding misses; between,
    // both bounds lie strictly inside [0, 1].
    let low = if successes == 0 { 0.0 } else { centre - half };
    let high = if successes == trials {
        1.0
    } else {
        centre + half
    };
    Some([low, high])
}

impl RaceResult {
    /// Collisions of every car, and the laps they completed (what collisions per lap divide by).
    pub fn collisions_and_laps(&self) -> (usize, usize) {
        let collisions = self.cars.iter().map(LapRecord::collisions).sum();
        let laps = self.cars.iter().map(|c| c.lap_times.len()).sum();
        (collisions, laps)
    }

    /// Whether this race meets the study's head-to-head target ([`meets_race_target`]).
    pub fn meets_target(&self) -> bool {
        let (collisions, laps) = self.collisions_and_laps();
        meets_race_target(collisions, laps, self.overtake_log.len())
    }

    /// The winner: the first car to complete every lap; if none did, the car ahead by race
    /// distance at the end (so laps first, then the distance into the current lap), provided it
    /// completed a lap; none if no car did.
    pub fn winner(&self) -> Option<usize> {
        let finished = self
            .cars
            .iter()
            .enumerate()
            .filter_map(|(i, c)| c.finish_time_s.map(|t| (i, t)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i);
        finished.or_else(|| {
            self.final_leader
                .filter(|&i| self.cars.get(i).is_some_and(|c| !c.lap_times.is_empty()))
        })
    }
}

/// Resets `env` with `seed` and drives every car with its policy (`policies[i]` for car `i`;
/// greedy unless `options.sample`, sampled from a generator seeded with `seed`) until every car
/// has completed `laps` laps or `max_time_s` of simulated time has passed. A car that has finished
/// keeps driving (it is still on the track) but nothing more is counted for it. Collisions restart
/// the car on its grid slot (the environment's rule) and are counted by kind.
///
/// The race order is by race distance over the deployment: the track's lap length times the laps
/// a car completed in earlier episodes, plus its race distance in the current episode (from its
/// grid slot, negative behind the line). A car that crashes keeps its laps and falls back to the
/// start of its lap.
///
/// # Errors
/// A [`CliError`] if a policy's shape does not fit or a step fails.
pub fn deploy(
    env: &mut RacingEnv,
    policies: &mut [Policy],
    laps: usize,
    max_time_s: f64,
    seed: u64,
    options: DeployOptions,
) -> Result<RaceResult, CliError> {
    let mut observations = vec![0.0; env.spec().n_agents() * env.spec().obs_dim()];
    env.reset(seed, &mut observations).map_err(CliError::new)?;
    deploy_from_current_state(env, policies, laps, max_time_s, seed, options)
}

/// [`deploy`] without the reset: from the cars as they stand (a scene built with
/// [`RacingEnv::place_car`] after a reset, for tests), until every car has `laps` laps or the
/// environment's clock reaches `max_time_s`. `seed` seeds only the sampling of actions.
///
/// # Errors
/// As [`deploy`], and a [`CliError`] if a car has timed a lap since the reset (the race counts
/// laps from none).
pub fn deploy_from_current_state(
    env: &mut RacingEnv,
    policies: &mut [Policy],
    laps: usize,
    max_time_s: f64,
    seed: u64,
    options: DeployOptions,
) -> Result<RaceResult, CliError> {
    let n = env.spec().n_agents();
    let d = env.spec().obs_dim();
    if policies.len() != n {
        return Err(CliError(format!(
            "{} policies for {n} cars",
            policies.len()
        )));
    }
    if let Some(i) = (0..n).find(|&i| !env.cars()[i].lap_times().is_empty()) {
        return Err(CliError(format!("car {i} has timed a lap since the reset")));
    }
    let mut b = Buffers::new(env);
    for i in 0..n {
        env.write_observation(i, &mut b.obs[i * d..(i + 1) * d]);
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5a3b1e);
    let mut actions = vec![0usize; 2 * n];
    let mut result = RaceResult {
        cars: vec![LapRecord::default(); n],
        following: vec![Following::default(); n],
        ..RaceResult::default()
    };
    let period = env.config().decision_period;
    let lap_length = env.track().lap_length();
    // Race distance over the whole deployment: the laps of earlier episodes plus the race distance
    // of the current one, so a car that crashes keeps its completed laps and restarts the lap
    // from the grid.
    let mut earlier = vec![0.0f64; n];
    let distance =
        |env: &RacingEnv, earlier: &[f64], i: usize| earlier[i] + env.cars()[i].race_distance();
    let ahead = |env: &RacingEnv, earlier: &[f64], i: usize, j: usize| {
        distance(env, earlier, i) > distance(env, earlier, j)
    };
    let leader = |env: &RacingEnv, earlier: &[f64]| {
        (0..n).reduce(|best, i| {
            if distance(env, earlier, i) > distance(env, earlier, best) {
                i
            } else {
                best
            }
        })
    };
    let mut order: Vec<bool> = (0..n * n)
        .map(|k| k / n != k % n && ahead(env, &earlier, k / n, k % n))
        .collect();
    let mut current_leader = leader(env, &earlier);
    // Overtakes whose car is still ahead of the one it passed (indices into the log).
    let mut holding: Vec<usize> = Vec::new();
    let poses = |env: &RacingEnv| -> Vec<Pose2> {
        env.cars()
            .iter()
            .map(|c| {
                let p = c.car().pose();
                Pose2::new(p.x, p.y, p.yaw)
            })
            .collect()
    };
    let keep = |result: &mut RaceResult, env: &RacingEnv, earlier: &[f64]| {
        if options.record_poses {
            result.history.push(poses(env));
            result
                .distances
                .push((0..n).map(|i| distance(env, earlier, i)).collect());
        }
    };
    keep(&mut result, env, &earlier);
    let mut step = 0;
    let done = |env: &RacingEnv, r: &RaceResult| {
        (0..n).all(|i| r.cars[i].finish_time_s.is_some() || env.cars()[i].lap_times().len() >= laps)
    };
    while !done(env, &result) && env.time() < max_time_s {
        for (i, policy) in policies.iter_mut().enumerate() {
            let (obs, act) = (&b.obs[i * d..(i + 1) * d], &mut actions[2 * i..2 * i + 2]);
            if options.sample {
                policy.act(obs, act, None, &mut rng)
            } else {
                policy.act_greedy(obs, act)
            }
            .map_err(CliError::new)?;
        }
        env.step(Actions::discrete(&actions), b.out())
            .map_err(CliError::new)?;
        for i in 0..n {
            let record = &mut result.cars[i];
            if record.finish_time_s.is_some() {
                continue;
            }
            record.count_collision(&b, env, i);
            let times = env.cars()[i].lap_times();
            record.lap_times = times[..times.len().min(laps)].to_vec();
            if times.len() >= laps {
                record.finish_time_s = Some(env.time());
            }
        }
        let restarted = b.terminated.iter().any(|&t| t) || b.truncated.iter().any(|&t| t);
        for (i, base) in earlier.iter_mut().enumerate() {
            if b.terminated[i] || b.truncated[i] {
                *base = lap_length * env.cars()[i].lap_times().len() as f64;
            }
        }
        let running = |result: &RaceResult, i: usize| {
            !b.terminated[i] && !b.truncated[i] && result.cars[i].finish_time_s.is_none()
        };
        holding.retain(|&k| {
            let (i, j) = (result.overtake_log[k].car, result.overtake_log[k].passed);
            let lead = distance(env, &earlier, i) - distance(env, &earlier, j);
            let held = lead > 0.0 && running(&result, i) && running(&result, j);
            if held {
                let overtake = &mut result.overtake_log[k];
                overtake.held_s += period;
                overtake.max_lead_m = overtake.max_lead_m.max(lead);
            }
            held
        });
        for i in 0..n {
            for j in 0..n {
                if i == j {
                    continue;
                }
                let now = ahead(env, &earlier, i, j);
                if now && !order[i * n + j] && !restarted && result.cars[i].finish_time_s.is_none()
                {
                    holding.push(result.overtake_log.len());
                    result.overtake_log.push(Overtake {
                        step,
                        time_s: env.time(),
                        car: i,
                        passed: j,
                        held_s: 0.0,
                        max_lead_m: distance(env, &earlier, i) - distance(env, &earlier, j),
                    });
                }
                order[i * n + j] = now;
            }
        }
        for i in (0..n).filter(|&i| result.cars[i].finish_time_s.is_none()) {
            let own = distance(env, &earlier, i);
            let gap = (0..n)
                .map(|j| distance(env, &earlier, j) - own)
                .filter(|&g| g > 0.0)
                .reduce(f64::min);
            if let Some(gap) = gap {
                let following = &mut result.following[i];
                following.closest_gap_m = following.closest_gap_m.min(gap);
                if gap < CLOSE_GAP_M {
                    following.close_s += period;
                }
            }
        }
        let l = leader(env, &earlier);
        if l != current_leader {
            result.leader_changes += 1;
            current_leader = l;
        }
        keep(&mut result, env, &earlier);
        step += 1;
    }
    result.time_s = env.time();
    result.finished = (0..n).all(|i| result.cars[i].finish_time_s.is_some());
    result.final_leader = current_leader;
    Ok(result)
}

/// A policy that always picks `throttle` and `steer` (indices into the levels), sampled or
/// not: the other choices' probabilities underflow to 0 in `f32` (logits 120 apart).
#[cfg(test)]
pub(crate) fn constant_policy(obs_dim: usize, throttle: usize, steer: usize) -> Policy {
    let mut params = vec![0.0f32; obs_dim * 6];
    let mut biases = [0.0f32; 6];
    biases[throttle] = 120.0;
    biases[3 + steer] = 120.0;
    params.extend(biases);
    let actor = av_ppo::nn::Mlp::from_data(av_ppo::nn::MlpData {
        sizes: vec![obs_dim, 6],
        hidden_activation: av_ppo::nn::Activation::Identity,
        output_activation: av_ppo::nn::Activation::Identity,
        params,
    })
    .unwrap();
    Policy::new(
        obs_dim,
        ActionBranches::new(vec![3, 3]).unwrap(),
        actor,
        None,
    )
    .unwrap()
}

#[cfg(test)]
mod tests {
    use super::*;

    proptest::proptest! {
        #[test]
        fn the_bootstrap_interval_lies_between_the_races_own_rates_and_is_seeded(
            races in proptest::collection::vec((0usize..6, 1usize..21), 1..30),
            seed in 0u64..1000,
        ) {
            let [low, high] = collisions_per_lap_interval(&races, seed).expect("races");
            // A draw's collisions over its laps is a mediant of the races' own rates.
            let rates = races.iter().map(|&(c, l)| c as f64 / l as f64);
            let lowest = rates.clone().fold(f64::INFINITY, f64::min);
            let highest = rates.fold(f64::NEG_INFINITY, f64::max);
            proptest::prop_assert!(
                lowest <= low && low <= high && high <= highest,
                "{:?}: {} {}", races, low, high
            );
            proptest::prop_assert_eq!(collisions_per_lap_interval(&races, seed), Some([low, high]));
        }

        #[test]
        fn the_wilson_interval_holds_the_share_inside_zero_to_one(
            (successes, trials) in proptest::strategy::Strategy::prop_flat_map(1usize..5000, |n| (0..=n, proptest::strategy::Just(n))),
        ) {
            let [low, high] = wilson_interval(successes, trials).expect("trials");
            let share = successes as f64 / trials as f64;
            proptest::prop_assert!(
                (0.0..=share).contains(&low) && (share..=1.0).contains(&high),
                "{} of {}: [{}, {}]", successes, trials, low, high
            );
        }
    }

    #[test]
    fn the_bootstrap_interval_needs_a_lap_and_is_a_point_for_identical_races() {
        assert_eq!(collisions_per_lap_interval(&[], 7), None);
        assert_eq!(collisions_per_lap_interval(&[(3, 0), (1, 0)], 7), None);
        // Identical races leave nothing to resample.
        assert_eq!(
            collisions_per_lap_interval(&[(1, 20); 10], 3),
            Some([0.05, 0.05])
        );
    }

    #[test]
    fn the_percentiles_leave_fifty_of_two_thousand_draws_outside_each_side() {
        let draws: Vec<f64> = (0..2000).map(f64::from).collect();
        assert_eq!(percentile(&draws, 0.025), 50.0);
        assert_eq!(percentile(&draws, 0.975), 1949.0);
        assert_eq!(percentile(&draws, 0.0), 0.0);
        assert_eq!(percentile(&draws, 1.0), 1999.0);
        assert_eq!(percentile(&[4.0], 0.975), 4.0);
    }

    #[test]
    fn one_race_in_twenty_with_all_the_collisions_spans_zero_to_twice_the_rate() {
        // 10 collisions, all in one race of 20 (laps 20 each): a draw holds that race k times,
        // k ~ Binomial(20, 1/20), so its rate is k/40: P(k = 0) = 0.36 puts the 2.5th
        // percentile at 0, and P(k >= 3) = 0.075, P(k >= 4) = 0.016 the 97.5th at 3/40.
        let mut races = [(0, 20); 20];
        races[7] = (10, 20);
        assert_eq!(collisions_per_lap_interval(&races, 2), Some([0.0, 0.075]));
    }

    #[test]
    fn clustered_collisions_widen_the_interval_beyond_spread_ones() {
        // 20 collisions in 400 laps either way: one per race, or all in two races.
        let spread = [(1, 20); 20];
        let mut clustered = [(0, 20); 20];
        clustered[3] = (10, 20);
        clustered[15] = (10, 20);
        let [a, b] = collisions_per_lap_interval(&spread, 1).expect("races");
        let [c, d] = collisions_per_lap_interval(&clustered, 1).expect("races");
        assert_eq!([a, b], [0.05, 0.05]);
        assert!(c < 0.01 && d > 0.1, "{c} {d}");
    }

    #[test]
    fn the_wilson_interval_matches_its_closed_forms() {
        // 0 of n: [0, z²/(n + z²)].
        let [low, high] = wilson_interval(0, 20).expect("trials");
        assert_eq!(low, 0.0);
        assert_eq!(wilson_interval(0, 100).expect("trials")[0], 0.0);
        let z2 = 1.959_963_984_540_054f64.powi(2);
        assert!((high - z2 / (20.0 + z2)).abs() < 1e-12, "{high}");
        // n of n mirrors it.
        let [low, high] = wilson_interval(20, 20).expect("trials");
        assert!(
            (low - 20.0 / (20.0 + z2)).abs() < 1e-12 && high == 1.0,
            "{low}"
        );
        // Half: symmetric about 0.5, and about ±0.096 for n = 100 (p ± 1.96·0.05 is ±0.098).
        let [low, high] = wilson_interval(50, 100).expect("trials");
        assert!((low + high - 1.0).abs() < 1e-12);
        assert!((high - 0.5 - 0.0965).abs() < 1e-3, "{high}");
        assert_eq!(wilson_interval(0, 0), None);
        assert_eq!(wilson_interval(4, 3), None);
    }

    #[test]
    fn an_overtake_is_held_until_the_passed_car_restarts() {
        // Car 0 on pole turns hard left into the wall again after every restart; car 1 drives
        // straight on at full throttle and gets by it while it is on its way back to the wall.
        let mut env = RacingEnv::new(RacingConfig::default()).unwrap();
        let d = env.spec().obs_dim();
        let mut policies = [constant_policy(d, 0, 2), constant_policy(d, 2, 1)];
        let result = deploy(&mut env, &mut policies, 1, 8.0, 0, DeployOptions::default()).unwrap();
        let pass = result.overtake_log[0];
        assert_eq!((pass.car, pass.passed), (1, 0), "{:?}", result.overtake_log);
        assert!(pass.max_lead_m > 0.0, "{pass:?}");
        // Held until the decision before the passed car's next collision, which restarts it.
        let next_collision = result.cars[pass.passed]
            .collision_log
            .iter()
            .map(|c| c.time_s)
            .filter(|&t| t > pass.time_s)
            .reduce(f64::min)
            .unwrap();
        assert!(pass.held_s > 0.0, "{pass:?}");
        let period = env.config().decision_period;
        let end = pass.time_s + pass.held_s + period;
        assert!(
            (end - next_collision).abs() < 1e-6,
            "{pass:?}, next collision {next_collision}"
        );
    }

    /// Porto with car 1 parked 0.535 m past the line and car 0 rolling at 3 m/s, its centre
    /// 0.01 m short of the line at the end of its first lap (every other gate passed): it
    /// completes the lap and runs into car 1 within one decision.
    fn crash_on_the_line(laps: usize) -> (RacingEnv, RaceResult) {
        let mut env = RacingEnv::new(RacingConfig::default()).unwrap();
        let d = env.spec().obs_dim();
        let mut observations = vec![0.0; 2 * d];
        env.reset(0, &mut observations).unwrap();
        let (length, gap_m) = (env.track().lap_length(), 0.535);
        let at = |env: &RacingEnv, s: f64| {
            let pose = env.track().centerline().pose_at(s, 0.0);
            let counter = av_scenario::LapCounter::at_progress(env.track().checkpoints(), s);
            (pose, counter)
        };
        let (pose, counter) = at(&env, gap_m);
        env.place_car(1, pose, 0.0, counter);
        let (pose, counter) = at(&env, length - 0.01);
        assert_eq!(
            counter.gates_passed() as usize,
            env.track().checkpoints().len()
        );
        env.place_car(0, pose, 3.0, counter);
        // Car 0 at half throttle (its 3 m/s is well below that level's top speed), straight on;
        // car 1 at the lowest throttle.
        let mut policies = [constant_policy(d, 1, 1), constant_policy(d, 0, 1)];
        let result = deploy_from_current_state(
            &mut env,
            &mut policies,
            laps,
            0.2,
            0,
            DeployOptions {
                record_poses: true,
                ..DeployOptions::default()
            },
        )
        .unwrap();
        (env, result)
    }

    #[test]
    fn a_crash_on_the_lap_completing_step_counts_the_lap_and_the_collision() {
        let (env, result) = crash_on_the_line(2);
        let period = env.config().decision_period;
        let car0 = &result.cars[0];
        assert_eq!(car0.lap_times.len(), 1, "{car0:?}");
        assert_eq!(car0.collision_log.len(), 1, "{car0:?}");
        let crash = &car0.collision_log[0];
        assert!(crash.opponent, "{crash:?}");
        assert!(
            (crash.time_s - period).abs() < 1e-9,
            "on the first decision: {crash:?}"
        );
        assert_eq!(crash.after_gate.as_deref(), Some("A"), "{crash:?}");
        assert_eq!(car0.finish_time_s, None);
        // Car 1 was run into from behind: a contact for it too, and no lap.
        let car1 = &result.cars[1];
        assert_eq!(car1.collision_log.len(), 1, "{car1:?}");
        assert!(car1.collision_log[0].opponent);
        assert!(car1.lap_times.is_empty());
        // Both restarted from the grid, car 0 one lap up: it keeps the lap in its race distance.
        // Car 0 was ahead before the crash too, so the order, the leader and the winner below are
        // checks of consistency; a restart that changes the order is the next test's.
        let grid = env.config().start_grid();
        let end = result.distances.last().unwrap();
        for (i, laps) in [(0, 1.0), (1, 0.0)] {
            let slot = grid.slot(env.grid_slot(i)).0 + laps * env.track().lap_length();
            assert!(
                end[i] >= slot && end[i] < slot + 0.2,
                "car {i} at {} m from the grid slot at {slot} m",
                end[i]
            );
        }
        assert!(result.overtake_log.is_empty(), "{:?}", result.overtake_log);
        assert_eq!(result.final_leader, Some(0));
        assert_eq!(result.winner(), Some(0));
    }

    #[test]
    fn a_crash_on_the_line_that_completes_the_race_still_counts() {
        let (env, result) = crash_on_the_line(1);
        let car0 = &result.cars[0];
        assert_eq!(car0.lap_times.len(), 1, "{car0:?}");
        assert_eq!(car0.collision_log.len(), 1, "{car0:?}");
        let finish = car0.finish_time_s.expect("car 0 finished");
        assert!(
            (finish - env.config().decision_period).abs() < 1e-9,
            "{finish}"
        );
        assert!(!result.finished, "car 1 has no lap");
        assert_eq!(result.winner(), Some(0));
    }

    #[test]
    fn a_restart_that_changes_the_order_is_a_leader_change_not_an_overtake() {
        // Porto: car 1 leads from 3 m past the line and turns hard left at full throttle into
        // the wall (at 0.66 s); car 0, 0.5 m past the line, goes straight on at the lowest
        // throttle, which reaches the wall at 0.96 s, after the race's 0.9 s. Car 1's crash puts
        // it back on its grid slot, behind car 0, which leads from then on without having passed
        // anybody.
        let mut env = RacingEnv::new(RacingConfig::default()).unwrap();
        let d = env.spec().obs_dim();
        let mut observations = vec![0.0; 2 * d];
        env.reset(0, &mut observations).unwrap();
        for (i, s) in [(0, 0.5), (1, 3.0)] {
            let pose = env.track().centerline().pose_at(s, 0.0);
            let counter = av_scenario::LapCounter::at_progress(env.track().checkpoints(), s);
            env.place_car(i, pose, 0.0, counter);
        }
        let mut policies = [constant_policy(d, 0, 1), constant_policy(d, 2, 2)];
        let result = deploy_from_current_state(
            &mut env,
            &mut policies,
            1,
            0.9,
            0,
            DeployOptions {
                record_poses: true,
                ..DeployOptions::default()
            },
        )
        .unwrap();
        let car1 = &result.cars[1];
        assert!(!car1.collision_log.is_empty(), "{car1:?}");
        assert!(
            result.cars[0].collision_log.is_empty(),
            "{:?}",
            result.cars[0]
        );
        // The order did change: car 1 ahead at the start, car 0 ahead at the end.
        let (first, last) = (&result.distances[0], result.distances.last().unwrap());
        assert!(
            first[1] > first[0] && last[0] > last[1],
            "{first:?} → {last:?}"
        );
        assert_eq!(result.leader_changes, 1);
        assert_eq!(result.final_leader, Some(0));
        assert!(result.overtake_log.is_empty(), "{:?}", result.overtake_log);
    }

    #[test]
    fn deploying_from_a_state_with_timed_laps_is_refused() {
        let (mut env, _) = crash_on_the_line(2);
        let d = env.spec().obs_dim();
        let mut policies = [constant_policy(d, 0, 1), constant_policy(d, 0, 1)];
        let error =
            deploy_from_current_state(&mut env, &mut policies, 2, 1.0, 0, DeployOptions::default())
                .unwrap_err();
        assert!(
            error.to_string().contains("car 0 has timed a lap"),
            "{error}"
        );
    }

    #[test]
    fn validation_counts_every_session() {
        // A car that turns into the wall after every restart, sampled as greedy (see
        // `constant_policy`): the greedy session from the other car's slot crashes as greedy
        // driving from that slot does, the greedy and each sampled one from its own as greedy
        // driving from its own.
        let race = RacingConfig::default();
        let env = RacingEnv::new(race.clone()).unwrap();
        let (track, d) = (env.shared_track().clone(), env.spec().obs_dim());
        let policy = constant_policy(d, 2, 2);
        let crashes_from = |slot: usize| {
            let config = RacingConfig {
                time_limit_s: 40.0,
                ..solo_config(&race, slot)
            };
            let mut env = RacingEnv::with_track(config, track.clone()).unwrap();
            let options = DeployOptions::default();
            let result = deploy(&mut env, &mut [policy.clone()], 1, 30.0, 0, options).unwrap();
            result.cars[0].collisions()
        };
        let (own, other) = (crashes_from(0), crashes_from(1));
        assert!(own > 0 && other > 0, "{own} {other}");
        // Different counts from the two slots, so the sum below tells which slot each greedy
        // session drove from.
        assert_ne!(own, other);
        let validation = validate_alone(&track, &race, &policy, 0, 1, 7).unwrap();
        let sessions = 2 + VALIDATION_SAMPLED_SESSIONS as usize;
        assert_eq!(validation.steps, 7);
        assert_eq!(
            validation.collisions,
            other + (sessions - 1) * own,
            "{validation:?}"
        );
        assert_eq!(validation.missing_laps, sessions);
        assert_eq!(validation.best_lap_s, f64::INFINITY);
    }

    #[test]
    fn validations_compare_per_lap_and_old_scores_are_not_read_back() {
        let score = |laps, collisions, best_lap_s| Validation {
            steps: 1,
            laps,
            collisions,
            missing_laps: 0,
            best_lap_s,
        };
        // 2 crashes in 90 laps beat 1 in 20; at equal rates the faster best lap wins.
        assert!(score(90, 2, 11.2).at_least_as_good_as(&score(20, 1, 11.0)));
        assert!(!score(20, 1, 11.0).at_least_as_good_as(&score(90, 2, 11.2)));
        assert!(score(90, 0, 11.0).at_least_as_good_as(&score(20, 0, 11.1)));
        let saved = score(90, 3, 11.25);
        assert_eq!(Validation::from_json(&saved.to_json()), Some(saved));
        let mut old = saved.to_json();
        old.as_object_mut().unwrap().remove("laps");
        assert_eq!(Validation::from_json(&old), None);
    }

    fn car(laps: usize, finish_time_s: Option<f64>) -> LapRecord {
        LapRecord {
            lap_times: vec![11.0; laps],
            finish_time_s,
            ..LapRecord::default()
        }
    }

    #[test]
    fn the_race_target_allows_one_collision_in_twenty_laps_and_needs_a_pass() {
        assert!(meets_race_target(1, 20, 1));
        assert!(meets_race_target(5, 100, 3));
        assert!(!meets_race_target(2, 20, 1));
        assert!(!meets_race_target(6, 100, 3));
        assert!(!meets_race_target(0, 20, 0), "no overtake");
        assert!(!meets_race_target(0, 0, 1), "no lap driven");
        assert!(within_collision_target(1, 20) && within_collision_target(0, 20));
        assert!(!within_collision_target(2, 20) && !within_collision_target(0, 0));
    }

    #[test]
    fn the_first_to_finish_wins() {
        let result = RaceResult {
            cars: vec![car(10, Some(114.0)), car(10, Some(113.4))],
            final_leader: Some(0),
            ..RaceResult::default()
        };
        assert_eq!(result.winner(), Some(1));
    }

    #[test]
    fn an_unfinished_race_goes_to_the_car_ahead_at_the_end() {
        // Equal laps: the slot order must not decide (it did, by taking the last maximum).
        for leader in [0, 1] {
            let result = RaceResult {
                cars: vec![car(7, None), car(7, None)],
                final_leader: Some(leader),
                ..RaceResult::default()
            };
            assert_eq!(result.winner(), Some(leader));
        }
        let no_laps = RaceResult {
            cars: vec![car(0, None), car(0, None)],
            final_leader: Some(0),
            ..RaceResult::default()
        };
        assert_eq!(no_laps.winner(), None);
    }
}
