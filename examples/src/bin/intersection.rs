//! The cooperative study: Nigels crossing a 4-lane 4-way intersection, trained with PPO and one
//! shared policy.
//!
//! ```text
//! intersection train   [--mode single|multi] [--steps N] [--seed S] [--out DIR] [--config FILE]
//!                      [--envs M] [--threads T] [--select-every N] [ENVIRONMENT OPTIONS] [--resume]
//! intersection eval    --policy FILE [--mode single|multi] [--episodes N] [--seed S] [--out DIR]
//!                      [--envs M] [ENVIRONMENT OPTIONS] [--sample] [--snapshots]
//!
//! ENVIRONMENT OPTIONS: [--paper] [--throttle fixed|two-branch|LEVELS] [--observe-ego]
//!                      [--decision-period S] [--spawn-jitter M] [--dense-shaping]
//! intersection figures [--single DIR] [--multi DIR] [--out FILE]
//! intersection export  --policy FILE [--out DIR]
//! ```
//!
//! `--mode single` is the paper's single-agent scenario; `--mode multi` is the multi-agent one
//! with the changes under which a shared policy learns it
//! ([`av_marl::IntersectionEnvConfig::multi_agent`], and γ = 0.995), or with `--paper` the
//! paper's own setting. `eval` must be given the environment options the policy was trained with.
//!
//! `train` uses the original's PPO settings (batch 64, buffer 1024, 3 epochs, 3 × 128 policy,
//! 1M steps) unless `--config` gives an ML-Agents-style TOML or JSON trainer config. It writes to
//! the output folder `metrics.csv` (one row per update), TensorBoard event files, `policy.json`
//! (the final policy alone), `best_policy.json` and `best_policy_score.json` (the best greedy
//! policy of the validations every `--select-every` steps, by default 25k single-agent and 10k
//! multi-agent, off for `--mode multi --paper`), `checkpoint.ckpt` (the whole training state),
//! `training.png` (the paper's Fig. 3 charts for this run) and `train.json` (wall clock and
//! throughput). Ctrl-C saves the checkpoint and exits cleanly; `--resume` continues from it
//! (the trainer exactly, the environments from fresh episodes), given the same mode,
//! environment options, `--envs` and `--select-every` as the run it continues (25000 for a run
//! whose `run.json` records none). `eval` runs the
//! greedy policy (or, with `--sample`, actions sampled from it, as ML-Agents' inference does by
//! default) for N episodes and prints a JSON summary (also written to `eval.json`);
//! `--snapshots` adds three top-down frames of one episode (the paper's Fig. 4) as
//! `snapshot_{1,2,3}.png` and the whole episode as `episode.gif` (one frame per decision, in
//! real time). `figures` draws Fig. 3 for both scenarios from two runs. `export` writes a policy
//! file as an ONNX model beside it (or into `--out`): raw observations in, logits and greedy
//! actions out (`av_ppo::onnx`).

use std::path::{Path, PathBuf};

use av_examples::selection::{BestPolicy, Score};
use av_examples::tensorboard::EventWriter;
use av_examples::{
    Args, CliError, CsvLog, EpisodeWindow, GifWriter, Progress, act, check_run, interrupt,
    load_config, out_dir, parse_numbers, plot, policy_spec, record, save_frame, save_run,
    write_json,
};
use av_marl::{
    Actions, IntersectionEnv, IntersectionEnvConfig, IntersectionMode, ParallelEnv, StepBuffers,
    ThrottleMode, VecRunner,
};
use av_ppo::config::Schedule;
use av_ppo::{Policy, PpoConfig, Trainer};
use av_scenario::{Canvas, Rgb};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const USAGE: &str = "usage:
  intersection train   [--mode single|multi] [--steps N] [--seed S] [--out DIR] [--config FILE] [--envs M]
                       [--threads T] [--select-every N] [ENVIRONMENT OPTIONS] [--resume]
  intersection eval    --policy FILE [--mode single|multi] [--episodes N] [--seed S] [--out DIR] [--envs M]
                       [ENVIRONMENT OPTIONS] [--sample] [--snapshots]
  intersection figures [--single DIR] [--multi DIR] [--out FILE]
  intersection export  --policy FILE [--out DIR]
