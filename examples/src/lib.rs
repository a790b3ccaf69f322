//! Shared pieces of the study binaries: command-line parsing helpers, the training loop that
//! connects `av-marl`'s vectorised runner to `av-ppo`'s trainers, progress reporting and CSV logs.

pub mod interrupt;
pub mod pairing;
pub mod plot;
pub mod racing_support;
pub mod selection;
pub mod tensorboard;

use std::fmt::Write as _;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use av_marl::{EpisodeStats, ParallelEnv, PolicyBatch, VecRunner};
use av_ppo::{StepResult, Trainer, UpdateMetrics};
use rand::Rng;

/// A command-line error: printed as one line, exit code 2.
#[derive(Debug)]
pub struct CliError(pub String);

impl std::fmt::Display for CliError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for CliError {}

impl CliError {
    /// An error from anything printable.
    pub fn new(message: impl std::fmt::Display) -> Self {
        Self(message.to_string())
    }
}

/// `--flag value` pairs and bare words, in order, from the command line after the subcommand.
#[derive(Debug, Default)]
pub struct Args {
    pairs: Vec<(String, Option<String>)>,
}

impl Args {
    /// Splits `args` into flags; a flag followed by another flag (or nothing) has no value.
    pub fn parse(args: impl IntoIterator<Item = String>) -> Result<Self, CliError> {
        let mut pairs = Vec::new();
        let mut args = args.into_iter().peekable();
        while let Some(flag) = args.next() {
            if !flag.starts_with("--") {
                return Err(CliError(format!("unexpected argument `{flag}`")));
            }
            let value = match args.peek() {
                Some(v) if !v.starts_with("--") => args.next(),
                _ => None,
            };
            pairs.push((flag, value));
        }
        Ok(Self { pairs })
    }

    /// Fails on any flag not in `known`.
    pub fn only(&self, known: &[&str]) -> Result<(), CliError> {
        for (flag, _) in &self.pairs {
            if !known.contains(&flag.as_str()) {
                return Err(CliError(format!(
                    "unknown option `{flag}` (known: {})",
                    known.join(", ")
                )));
            }
        }
        Ok(())
    }

    /// Whether `flag` was given.
    pub fn has(&self, flag: &str) -> bool {
        self.pairs.iter().any(|(f, _)| f == flag)
    }

    /// The value of `flag`, if given.
    pub fn value(&self, flag: &str) -> Result<Option<&str>, CliError> {
        match self.pairs.iter().rev().find(|(f, _)| f == flag) {
            None => Ok(None),
            Some((_, Some(v))) => Ok(Some(v)),
            Some((_, None)) => Err(CliError(format!("`{flag}` needs a value"))),
        }
    }

    /// The command that resumes a run started with these arguments: `command`, then the flags
    /// in the order given except `--resume` and those in `refused` (what `--resume` refuses, with
    /// their values), then `--resume`. A resumed run must repeat the settings its identity checks
    /// (`--mode`, `--envs`, `--track`, ...), so a hint that drops them would be refused.
    pub fn resume_command(&self, command: &str, refused: &[&str]) -> String {
        let mut line = command.to_string();
        for (flag, value) in &self.pairs {
            if flag == "--resume" || refused.contains(&flag.as_str()) {
                continue;
            }
            line.push(' ');
            line.push_str(flag);
            if let Some(value) = value {
                line.push(' ');
                if value.contains(char::is_whitespace) {
                    line.push_str(&format!("'{value}'"));
                } else {
                    line.push_str(value);
                }
            }
        }
        line + " --resume"
    }

    /// The value of `flag` parsed, or `default`.
    pub fn parsed<T: std::str::FromStr>(&self, flag: &str, default: T) -> Result<T, CliError> {
        match self.value(flag)? {
            None => Ok(default),
            Some(v) => v
                .parse()
                .map_err(|_| CliError(format!("`{flag}` expects a number, got `{v}`"))),
        }
    }

    /// The value of `flag`, `true` or `false`, or `default` if the flag is not given.
    pub fn switch(&self, flag: &str, default: bool) -> Result<bool, CliError> {
        match self.value(flag)? {
            None => Ok(default),
            Some(v) => v
                .parse()
                .map_err(|_| CliError(format!("`{flag}` takes `true` or `false`, got `{v}`"))),
        }
    }
}

