//! The competitive study: two F1TENTH cars racing each other on Porto, one policy per car, trained
//! with PPO plus behavioural cloning, GAIL and curiosity from demonstration laps.
//!
//! ```text
//! racing record-demos [--track DIR|porto] [--laps 5] [--seed S] [--out DIR] [--demo-friction F|F0,F1]
//!                     [--speed-observation true|encoder] [--feedback-observation true|false]
//!                     [--steer-levels N] [--throttle-levels U,U,...]
//! racing train        [--track DIR|porto] [--steps N] [--seed S] [--out DIR] [--config FILE]
//!                     [--demos DIR | --demo-friction F|F0,F1] [--envs M] [--threads T]
//!                     [--collision-penalty P] [--speed-observation true|encoder] [--bc-steps N]
//!                     [--select-every N] [--pair-races N] [--overtake-reward R] [--contact-penalty P] [--shuffle-grid true|false]
//!                     [--top-speed-range LOW,HIGH] [--restart-together] [--respawn-ahead LOW,HIGH]
//!                     [--rewind S] [--traffic F|LOW,HIGH] [--start-practice K] [--lidar-beams N]
//!                     [--opponent-observation] [--feedback-observation true|false]
//!                     [--steer-levels N] [--throttle-levels U,U,...] [--resume]
//! racing race         [--track DIR|porto] [--policies DIR] [--laps K] [--seed S] [--out DIR] [--solo]
//!                     [--sample] [--races N] [--snapshots] [--final] [--pole C]
//! racing choose-pair  [--track DIR|porto] [--policies DIR] [--pair-races N] [--threads T]
//! racing export       --policy FILE [--out DIR]
//! ```
//!
//! `record-demos` drives each car alone (a single-car session in its own grid slot) for 5 laps with
//! the scripted pure-pursuit driver, with steer noise, a deliberately sub-optimal line and a
//! cautious speed profile, in the racing action space (the throttle level for its target speed),
//! and saves `demos_car0.json`, `demos_car1.json` in av-ppo's demonstration format. A lap that
//! ends in a collision is thrown away and driven again, so the recording holds 5 clean laps per
//! car.
//! `--demo-friction` sets the friction of the driver's speed profile (0.33 by default; one value
//! for both cars, or one per car, so that the two drivers differ in pace). The original recorded
//! 5 laps of **manual** driving per car; the noisy scripted driver stands in for the human here.
//! The demonstrations observe what `train`'s policies observe by default (the true speed, the
//! steering feedback and the yaw rate); `--speed-observation` and `--feedback-observation` match
//! them to a `train` run with other settings, and `--steer-levels` and `--throttle-levels` to one
//! with other action levels. `demos.json` records them all, and `train --demos` refuses
//! demonstrations recorded with other observations or levels than its own.
//!
//! `train` trains both cars, one policy each, in `M` copies of the two-car race stepped together,
//! with the original's trainer settings (`PpoConfig::racing()`: PPO batch 64, buffer 1024, 3
//! epochs, 3 × 128 policy; BC 0.5, GAIL 0.01, curiosity 0.02; PARAMETERS.md) unless `--config`
//! gives an ML-Agents-style TOML or JSON trainer config. Six defaults deviate from the original,
//! each measured in examples/README.md and one flag away from it: the collision reward is −20
//! (`--collision-penalty 1` for the paper's −1, see `DEFAULT_COLLISION_PENALTY`), the policies
//! observe their true speed (`--speed-observation encoder` for the rear encoders', see
//! `DEFAULT_SPEED_OBSERVATION`) and, after the LIDAR's ranges, the steering feedback (where the
//! rate-limited steering is, as a fraction of full lock) and the IMU's yaw rate
//! (`--feedback-observation false` for the paper's observation without them, see
//! `DEFAULT_FEEDBACK_OBSERVATION`), the throttle branch has seven levels, 0.1, 0.15, 0.2, 0.25,
//! 0.3, 0.5 and 1.0, instead of the paper's 0.1, 0.5 and 1.0 (`--throttle-levels 0.1,0.5,1.0`
//! for the paper's, or any 2 to 16 increasing throttles in [0, 1]; see
//! `DEFAULT_THROTTLE_LEVELS`; `race` reads a run's levels back), behavioural cloning fades out
//! linearly over the run (`--bc-steps 0` for the original's constant strength; a `--config`
//! file's own `behavioral_cloning.steps` is kept), and training draws the grid order at random
//! at every standing start, so that each car trains from pole and from behind
//! (`--shuffle-grid false` for the original's fixed order, car 0 on pole; see
//! `DEFAULT_SHUFFLE_GRID`; validation, the choice of the pair and `race` keep their own grids).
//! Thirteen extensions were measured and are off by default (examples/README.md's "What was tried
//! and not kept" and examples/EXPERIMENTS.md have what each did):
//! - `--overtake-reward R` pays R per pass to the passing car (see `DEFAULT_OVERTAKE_REWARD`);
//! - `--contact-penalty P` costs both cars of a contact between them P more than the collision
//!   penalty (`RacingRewards::contact`; see `DEFAULT_CONTACT_PENALTY`);
//! - `--top-speed-range LOW,HIGH` gives each car a top-speed governor (m/s) drawn at every restart
//!   of training (`RacingConfig::top_speed_range`; validation and `race` run without it);
//! - `--restart-together` sends both cars back to the grid whenever one collides
//!   (`RacingConfig::restart_together`; `race` keeps its own rule: only the car that collided
//!   restarts);
//! - `--demo-friction F0,F1` gives the cars' demonstrators different paces;
//! - `--respawn-ahead LOW,HIGH` restarts a car that collided or timed out alone at rest LOW–HIGH m
//!   ahead of the other car, wherever it is, so that the other car comes up behind a slower one
//!   all round the track (`RacingConfig::respawn_ahead`; `race` keeps the grid);
//! - `--rewind S` restarts a car that hit a wall where it was S seconds before, at the speed it
//!   had then, once per crash (`RacingConfig::rewind_s`; validation and `race` keep the grid), so
//!   that it practises the spots where it crashes;
//! - `--traffic F` (with `--respawn-ahead`) adds to every training copy a third car that no
//!   policy drives: the demonstration driver with its speed profile for friction F (slower below
//!   0.33), put back ahead of a learner every 10 s (`racing_support::Traffic`); `--traffic
//!   LOW,HIGH` spreads the frictions evenly over the copies, from LOW in the first to HIGH in the
//!   last, so that the learners meet cars of several paces;
//! - `--start-practice K` makes K of the M copies practise standing starts: every car goes back
//!   to a grid drawn again on every collision and every 15 s (no restarts ahead in those copies;
//!   with 2 of 8 on the shuffled grid, seeds 0–11: a fifth fewer collisions, but 31 of 48 series
//!   meet the head-to-head target against 33, the car behind passing less);
//! - `--lidar-beams N` gives the policies N LIDAR beams over the same 270° instead of the paper's
//!   27 (10.4° apart: from 1.5 m away a car's 0.27 m width fits between two of them); `race`
//!   reads the count back from the run;
//! - `--opponent-observation` gives the policies four more inputs: whether another car is within
//!   the LIDAR's range, where the nearest is in the car's frame and how fast it moves relative to
//!   the car (`RacingConfig::opponent_observation`, a tracker's output); `race` reads it back;
//! - `--steer-levels N` (odd) gives the action's steer branch N levels evenly over full lock
//!   either way instead of the paper's three (`RacingConfig::steer_levels`); the demonstrator
//!   takes the first level at least as far over as its steer, and `race` reads the count back.
//!   Measured on one seed, five levels learnt worse (examples/EXPERIMENTS.md);
//! - `--lidar-noise SIGMA` adds Gaussian noise of SIGMA m to every LIDAR range of everything
//!   `train` (or `record-demos`) drives: the demonstrations, the training copies and the
//!   validations (`RacingConfig::lidar_noise_std`); `race` deploys on the exact twin.
//!
//! Without `--demos` it records the demonstrations first (into `OUT/demos`, with `--demo-friction`
//! as `record-demos`). It writes `metrics_car0.csv`, `metrics_car1.csv` (one row per update),
//! TensorBoard event files in `car0/` and `car1/` (`tensorboard --logdir OUT`), `policy_car0.json`,
//! `policy_car1.json`, `checkpoint_car0.ckpt`, `checkpoint_car1.ckpt` (the whole training state),
//! `training.png` (the charts of the paper's Fig. 5 for both cars), `run.json` (the run's identity:
//! what `--resume` and `race` read back) and `train.json` (wall clock, throughput, settings, every
//! validation). Every `--select-every` steps per car (100k; 0 turns it off) and at the end, each
//! car's policy is validated alone in ten 10-lap sessions (greedy from its own grid slot, as
//! `race --solo` drives it, greedy from the other car's, and eight sampled from its own;
//! `racing_support::validate_alone`),
//! and the one with the fewest collisions and missing laps over them, then the fastest best lap,
//! is kept as `best_policy_car0.json` /
//! `best_policy_car1.json`. Each clean validated policy (no collision, no missing lap) is also
//! kept in `OUT/candidates`. At the end `train` chooses the two policies that race together
//! (`--pair-races N`, 20; 0 keeps each car's own best; `av_examples::pairing`): every one of
//! car 0's candidates (its 8 fastest) races every one of car 1's in N sampled 10-lap races,
//! alternating the pole; the 4 best pairs race 5N more races of other seeds; and the first of
//! those replaces both `best_policy_car{i}.json`: the likeliest to meet the head-to-head target
//! from either grid order, then the one with the most races that meet it on their own
//! (`SeriesScore::rank`). `pair_selection.json` (and `train.json`) have every series. The default budget is 1M agent-steps per car, the original's
//! `max_steps` (4 minutes on the idle 2-core machine of the first measurements, 5–10 minutes on
//! the slower VMs of later sessions; examples/README.md). Ctrl-C saves the checkpoints and
//! exits cleanly; `--resume` continues from them with the run's own settings.
//!
//! `race` loads both policies (the pair `train` chose, or each car's best validated one when
//! the run kept them; the final ones with `--final`) and deploys them head to head from the phase-shifted start grid for K laps (10),
//! car C on pole and the other 1 m behind (`--pole`, car 0 by default, `RacingConfig::pole`;
//! `--pole 1` reverses the grid, so that either car can start behind), greedily or with `--sample` sampling their actions
//! (as ML-Agents' inference does),
//! printing a JSON summary (also written to `race.json`): per car laps, lap times, best lap and
//! collisions (wall, opponent), how closely each car followed the car ahead; for the race
//! overtakes, leader changes and the winner; and three
//! references on the same track (one car, centerline): the pure-pursuit baseline, the baseline
//! tuned for the track and the discretised driver (`racing_support::tuned_baseline`,
//! `discretised_driver_config`). With `--solo` each car runs alone for K laps instead (the
//! study's target: 10 clean laps, best lap within 5% of the baseline), written to `solo.json`.
//! `--snapshots` draws the first overtake of the race (the paper's Fig. 6, see
//! `overtake_snapshots`).
//!
//! `choose-pair` chooses a run's pair again from its candidates, as `train` does at the end, with
//! `--pair-races` screening races per pair (the run's own number by default), and writes
//! `pair_selection.json`; `train.json` takes the new pair and the new choice's time
//! (`pair_selection_s`), while `wall_clock_s` stays the training run's, its first choice
//! included.
//!
//! `export` writes one car's policy file (`policy_car0.json`, `best_policy_car1.json`, ...) as an
//! ONNX model beside it (or into `--out`): raw observations in, logits and greedy actions out
//! (`av_ppo::onnx`).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use av_examples::pairing::{
    FINAL_SERIES_FACTOR, MAX_CANDIDATES, MAX_PAIR_RACES, PairResult, choose_pair,
};
use av_examples::racing_support::{
    CLOSE_GAP_M, Collision, DEMO_FRICTION, DeployOptions, LapRecord, REFERENCE_STEER_DEADBAND,
    RaceResult, Traffic, Validation, best_policy_path, best_policy_score_path, check_policy,
    collisions_per_lap_interval, demo_driver_config, demo_path, deploy, discretised_driver_config,
    four_decimals, load_track, meets_race_target, ms, ms_all, policy_path, pursuit_baseline,
    record_demonstrations, solo_config, track_source, tuned_baseline, validate_alone,
    wilson_interval,
};
use av_examples::selection::{BestPolicy, Score, read_score};
use av_examples::tensorboard::EventWriter;
use av_examples::{
    Args, CliError, CsvLog, EpisodeWindow, Progress, act, check_run, interrupt, load_config,
    out_dir, parse_numbers, plot, policy_spec, record, save_frame, save_run, write_json,
};
use av_marl::{
    CarConfig, OPPONENT_INPUTS, PurePursuitConfig, RacingConfig, RacingEnv, SpeedObservation,
    TrackSource, VecRunner, wall_grid,
};
use av_ppo::demo::{DemoError, Demonstrations};
use av_ppo::{Policy, PpoConfig, PpoError, Trainer, UpdateMetrics};
use av_scenario::{Canvas, Rgb, Track};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use serde_json::json;