ENVIRONMENT OPTIONS: [--paper] [--throttle fixed|two-branch|LEVELS] [--observe-ego] [--decision-period S]
                     [--spawn-jitter M] [--dense-shaping]";

fn main() {
    av_examples::run_cli("intersection", USAGE, |command, args| match command {
        "train" => Some(train(args)),
        "export" => Some(av_examples::export_onnx(args)),
        "eval" => Some(eval(args)),
        "figures" => Some(figures(args)),
        _ => None,
    });
}

fn mode(args: &Args) -> Result<IntersectionMode, CliError> {
    match args.value("--mode")?.unwrap_or("single") {
        "single" => Ok(IntersectionMode::SingleAgent),
        "multi" => Ok(IntersectionMode::MultiAgent),
        other => Err(CliError(format!(
            "`--mode` is `single` or `multi`, got `{other}`"
        ))),
    }
}

/// The environment a command line asks for: the paper's single-agent scenario for `--mode single`;
/// for `--mode multi` the scenario with the changes that let a shared policy learn it
/// ([`IntersectionEnvConfig::multi_agent`]), or with `--paper` the paper's own setting; then the
/// options given.
fn env_config(args: &Args) -> Result<IntersectionEnvConfig, CliError> {
    let mode = mode(args)?;
    let defaults = match mode {
        IntersectionMode::MultiAgent if tuned_multi_agent(args, mode) => {
            IntersectionEnvConfig::multi_agent()
        }
        _ => IntersectionEnvConfig {
            mode,
            ..IntersectionEnvConfig::default()
        },
    };
    let throttle = match args.value("--throttle")? {
        None => defaults.throttle.clone(),
        Some("fixed") => ThrottleMode::Fixed(0.8),
        Some("two-branch") => ThrottleMode::two_branch(),
        Some(levels) => parse_numbers(levels)
            .map(ThrottleMode::Choice)
            .ok_or_else(|| {
                CliError(format!(
                    "`--throttle` is `fixed` (the paper's 80 %), `two-branch` ({{0.5, 1}}) or a list of levels in [0, 1] such as `0,0.5,1`, got `{levels}`"
                ))
            })?,
    };
    Ok(IntersectionEnvConfig {
        dense_shaping: args.has("--dense-shaping"),
        throttle,
        spawn_jitter: args.parsed("--spawn-jitter", defaults.spawn_jitter)?,
        decision_period: args.parsed("--decision-period", defaults.decision_period)?,
        observe_ego: defaults.observe_ego || args.has("--observe-ego"),
        ..defaults
    })
}

/// Whether the run uses this toolkit's multi-agent setting (environment and trainer) rather than
/// the paper's: `--mode multi` without `--paper`.
fn tuned_multi_agent(args: &Args, mode: IntersectionMode) -> bool {
    mode == IntersectionMode::MultiAgent && !args.has("--paper")
}

/// The trainer settings: `--config FILE`, or the original's. The multi-agent scenario (unless
/// `--paper`) changes two of them, measured over four seeds (examples/EXPERIMENTS.md):
///
/// * γ = 0.995 instead of 0.99: at 10 Hz decisions, waiting a second for another car then costs
///   5 % of the arrival reward instead of 10 %, and with 0.99 most seeds never learn to let a
///   crossing car pass;
/// * constant learning rate, β and ε instead of ML-Agents' linear decay: the cars learn against
///   each other, and a schedule that decays to zero freezes whatever convention they had at the
///   time, often one in which two cars collide; held constant, training keeps finding the
///   conventions again, and `--select-every` keeps the best policy it passes through.
fn trainer_config(args: &Args, env: &IntersectionEnvConfig) -> Result<PpoConfig, CliError> {
    if let Some(path) = args.value("--config")? {
        return load_config(Path::new(path));
    }
    let mut config = PpoConfig::default();
    if tuned_multi_agent(args, env.mode) {
        config.reward_signals.extrinsic.gamma = 0.995;
        let h = &mut config.hyperparameters;
        h.learning_rate_schedule = Schedule::Constant;
        h.beta_schedule = Schedule::Constant;
        h.epsilon_schedule = Schedule::Constant;
    }
    Ok(config)
}