/// A comma-separated list of numbers such as `0,0.5,1` (spaces around the items allowed), the
/// form of every option that takes several; `None` if an item is not a number (each option then
/// says what it takes).
///
/// ```
/// use av_examples::parse_numbers;
///
/// assert_eq!(parse_numbers("0, 0.5,1"), Some(vec![0.0, 0.5, 1.0]));
/// assert_eq!(parse_numbers("0.33,fast"), None);
/// ```
pub fn parse_numbers(text: &str) -> Option<Vec<f64>> {
    text.split(',')
        .map(|item| item.trim().parse().ok())
        .collect()
}

/// Episode outcomes gathered between two reports.
#[derive(Debug, Clone, Default)]
pub struct EpisodeWindow {
    /// Episodes that ended.
    pub episodes: usize,
    /// Sum of their returns.
    pub total_return: f64,
    /// Sum of their lengths.
    pub total_length: f64,
    /// Sum of each metric, by name.
    pub metrics: Vec<(String, f64)>,
}

impl EpisodeWindow {
    /// Adds one finished episode.
    pub fn add(&mut self, stats: &EpisodeStats) {
        self.episodes += 1;
        self.total_return += stats.total_reward;
        self.total_length += f64::from(stats.length);
        for (name, value) in &stats.metrics {
            match self.metrics.iter_mut().find(|(n, _)| n == name) {
                Some((_, sum)) => *sum += value,
                None => self.metrics.push((name.clone(), *value)),
            }
        }
    }

    /// Mean of a metric over the episodes, if any episode reported it.
    pub fn mean(&self, name: &str) -> Option<f64> {
        let n = self.episodes.max(1) as f64;
        self.metrics
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v / n)
    }

    /// Mean return.
    pub fn mean_return(&self) -> Option<f64> {
        (self.episodes > 0).then(|| self.total_return / self.episodes as f64)
    }

    /// Mean episode length, decisions.
    pub fn mean_length(&self) -> Option<f64> {
        (self.episodes > 0).then(|| self.total_length / self.episodes as f64)
    }
}

/// Progress on stdout: a one-line bar redrawn in place on a terminal, plain periodic lines
/// otherwise (pipes, CI logs).
#[derive(Debug)]
pub struct Progress {
    start: Instant,
    first: u64,
    total: u64,
    terminal: bool,
    last_line: Instant,
}

impl Progress {
    /// Progress towards `total` agent-steps.
    pub fn new(total: u64) -> Self {
        Self::starting_at(0, total)
    }

    /// Progress towards `total` agent-steps of a run resumed at `first` (rates count from there).
    pub fn starting_at(first: u64, total: u64) -> Self {
        Self {
            start: Instant::now(),
            first,
            total,
            terminal: std::io::stdout().is_terminal(),
            last_line: Instant::now(),
        }
    }

    /// Seconds since the start.
    pub fn elapsed(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Reports `steps` done, with a free-form tail (recent reward, success).
    pub fn report(&mut self, steps: u64, tail: &str) {
        let elapsed = self.elapsed().max(1e-9);
        let rate = steps.saturating_sub(self.first) as f64 / elapsed;
        let eta = (self.total.saturating_sub(steps)) as f64 / rate.max(1e-9);
        let fraction = (steps as f64 / self.total.max(1) as f64).min(1.0);
        if self.terminal {
            let filled = (fraction * 30.0) as usize;
            write_stdout(format_args!(
                "\r[{}{}] {steps}/{} {rate:.0} steps/s ETA {eta:.0}s {tail}   ",
                "#".repeat(filled),
                "-".repeat(30 - filled),
                self.total
            ));
        } else if self.last_line.elapsed().as_secs_f64() >= 5.0 || steps >= self.total {
            outln!(
                "steps {steps}/{} ({:.0}%) {rate:.0} steps/s ETA {eta:.0}s {tail}",
                self.total,
                100.0 * fraction
            );
            self.last_line = Instant::now();
        }
    }

    /// Ends the bar's line.
    pub fn finish(&self) {
        if self.terminal {
            outln!();
        }
    }
}

/// A CSV file of one row per update.
#[derive(Debug)]
pub struct CsvLog {
    file: std::io::BufWriter<std::fs::File>,
}

/// The CSV columns of [`CsvLog`].
pub const CSV_HEADER: &str = "update,steps,wall_s,policy_loss,value_loss,entropy,approx_kl,clip_fraction,explained_variance,learning_rate,beta,epsilon,extrinsic_reward,gail_reward,curiosity_reward,bc_loss,episodes,mean_return,mean_length,success_rate";

impl CsvLog {
    /// Creates (or truncates) `path` and writes the header, or appends when `append` (a resumed run).
    pub fn create(path: &Path, append: bool) -> Result<Self, CliError> {
        let exists = path.exists();
        let file = std::fs::OpenOptions::new()
            .create(true)
            .write(true)
            .append(append)
            .truncate(!append)
            .open(path)
            .map_err(|e| CliError(format!("cannot write {}: {e}", path.display())))?;
        let mut log = Self {
            file: std::io::BufWriter::new(file),
        };
        if !(append && exists) {
            writeln!(log.file, "{CSV_HEADER}").map_err(CliError::new)?;
        }
        Ok(log)
    }