const USAGE: &str = "usage:
  racing record-demos [--track DIR|porto] [--laps 5] [--seed S] [--out DIR] [--demo-friction F|F0,F1]
                      [--speed-observation true|encoder] [--feedback-observation true|false]
                      [--steer-levels N] [--throttle-levels U,U,...] [--lidar-noise SIGMA]
  racing train        [--track DIR|porto] [--steps N] [--seed S] [--out DIR] [--config FILE]
                      [--demos DIR | --demo-friction F|F0,F1] [--envs M] [--threads T]
                      [--collision-penalty P] [--speed-observation true|encoder] [--bc-steps N] [--select-every N]
                      [--pair-races N] [--overtake-reward R] [--contact-penalty P] [--shuffle-grid true|false] [--top-speed-range LOW,HIGH] [--restart-together]
                      [--respawn-ahead LOW,HIGH] [--rewind S] [--traffic F|LOW,HIGH] [--start-practice K] [--lidar-beams N]
                      [--opponent-observation] [--feedback-observation true|false] [--steer-levels N]
                      [--throttle-levels U,U,...] [--lidar-noise SIGMA] [--resume]
  racing race         [--track DIR|porto] [--policies DIR] [--laps K] [--seed S] [--out DIR] [--solo] [--sample] [--races N]
                      [--snapshots] [--final] [--pole C]
  racing choose-pair  [--track DIR|porto] [--policies DIR] [--pair-races N] [--threads T]
  racing export       --policy FILE [--out DIR]";

/// Cars in the race (one policy each).
const CARS: usize = 2;

/// The episodes of `train --start-practice`'s copies, s: about a lap and a third of Porto, so that the
/// standing start, where the races' contacts happen, is a large part of their driving.
const START_PRACTICE_S: f64 = 15.0;

/// The collision penalty `train` uses unless `--collision-penalty` says otherwise: 20, against the
/// paper's 1. The speed term pays 0.01·v per 50 Hz decision (about 1.4 per second at Porto's
/// 2.8 m/s), so a penalty of 1 costs less than a second of driving and the policies learned to
/// trade crashes for pace (measured with 1: one car crashed 9 times in 10 solo laps, and
/// head-to-head the cars ran into each other at the same bend after every restart). With 10,
/// the default before, a crash cost about 7 s of driving; over seeds 0–5, 11 of 12 cars were
/// clean alone and no series of 20 sampled races met the head-to-head target. With 20 (about
/// 14 s), and the validation's eight sampled sessions, 12 of 12 were clean and 3 of 6 series met
/// it (examples/EXPERIMENTS.md).
const DEFAULT_COLLISION_PENALTY: f64 = 20.0;

/// Whether `train`'s policies observe the steering feedback and the yaw rate
/// (`RacingConfig::feedback_observation`) unless `--feedback-observation false` says otherwise:
/// they do. The paper's observation has neither, and a policy that steers at full lock or straight
/// ahead cannot tell where the rate-limited steering is (0.16 s from centre to lock) nor how fast
/// the car already turns. Measured over seeds 0–5 with the vehicle model's whole-car yaw inertia
/// (examples/README.md): with them all 12 cars lap alone cleanly and the series of 20 sampled
/// races run at 0.0075–0.06 collisions per lap (seed 1's meets the head-to-head target);
/// without them 10 of 12 cars are clean alone, the series run at 0.0075–0.1175 and none meets
/// it.
const DEFAULT_FEEDBACK_OBSERVATION: bool = true;

/// The throttle of each index of the action's throttle branch in `train` and `record-demos`
/// unless `--throttle-levels` says otherwise (`RacingConfig::throttle_levels`): seven levels,
/// where the paper has 0.1, 0.5 and 1.0. With the F1TENTH drive's back-EMF a throttle `u`
/// holds the wheels at about `u` × 22.88 m/s, and its torque is far above what the tires
/// transmit, so any level above the car's speed accelerates it at the tires' limit: the
/// paper's levels hold 2.29 or 11.4 m/s and nothing between, and the policies came out of the
/// C–G hairpin at the lowest level, floored 0.5 and ran onto the infield's end. The levels
/// between hold 3.43–6.86 m/s, Porto's corner speeds. Measured over seeds 0–11 against the
/// paper's levels, twice as many head-to-head series meet the target and the cars crash alone
/// a fifteenth as often (examples/README.md, "Results with seven throttle levels").
const DEFAULT_THROTTLE_LEVELS: [f64; 7] = [0.1, 0.15, 0.2, 0.25, 0.3, 0.5, 1.0];

/// The speed observation `train` uses unless `--speed-observation` says otherwise: the true speed.
/// On this drive model the rear encoders read about the commanded throttle level's wheel speed
/// (the wheels follow the throttle and slip), not the car's speed, so with the encoders' reading
/// the policy cannot tell how fast it enters a corner ([`SpeedObservation`]).
const DEFAULT_SPEED_OBSERVATION: SpeedObservation = SpeedObservation::True;

/// The LIDAR range noise, m (standard deviation), of the demonstrations, training copies and
/// validations of `train` (and of `record-demos`) unless `--lidar-noise` says otherwise
/// (`RacingConfig::lidar_noise_std`): none, as the paper's twin; `race` always deploys on the
/// exact twin. Measured with 0.01 and 0.02 over seeds 0–5 (examples/EXPERIMENTS.md): with 0.01
/// one 100-race series of six met the head-to-head target (without: two), at 0.049 collisions per
/// lap on average (0.042), and two cars of twelve hit a wall alone (none); with 0.02 also one, at
/// 0.062 (seed 2's pair collides from the start), and one car hit a wall alone.
const DEFAULT_LIDAR_NOISE: f64 = 0.0;

/// Whether `train` draws the grid order at random at every standing start
/// (`RacingConfig::shuffle_grid`) unless `--shuffle-grid false` says otherwise: it does. With
/// the original's fixed order car 0 starts every standing start on pole, and is behind the other
/// car only after its own restarts: each car trains its starts from one slot, while the races
/// are decided at the start and the evaluation races from both poles. With it the pairs chosen
/// by races passed rarely from one grid order at least (at most four times in 100 races on 11
/// of 12 seeds). Measured over seeds 0–11 against the fixed order, each run's
/// pair chosen by races and raced 100 times from each pole in two series of race seeds
/// (examples/README.md): 33 of the 48 series meet the head-to-head target (29), the cars pass
/// 2.9 times as often (735 overtakes, 255), a series' verdict agrees with the other series' on
/// 23 of 24 seed-and-pole cells (19), at 0.030 collisions per lap (0.026).
const DEFAULT_SHUFFLE_GRID: bool = true;

/// The overtake reward `train` uses unless `--overtake-reward` says otherwise: none, as in the
/// paper. Measured with 1 per pass (about 0.7 s of the speed term at Porto's pace, a tenth of the
/// collision penalty of 10 then): the cars passed more often in sampled races but crashed more
/// in traffic, and on seed 3 a greedy pass ended in a contact at gate G after every restart
/// (examples/EXPERIMENTS.md; with the current defaults examples/README.md).
const DEFAULT_OVERTAKE_REWARD: f64 = 0.0;

/// The contact penalty `train` adds to the collision penalty on a contact between the cars
/// unless `--contact-penalty` says otherwise: none, as in the paper, where a contact costs what a
/// wall does (`RacingRewards::contact`). Measured with 20 (a contact costing 40) on seeds 11, 9,
/// 6, 5, 1 and 4: 10 of 24 series met the head-to-head target (11 without), at 0.047 collisions
/// per lap (0.036), and the contacts grew on five of the six seeds (examples/EXPERIMENTS.md).
const DEFAULT_CONTACT_PENALTY: f64 = 0.0;

fn main() {
    av_examples::run_cli("racing", USAGE, |command, args| match command {
        "record-demos" => Some(record_demos(args)),
        "train" => Some(train(args)),
        "export" => Some(av_examples::export_onnx(args)),
        "race" => Some(race(args)),
        "choose-pair" => Some(choose_pair_again(args)),
        _ => None,
    });
}

fn track(args: &Args) -> Result<(TrackSource, Arc<Track>), CliError> {
    let source = track_source(args.value("--track")?)?;
    let track = load_track(&source)?;
    Ok((source, track))
}

fn track_label(source: &TrackSource, track: &Track) -> serde_json::Value {
    match source {
        TrackSource::Porto => json!("porto"),
        _ => json!(track.name()),
    }
}

/// The race's settings on a loaded track (the track setting itself is unused: copies share it).
fn race_config(source: &TrackSource) -> RacingConfig {
    RacingConfig {
        track: source.clone(),
        cars: CARS,
        ..RacingConfig::default()
    }
}