fn runner(
    config: &IntersectionEnvConfig,
    copies: usize,
    threads: usize,
) -> Result<VecRunner<IntersectionEnv>, CliError> {
    let envs = (0..copies.max(1))
        .map(|_| IntersectionEnv::new(config.clone()))
        .collect::<Result<Vec<_>, _>>()
        .map_err(CliError::new)?;
    VecRunner::new(envs, threads).map_err(CliError::new)
}

fn train(args: &Args) -> Result<(), CliError> {
    args.only(&[
        "--mode",
        "--steps",
        "--seed",
        "--out",
        "--config",
        "--envs",
        "--threads",
        "--dense-shaping",
        "--throttle",
        "--spawn-jitter",
        "--decision-period",
        "--observe-ego",
        "--paper",
        "--select-every",
        "--resume",
    ])?;
    let env = env_config(args)?;
    let mode = env.mode;
    let seed: u64 = args.parsed("--seed", 0)?;
    let resume = args.has("--resume");
    if resume && (args.has("--steps") || args.has("--config")) {
        return Err(CliError(
            "`--resume` continues the saved run with its own settings: drop `--steps` and `--config`"
                .into(),
        ));
    }
    let mut config = trainer_config(args, &env)?;
    let steps: u64 = args.parsed("--steps", config.max_steps)?;
    config.max_steps = steps;
    // Single-agent copies carry one learner each, multi-agent copies four.
    let default_copies = match mode {
        IntersectionMode::SingleAgent => 16,
        IntersectionMode::MultiAgent => 4,
    };
    let copies: usize = args.parsed("--envs", default_copies)?;
    let threads: usize = args.parsed("--threads", 0)?;
    // Best-policy selection in both modes: without it, single-agent seeds 1 and 2 end on greedy
    // policies that leave their lane in 11 % of episodes although they pass through ones that
    // arrive every time. Multi-agent validations swing between checks (0.07 to 0.9 on the mean
    // 25k steps apart on seed 1), so they validate every 10k steps: seed 1 then keeps a policy
    // whose worst car arrives in 99.6 % of evaluation episodes instead of 62 %; single-agent
    // policies gain nothing from it and train 30 s longer. The paper's multi-agent setting
    // (`--paper`), which no policy solves, trains as the original did.
    let paper_multi_agent = mode == IntersectionMode::MultiAgent && args.has("--paper");
    let default_selection = match mode {
        _ if paper_multi_agent => 0,
        IntersectionMode::SingleAgent => 25_000,
        IntersectionMode::MultiAgent => 10_000,
    };
    // What a `run.json` without `select_every` was trained with: the defaults before the
    // multi-agent interval moved to 10k.
    let unrecorded_selection = if paper_multi_agent { 0 } else { 25_000 };
    let select_every: u64 = args.parsed("--select-every", default_selection)?;
    let out = out_dir(args, "runs/intersection")?;

    let mut runner = runner(&env, copies, threads)?;
    let spec = policy_spec(&runner, 0)?;
    let checkpoint = out.join("checkpoint.ckpt");
    let mut run = serde_json::json!({
        "study": "intersection",
        "mode": format!("{mode:?}"),
        "env_copies": copies,
        "environment": format!("{env:?}"),
    });
    // Recorded only away from the interval of runs that did not record it, so that those keep
    // their identity: a resumed run validates on the schedule it started with.
    if select_every != unrecorded_selection {
        run["select_every"] = serde_json::json!(select_every);
    }
    if resume {
        check_run(&out, &run).map_err(|refused| {
            let saved = std::fs::read_to_string(out.join("run.json")).unwrap_or_default();
            let unrecorded = serde_json::from_str::<serde_json::Value>(&saved)
                .is_ok_and(|saved| saved.get("select_every").is_none());
            if unrecorded && run.get("select_every").is_some() {
                CliError(format!(
                    "{} (a run that recorded no interval validated every {unrecorded_selection} \
                     steps: resume it with `--select-every {unrecorded_selection}`)",
                    refused.0
                ))
            } else {
                refused
            }
        })?;
    }
    let (mut trainer, mut rng) = if resume {
        let (trainer, rng) = Trainer::load_checkpoint_for(&checkpoint, &spec).map_err(|e| {
            CliError(format!(
                "cannot resume from {}: {e} (was it written by `intersection train --mode {}` with the same --envs?)",
                checkpoint.display(),
                if mode == IntersectionMode::SingleAgent { "single" } else { "multi" }
            ))
        })?;
        (trainer, rng)
    } else {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let trainer = Trainer::new(config, spec, None, &mut rng).map_err(CliError::new)?;
        save_run(&out, &run)?;
        (trainer, rng)
    };
    // Right after the run's identity is saved: a fresh run forgets an earlier run's best policy
    // before anything else can fail, and a resumed one competes with the one saved before the
    // interruption.
    let mut selection = BestPolicy::<Validation>::new(
        select_every,
        trainer.steps(),
        out.join("best_policy.json"),
        out.join("best_policy_score.json"),
        resume,
    );
    let steps = if resume {
        trainer.config().max_steps
    } else {
        steps
    };
    let interrupt = interrupt::install().map_err(CliError::new)?;
    let mut csv = CsvLog::create(&out.join("metrics.csv"), resume)?;
    let mut events = EventWriter::create(&out).map_err(CliError::new)?;
    // A resumed run restarts the environments' episodes; the trainer continues exactly.
    runner
        .reset(av_marl::copy_seed(seed, trainer.updates() as usize))
        .map_err(CliError::new)?;
    let first_step = trainer.steps();
    let mut progress = Progress::starting_at(first_step, steps);
    let mut window = EpisodeWindow::default();
    let mut last = EpisodeWindow::default();
    let validation_env = IntersectionEnvConfig {
        dense_shaping: false,
        ..env.clone()
    };
    // Validations run beside training, on the core that the serial PPO update leaves idle.
    let validate_in_background = |selection: &mut BestPolicy<Validation>, trainer: &Trainer| {
        let (steps, env) = (trainer.steps(), validation_env.clone());
        selection.offer_in_background(trainer.policy().clone(), steps, move |policy| {
            validate(policy, steps, &env, seed)
        })
    };
    while trainer.steps() < steps {
        act(&mut trainer, runner.policy_mut(0), &mut rng)?;
        runner.step().map_err(CliError::new)?;
        let batch = runner.policy(0);
        for info in &batch.outputs.infos {
            if let Some(stats) = &info.episode {
                window.add(stats);
            }
        }
        if let Some(metrics) = record(&mut trainer, batch, &mut rng)? {
            csv.row(&metrics, progress.elapsed(), &window)?;
            events
                .add_update(&metrics, &window)
                .and_then(|()| events.flush())
                .map_err(CliError::new)?;
            if window.episodes > 0 {
                last = std::mem::take(&mut window);
            }
            let tail = format!(
                "return {:.3} success {:.1}% entropy {:.3}",
                last.mean_return().unwrap_or(0.0),
                100.0 * last.mean("success").unwrap_or(0.0),
                metrics.entropy
            );
            progress.report(trainer.steps(), &tail);
            if selection.due(trainer.steps()) {
                validate_in_background(&mut selection, &trainer)?;
            }
            if interrupt.requested() {
                break;
            }
        }
    }
    trainer
        .save_checkpoint(&checkpoint, &rng)
        .map_err(CliError::new)?;
    trainer
        .policy()
        .save(out.join("policy.json"))
        .map_err(CliError::new)?;
    // The last update rarely lands on an interval: the final policy is a candidate too (after
    // the saves, so that a failed validation loses no training). An interrupted run still
    // offers the validation it started, so that a resumed run competes with its score.
    selection.settle()?;
    if !interrupt.requested() && selection.final_due(trainer.steps()) {
        let score = validate(trainer.policy(), trainer.steps(), &validation_env, seed)?;
        selection.offer(trainer.policy(), score)?;
    }
    progress.finish();
    let wall = progress.elapsed();
    if interrupt.requested() {
        av_examples::outln!(
            "interrupted at {} steps: checkpoint saved to {}; continue with `{}`",
            trainer.steps(),
            checkpoint.display(),
            args.resume_command("intersection train", &["--steps", "--config"])
        );
        return Ok(());
    }
    let label = if mode == IntersectionMode::SingleAgent {
        "single-agent"
    } else {
        "multi-agent"
    };
    plot::figure_from_csv(
        &[(label, &out.join("metrics.csv"))],
        &FIG3_COLUMNS,
        "steps",
        &out.join("training.png"),
    )
    .map_err(CliError::new)?;
    let summary = serde_json::json!({
        "mode": format!("{mode:?}"),
        "steps": trainer.steps(),
        "updates": trainer.updates(),
        "wall_clock_s": wall,
        "agent_steps_per_s": (trainer.steps() - first_step) as f64 / wall,
        "resumed_at": resume.then_some(first_step),
        "seed": seed,
        "env_copies": copies,
        "select_every": select_every,
        "best_policy": selection.best().map(|best| best.to_json()),
        "validations": selection.history().iter().map(Score::to_json).collect::<Vec<_>>(),
    });
    write_json(&out.join("train.json"), &summary)?;
    av_examples::outln!(
        "{}",
        serde_json::to_string_pretty(&summary).map_err(CliError::new)?
    );
    Ok(())
}