    /// Appends one update.
    pub fn row(
        &mut self,
        m: &UpdateMetrics,
        wall: f64,
        window: &EpisodeWindow,
    ) -> Result<(), CliError> {
        let opt = |v: Option<f32>| v.map_or(String::new(), |v| v.to_string());
        let optd = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.6}"));
        let mut line = String::new();
        let _ = write!(
            line,
            "{},{},{wall:.3},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            m.update,
            m.steps,
            m.policy_loss,
            m.value_loss,
            m.entropy,
            m.approx_kl,
            m.clip_fraction,
            m.explained_variance,
            m.learning_rate,
            m.beta,
            m.epsilon,
            m.extrinsic_reward,
            opt(m.gail_reward),
            opt(m.curiosity_reward),
            opt(m.bc_loss),
            window.episodes,
            optd(window.mean_return()),
            optd(window.mean_length()),
            optd(window.mean("success")),
        );
        writeln!(self.file, "{line}").map_err(CliError::new)?;
        self.file.flush().map_err(CliError::new)
    }
}

/// One decision of policy `trainer` on `batch`: sample actions into the batch.
pub fn act<R: Rng + ?Sized>(
    trainer: &mut Trainer,
    batch: &mut PolicyBatch,
    rng: &mut R,
) -> Result<(), CliError> {
    trainer
        .act(
            &batch.outputs.observations,
            &mut batch.discrete_actions,
            rng,
        )
        .map_err(CliError::new)
}

/// Hands the outcome of the last step in `batch` to `trainer`; returns the update's metrics if the
/// buffer filled.
pub fn record<R: Rng + ?Sized>(
    trainer: &mut Trainer,
    batch: &PolicyBatch,
    rng: &mut R,
) -> Result<Option<UpdateMetrics>, CliError> {
    trainer
        .record(
            StepResult {
                rewards: &batch.outputs.rewards,
                terminated: &batch.outputs.terminated,
                truncated: &batch.outputs.truncated,
                next_obs: &batch.outputs.observations,
                final_obs: &batch.outputs.final_observations,
            },
            rng,
        )
        .map_err(CliError::new)
}

/// The `av_ppo` spec of one policy's rows in a runner.
pub fn policy_spec<E: ParallelEnv + Send>(
    runner: &VecRunner<E>,
    policy: usize,
) -> Result<av_ppo::EnvSpec, CliError> {
    let spec = runner.spec();
    Ok(av_ppo::EnvSpec {
        obs_dim: spec.obs_dim(),
        branches: av_ppo::heads::ActionBranches::new(spec.action_space.branches().to_vec())
            .map_err(CliError::new)?,
        n_agents: runner.policy(policy).len(),
    })
}

/// The folder named by `--out` (or `default`), created if missing.
pub fn out_dir(args: &Args, default: &str) -> Result<std::path::PathBuf, CliError> {
    let dir = std::path::PathBuf::from(args.value("--out")?.unwrap_or(default));
    std::fs::create_dir_all(&dir)
        .map_err(|e| CliError(format!("cannot create {}: {e}", dir.display())))?;
    Ok(dir)
}

/// An ML-Agents-style trainer configuration from a TOML file, or JSON for a `.json` path,
/// validated.
pub fn load_config(path: &Path) -> Result<av_ppo::PpoConfig, CliError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| CliError(format!("cannot read {}: {e}", path.display())))?;
    let config: av_ppo::PpoConfig = if path.extension().is_some_and(|e| e == "json") {
        serde_json::from_str(&text).map_err(|e| CliError(format!("{}: {e}", path.display())))?
    } else {
        toml::from_str(&text).map_err(|e| CliError(format!("{}: {e}", path.display())))?
    };
    config
        .validate()
        .map_err(|e| CliError(format!("{}: {e}", path.display())))?;
    Ok(config)
}