/// The identity (`run.json`) of the training run in `dir`, if there is one.
fn saved_run(dir: &Path) -> Option<serde_json::Value> {
    std::fs::read_to_string(dir.join("run.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
}

/// Sets in `race` what a run's policies observe, from its `run.json`: the speed
/// (`speed_observation`, in [`SpeedObservation`]'s serde names; the encoders' if absent), the
/// LIDAR beams (`lidar_beams`; the paper's 27 if absent), the nearest other car
/// (`opponent_observation`; not if absent), the steering feedback with the yaw rate
/// (`feedback_observation`; not if absent), how they steer (`steer_levels`; the paper's 3 if
/// absent) and the throttle levels they choose from (`throttle_levels`; the paper's if absent).
fn observe_as_run(race: &mut RacingConfig, run: &serde_json::Value) {
    let paper = RacingConfig::default();
    race.speed_observation =
        SpeedObservation::deserialize(&run["speed_observation"]).unwrap_or_default();
    race.lidar_beams = run["lidar_beams"]
        .as_u64()
        .map_or(paper.lidar_beams, |n| n as usize);
    race.opponent_observation = run["opponent_observation"].as_bool().unwrap_or(false);
    race.feedback_observation = run["feedback_observation"].as_bool().unwrap_or(false);
    race.steer_levels = run["steer_levels"]
        .as_u64()
        .map_or(paper.steer_levels, |n| n as usize);
    race.throttle_levels =
        Vec::<f64>::deserialize(&run["throttle_levels"]).unwrap_or(paper.throttle_levels);
}

/// Sets in `race` the speed and feedback observations `--speed-observation` and
/// `--feedback-observation` ask for, the steer levels of `--steer-levels`, the throttle levels of
/// `--throttle-levels` and the LIDAR noise of `--lidar-noise` (`train`'s defaults otherwise), as
/// `train` and `record-demos` read them.
fn observe_as_asked(args: &Args, race: &mut RacingConfig) -> Result<(), CliError> {
    race.speed_observation = match args.value("--speed-observation")? {
        None => DEFAULT_SPEED_OBSERVATION,
        Some(name) => SpeedObservation::deserialize(json!(name)).map_err(|_| {
            CliError(format!(
                "`--speed-observation` takes `true` or `encoder`, got `{name}`"
            ))
        })?,
    };
    race.feedback_observation =
        args.switch("--feedback-observation", DEFAULT_FEEDBACK_OBSERVATION)?;
    race.steer_levels = args.parsed("--steer-levels", race.steer_levels)?;
    race.throttle_levels = match args.value("--throttle-levels")? {
        None => DEFAULT_THROTTLE_LEVELS.to_vec(),
        Some(text) => parse_numbers(text).ok_or_else(|| {
            CliError(format!(
                "`--throttle-levels` takes throttles such as 0.1,0.5,1.0, got `{text}`"
            ))
        })?,
    };
    race.lidar_noise_std = args.parsed("--lidar-noise", DEFAULT_LIDAR_NOISE)?;
    race.validate().map_err(CliError::new)?;
    Ok(())
}

/// What the demonstrations' observations read (with how much LIDAR noise) and which steer and
/// throttle levels their actions choose from, as `demos.json` records it.
fn demo_observation(race: &RacingConfig) -> serde_json::Value {
    json!({
        "speed_observation": race.speed_observation,
        "feedback_observation": race.feedback_observation,
        "steer_levels": race.steer_levels,
        "throttle_levels": race.throttle_levels,
        "lidar_noise_std": race.lidar_noise_std,
    })
}

/// Refuses demonstrations in `dir` recorded with another speed or feedback observation, other
/// steer or throttle levels or another LIDAR noise than `race`'s, as their `demos.json` says:
/// their inputs have the same width either way, and the policies would imitate other readings (or other actions) than
/// their own. A `demos.json` without the keys, written
/// before they were, is not checked: `record-demos` then recorded the rear encoders' speed, but
/// `train` recorded its own demonstrations with its own speed observation, and the file does not
/// say which wrote it. A `demos.json` without `steer_levels` (or `throttle_levels`) was recorded
/// with the paper's levels.
fn check_demo_observation(dir: &Path, race: &RacingConfig) -> Result<(), CliError> {
    let Ok(text) = std::fs::read_to_string(dir.join("demos.json")) else {
        return Ok(());
    };
    let Ok(summary) = serde_json::from_str::<serde_json::Value>(&text) else {
        return Ok(());
    };
    let own = demo_observation(race);
    let mut recorded = own.clone();
    for (key, value) in recorded.as_object_mut().into_iter().flatten() {
        *value = summary[key.as_str()].clone();
    }
    // Every recording made before `steer_levels` or `throttle_levels` was a key chose among the
    // paper's levels, and every one before `lidar_noise_std` read exact ranges.
    let paper = RacingConfig::default();
    if recorded["steer_levels"].is_null() {
        recorded["steer_levels"] = json!(paper.steer_levels);
    }
    if recorded["throttle_levels"].is_null() {
        recorded["throttle_levels"] = json!(paper.throttle_levels);
    }
    if recorded["lidar_noise_std"].is_null() {
        recorded["lidar_noise_std"] = json!(0.0);
    }
    if recorded == own
        || recorded
            .as_object()
            .into_iter()
            .flatten()
            .any(|(_, v)| v.is_null())
    {
        return Ok(());
    }
    Err(CliError(format!(
        "the demonstrations in {} were recorded observing {recorded}, and this run observes \
         {own}: record them again with the same `--speed-observation`, \
         `--feedback-observation`, `--steer-levels`, `--throttle-levels` and `--lidar-noise`, or drop \
         `--demos` and `train` records \
         its own",
        dir.display(),
    )))
}

/// A non-negative reward setting of `train`: the saved run's `key` (`missing` if the run has
/// none) when resuming, else `flag`'s value (`default` if not given).
fn reward_setting(
    args: &Args,
    saved: Option<&serde_json::Value>,
    (key, missing): (&str, f64),
    (flag, default): (&str, f64),
) -> Result<f64, CliError> {
    let value = match saved {
        Some(run) => run[key].as_f64().unwrap_or(missing),
        None => args.parsed(flag, default)?,
    };
    if value.is_finite() && value >= 0.0 {
        Ok(value)
    } else {
        Err(CliError(format!(
            "`{flag}` must be a non-negative number, got {value}"
        )))
    }
}

fn print_json(value: &serde_json::Value) -> Result<(), CliError> {
    av_examples::outln!(
        "{}",
        serde_json::to_string_pretty(value).map_err(CliError::new)?
    );
    Ok(())
}

/// Records `laps` demonstration laps of every car into `dir`, car `i`'s driver with a speed
/// profile for `frictions[i]`; returns the JSON summary.
fn record_into(
    dir: &Path,
    track: &Arc<Track>,
    race: &RacingConfig,
    laps: usize,
    seed: u64,
    frictions: &[f64],
) -> Result<(Vec<Demonstrations>, serde_json::Value), CliError> {
    if frictions.len() != race.cars {
        return Err(CliError(format!(
            "{} demonstration frictions for {} cars",
            frictions.len(),
            race.cars
        )));
    }
    std::fs::create_dir_all(dir)
        .map_err(|e| CliError(format!("cannot create {}: {e}", dir.display())))?;
    let mut all = Vec::new();
    let mut cars = Vec::new();
    for (car, &friction) in frictions.iter().enumerate() {
        let mut rng = ChaCha8Rng::seed_from_u64(av_marl::copy_seed(seed, car));
        let driver = PurePursuitConfig {
            friction,
            ..demo_driver_config()
        };
        let session =
            record_demonstrations(track, race, car, laps, seed + car as u64, driver, &mut rng)?;
        let path = demo_path(dir, car);
        session
            .demos
            .save(&path)
            .map_err(|e| CliError(format!("{}: {e}", path.display())))?;
        cars.push(json!({
            "car": car,
            "file": path.display().to_string(),
            "steps": session.demos.len(),
            "laps": session.lap_times.len(),
            "lap_times_s": ms_all(&session.lap_times),
            "collisions": session.collisions,
            "discarded_steps": session.discarded_steps,
            "friction": driver.friction,
        }));
        all.push(session.demos);
    }
    let driver = demo_driver_config();
    let mut summary = demo_observation(race);
    summary["driver"] = json!(format!(
        "pure pursuit of the centerline with steer noise {}, corner offset {} m, apex delay {} m, \
         a speed profile for each car's friction, the throttle level for it on the speed (with \
         the paper's levels bang-bang 0.1/0.5) with a {} s preview (stands in for the original's \
         manual driving)",
        driver.steer_noise, driver.corner_offset, driver.apex_delay, driver.speed_preview
    ));
    summary["seed"] = json!(seed);
    summary["cars"] = json!(cars);
    Ok((all, summary))
}

/// Comma-separated frictions, each in (0, 1] (the tire's peak is 1.0); `None` if any is not.
fn parse_frictions(text: &str) -> Option<Vec<f64>> {
    parse_numbers(text).filter(|values| values.iter().all(|&f| f > 0.0 && f <= 1.0))
}

/// The friction of each car's demonstration driver: `--demo-friction F` for every car, or
/// `F0,F1` one per car; [`DEMO_FRICTION`] by default.
fn demo_frictions(args: &Args) -> Result<Vec<f64>, CliError> {
    let Some(text) = args.value("--demo-friction")? else {
        return Ok(vec![DEMO_FRICTION; CARS]);
    };
    let bad = || {
        CliError(format!(
            "`--demo-friction` takes one friction for every car or {CARS} comma-separated, each \
             in (0, 1] (the tire's peak is 1.0), got `{text}`"
        ))
    };
    let values = parse_frictions(text).ok_or_else(bad)?;
    match values.len() {
        1 => Ok(vec![values[0]; CARS]),
        n if n == CARS => Ok(values),
        _ => Err(bad()),
    }
}

fn record_demos(args: &Args) -> Result<(), CliError> {
    args.only(&[
        "--track",
        "--laps",
        "--seed",
        "--out",
        "--demo-friction",
        "--speed-observation",
        "--feedback-observation",
        "--steer-levels",
        "--throttle-levels",
        "--lidar-noise",
    ])?;
    let (source, track) = track(args)?;
    let laps: usize = args.parsed("--laps", 5)?;
    if laps == 0 {
        return Err(CliError("`--laps` must be at least 1".into()));
    }
    let seed: u64 = args.parsed("--seed", 0)?;
    let out = out_dir(args, "runs/racing/demos")?;
    let mut race = race_config(&source);
    observe_as_asked(args, &mut race)?;
    let frictions = demo_frictions(args)?;
    let (_, mut summary) = record_into(&out, &track, &race, laps, seed, &frictions)?;
    summary["track"] = track_label(&source, &track);
    write_json(&out.join("demos.json"), &summary)?;
    print_json(&summary)
}

fn load_demos(dir: &Path) -> Result<Vec<Demonstrations>, CliError> {
    (0..CARS)
        .map(|car| {
            let path = demo_path(dir, car);
            Demonstrations::load(&path).map_err(|e| CliError(format!("{}: {e}", path.display())))
        })
        .collect()
}

/// Records the outcome of the last step for every car, the cars' updates in parallel on the step
/// that fills their buffers (the two trainers are independent and fill up together).
fn record_all(
    trainers: &mut [Trainer],
    runner: &VecRunner<RacingEnv>,
    rngs: &mut [ChaCha8Rng],
) -> Result<Vec<Option<UpdateMetrics>>, CliError> {
    let updating = trainers.iter().any(|t| {
        let rows = t.spec().n_agents as u64;
        (t.steps() / rows + 1).is_multiple_of(t.rows_per_update() as u64)
    });
    if !updating {
        return trainers
            .iter_mut()
            .zip(rngs.iter_mut())
            .enumerate()
            .map(|(p, (t, rng))| record(t, runner.policy(p), rng))
            .collect();
    }
    std::thread::scope(|scope| {
        let handles: Vec<_> = trainers
            .iter_mut()
            .zip(rngs.iter_mut())
            .enumerate()
            .map(|(p, (t, rng))| {
                let batch = runner.policy(p);
                scope.spawn(move || record(t, batch, rng))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .map_err(|_| CliError("a trainer thread panicked".into()))?
            })
            .collect()
    })
}

/// The charts of the paper's Fig. 5: BC loss, GAIL reward, curiosity reward, extrinsic reward,
/// policy entropy and episode length against training steps.
const FIG5_COLUMNS: [(&str, &str); 6] = [
    ("bc_loss", "Behavioural cloning loss"),
    ("gail_reward", "GAIL reward"),
    ("curiosity_reward", "Curiosity reward"),
    ("extrinsic_reward", "Extrinsic reward (per step)"),
    ("entropy", "Policy entropy"),
    ("mean_length", "Episode length (decisions)"),
];

fn checkpoint_path(dir: &Path, car: usize) -> PathBuf {
    dir.join(format!("checkpoint_car{car}.ckpt"))
}

/// `--traffic F` or `--traffic LOW,HIGH`: the traffic drivers' frictions, `[F, F]` for one pace.
fn traffic_frictions(args: &Args) -> Result<Option<[f64; 2]>, CliError> {
    let Some(text) = args.value("--traffic")? else {
        return Ok(None);
    };
    let bad = || {
        CliError(format!(
            "`--traffic` takes the traffic driver's friction F, or LOW,HIGH for paces spread over \
             the copies, each in (0, 1] (the tire's peak is 1.0; the demonstrations' is \
             {DEMO_FRICTION}) with LOW <= HIGH, got `{text}`"
        ))
    };
    match parse_frictions(text).ok_or_else(bad)?[..] {
        [f] => Ok(Some([f, f])),
        [low, high] if low <= high => Ok(Some([low, high])),
        _ => Err(bad()),
    }
}

/// How `run.json` records the traffic frictions: one pace as a number, as before ranges were
/// taken, so that earlier runs keep their identity; else `[LOW, HIGH]`.
fn traffic_identity([low, high]: [f64; 2]) -> serde_json::Value {
    if low == high {
        json!(low)
    } else {
        json!([low, high])
    }
}

/// The traffic frictions a run was trained with ([`traffic_identity`] read back).
fn run_traffic_frictions(run: &serde_json::Value) -> Option<[f64; 2]> {
    let value = &run["traffic_friction"];
    value
        .as_f64()
        .map(|f| [f, f])
        .or_else(|| serde_json::from_value(value.clone()).ok())
}

/// The value of an option that takes `LOW,HIGH` in `unit`, if given.
fn range_option(args: &Args, flag: &str, unit: &str) -> Result<Option<[f64; 2]>, CliError> {
    args.value(flag)?
        .map(|text| {
            parse_numbers(text)
                .and_then(|range| <[f64; 2]>::try_from(range).ok())
                .ok_or_else(|| CliError(format!("`{flag}` takes LOW,HIGH in {unit}, got `{text}`")))
        })
        .transpose()
}

/// The `train` flags that `--resume` refuses: the run's own settings, read back from its
/// `run.json` and checkpoints.
const RESUME_REFUSES: [&str; 24] = [
    "--steps",
    "--config",
    "--demos",
    "--collision-penalty",
    "--speed-observation",
    "--bc-steps",
    "--select-every",
    "--pair-races",
    "--overtake-reward",
    "--contact-penalty",
    "--shuffle-grid",
    "--top-speed-range",
    "--restart-together",
    "--respawn-ahead",
    "--rewind",
    "--traffic",
    "--lidar-beams",
    "--start-practice",
    "--opponent-observation",
    "--feedback-observation",
    "--steer-levels",
    "--throttle-levels",
    "--lidar-noise",
    "--demo-friction",
];

fn train(args: &Args) -> Result<(), CliError> {
    let accepted_on_resume = [
        "--track",
        "--seed",
        "--out",
        "--envs",
        "--threads",
        "--resume",
    ];
    let known: Vec<&str> = accepted_on_resume
        .into_iter()
        .chain(RESUME_REFUSES)
        .collect();
    args.only(&known)?;
    let resume = args.has("--resume");
    if args.has("--demos") && args.has("--demo-friction") {
        return Err(CliError(
            "`--demo-friction` sets the driver of the demonstrations `train` records: it does not \
             apply to the recorded ones of `--demos`"
                .into(),
        ));
    }
    if resume && RESUME_REFUSES.iter().any(|f| args.has(f)) {
        let flags: Vec<String> = RESUME_REFUSES.iter().map(|f| format!("`{f}`")).collect();
        return Err(CliError(format!(
            "`--resume` continues the saved run with its own settings and demonstrations: drop \
             any of {}",
            flags.join(", ")
        )));
    }
    let (source, track) = track(args)?;
    let seed: u64 = args.parsed("--seed", 0)?;
    let mut config = match args.value("--config")? {
        Some(path) => load_config(Path::new(path))?,
        None => PpoConfig::racing(),
    };
    let steps: u64 = args.parsed("--steps", config.max_steps)?;
    config.max_steps = steps;
    // Behavioural cloning fades out linearly over the run (ML-Agents' `behavioral_cloning.steps`)
    // unless a config file or `--bc-steps` says otherwise; the original kept it constant
    // (`steps: 0`), which holds the policies at the demonstrations' pace.
    let from_file = args.has("--config");
    if let Some(bc) = config.behavioral_cloning.as_mut() {
        let default = if from_file { bc.steps } else { steps };
        bc.steps = args.parsed("--bc-steps", default)?;
    }
    let copies: usize = args.parsed("--envs", 8)?;
    let threads: usize = args.parsed("--threads", 0)?;
    let out = out_dir(args, "runs/racing")?;
    let mut race = race_config(&source);
    // A resumed run keeps the penalty and observation it was started with.
    let saved = if resume { saved_run(&out) } else { None };
    let select_every: u64 = match &saved {
        Some(run) => run["select_every"].as_u64().unwrap_or(DEFAULT_SELECT_EVERY),
        None => args.parsed("--select-every", DEFAULT_SELECT_EVERY)?,
    };
    let pair_races: usize = match &saved {
        Some(run) => run["pair_races"]
            .as_u64()
            .map_or(DEFAULT_PAIR_RACES, |n| n as usize),
        None => args.parsed("--pair-races", DEFAULT_PAIR_RACES)?,
    };
    if pair_races > MAX_PAIR_RACES {
        return Err(CliError(format!(
            "`--pair-races` takes 0 (off) to {MAX_PAIR_RACES} races per pair"
        )));
    }
    // (A run without the key was trained with the paper's reward.)
    let paper = -av_marl::RacingRewards::default().collision;
    let penalty = reward_setting(
        args,
        saved.as_ref(),
        ("collision_penalty", paper),
        ("--collision-penalty", DEFAULT_COLLISION_PENALTY),
    )?;
    race.rewards.collision = -penalty;
    // (A run without these keys was trained without them.)
    let overtake = reward_setting(
        args,
        saved.as_ref(),
        ("overtake_reward", 0.0),
        ("--overtake-reward", DEFAULT_OVERTAKE_REWARD),
    )?;
    race.rewards.overtake = overtake;
    let contact = reward_setting(
        args,
        saved.as_ref(),
        ("contact_penalty", 0.0),
        ("--contact-penalty", DEFAULT_CONTACT_PENALTY),
    )?;
    race.rewards.contact = -contact;
    race.shuffle_grid = match &saved {
        Some(run) => run["shuffle_grid"].as_bool().unwrap_or(false),
        None => args.switch("--shuffle-grid", DEFAULT_SHUFFLE_GRID)?,
    };
    race.restart_together = match &saved {
        Some(run) => run["restart_together"].as_bool().unwrap_or(false),
        None => args.has("--restart-together"),
    };
    race.top_speed_range = match &saved {
        Some(run) => serde_json::from_value(run["top_speed_range"].clone()).unwrap_or(None),
        None => range_option(args, "--top-speed-range", "m/s")?,
    };
    race.respawn_ahead = match &saved {
        Some(run) => serde_json::from_value(run["respawn_ahead"].clone()).unwrap_or(None),
        None => range_option(args, "--respawn-ahead", "m")?,
    };
    race.rewind_s = match &saved {
        Some(run) => run["rewind_s"].as_f64(),
        // `RacingConfig::validate` (in `observe_as_asked`) checks the range.
        None => args
            .has("--rewind")
            .then(|| args.parsed("--rewind", 0.0))
            .transpose()?,
    };
    match &saved {
        Some(run) => {
            observe_as_run(&mut race, run);
            // `race` deploys on the exact twin; only training reads its noise back.
            race.lidar_noise_std = run["lidar_noise_std"].as_f64().unwrap_or(0.0);
        }
        None => {
            race.lidar_beams = args.parsed("--lidar-beams", race.lidar_beams)?;
            race.opponent_observation = args.has("--opponent-observation");
            observe_as_asked(args, &mut race)?;
        }
    }
    let start_practice: usize = match &saved {
        Some(run) => run["start_practice"].as_u64().unwrap_or(0) as usize,
        None => args.parsed("--start-practice", 0)?,
    };
    if start_practice > copies.max(1) {
        return Err(CliError(format!(
            "`--start-practice {start_practice}` asks for more copies than the {} of `--envs`",
            copies.max(1)
        )));
    }
    let traffic_friction = match &saved {
        Some(run) => run_traffic_frictions(run),
        None => traffic_frictions(args)?,
    };
    if traffic_friction.is_some() && race.respawn_ahead.is_none() {
        return Err(CliError(
            "`--traffic` puts its car ahead of a learner by the gap of `--respawn-ahead LOW,HIGH`: \
             give both"
                .into(),
        ));
    }
    if let Some([low, high]) = traffic_friction
        && low < high
        && copies.max(1) == 1
    {
        return Err(CliError(format!(
            "`--traffic {low},{high}` spreads the paces over the copies of `--envs`: with one copy \
             give one friction"
        )));
    }
    // (A run without the key recorded its demonstrations at the default friction, or loaded them.)
    let frictions = match &saved {
        Some(run) => serde_json::from_value(run["demo_friction"].clone())
            .unwrap_or_else(|_| vec![DEMO_FRICTION; CARS]),
        None => demo_frictions(args)?,
    };

    let mut run = json!({
        "study": "racing",
        "track": track_label(&source, &track),
        "env_copies": copies,
    });
    // Recorded only when it differs from the paper's, so that runs of the paper's reward keep
    // their identity.
    if penalty != paper {
        run["collision_penalty"] = json!(penalty);
    }
    if overtake != 0.0 {
        run["overtake_reward"] = json!(overtake);
    }
    if contact != 0.0 {
        run["contact_penalty"] = json!(contact);
    }
    if race.shuffle_grid {
        run["shuffle_grid"] = json!(true);
    }
    if let Some(range) = race.top_speed_range {
        run["top_speed_range"] = json!(range);
    }
    if race.restart_together {
        run["restart_together"] = json!(true);
    }
    if let Some(range) = race.respawn_ahead {
        run["respawn_ahead"] = json!(range);
    }
    if let Some(seconds) = race.rewind_s {
        run["rewind_s"] = json!(seconds);
    }
    if let Some(frictions) = traffic_friction {
        run["traffic_friction"] = traffic_identity(frictions);
    }
    if start_practice > 0 {
        run["start_practice"] = json!(start_practice);
    }
    if select_every != DEFAULT_SELECT_EVERY {
        run["select_every"] = json!(select_every);
    }
    if pair_races != DEFAULT_PAIR_RACES {
        run["pair_races"] = json!(pair_races);
    }
    if race.lidar_beams != RacingConfig::default().lidar_beams {
        run["lidar_beams"] = json!(race.lidar_beams);
    }
    if race.opponent_observation {
        run["opponent_observation"] = json!(true);
    }
    if race.feedback_observation {
        run["feedback_observation"] = json!(true);
    }
    if race.steer_levels != RacingConfig::default().steer_levels {
        run["steer_levels"] = json!(race.steer_levels);
    }
    if race.throttle_levels != RacingConfig::default().throttle_levels {
        run["throttle_levels"] = json!(race.throttle_levels);
    }
    if race.lidar_noise_std > 0.0 {
        run["lidar_noise_std"] = json!(race.lidar_noise_std);
    }
    if frictions.iter().any(|&f| f != DEMO_FRICTION) {
        run["demo_friction"] = json!(frictions);
    }
    if race.speed_observation == SpeedObservation::True {
        run["speed_observation"] = json!(race.speed_observation);
    }
    if resume {
        check_run(&out, &run)?;
    }

    let walls = Arc::new(wall_grid(&track).map_err(CliError::new)?);
    // The traffic car, if any, is the last of each copy; validation and `race` run without it.
    let training_race = RacingConfig {
        cars: CARS + usize::from(traffic_friction.is_some()),
        ..race.clone()
    };
    let mut traffic = traffic_friction
        .map(|frictions| Traffic::new(&track, copies.max(1), frictions, seed ^ 0x7aff1c))
        .transpose()?;
    // Start practice: every episode of these copies is a standing start from a grid drawn again.
    // Without restarts ahead: its time limit would then not bring all the cars back together
    // (a traffic car, put back every 10 s, keeps a clock of its own).
    let practice = RacingConfig {
        respawn_ahead: None,
        restart_together: true,
        shuffle_grid: true,
        time_limit_s: START_PRACTICE_S,
        ..training_race.clone()
    };
    let envs = (0..copies.max(1))
        .map(|k| {
            RacingEnv::with_parts(
                if k < start_practice {
                    practice.clone()
                } else {
                    training_race.clone()
                },
                track.clone(),
                walls.clone(),
                CarConfig::f1tenth(),
            )
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(CliError::new)?;
    let mut runner = VecRunner::new(envs, threads).map_err(CliError::new)?;
    if traffic.is_some() {
        // The traffic's driver follows its line: nobody restarts in front of it.
        for env in runner.envs_mut() {
            env.set_blind(CARS, true);
        }
    }
    let mut trainers = Vec::new();
    let mut rngs = Vec::new();
    let demos_dir = if resume {
        for car in 0..CARS {
            let spec = policy_spec(&runner, car)?;
            let path = checkpoint_path(&out, car);
            let (trainer, rng) = Trainer::load_checkpoint_for(&path, &spec).map_err(|e| {
                CliError(format!(
                    "cannot resume from {}: {e} (was it written by `racing train` with the same --envs?)",
                    path.display()
                ))
            })?;
            trainers.push(trainer);
            rngs.push(rng);
        }
        None
    } else {
        let (demos, dir) = match args.value("--demos")? {
            Some(dir) => {
                check_demo_observation(Path::new(dir), &race)?;
                (load_demos(Path::new(dir))?, PathBuf::from(dir))
            }
            None => {
                let dir = out.join("demos");
                av_examples::outln!("recording demonstrations into {}", dir.display());
                let (demos, summary) = record_into(&dir, &track, &race, 5, seed, &frictions)?;
                write_json(&dir.join("demos.json"), &summary)?;
                (demos, dir)
            }
        };
        for (car, demos) in demos.into_iter().enumerate() {
            let mut rng = ChaCha8Rng::seed_from_u64(av_marl::copy_seed(seed ^ 0x5eed, car));
            let spec = policy_spec(&runner, car)?;
            let mut config = config.clone();
            if race.opponent_observation
                && let Some(gail) = config.reward_signals.gail.as_mut()
            {
                // The demonstrations are driven alone, so their opponent inputs always read
                // zero; in view, they would tell the discriminator every state near another
                // car is the policy's.
                gail.observed_inputs
                    .get_or_insert(spec.obs_dim.saturating_sub(OPPONENT_INPUTS));
            }
            let trainer = Trainer::new(config, spec, Some(demos), &mut rng).map_err(|e| {
                let hint = match e {
                    PpoError::Demo(DemoError::Mismatch { .. }) => {
                        " (`--lidar-beams`, `--opponent-observation` and \
                         `--feedback-observation` change the policies' inputs, `--steer-levels` \
                         and `--throttle-levels` their actions: drop `--demos` and `train` records its own)"
                    }
                    _ => "",
                };
                CliError(format!("car {car}: {e}{hint}"))
            })?;
            trainers.push(trainer);
            rngs.push(rng);
        }
        save_run(&out, &run)?;
        Some(dir)
    };
    // Right after the run's identity is saved: a fresh run forgets an earlier run's best
    // policies before anything else can fail, and a resumed one competes with those saved
    // before the interruption.
    let mut selection: Vec<BestPolicy<Validation>> = (0..CARS)
        .map(|car| {
            BestPolicy::new(
                select_every,
                trainers[car].steps(),
                best_policy_path(&out, car),
                best_policy_score_path(&out, car),
                resume,
            )
        })
        .collect();
    // Its existence tells `choose-pair` that this run kept candidates, even if none was clean.
    let candidates = out.join(CANDIDATES_DIR);
    if resume {
        forget_candidates_after(&candidates, trainers[0].steps())?;
    } else {
        let _ = std::fs::remove_dir_all(&candidates);
    }
    if select_every > 0 {
        std::fs::create_dir_all(&candidates)
            .map_err(|e| CliError(format!("{}: {e}", candidates.display())))?;
    }
    let steps = if resume {
        trainers[0].config().max_steps
    } else {
        steps
    };
    let interrupt = interrupt::install().map_err(CliError::new)?;
    let mut csvs = (0..CARS)
        .map(|car| CsvLog::create(&out.join(format!("metrics_car{car}.csv")), resume))
        .collect::<Result<Vec<_>, _>>()?;
    // One TensorBoard run per car, so both cars' curves share each panel.
    let mut events = (0..CARS)
        .map(|car| EventWriter::create(&out.join(format!("car{car}"))).map_err(CliError::new))
        .collect::<Result<Vec<_>, _>>()?;
    // A resumed run restarts the races; the trainers continue exactly.
    runner
        .reset(av_marl::copy_seed(seed, trainers[0].updates() as usize))
        .map_err(CliError::new)?;
    let first_step = trainers[0].steps();
    let mut progress = Progress::starting_at(first_step, steps);
    let mut windows = vec![EpisodeWindow::default(); CARS];
    let mut last = vec![EpisodeWindow::default(); CARS];
    while trainers[0].steps() < steps {
        for (car, trainer) in trainers.iter_mut().enumerate() {
            act(trainer, runner.policy_mut(car), &mut rngs[car])?;
        }
        if let Some(traffic) = traffic.as_mut() {
            traffic.act(&mut runner, CARS);
        }
        runner.step().map_err(CliError::new)?;
        for (car, window) in windows.iter_mut().enumerate() {
            for info in &runner.policy(car).outputs.infos {
                if let Some(stats) = &info.episode {
                    window.add(stats);
                }
            }
        }
        let updates = record_all(&mut trainers, &runner, &mut rngs)?;
        if updates.iter().any(Option::is_some) {
            let mut tail = String::new();
            for (car, metrics) in updates.iter().enumerate() {
                let Some(metrics) = metrics else { continue };
                csvs[car].row(metrics, progress.elapsed(), &windows[car])?;
                events[car]
                    .add_update(metrics, &windows[car])
                    .and_then(|()| events[car].flush())
                    .map_err(CliError::new)?;
                // Episodes last up to 60 s (3000 decisions), so an update of 128 decisions per
                // copy sees few of them: report over at least one episode per copy.
                if windows[car].episodes >= copies.max(1) {
                    last[car] = std::mem::take(&mut windows[car]);
                }
                tail.push_str(&format!(
                    "car{car}: return {:.2} laps {:.2} crash {:.0}% passes {:.2} | ",
                    last[car].mean_return().unwrap_or(0.0),
                    last[car].mean("laps").unwrap_or(0.0),
                    100.0 * last[car].mean("collision").unwrap_or(0.0),
                    last[car].mean("overtakes").unwrap_or(0.0),
                ));
            }
            progress.report(trainers[0].steps(), tail.trim_end_matches(" | "));
            if selection[0].due(trainers[0].steps()) {
                validate_cars(&mut selection, &trainers, &track, &race, &candidates)?;
            }
            if interrupt.requested() {
                break;
            }
        }
    }
    for (car, trainer) in trainers.iter().enumerate() {
        trainer
            .save_checkpoint(checkpoint_path(&out, car), &rngs[car])
            .map_err(CliError::new)?;
        let path = policy_path(&out, car);
        trainer
            .policy()
            .save(&path)
            .map_err(|e| CliError(format!("{}: {e}", path.display())))?;
    }
    // The last update rarely lands on an interval: the final policies are candidates too (after
    // the saves, so that a failed validation loses no training).
    if !interrupt.requested() && selection[0].final_due(trainers[0].steps()) {
        validate_cars(&mut selection, &trainers, &track, &race, &candidates)?;
    }
    // A Ctrl-C during the choice of the pair takes effect after it: training is complete.
    let interrupted = interrupt.requested();
    let pairing_started = std::time::Instant::now();
    let pair_selection = if !interrupted && select_every > 0 && pair_races > 0 {
        let choice =
            select_pair(&out, &source, &track, &run, pair_races, threads).map_err(|e| {
                CliError(format!(
                    "choosing the pair: {e} (training is saved: `racing choose-pair --policies {}` \
                 tries again)",
                    out.display()
                ))
            })?;
        write_json(&out.join("pair_selection.json"), &choice)?;
        Some(choice)
    } else {
        None
    };
    let pairing_s = pairing_started.elapsed().as_secs_f64();
    progress.finish();
    let wall = progress.elapsed();
    if interrupted {
        av_examples::outln!(
            "interrupted at {} steps per car: checkpoints saved to {}; continue with `{}`",
            trainers[0].steps(),
            out.display(),
            args.resume_command("racing train", &RESUME_REFUSES)
        );
        return Ok(());
    }
    let csv_files: Vec<(String, PathBuf)> = (0..CARS)
        .map(|car| {
            (
                format!("car {car}"),
                out.join(format!("metrics_car{car}.csv")),
            )
        })
        .collect();
    let series: Vec<(&str, &Path)> = csv_files
        .iter()
        .map(|(label, path)| (label.as_str(), path.as_path()))
        .collect();
    plot::figure_from_csv(&series, &FIG5_COLUMNS, "steps", &out.join("training.png"))
        .map_err(CliError::new)?;
    let per_car = trainers[0].steps();
    let total: u64 = trainers.iter().map(|t| t.steps() - first_step).sum();
    let mut summary = json!({
        "track": track_label(&source, &track),
        "steps_per_car": per_car,
        "agent_steps": total,
        "updates_per_car": trainers[0].updates(),
        "wall_clock_s": wall,
        // The throughput of training: without the choice of the pair after it.
        "agent_steps_per_s": total as f64 / (wall - pairing_s),
        "steps_per_car_per_s": (per_car - first_step) as f64 / (wall - pairing_s),
        "resumed_at": resume.then_some(first_step),
        "seed": seed,
        "env_copies": copies,
        "collision_penalty": penalty,
        "overtake_reward": overtake,
        "contact_penalty": contact,
        "shuffle_grid": race.shuffle_grid,
        "top_speed_range": race.top_speed_range,
        "restart_together": race.restart_together,
        "respawn_ahead": race.respawn_ahead,
        "rewind_s": race.rewind_s,
        "traffic_friction": &run["traffic_friction"],
        "lidar_beams": race.lidar_beams,
        "steer_levels": race.steer_levels,
        "throttle_levels": race.throttle_levels,
        "lidar_noise_std": race.lidar_noise_std,
        "opponent_observation": race.opponent_observation,
        "feedback_observation": race.feedback_observation,
        "start_practice": start_practice,
        "select_every": select_every,
        "pair_races": pair_races,
        "speed_observation": race.speed_observation,
        "bc_steps": trainers[0].config().behavioral_cloning.as_ref().map(|bc| bc.steps),
        // Both null on a resumed run, as the demonstrations were made before it.
        "demo_friction": (demos_dir.is_some() && !args.has("--demos")).then_some(&frictions),
        "demonstrations": demos_dir.map(|d| d.display().to_string()),
        "best_policies": match &pair_selection {
            Some(choice) => choice["chosen"].clone(),
            None => json!(selection.iter().map(|s| s.best().map(|v| v.to_json())).collect::<Vec<_>>()),
        },
        "validations": selection.iter().map(|s| s.history().iter().map(Score::to_json).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "last_window": (0..CARS).map(|car| json!({
            "car": car,
            "episodes": last[car].episodes,
            "mean_return": last[car].mean_return(),
            "mean_laps": last[car].mean("laps"),
            "collision_rate": last[car].mean("collision"),
        })).collect::<Vec<_>>(),
    });
    summary["pair_selection_s"] = json!(pair_selection.is_some().then_some(pairing_s));
    summary["pair_selection"] = json!(pair_selection);
    write_json(&out.join("train.json"), &summary)?;
    print_json(&summary)
}

/// Steps per car between best-policy validations (`--select-every`; 0: off).
const DEFAULT_SELECT_EVERY: u64 = 100_000;

/// Laps of each validation session (see [`validate_alone`]).
const VALIDATION_LAPS: usize = 10;

/// Screening races per pair of candidates in the choice of the pair (`--pair-races`; 0: off,
/// each car keeps its own best); see [`select_pair`].
const DEFAULT_PAIR_RACES: usize = 20;

/// The run folder's subfolder of every clean validated policy, the candidates of
/// [`select_pair`].
const CANDIDATES_DIR: &str = "candidates";

/// The files of car `car`'s candidate policy after `steps` steps and of its validation score.
fn candidate_paths(dir: &Path, car: usize, steps: u64) -> (PathBuf, PathBuf) {
    (
        dir.join(format!("policy_car{car}_{steps}.json")),
        dir.join(format!("score_car{car}_{steps}.json")),
    )
}

/// The steps of car `car`'s candidates in `dir` (from their score files' names); none if `dir`
/// does not exist.
fn candidate_steps(dir: &Path, car: usize) -> Result<Vec<u64>, CliError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(CliError(format!("{}: {e}", dir.display()))),
    };
    let prefix = format!("score_car{car}_");
    let mut steps = Vec::new();
    for entry in entries {
        let name = entry
            .map_err(|e| CliError(format!("{}: {e}", dir.display())))?
            .file_name();
        if let Some(s) = name
            .to_str()
            .and_then(|n| n.strip_prefix(&prefix))
            .and_then(|n| n.strip_suffix(".json"))
            .and_then(|n| n.parse::<u64>().ok())
        {
            steps.push(s);
        }
    }
    Ok(steps)
}

/// Car `car`'s candidates in `dir`: the [`MAX_CANDIDATES`] fastest (by the validation's best
/// lap; a tie to the later policy), fastest first, as their scores and their policies.
fn load_candidates(dir: &Path, car: usize) -> Result<(Vec<Validation>, Vec<Policy>), CliError> {
    let mut scores = candidate_steps(dir, car)?
        .into_iter()
        .map(|steps| read_score::<Validation>(&candidate_paths(dir, car, steps).1))
        .collect::<Result<Vec<_>, _>>()?;
    scores.sort_by(|a, b| {
        a.best_lap_s
            .total_cmp(&b.best_lap_s)
            .then(b.steps.cmp(&a.steps))
    });
    scores.truncate(MAX_CANDIDATES);
    let policies = scores
        .iter()
        .map(|score| load_policy(&candidate_paths(dir, car, score.steps).0))
        .collect::<Result<Vec<_>, _>>()?;
    Ok((scores, policies))
}

/// The policy in `path`; the error names the file.
fn load_policy(path: &Path) -> Result<Policy, CliError> {
    Policy::load(path).map_err(|e| CliError(format!("{}: {e}", path.display())))
}

/// Deletes the candidates of more than `steps` steps from `dir`: after a resume from a
/// checkpoint at `steps`, validations past it belong to training that was lost.
fn forget_candidates_after(dir: &Path, steps: u64) -> Result<(), CliError> {
    for car in 0..CARS {
        for later in candidate_steps(dir, car)?
            .into_iter()
            .filter(|&s| s > steps)
        {
            let (policy_file, score_file) = candidate_paths(dir, car, later);
            for file in [policy_file, score_file] {
                std::fs::remove_file(&file)
                    .or_else(|e| match e.kind() {
                        std::io::ErrorKind::NotFound => Ok(()),
                        _ => Err(e),
                    })
                    .map_err(|e| CliError(format!("{}: {e}", file.display())))?;
            }
        }
    }
    Ok(())
}

/// `choose-pair`: [`select_pair`] for the run in `--policies`, with its own observations and
/// actions and (unless `--pair-races` says otherwise) its screening races; it updates the run's
/// `train.json` to the new pair.
fn choose_pair_again(args: &Args) -> Result<(), CliError> {
    args.only(&["--track", "--policies", "--pair-races", "--threads"])?;
    let (source, track) = track(args)?;
    let dir = PathBuf::from(args.value("--policies")?.unwrap_or("runs/racing"));
    let run = saved_run(&dir)
        .filter(|run| run["study"] == "racing")
        .ok_or_else(|| {
            CliError(format!(
                "{} holds no racing run (its run.json is missing or from the other study)",
                dir.display()
            ))
        })?;
    if !dir.join(CANDIDATES_DIR).is_dir() {
        return Err(CliError(format!(
            "{} has no {CANDIDATES_DIR}/ folder: its `train` kept no candidates to choose from",
            dir.display()
        )));
    }
    if run["track"] != track_label(&source, &track) {
        return Err(CliError(format!(
            "{} was trained on {}: give its track with `--track`",
            dir.display(),
            run["track"]
        )));
    }
    // A run trained with the choice off (0) chooses with the default number.
    let default = run["pair_races"]
        .as_u64()
        .filter(|&n| n > 0)
        .map_or(DEFAULT_PAIR_RACES, |n| n as usize);
    let races: usize = args.parsed("--pair-races", default)?;
    if !(1..=MAX_PAIR_RACES).contains(&races) {
        return Err(CliError(format!(
            "`--pair-races` takes 1 to {MAX_PAIR_RACES} races per pair"
        )));
    }
    let threads = args.parsed("--threads", 0)?;
    let started = std::time::Instant::now();
    let choice = select_pair(&dir, &source, &track, &run, races, threads)?;
    let pairing_s = started.elapsed().as_secs_f64();
    write_json(&dir.join("pair_selection.json"), &choice)?;
    // `train.json` describes the policies kept: the new pair, and how long its choice took
    // (`wall_clock_s` stays training's own, with its first choice).
    let summary_file = dir.join("train.json");
    if let Some(mut summary) = std::fs::read_to_string(&summary_file)
        .ok()
        .and_then(|text| serde_json::from_str::<serde_json::Value>(&text).ok())
    {
        summary["best_policies"] = choice["chosen"].clone();
        summary["pair_selection"] = choice.clone();
        summary["pair_selection_s"] = json!(pairing_s);
        write_json(&summary_file, &summary)?;
    }
    print_json(&choice)
}

/// Chooses the pair of policies that races together ([`choose_pair`]) from each car's
/// candidates, its clean validated policies in `out`'s [`CANDIDATES_DIR`] (a car without one
/// brings its best policy alone), in `races` screening races per pair, and keeps it as both
/// cars' `best_policy_car{i}.json` (with the candidate's validation score beside it). The pairs
/// race as `race` deploys the run whose identity is `run` (its `run.json`): its observations
/// and actions on `track`, none of training's extensions, so that `train` and `choose-pair`
/// choose alike. Pairs race on `threads` threads (0: one per core). Returns what was raced,
/// for `train.json` and `pair_selection.json`.
fn select_pair(
    out: &Path,
    source: &TrackSource,
    track: &Arc<Track>,
    run: &serde_json::Value,
    races: usize,
    threads: usize,
) -> Result<serde_json::Value, CliError> {
    let mut race = race_config(source);
    observe_as_run(&mut race, run);
    let dir = out.join(CANDIDATES_DIR);
    let (mut scores, mut policies) = (Vec::new(), Vec::new());
    for car in 0..CARS {
        let (mut found, mut loaded) = load_candidates(&dir, car)?;
        if found.is_empty() {
            found.push(read_score(&best_policy_score_path(out, car))?);
            loaded.push(load_policy(&best_policy_path(out, car))?);
        }
        scores.push(found);
        policies.push(loaded);
    }
    if scores[0].len() * scores[1].len() > 1 {
        av_examples::outln!(
            "choosing the pair: {} x {} candidates race each other",
            scores[0].len(),
            scores[1].len()
        );
    }
    let choice = choose_pair(track, &race, [&policies[0], &policies[1]], races, threads)?;
    for (car, &index) in choice.chosen.iter().enumerate() {
        let path = best_policy_path(out, car);
        policies[car][index]
            .save(&path)
            .map_err(|e| CliError(format!("{}: {e}", path.display())))?;
        write_json(
            &best_policy_score_path(out, car),
            &scores[car][index].to_json(),
        )?;
    }
    let steps = |pair: [usize; 2]| [scores[0][pair[0]].steps, scores[1][pair[1]].steps];
    let rows = |results: &[PairResult]| {
        results
            .iter()
            .map(|r| json!({ "steps": steps(r.candidates), "series": r.score.to_json() }))
            .collect::<Vec<_>>()
    };
    Ok(json!({
        "candidates": scores.iter().map(|c| c.iter().map(|s| s.steps).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "screening_races_per_pair": races,
        "final_races_per_pair": races * FINAL_SERIES_FACTOR,
        "screening": rows(&choice.screening),
        "finals": rows(&choice.finals),
        "chosen": choice.chosen.iter().enumerate().map(|(car, &i)| scores[car][i].to_json()).collect::<Vec<_>>(),
    }))
}

/// Validates each car's current policy alone ([`validate_alone`]) and offers it to that car's
/// selection, which keeps the best so far as `best_policy_car{i}.json` with its score in
/// `best_policy_score_car{i}.json` (`train` does this every `--select-every` steps per car and at
/// the end). A clean validation's policy and score also go into `candidates` (the folder of
/// [`CANDIDATES_DIR`]), for [`select_pair`].
fn validate_cars(
    selection: &mut [BestPolicy<Validation>],
    trainers: &[Trainer],
    track: &Arc<Track>,
    race: &RacingConfig,
    candidates: &Path,
) -> Result<(), CliError> {
    // One thread per car: the sessions are independent, and training waits for them.
    let validations: Vec<_> = std::thread::scope(|scope| {
        let handles: Vec<_> = trainers
            .iter()
            .enumerate()
            .map(|(car, trainer)| {
                scope.spawn(move || {
                    let (policy, steps) = (trainer.policy(), trainer.steps());
                    validate_alone(track, race, policy, car, VALIDATION_LAPS, steps)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|handle| {
                handle
                    .join()
                    .unwrap_or_else(|_| Err(CliError("a validation thread panicked".into())))
            })
            .collect()
    });
    for (car, ((trainer, selection), validation)) in
        trainers.iter().zip(selection).zip(validations).enumerate()
    {
        let validation = validation?;
        selection.offer(trainer.policy(), validation)?;
        if validation.is_clean() {
            let (policy_file, score_file) = candidate_paths(candidates, car, validation.steps);
            trainer
                .policy()
                .save(&policy_file)
                .map_err(|e| CliError(format!("{}: {e}", policy_file.display())))?;
            write_json(&score_file, &validation.to_json())?;
        }
    }
    Ok(())
}

fn race(args: &Args) -> Result<(), CliError> {
    args.only(&[
        "--track",
        "--policies",
        "--laps",
        "--seed",
        "--out",
        "--solo",
        "--sample",
        "--snapshots",
        "--final",
        "--pole",
        "--races",
    ])?;
    let (source, track) = track(args)?;
    let laps: usize = args.parsed("--laps", 10)?;
    if laps == 0 {
        return Err(CliError("`--laps` must be at least 1".into()));
    }
    let seed: u64 = args.parsed("--seed", 1)?;
    let dir = PathBuf::from(args.value("--policies")?.unwrap_or("runs/racing"));
    let solo = args.has("--solo");
    // The environment checks that the pole car exists.
    let pole: usize = args.parsed("--pole", 0)?;
    if solo && args.has("--pole") {
        return Err(CliError(
            "`--pole` orders the grid of a head-to-head race: drop `--solo`".into(),
        ));
    }
    let snapshots = args.has("--snapshots");
    if solo && snapshots {
        return Err(CliError(
            "`--snapshots` draws the first overtake of a head-to-head race: drop `--solo`".into(),
        ));
    }
    let options = DeployOptions {
        sample: args.has("--sample"),
        record_poses: snapshots,
    };
    let races: usize = args.parsed("--races", 1)?;
    if races == 0 {
        return Err(CliError("`--races` must be at least 1".into()));
    }
    if races > 1 && (solo || snapshots) {
        return Err(CliError(
            "`--races N` runs a series of head-to-head races: drop `--solo` and `--snapshots`"
                .into(),
        ));
    }
    let last_seed = seed.checked_add(races as u64 - 1).ok_or_else(|| {
        CliError(format!(
            "`--seed {seed}` with `--races {races}`: the last race's seed would pass {}",
            u64::MAX
        ))
    })?;
    if races > 1 && !options.sample {
        return Err(CliError(
            "`--races N` runs N sampled races: add `--sample` (a greedy race is deterministic, so \
             every race of the series would be the same)"
                .into(),
        ));
    }
    let mut race = race_config(&source);
    // The policies observe what they were trained with.
    let saved = saved_run(&dir);
    if let Some(run) = &saved {
        observe_as_run(&mut race, run);
    }
    // A generous cap: a lap of 60 s is slower than a policy that merely creeps round.
    let max_time = 60.0 * laps as f64;
    let long_race = RacingConfig {
        time_limit_s: max_time + 10.0,
        pole,
        ..race.clone()
    };
    let probe = RacingEnv::with_track(long_race.clone(), track.clone()).map_err(CliError::new)?;
    let mut policies = Vec::new();
    // The best validated policies when the run kept them, unless `--final`.
    let best = !args.has("--final") && (0..CARS).all(|car| best_policy_path(&dir, car).exists());
    for car in 0..CARS {
        let path = if best {
            best_policy_path(&dir, car)
        } else {
            policy_path(&dir, car)
        };
        if !path.exists() && dir.join("policy.json").exists() {
            return Err(CliError(format!(
                "{} holds `policy.json` but no `policy_car0.json`: is it an intersection run?",
                dir.display()
            )));
        }
        let policy = Policy::load(&path).map_err(CliError::new)?;
        check_policy(&policy, &probe, &path)?;
        policies.push(policy);
    }
    let baseline = pursuit_baseline(&track, &race, 3, PurePursuitConfig::default(), false)?;
    let discretised = discretised_driver_config();
    let baseline_discrete = pursuit_baseline(&track, &race, 3, discretised, true)?;
    let tuned = tuned_baseline(&track, &race, 3)?;
    let reference = baseline.best_lap();
    let reference_discrete = baseline_discrete.best_lap();
    let reference_tuned = tuned.as_ref().and_then(|(_, r)| r.best_lap());
    let ratio = |record: &LapRecord, base: Option<f64>| match (record.best_lap(), base) {
        (Some(best), Some(base)) => Some(four_decimals(best / base)),
        _ => None,
    };
    let ratios = |record: &LapRecord| {
        json!({
            "best_lap_vs_baseline": ratio(record, reference),
            "best_lap_vs_tuned_baseline": ratio(record, reference_tuned),
            "best_lap_vs_discretised_baseline": ratio(record, reference_discrete),
        })
    };
    let baseline_json = json!({
        "driver": "pure pursuit of the centerline, one car alone, default settings, continuous controls",
        "best_lap_s": reference.map(ms),
        "lap_times_s": ms_all(&baseline.lap_times),
        "collisions": baseline.collisions(),
        "tuned": tuned.as_ref().map(|(config, record)| json!({
            "driver": "the same, with the fastest friction x lookahead of the search that stays clean with its neighbouring lookaheads",
            "friction": config.friction,
            "lookahead_min_m": config.lookahead_min,
            "best_lap_s": record.best_lap().map(ms),
            "lap_times_s": ms_all(&record.lap_times),
        })),
        "discretised": {
            "driver": format!(
                "the default settings with a {} s speed preview through the racing action space, \
                 the throttle level for the profile's speed on the true speed (with the paper's \
                 levels bang-bang 0.1/0.5), steering straight below {} of full lock",
                discretised.speed_preview, REFERENCE_STEER_DEADBAND
            ),
            "throttle_levels": race.throttle_levels,
            "best_lap_s": reference_discrete.map(ms),
            "lap_times_s": ms_all(&baseline_discrete.lap_times),
            "collisions": baseline_discrete.collisions(),
        },
    });
    let out = out_dir(args, "runs/racing")?;
    let summary = if solo {
        let mut cars = Vec::new();
        for (car, policy) in policies.into_iter().enumerate() {
            let config = RacingConfig {
                time_limit_s: max_time + 10.0,
                ..solo_config(&race, car)
            };
            let mut env = RacingEnv::with_track(config, track.clone()).map_err(CliError::new)?;
            let result = deploy(&mut env, &mut [policy], laps, max_time, seed, options)?;
            let record = &result.cars[0];
            let r = ratio(record, reference);
            let mut value = record.to_json();
            value["car"] = json!(car);
            value["clean"] = json!(record.lap_times.len() >= laps && record.collisions() == 0);
            value["vs"] = ratios(record);
            value["within_5_percent_of_baseline"] = json!(r.map(|r| r <= 1.05));
            cars.push(value);
        }
        json!({
            "track": track_label(&source, &track),
            "mode": "solo",
            "actions": if options.sample { "sampled" } else { "greedy" },
            "laps": laps,
            "seed": seed,
            "cars": cars,
            "baseline": baseline_json,
        })
    } else if races > 1 {
        let mut results = Vec::new();
        for race_seed in seed..=last_seed {
            let mut env =
                RacingEnv::with_track(long_race.clone(), track.clone()).map_err(CliError::new)?;
            let result = deploy(&mut env, &mut policies, laps, max_time, race_seed, options)?;
            results.push((race_seed, result));
        }
        let per_race: Vec<(usize, usize)> = results
            .iter()
            .map(|(_, r)| r.collisions_and_laps())
            .collect();
        let (collisions, laps_driven) = per_race
            .iter()
            .fold((0, 0), |(c, l), (dc, dl)| (c + dc, l + dl));
        let overtakes: usize = results.iter().map(|(_, r)| r.overtake_log.len()).sum();
        let count =
            |keep: &dyn Fn(&RaceResult) -> bool| results.iter().filter(|(_, r)| keep(r)).count();
        let kind = |opponent: bool| {
            results
                .iter()
                .flat_map(|(_, r)| &r.cars)
                .flat_map(|record| &record.collision_log)
                .filter(|c| c.opponent == opponent)
                .count()
        };
        let with_overtake = count(&|r| !r.overtake_log.is_empty());
        let meeting = count(&|r| r.meets_target());
        let rows: Vec<serde_json::Value> = results
            .iter()
            .map(|(race_seed, result)| {
                let mut row = race_outcome(result);
                row["seed"] = json!(race_seed);
                row
            })
            .collect();
        json!({
            "mode": "head-to-head series",
            "actions": "sampled",
            "laps": laps,
            "pole": format!("car{pole}"),
            "seeds": [seed, last_seed],
            "series": {
                "races": races,
                "laps_driven": laps_driven,
                "collisions": collisions,
                "wall_collisions": kind(false),
                "opponent_collisions": kind(true),
                "collisions_per_lap": per_lap(collisions, laps_driven),
                "collisions_per_lap_95": collisions_per_lap_interval(&per_race, seed).map(rounded),
                "overtakes": overtakes,
                "races_with_an_overtake": with_overtake,
                "races_with_an_overtake_95": wilson_interval(with_overtake, races).map(rounded),
                "races_meeting_target": meeting,
                "races_meeting_target_95": wilson_interval(meeting, races).map(rounded),
                "meets_target": meets_race_target(collisions, laps_driven, overtakes),
                "wins": (0..CARS).map(|car| count(&|r| r.winner() == Some(car))).collect::<Vec<_>>(),
            },
            "races": rows,
            "baseline": baseline_json,
        })
    } else {
        let mut env = RacingEnv::with_track(long_race, track.clone()).map_err(CliError::new)?;
        let result = deploy(&mut env, &mut policies, laps, max_time, seed, options)?;
        let mut summary = race_json(&env, &result, laps, &ratios, seed, baseline_json)?;
        summary["actions"] = json!(if options.sample { "sampled" } else { "greedy" });
        if snapshots {
            summary["snapshots"] = overtake_snapshots(&env, &result, &out)?;
        }
        summary
    };
    let mut summary = summary;
    summary["track"] = track_label(&source, &track);
    summary["speed_observation"] = json!(race.speed_observation);
    summary["policies"] = json!(if best { "best validated" } else { "final" });
    print_json(&summary)?;
    let file = if solo {
        "solo.json"
    } else if races > 1 {
        "races.json"
    } else {
        "race.json"
    };
    write_json(&out.join(file), &summary)
}

/// An interval's bounds to 4 decimals ([`four_decimals`]).
fn rounded(interval: [f64; 2]) -> [f64; 2] {
    interval.map(four_decimals)
}

/// Collisions per lap driven (per collision if no lap was driven).
fn per_lap(collisions: usize, laps_driven: usize) -> f64 {
    collisions as f64 / laps_driven.max(1) as f64
}

/// What one head-to-head race came to, as both the single race's `race` object and a series'
/// rows give it.
fn race_outcome(result: &RaceResult) -> serde_json::Value {
    let (collisions, laps_driven) = result.collisions_and_laps();
    let mut collision_log: Vec<(usize, &Collision)> = result
        .cars
        .iter()
        .enumerate()
        .flat_map(|(car, record)| record.collision_log.iter().map(move |c| (car, c)))
        .collect();
    collision_log.sort_by(|a, b| a.1.time_s.total_cmp(&b.1.time_s).then(a.0.cmp(&b.0)));
    json!({
        "overtakes": result.overtake_log.len(),
        "overtake_log": result.overtake_log.iter().map(|o| json!({
            "time_s": ms(o.time_s),
            "car": format!("car{}", o.car),
            "passed": format!("car{}", o.passed),
            "held_s": ms(o.held_s),
            "max_lead_m": ms(o.max_lead_m),
        })).collect::<Vec<_>>(),
        "leader_changes": result.leader_changes,
        "winner": result.winner().map(|w| format!("car{w}")),
        "finished": result.finished,
        "time_s": ms(result.time_s),
        "laps_driven": laps_driven,
        "collisions": collisions,
        "wall_collisions": result.cars.iter().map(LapRecord::wall_collisions).sum::<usize>(),
        "opponent_collisions": result.cars.iter().map(LapRecord::opponent_collisions).sum::<usize>(),
        "collision_log": collision_log.iter().map(|(car, c)| json!({
            "time_s": ms(c.time_s),
            "car": format!("car{car}"),
            "with": if c.opponent { "opponent" } else { "wall" },
            "after_gate": c.after_gate,
        })).collect::<Vec<_>>(),
        "collisions_per_lap": per_lap(collisions, laps_driven),
        "meets_target": result.meets_target(),
    })
}

/// The head-to-head summary of `result`, raced in `env`.
fn race_json(
    env: &RacingEnv,
    result: &RaceResult,
    laps: usize,
    ratios: &dyn Fn(&LapRecord) -> serde_json::Value,
    seed: u64,
    baseline: serde_json::Value,
) -> Result<serde_json::Value, CliError> {
    let cars: Vec<serde_json::Value> = result
        .cars
        .iter()
        .enumerate()
        .map(|(car, record)| {
            let mut value = record.to_json();
            value["car"] = json!(car);
            value["grid_slot"] = json!(env.grid_slot(car));
            value["overtakes"] = json!(result.overtake_log.iter().filter(|o| o.car == car).count());
            let following = result.following[car];
            value["following"] = json!({
                "closest_gap_m": following.closest_gap_m.is_finite().then(|| ms(following.closest_gap_m)),
                "close_behind_s": ms(following.close_s),
                "close_means_within_m": CLOSE_GAP_M,
            });
            value["vs"] = ratios(record);
            value
        })
        .collect();
    let mut outcome = race_outcome(result);
    outcome["pole"] = json!(format!("car{}", env.config().pole));
    Ok(json!({
        "mode": "head-to-head",
        "laps": laps,
        "seed": seed,
        "cars": cars,
        "race": outcome,
        "baseline": baseline,
    }))
}

/// Gap, m of race distance, that counts as "behind" and "ahead" in the overtake snapshots (about
/// a car length).
const SNAPSHOT_GAP: f64 = 0.5;
/// How far, decisions, the snapshots look before and after the overtake for that gap (3 s).
const SNAPSHOT_REACH: usize = 150;
/// Decisions of trail drawn behind each car in the snapshots (1.5 s).
const SNAPSHOT_TRAIL: usize = 75;

/// The paper's Fig. 6: three top-down frames of the race's first overtake, written to `out` as
/// `overtake_{1,2,3}.png`: before (the overtaking car last a car length or more behind, at most
/// 3 s earlier), alongside (the first instant it is ahead by race distance) and after (first a car
/// length or more ahead, at most 3 s later), each car with its last 1.5 s of trail, in one window
/// framing both cars in all three frames. Without an overtake nothing is drawn and the JSON says
/// so.
fn overtake_snapshots(
    env: &RacingEnv,
    result: &RaceResult,
    out: &Path,
) -> Result<serde_json::Value, CliError> {
    let Some(first) = result.overtake_log.first() else {
        return Ok(json!({
            "files": [],
            "message": "no overtake happened in this race: no snapshots were written",
        }));
    };
    let (a, b) = (first.car, first.passed);
    let d = &result.distances;
    let last = d.len() - 1;
    let along = (first.step + 1).min(last);
    let before = (along.saturating_sub(SNAPSHOT_REACH)..along)
        .rev()
        .find(|&k| d[k][b] - d[k][a] >= SNAPSHOT_GAP)
        .unwrap_or(along.saturating_sub(SNAPSHOT_REACH / 3));
    let after = (along..=(along + SNAPSHOT_REACH).min(last))
        .find(|&k| d[k][a] - d[k][b] >= SNAPSHOT_GAP)
        .unwrap_or((along + SNAPSHOT_REACH / 3).min(last));
    let frames = [(before, "BEFORE"), (along, "ALONGSIDE"), (after, "AFTER")];
    let mut lo = result.history[before][a].position();
    let mut hi = lo;
    for &(k, _) in &frames {
        for car in [a, b] {
            let p = result.history[k][car].position();
            lo = lo.inf(&p);
            hi = hi.sup(&p);
        }
    }
    // 2 m round the cars, and 0.5 m more at the top for the label.
    (lo.x, lo.y, hi.x, hi.y) = (lo.x - 2.0, lo.y - 2.0, hi.x + 2.0, hi.y + 2.5);
    let period = env.config().decision_period;
    let mut files = Vec::new();
    for (n, &(k, label)) in frames.iter().enumerate() {
        let mut canvas = Canvas::for_track_window(env.track(), lo, hi, 80.0);
        canvas.cars_with_trails(
            &result.history[k.saturating_sub(SNAPSHOT_TRAIL)..=k],
            env.footprint(),
        );
        let band = [
            canvas.to_world(0, 0),
            canvas.to_world(canvas.width() - 1, 0),
            canvas.to_world(canvas.width() - 1, 30),
            canvas.to_world(0, 30),
        ];
        canvas.fill_polygon(&band, Rgb::WHITE, 1.0);
        // The renderer's font has capitals and digits only.
        canvas.text(
            canvas.to_world(8, 8),
            &format!("{label} T {} MS", (k as f64 * period * 1000.0).round()),
            2,
            Rgb::BLACK,
        );
        files.push(save_frame(
            &canvas,
            &out.join(format!("overtake_{}.png", n + 1)),
        )?);
    }
    Ok(json!({
        "files": files,
        "overtake": {
            "car": format!("car{a}"),
            "passed": format!("car{b}"),
            "time_s": ms(along as f64 * period),
            "frames_s": frames.iter().map(|&(k, _)| ms(k as f64 * period)).collect::<Vec<_>>(),
            "gaps_m": frames.iter().map(|&(k, _)| ms(d[k][a] - d[k][b])).collect::<Vec<_>>(),
        },
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_traffic_pace_keeps_the_identity_of_a_number_and_a_range_reads_back() {
        assert_eq!(traffic_identity([0.2, 0.2]), json!(0.2));
        for frictions in [[0.2, 0.2], [0.2, 0.3]] {
            let run = json!({ "traffic_friction": traffic_identity(frictions) });
            assert_eq!(run_traffic_frictions(&run), Some(frictions));
        }
        assert_eq!(run_traffic_frictions(&json!({})), None);
    }
}