/// The charts of the paper's Fig. 3: cumulative reward, episode length and policy entropy against
/// training steps.
const FIG3_COLUMNS: [(&str, &str); 3] = [
    ("mean_return", "Cumulative reward"),
    ("mean_length", "Episode length (decisions)"),
    ("entropy", "Policy entropy"),
];

/// `figures --single DIR --multi DIR [--out FILE]`: the paper's Fig. 3 for both scenarios.
fn figures(args: &Args) -> Result<(), CliError> {
    args.only(&["--single", "--multi", "--out"])?;
    let mut runs = Vec::new();
    for (flag, label) in [("--single", "single-agent"), ("--multi", "multi-agent")] {
        if let Some(dir) = args.value(flag)? {
            runs.push((label, Path::new(dir).join("metrics.csv")));
        }
    }
    if runs.is_empty() {
        return Err(CliError(
            "figures needs `--single DIR` and/or `--multi DIR`".into(),
        ));
    }
    let out = PathBuf::from(args.value("--out")?.unwrap_or("runs/intersection/fig3.png"));
    let series: Vec<(&str, &Path)> = runs.iter().map(|(l, p)| (*l, p.as_path())).collect();
    plot::figure_from_csv(&series, &FIG3_COLUMNS, "steps", &out).map_err(CliError::new)?;
    av_examples::outln!("wrote {}", out.display());
    Ok(())
}