/// Writes `value` as pretty JSON to `path`.
pub fn write_json(path: &Path, value: &serde_json::Value) -> Result<(), CliError> {
    let text = serde_json::to_string_pretty(value).map_err(CliError::new)?;
    std::fs::write(path, text)
        .map_err(|e| CliError(format!("cannot write {}: {e}", path.display())))
}

/// `export --policy FILE [--out DIR]`, the same in both studies: writes the policy in `FILE` (a
/// `policy*.json` that `train` wrote) as an ONNX model (`av_ppo::Policy::to_onnx`: raw
/// observations `obs` in, `logits` and greedy `actions` out) to `DIR` (the policy's own folder by
/// default) under the policy's name with the extension `.onnx`, and prints a JSON summary of the
/// model's interface.
pub fn export_onnx(args: &Args) -> Result<(), CliError> {
    args.only(&["--policy", "--out"])?;
    let policy_path = PathBuf::from(args.value("--policy")?.ok_or_else(|| {
        CliError("`export` needs `--policy FILE` (a policy JSON that `train` wrote)".into())
    })?);
    // The policy file's error names the file.
    let policy = av_ppo::Policy::load(&policy_path).map_err(CliError::new)?;
    let folder = match args.value("--out")? {
        Some(_) => out_dir(args, "")?,
        None => policy_path
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default(),
    };
    // A path that loaded names a file.
    let name = policy_path.file_name().unwrap_or_default();
    let model = folder.join(Path::new(name).with_extension("onnx"));
    if model == policy_path {
        return Err(CliError(format!(
            "{} would be overwritten by its own ONNX model: give the policy JSON that `train` wrote",
            policy_path.display()
        )));
    }
    policy
        .save_onnx(&model)
        .map_err(|e| CliError(format!("cannot write {}: {e}", model.display())))?;
    let summary = serde_json::json!({
        "onnx": model.display().to_string(),
        "opset": av_ppo::onnx::OPSET,
        "input": { "name": av_ppo::onnx::INPUT_NAME, "shape": ["batch", policy.obs_dim()] },
        "outputs": [
            { "name": av_ppo::onnx::LOGITS_NAME, "shape": ["batch", policy.branches().total()] },
            { "name": av_ppo::onnx::ACTIONS_NAME, "shape": ["batch", policy.branches().len()] },
        ],
        "action_branches": policy.branches().sizes(),
        "normalizes_observations": policy.normalizer().is_some(),
    });
    outln!(
        "{}",
        serde_json::to_string_pretty(&summary).map_err(CliError::new)?
    );
    Ok(())
}

/// Runs a study binary's command line: `dispatch(command, args)` runs a subcommand, or returns
/// `None` for an unknown one. No command, `help`, or `--help` / `-h` anywhere on the line prints
/// `usage` and runs nothing. An error is printed as one line `program: message` and the process
/// exits with code 2 (never a panic trace).
pub fn run_cli(
    program: &str,
    usage: &str,
    dispatch: impl FnOnce(&str, &Args) -> Option<Result<(), CliError>>,
) {
    let mut args = std::env::args().skip(1);
    let command = args.next();
    let args: Vec<String> = args.collect();
    let asks_for_help = matches!(command.as_deref(), None | Some("--help" | "-h" | "help"))
        || args.iter().any(|a| a == "--help" || a == "-h");
    let result = match command {
        Some(name) if !asks_for_help => Args::parse(args).and_then(|args| {
            dispatch(&name, &args)
                .unwrap_or_else(|| Err(CliError(format!("unknown command `{name}`\n{usage}"))))
        }),
        _ => {
            outln!("{usage}");
            Ok(())
        }
    };
    if let Err(e) = result {
        eprintln!("{program}: {e}");
        std::process::exit(2);
    }
}

/// Writes to stdout and flushes. A closed stdout (`eval | head -3`) ends the program quietly with
/// status 0, as a pipeline expects, where `print!` would panic.
pub fn write_stdout(text: std::fmt::Arguments<'_>) {
    let mut out = std::io::stdout().lock();
    if let Err(e) = out.write_fmt(text).and_then(|()| out.flush())
        && e.kind() == std::io::ErrorKind::BrokenPipe
    {
        std::process::exit(0);
    }
}

