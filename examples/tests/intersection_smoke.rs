//! Smoke test of every `intersection` subcommand on a tiny budget: each runs end to end and
//! writes its outputs; bad arguments and foreign files give a message and exit code 2.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn intersection(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_intersection"))
        .args(args)
        .output()
        .expect("the binary runs")
}

/// Asserts that a run of the binary exited with success, showing its stderr otherwise.
fn succeeded(run: &Output) {
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "av-intersection-smoke-{}-{name}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

#[test]
fn train_resume_eval_and_figures_run_end_to_end() {
    let dir = scratch("run");
    let out = dir.to_str().unwrap();
    let trained = intersection(&["train", "--steps", "3000", "--out", out, "--envs", "4"]);
    succeeded(&trained);
    // Single-agent training keeps its best validated policy by default (validated at the end).
    for file in [
        "metrics.csv",
        "policy.json",
        "best_policy.json",
        "best_policy_score.json",
        "checkpoint.ckpt",
        "train.json",
        "training.png",
        "run.json",
    ] {
        assert!(dir.join(file).exists(), "{file} missing");
    }
    assert!(std::fs::read_dir(&dir).unwrap().any(|e| {
        e.unwrap()
            .file_name()
            .to_string_lossy()
            .starts_with("events.out.tfevents")
    }));
    assert!(json(&dir.join("train.json"))["steps"].as_u64().unwrap() >= 3000);

    // Resuming a finished run is a no-op that still succeeds; a different mode is refused.
    let resumed = intersection(&["train", "--resume", "--out", out, "--envs", "4"]);
    succeeded(&resumed);
    let wrong = intersection(&["train", "--resume", "--out", out, "--mode", "multi"]);
    assert_eq!(wrong.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&wrong.stderr).contains("cannot resume"));

    let policy = dir.join("policy.json");
    // The policy as ONNX beside it, the interface in the summary.
    let exported = intersection(&["export", "--policy", policy.to_str().unwrap()]);
    succeeded(&exported);
    let summary: serde_json::Value = serde_json::from_slice(&exported.stdout).unwrap();
    assert_eq!(summary["input"]["name"], "obs");
    assert_eq!(summary["outputs"][1]["name"], "actions");
    let model = dir.join("policy.onnx");
    // An ONNX ModelProto opens with its IR version (field 1, varint 7).
    assert_eq!(std::fs::read(&model).unwrap()[..2], [0x08, 7]);
    let evaluated = intersection(&[
        "eval",
        "--policy",
        policy.to_str().unwrap(),
        "--episodes",
        "8",
        "--out",
        out,
        "--snapshots",
    ]);
    succeeded(&evaluated);
    // The JSON summary, then a line naming the snapshot files.
    let stdout = String::from_utf8_lossy(&evaluated.stdout);
    let json_end = stdout.rfind('}').unwrap() + 1;
    let summary: serde_json::Value = serde_json::from_str(&stdout[..json_end]).unwrap();
    assert_eq!(summary["episodes"], 8);
    for k in 1..=3 {
        assert!(dir.join(format!("snapshot_{k}.png")).exists());
    }
    // The episode as an animated GIF: one frame per decision, each shown for the decision period.
    let gif = std::fs::File::open(dir.join("episode.gif")).unwrap();
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::Indexed);
    let mut decoder = options.read_info(std::io::BufReader::new(gif)).unwrap();
    let (width, height) = (decoder.width(), decoder.height());
    assert!(width > 100 && width == height, "{width} × {height}");
    let mut frames = 0;
    while let Some(frame) = decoder.read_next_frame().unwrap() {
        assert_eq!((frame.width, frame.height), (width, height));
        assert_eq!(frame.delay, 4, "25 Hz decisions: 4 hundredths of a second");
        frames += 1;
    }
    assert!(frames > 10, "{frames} frames");
    assert!(stdout.contains("episode.gif"), "{stdout}");
    for key in [
        "success_rate",
        "collision_rate",
        "lane_violation_rate",
        "timeout_rate",
        "mean_time_to_goal_s",
    ] {
        assert!(summary[key].is_number(), "{key} in {summary}");
    }

    // The single-agent policy has the paper's observation: it drives the paper's multi-agent
    // setting, and the default multi-agent setting (own state observed) refuses it.
    let eval_multi = |extra: &[&str]| {
        let mut args = vec![
            "eval",
            "--policy",
            policy.to_str().unwrap(),
            "--mode",
            "multi",
            "--episodes",
            "8",
            "--envs",
            "2",
            "--out",
            out,
        ];
        args.extend_from_slice(extra);
        intersection(&args)
    };
    let multi = eval_multi(&["--paper"]);
    succeeded(&multi);
    let summary: serde_json::Value = serde_json::from_slice(&multi.stdout).unwrap();
    assert!(summary["all_cars_succeed_rate"].is_number(), "{summary}");
    let refused = eval_multi(&[]);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("observes 14 values") && !stderr.contains("panicked"),
        "{stderr}"
    );

    // The default multi-agent setting trains and evaluates end to end.
    let multi_dir = dir.join("multi");
    let multi_out = multi_dir.to_str().unwrap();
    let trained = intersection(&[
        "train",
        "--mode",
        "multi",
        "--steps",
        "2500",
        "--envs",
        "1",
        "--select-every",
        "1024",
        "--out",
        multi_out,
    ]);
    succeeded(&trained);
    let summary = json(&multi_dir.join("train.json"));
    assert_eq!(summary["select_every"], 1024);
    // The interval is part of the run's identity: resuming on another schedule is refused.
    let rescheduled = intersection(&[
        "train", "--mode", "multi", "--envs", "1", "--resume", "--out", multi_out,
    ]);
    let stderr = String::from_utf8_lossy(&rescheduled.stderr);
    assert_eq!(rescheduled.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("cannot resume in") && stderr.contains("`select_every` (saved: 1024;"),
        "{stderr}"
    );
    succeeded(&intersection(&[
        "train",
        "--mode",
        "multi",
        "--envs",
        "1",
        "--select-every",
        "1024",
        "--resume",
        "--out",
        multi_out,
    ]));
    let best = &summary["best_policy"];
    assert!(best["steps"].as_u64().is_some_and(|s| s >= 1024), "{best}");
    assert!(
        best["validation_worst_car_success_rate"].is_number(),
        "{best}"
    );
    assert_eq!(
        &json(&multi_dir.join("best_policy_score.json")),
        best,
        "the score a resumed run competes with"
    );
    // Validated at 1024 and 2048 steps, and the final policy (2500 steps, off the interval).
    let validated: Vec<u64> = summary["validations"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["steps"].as_u64().unwrap())
        .collect();
    assert_eq!(validated, [1024, 2048, 2500]);
    assert_eq!(summary["steps"], 2500);
    // The kept policy scores at least as well as every validation (worst car, then the mean).
    let score = |v: &serde_json::Value| {
        (
            v["validation_worst_car_success_rate"].as_f64().unwrap(),
            v["validation_success_rate"].as_f64().unwrap(),
        )
    };
    for v in summary["validations"].as_array().unwrap() {
        assert!(score(best) >= score(v), "{best} against {v}");
    }
    // A multi-agent run that recorded no interval validated every 25k steps, the default then;
    // the default is now 10k, so it resumes only when asked for its own interval.
    let unrecorded_dir = dir.join("multi_unrecorded");
    let unrecorded = unrecorded_dir.to_str().unwrap();
    let multi_train = |extra: &[&str]| {
        let mut args = vec![
            "train", "--mode", "multi", "--envs", "1", "--out", unrecorded,
        ];
        args.extend_from_slice(extra);
        intersection(&args)
    };
    succeeded(&multi_train(&[
        "--steps",
        "1500",
        "--select-every",
        "25000",
    ]));
    assert!(
        json(&unrecorded_dir.join("run.json"))
            .get("select_every")
            .is_none()
    );
    assert_eq!(
        json(&unrecorded_dir.join("train.json"))["select_every"],
        25_000
    );
    let rescheduled = multi_train(&["--resume"]);
    let stderr = String::from_utf8_lossy(&rescheduled.stderr);
    assert_eq!(rescheduled.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("`select_every` (saved: absent; this run: 10000)")
            && stderr.contains("resume it with `--select-every 25000`"),
        "{stderr}"
    );
    succeeded(&multi_train(&["--select-every", "25000", "--resume"]));
    let multi_policy = multi_dir.join("best_policy.json");
    let evaluated = intersection(&[
        "eval",
        "--policy",
        multi_policy.to_str().unwrap(),
        "--mode",
        "multi",
        "--episodes",
        "8",
        "--out",
        multi_out,
    ]);
    succeeded(&evaluated);
    let summary: serde_json::Value = serde_json::from_slice(&evaluated.stdout).unwrap();
    assert_eq!(
        summary["success_rate_per_car"].as_array().map(Vec::len),
        Some(4)
    );

    let figure = dir.join("fig3.png");
    let drawn = intersection(&[
        "figures",
        "--single",
        out,
        "--multi",
        out,
        "--out",
        figure.to_str().unwrap(),
    ]);
    succeeded(&drawn);
    assert!(figure.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn help_on_any_subcommand_prints_the_usage_and_runs_nothing() {
    for args in [
        &["-h"][..],
        &["train", "--help"],
        &["eval", "--policy", "x.json", "-h"],
    ] {
        let out = intersection(args);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert_eq!(out.status.code(), Some(0), "{args:?}");
        assert!(
            stdout.starts_with("usage:") && stdout.contains("intersection eval"),
            "{args:?}"
        );
    }
}

#[test]
fn bad_arguments_and_files_are_messages_not_panics() {
    let scratch_dir = scratch("bad-arguments");
    let scratch_out = scratch_dir.to_str().unwrap();
    for args in [
        vec!["train", "--mode", "triple"],
        vec!["train", "--steps", "many"],
        vec!["train", "--bogus"],
        vec!["train", "--throttle", "0.5,1.5", "--out", scratch_out],
        vec!["train", "--throttle", "fast"],
        vec!["fly"],
        vec!["eval"],
        vec!["eval", "--policy", "/nonexistent/policy.json"],
        vec!["export"],
        vec!["export", "--policy", "/nonexistent/policy.json"],
    ] {
        let out = intersection(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.starts_with("intersection: ") && !stderr.contains("panicked"),
            "{args:?}: {stderr}"
        );
    }
    let _ = std::fs::remove_dir_all(&scratch_dir);
}