fn eval(args: &Args) -> Result<(), CliError> {
    args.only(&[
        "--policy",
        "--mode",
        "--episodes",
        "--seed",
        "--out",
        "--envs",
        "--throttle",
        "--spawn-jitter",
        "--decision-period",
        "--observe-ego",
        "--paper",
        "--dense-shaping",
        "--sample",
        "--snapshots",
    ])?;
    let sample = args.has("--sample");
    let path = args
        .value("--policy")?
        .ok_or_else(|| CliError("eval needs `--policy FILE`".into()))?;
    let mut policy = Policy::load(path).map_err(CliError::new)?;
    let env = env_config(args)?;
    let episodes: usize = args.parsed("--episodes", 1000)?;
    let seed: u64 = args.parsed("--seed", 1)?;
    let copies: usize = args.parsed("--envs", 8)?;
    let eval_env = IntersectionEnvConfig {
        dense_shaping: false,
        ..env
    };
    let expected = IntersectionEnv::new(eval_env.clone())
        .map_err(CliError::new)?
        .spec()
        .obs_dim();
    if policy.obs_dim() != expected {
        return Err(CliError(format!(
            "{path}: the policy observes {} values, the intersection gives {expected}: is it a racing policy, or one trained with other environment options?",
            policy.obs_dim(),
        )));
    }
    let summary = evaluate(&mut policy, &eval_env, copies, 0, episodes, seed, sample)?.to_json();
    av_examples::outln!(
        "{}",
        serde_json::to_string_pretty(&summary).map_err(CliError::new)?
    );
    let out = out_dir(args, "runs/intersection")?;
    write_json(&out.join("eval.json"), &summary)?;
    if args.has("--snapshots") {
        let frames = snapshots(&eval_env, &mut policy, seed, &out)?;
        av_examples::outln!("snapshots: {}", frames.join(", "));
    }
    Ok(())
}