/// `println!` through [`write_stdout`]: a closed stdout ends the program quietly.
#[macro_export]
macro_rules! outln {
    () => {
        $crate::write_stdout(format_args!("\n"))
    };
    ($($arg:tt)*) => {
        $crate::write_stdout(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// Saves a rendered frame as PNG at `path` and returns the path as text (for the list of frames a
/// command prints).
///
/// # Errors
/// A [`CliError`] naming the file if it cannot be written.
pub fn save_frame(canvas: &av_scenario::Canvas, path: &Path) -> Result<String, CliError> {
    canvas
        .save_png(path)
        .map_err(|e| CliError(format!("cannot write {}: {e}", path.display())))?;
    Ok(path.display().to_string())
}

/// An animated GIF written frame by frame from [`Canvas`](av_scenario::Canvas)es of one size,
/// looping forever (the `gif` crate's LZW encoder; colours quantised per frame).
pub struct GifWriter {
    encoder: gif::Encoder<std::io::BufWriter<std::fs::File>>,
    size: (u16, u16),
    path: PathBuf,
}

impl GifWriter {
    /// Creates `path` for frames of `width` × `height` px.
    ///
    /// # Errors
    /// A [`CliError`] naming the file if it cannot be created, or if a side exceeds 65,535 px.
    pub fn create(path: &Path, width: usize, height: usize) -> Result<Self, CliError> {
        let error =
            |e: &dyn std::fmt::Display| CliError(format!("cannot write {}: {e}", path.display()));
        let size = (
            u16::try_from(width).map_err(|e| error(&e))?,
            u16::try_from(height).map_err(|e| error(&e))?,
        );
        let file = std::fs::File::create(path).map_err(|e| error(&e))?;
        let mut encoder = gif::Encoder::new(std::io::BufWriter::new(file), size.0, size.1, &[])
            .map_err(|e| error(&e))?;
        encoder
            .set_repeat(gif::Repeat::Infinite)
            .map_err(|e| error(&e))?;
        Ok(Self {
            encoder,
            size,
            path: path.to_path_buf(),
        })
    }

    /// Adds `canvas` as the next frame, shown for `delay_s` seconds (GIF counts in 0.01 s).
    ///
    /// # Errors
    /// A [`CliError`] if the canvas has another size or the file cannot be written.
    pub fn add(&mut self, canvas: &av_scenario::Canvas, delay_s: f64) -> Result<(), CliError> {
        if (canvas.width(), canvas.height()) != (usize::from(self.size.0), usize::from(self.size.1))
        {
            return Err(CliError(format!(
                "{}: a {} × {} frame in a {} × {} animation",
                self.path.display(),
                canvas.width(),
                canvas.height(),
                self.size.0,
                self.size.1
            )));
        }
        // Speed 10 of 1..30: NeuQuant samples every 10th pixel, plenty for flat-shaded scenes.
        let mut frame = gif::Frame::from_rgb_speed(self.size.0, self.size.1, canvas.pixels(), 10);
        frame.delay = (delay_s * 100.0).round().clamp(1.0, f64::from(u16::MAX)) as u16;
        self.encoder
            .write_frame(&frame)
            .map_err(|e| CliError(format!("cannot write {}: {e}", self.path.display())))
    }

    /// The file's path, as text.
    pub fn path(&self) -> String {
        self.path.display().to_string()
    }
}

/// The identity of a training run (`run` as JSON: study, mode, copies, ...) is kept in `run.json`
/// in its folder: [`save_run`] writes it once a fresh run is set up, and `--resume` checks it
/// here, so a folder holding another study's or another mode's run is refused with a message
/// instead of resuming the wrong thing.
pub fn check_run(out: &Path, run: &serde_json::Value) -> Result<(), CliError> {
    let file = out.join("run.json");
    let saved = std::fs::read_to_string(&file)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    match saved {
        Some(saved) if saved == *run => Ok(()),
        Some(saved) => Err(CliError(format!(
            "cannot resume in {}: the run it holds differs in {}",
            out.display(),
            run_differences(&saved, run)
        ))),
        None => Err(CliError(format!(
            "cannot resume in {}: it holds no training run ({} is missing or unreadable)",
            out.display(),
            file.display()
        ))),
    }
}

/// The keys in which two run identities differ, each with both values (`absent` where one has
/// none); a long text, such as an environment's settings, is cut to where the two first differ.
fn run_differences(saved: &serde_json::Value, run: &serde_json::Value) -> String {
    let keys = |v: &serde_json::Value| {
        v.as_object()
            .map(|o| o.keys().cloned().collect::<Vec<_>>())
            .unwrap_or_default()
    };
    let mut names = keys(saved);
    names.extend(keys(run));
    names.sort();
    names.dedup();
    let differences: Vec<String> = names
        .iter()
        .filter(|key| saved.get(key.as_str()) != run.get(key.as_str()))
        .map(|key| {
            let (held, asked) = excerpts(saved.get(key.as_str()), run.get(key.as_str()));
            format!("`{key}` (saved: {held}; this run: {asked})")
        })
        .collect();
    if differences.is_empty() {
        // Not objects: show them whole.
        format!("everything (saved: {saved}; this run: {run})")
    } else {
        differences.join(", ")
    }
}

/// Both values as text, from a little before the first character where they differ when that
/// is far in (environment settings share long prefixes).
fn excerpts(a: Option<&serde_json::Value>, b: Option<&serde_json::Value>) -> (String, String) {
    const CONTEXT: usize = 40;
    let text = |v: Option<&serde_json::Value>| v.map_or("absent".to_string(), |v| v.to_string());
    let (a, b) = (text(a), text(b));
    let common = a
        .char_indices()
        .zip(b.chars())
        .find(|((_, x), y)| x != y)
        .map_or(a.len().min(b.len()), |((i, _), _)| i);
    let cut = |t: &str| {
        let start = common.saturating_sub(CONTEXT);
        let start = (0..=start)
            .rev()
            .find(|&i| t.is_char_boundary(i))
            .unwrap_or(0);
        let rest = &t[start..];
        let end = rest
            .char_indices()
            .nth(3 * CONTEXT)
            .map_or(rest.len(), |(i, _)| i);
        format!(
            "{}{}{}",
            if start > 0 { "…" } else { "" },
            &rest[..end],
            if end < rest.len() { "…" } else { "" }
        )
    };
    (cut(&a), cut(&b))
}

/// Writes a fresh run's identity for [`check_run`].
pub fn save_run(out: &Path, run: &serde_json::Value) -> Result<(), CliError> {
    write_json(&out.join("run.json"), run)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_refused_resume_names_only_what_differs() {
        let dir = std::env::temp_dir().join(format!("av-check-run-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let long = "x".repeat(500);
        let saved =
            serde_json::json!({"study": "intersection", "environment": format!("{long}a{long}")});
        save_run(&dir, &saved).unwrap();
        assert!(check_run(&dir, &saved).is_ok());
        let asked = serde_json::json!({
            "study": "intersection",
            "environment": format!("{long}b{long}"),
            "select_every": 10000,
        });
        let message = check_run(&dir, &asked).unwrap_err().0;
        assert!(
            message.contains("`select_every` (saved: absent; this run: 10000)"),
            "{message}"
        );
        assert!(message.contains("`environment` (saved: …x"), "{message}");
        assert!(
            message.contains("xa") && message.contains("xb"),
            "{message}"
        );
        assert!(
            !message.contains("study") && message.len() < 600,
            "{message}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
        let missing = check_run(&dir, &asked).unwrap_err().0;
        assert!(missing.contains("holds no training run"), "{missing}");
    }

    #[test]
    fn a_switch_takes_true_or_false_and_needs_a_value() {
        let given = ["--on", "true", "--off", "false", "--bare", "--odd", "yes"];
        let args = Args::parse(given.map(String::from)).unwrap();
        assert!(args.switch("--on", false).unwrap());
        assert!(!args.switch("--off", true).unwrap());
        assert!(args.switch("--absent", true).unwrap());
        assert!(!args.switch("--absent", false).unwrap());
        assert_eq!(
            args.switch("--bare", true).unwrap_err().0,
            "`--bare` needs a value"
        );
        assert_eq!(
            args.switch("--odd", true).unwrap_err().0,
            "`--odd` takes `true` or `false`, got `yes`"
        );
    }

    #[test]
    fn the_resume_command_keeps_the_checked_flags_and_drops_the_refused_ones() {
        let given = [
            "--mode", "multi", "--steps", "500", "--paper", "--out", "my runs", "--resume",
            "--envs", "2",
        ];
        let args = Args::parse(given.map(String::from)).unwrap();
        assert_eq!(
            args.resume_command("intersection train", &["--steps", "--config"]),
            "intersection train --mode multi --paper --out 'my runs' --envs 2 --resume"
        );
    }
}