/// Runs `policy` (greedy, or sampled with `sample`) for `episodes` episodes in `copies` copies of
/// `env` on `threads` worker threads (0: one per core) and summarises them. Multi-agent
/// evaluation runs in rounds: every copy starts all its cars together and a round ends when each car has finished its first
/// episode (later episodes of the round are not counted), so the rate at which all cars of a round
/// arrive is defined.
fn evaluate(
    policy: &mut Policy,
    env: &IntersectionEnvConfig,
    copies: usize,
    threads: usize,
    episodes: usize,
    seed: u64,
    sample: bool,
) -> Result<Evaluation, CliError> {
    let mode = env.mode;
    let mut runner = runner(env, copies, threads)?;
    let rounds_mode = mode == IntersectionMode::MultiAgent;
    let cars = runner.spec().n_agents();
    let mut round = 0u64;
    runner
        .reset(copy_round_seed(seed, round))
        .map_err(CliError::new)?;
    let mut finished = vec![false; runner.policy(0).len()];
    let mut succeeded = vec![false; finished.len()];
    let (mut rounds, mut all_succeeded) = (0usize, 0usize);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut window = EpisodeWindow::default();
    // Episodes and arrivals of each car (route) of a copy.
    let mut per_car = vec![(0usize, 0usize); cars];
    while window.episodes < episodes {
        let batch = runner.policy_mut(0);
        let obs = &batch.outputs.observations;
        let acted = if sample {
            policy.act(obs, &mut batch.discrete_actions, None, &mut rng)
        } else {
            policy.act_greedy(obs, &mut batch.discrete_actions)
        };
        acted.map_err(CliError::new)?;
        runner.step().map_err(CliError::new)?;
        for (row, info) in runner.policy(0).outputs.infos.iter().enumerate() {
            if let Some(stats) = &info.episode
                && window.episodes < episodes
                && !(rounds_mode && finished[row])
            {
                window.add(stats);
                finished[row] = true;
                succeeded[row] = stats.metric("success") == Some(1.0);
                per_car[row % cars].0 += 1;
                per_car[row % cars].1 += usize::from(succeeded[row]);
            }
        }
        if rounds_mode && finished.iter().all(|&f| f) {
            for s in succeeded.chunks(cars) {
                rounds += 1;
                all_succeeded += usize::from(s.iter().all(|&s| s));
            }
            round += 1;
            runner
                .reset(copy_round_seed(seed, round))
                .map_err(CliError::new)?;
            finished.fill(false);
            succeeded.fill(false);
        }
    }
    Ok(Evaluation {
        mode,
        sample,
        per_car: per_car
            .iter()
            .map(|&(n, k)| if n > 0 { k as f64 / n as f64 } else { 0.0 })
            .collect(),
        all_cars: (rounds_mode && rounds > 0).then(|| all_succeeded as f64 / rounds as f64),
        rounds: rounds_mode.then_some(rounds),
        window,
    })
}

/// What [`evaluate`] measured.
struct Evaluation {
    mode: IntersectionMode,
    sample: bool,
    /// The counted episodes.
    window: EpisodeWindow,
    /// Success rate of each car (route).
    per_car: Vec<f64>,
    /// Multi-agent: the rate at which every car of a round arrives.
    all_cars: Option<f64>,
    /// Multi-agent: rounds run.
    rounds: Option<usize>,
}

impl Evaluation {
    fn rate(&self, name: &str) -> f64 {
        self.window.mean(name).unwrap_or(0.0)
    }

    /// The worst car's success rate.
    fn worst_car(&self) -> f64 {
        self.per_car.iter().copied().fold(f64::INFINITY, f64::min)
    }

    /// The `eval` summary.
    fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "mode": format!("{:?}", self.mode),
            "actions": if self.sample { "sampled" } else { "greedy" },
            "episodes": self.window.episodes,
            "success_rate": self.rate("success"),
            "collision_rate": self.rate("collision") + self.rate("road_edge"),
            "lane_violation_rate": self.rate("lane_violation"),
            "timeout_rate": self.rate("timeout"),
            "mean_time_to_goal_s": self.rate("time_to_goal_s"),
            "mean_return": self.window.mean_return(),
            "all_cars_succeed_rate": self.all_cars,
            "rounds": self.rounds,
            "success_rate_per_car": self.per_car,
        })
    }
}

/// The paper's Fig. 4: three top-down frames (early, middle, late) of one deployment episode of the
/// greedy policy, with every car's trail since the environment last placed it, as
/// `snapshot_{1,2,3}.png` in `out`. The episode is car 0's first one.
fn snapshots(
    config: &IntersectionEnvConfig,
    policy: &mut Policy,
    seed: u64,
    out: &Path,
) -> Result<Vec<String>, CliError> {
    let mut env = IntersectionEnv::new(config.clone()).map_err(CliError::new)?;
    let mut buffers = StepBuffers::new(env.spec());
    env.reset(seed, &mut buffers.observations)
        .map_err(CliError::new)?;
    let poses = |env: &IntersectionEnv| -> Vec<av_scenario::Pose2> {
        env.cars()
            .map(|c| {
                let p = c.pose();
                av_scenario::Pose2::new(p.x, p.y, p.yaw)
            })
            .collect()
    };
    let mut history = vec![poses(&env)];
    // Per instant, where each car's trail begins: at its latest move by the environment rather
    // than by driving (a multi-agent car restarting at its spawn, a failed single-agent peer
    // taken off the road), so that no trail draws a line across the map. A Nigel drives at most
    // 0.1 m per decision.
    const MOVED_BY_THE_ENVIRONMENT_M: f64 = 1.0;
    let mut trail_starts = vec![vec![0; history[0].len()]];
    let mut actions = vec![0; env.spec().n_agents() * env.spec().discrete_width()];
    loop {
        policy
            .act_greedy(&buffers.observations, &mut actions)
            .map_err(CliError::new)?;
        env.step(Actions::discrete(&actions), buffers.output())
            .map_err(CliError::new)?;
        if buffers.terminated[0] || buffers.truncated[0] {
            break;
        }
        let now = poses(&env);
        let before = &history[history.len() - 1];
        let mut starts = trail_starts[trail_starts.len() - 1].clone();
        for (car, start) in starts.iter_mut().enumerate() {
            if (now[car].position() - before[car].position()).norm() > MOVED_BY_THE_ENVIRONMENT_M {
                *start = history.len();
            }
        }
        history.push(now);
        trail_starts.push(starts);
    }
    let footprint = env.intersection().config().footprint;
    let draw_cars = |canvas: &mut Canvas, last: usize| {
        for (car, pose) in history[last].iter().enumerate() {
            let trail: Vec<_> = history[trail_starts[last][car]..=last]
                .iter()
                .map(|instant| instant[car].position())
                .collect();
            canvas.trail(&trail, Rgb::car(car));
            canvas.car(pose, &footprint, Rgb::car(car));
        }
    };
    let mut written = Vec::new();
    for (k, fraction) in [0.2, 0.55, 1.0].into_iter().enumerate() {
        let last = ((history.len() - 1) as f64 * fraction).round() as usize;
        let mut canvas = Canvas::for_intersection(env.intersection(), 120.0);
        draw_cars(&mut canvas, last);
        let t = last as f64 * config.decision_period;
        let corner = canvas.to_world(10, 10);
        // The renderer's font has capitals and digits only.
        canvas.text(
            corner,
            &format!("T {} MS", (t * 1000.0).round()),
            3,
            Rgb::WHITE,
        );
        written.push(save_frame(
            &canvas,
            &out.join(format!("snapshot_{}.png", k + 1)),
        )?);
    }
    // The whole episode as an animation, one frame per decision, at half the snapshots' scale.
    let frame = |last: usize| {
        let mut canvas = Canvas::for_intersection(env.intersection(), 60.0);
        draw_cars(&mut canvas, last);
        canvas
    };
    let first = frame(0);
    let mut gif = GifWriter::create(&out.join("episode.gif"), first.width(), first.height())?;
    gif.add(&first, config.decision_period)?;
    for last in 1..history.len() {
        gif.add(&frame(last), config.decision_period)?;
    }
    written.push(gif.path());
    Ok(written)
}

/// One validation of a policy for best-policy selection (`--select-every`): greedy validation
/// episodes of the current policy every `--select-every` steps and at the end of training; the
/// policy whose worst car does best (then the best mean) is kept as `best_policy.json`, its score
/// as `best_policy_score.json`.
#[derive(Debug, Clone, Copy)]
struct Validation {
    steps: u64,
    worst_car: f64,
    mean: f64,
}

impl Score for Validation {
    fn steps(&self) -> u64 {
        self.steps
    }

    /// The order selection keeps: the worst car (the study's target is per car), then the mean.
    fn at_least_as_good_as(&self, best: &Self) -> bool {
        (self.worst_car, self.mean) >= (best.worst_car, best.mean)
    }

    fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "steps": self.steps,
            "validation_success_rate": self.mean,
            "validation_worst_car_success_rate": self.worst_car,
        })
    }

    fn from_json(value: &serde_json::Value) -> Option<Self> {
        Some(Self {
            steps: value["steps"].as_u64()?,
            worst_car: value["validation_worst_car_success_rate"].as_f64()?,
            mean: value["validation_success_rate"].as_f64()?,
        })
    }
}

/// Validation episodes per candidate.
const VALIDATION_EPISODES: usize = 256;

/// Worker threads of a validation's runner: one, since it runs beside training (the results do
/// not depend on the count).
const VALIDATION_THREADS: usize = 1;

/// Validates `policy` (trained for `steps`) on `env` over [`VALIDATION_EPISODES`] greedy episodes
/// of their own seed.
fn validate(
    policy: &Policy,
    steps: u64,
    env: &IntersectionEnvConfig,
    seed: u64,
) -> Result<Validation, CliError> {
    let mut candidate = policy.clone();
    let evaluation = evaluate(
        &mut candidate,
        env,
        8,
        VALIDATION_THREADS,
        VALIDATION_EPISODES,
        seed + SELECTION_SEED,
        false,
    )?;
    Ok(Validation {
        steps,
        worst_car: evaluation.worst_car(),
        mean: evaluation.rate("success"),
    })
}

/// Added to the training seed for the validation episodes of `--select-every`, so that they are
/// neither the training episodes nor those of `eval` (seed 1 by default).
const SELECTION_SEED: u64 = 1_000_003;

/// The runner seed of evaluation round `round`.
fn copy_round_seed(seed: u64, round: u64) -> u64 {
    av_marl::copy_seed(seed, round as usize)
}
