//! Smoke tests of the `racing` binary on a tiny budget: every subcommand runs end to end into a
//! temporary folder and writes files that parse; bad input exits with code 2 and a one-line
//! message, never a panic.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use av_examples::racing_support::{collisions_per_lap_interval, four_decimals, wilson_interval};
use av_ppo::demo::Demonstrations;
use av_ppo::heads::ActionBranches;
use av_ppo::{EnvSpec, Policy, PpoConfig, Trainer};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn racing(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_racing"))
        .args(args)
        .output()
        .expect("the racing binary runs")
}

/// A fresh, empty folder under the system's temporary folder.
fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("racing_smoke_{}_{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn ok(output: &Output) -> serde_json::Value {
    assert!(
        output.status.success(),
        "exit {:?}\nstdout: {}\nstderr: {}",
        output.status.code(),
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    // The JSON summary is the last thing on stdout (progress lines may precede it).
    let text = String::from_utf8_lossy(&output.stdout);
    let start = text.find("\n{").map_or(0, |i| i + 1);
    serde_json::from_str(&text[start..]).expect("stdout ends with a JSON summary")
}

fn json_file(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

fn s(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// `train --resume` of the run in `run`, with `envs` copies; its JSON summary.
fn resume_in(run: &Path, envs: &str) -> serde_json::Value {
    ok(&racing(&[
        "train",
        "--resume",
        "--envs",
        envs,
        "--out",
        s(run),
    ]))
}

/// `choose-pair` in a copy of `run` whose candidates are made up: two clean ones per car (its
/// best policy, and the other car's final one, which fits as both cars observe and act alike).
/// The four pairs go straight to the final series; the pair that ranks first there is kept as
/// both cars' files, byte for byte, with its scores, and `train.json` follows (with the new choice's time).
fn choose_among_made_up_candidates(run: &Path) {
    let copy = run.with_file_name("run_made_up_candidates");
    let _ = std::fs::remove_dir_all(&copy);
    let candidates = copy.join("candidates");
    std::fs::create_dir_all(&candidates).unwrap();
    std::fs::copy(run.join("run.json"), copy.join("run.json")).unwrap();
    // A time no choice takes, so that the one `choose-pair` writes shows.
    let mut summary = json_file(&run.join("train.json"));
    summary["pair_selection_s"] = serde_json::json!(-1.0);
    std::fs::write(copy.join("train.json"), summary.to_string()).unwrap();
    for car in 0..2 {
        let sources = [
            (1024, run.join(format!("best_policy_car{car}.json")), 11.0),
            (2048, run.join(format!("policy_car{}.json", 1 - car)), 11.1),
        ];
        for (steps, source, best_lap_s) in sources {
            std::fs::copy(
                source,
                candidates.join(format!("policy_car{car}_{steps}.json")),
            )
            .unwrap();
            let score = serde_json::json!({
                "steps": steps, "laps": 100, "collisions": 0, "missing_laps": 0,
                "best_lap_s": best_lap_s,
            });
            std::fs::write(
                candidates.join(format!("score_car{car}_{steps}.json")),
                score.to_string(),
            )
            .unwrap();
        }
    }
    let choice = ok(&racing(&[
        "choose-pair",
        "--policies",
        s(&copy),
        "--pair-races",
        "1",
        "--threads",
        "2",
    ]));
    assert_eq!(
        choice["candidates"],
        serde_json::json!([[1024, 2048], [1024, 2048]]),
        "the faster first"
    );
    assert!(
        choice["screening"].as_array().unwrap().is_empty(),
        "{choice}"
    );
    let finals = choice["finals"].as_array().unwrap();
    assert_eq!(finals.len(), 4, "{choice}");
    assert!(finals.iter().all(|f| f["series"]["races"] == 5), "{choice}");
    let steps = finals[0]["steps"].as_array().unwrap();
    for car in 0..2 {
        assert_eq!(choice["chosen"][car]["steps"], steps[car], "{choice}");
        let kept = std::fs::read(copy.join(format!("best_policy_car{car}.json"))).unwrap();
        let candidate =
            std::fs::read(candidates.join(format!("policy_car{car}_{}.json", steps[car]))).unwrap();
        assert!(
            kept == candidate,
            "car {car} keeps the chosen candidate's policy"
        );
        assert_eq!(
            json_file(&copy.join(format!("best_policy_score_car{car}.json"))),
            choice["chosen"][car]
        );
    }
    let summary = json_file(&copy.join("train.json"));
    assert_eq!(summary["best_policies"], choice["chosen"]);
    assert_eq!(summary["pair_selection"], choice);
    let pairing_s = summary["pair_selection_s"].as_f64().unwrap();
    assert!(pairing_s >= 0.0, "the new choice's time, got {pairing_s}");
}

/// `race` with the policies of `run`, `laps` laps and its output written into `run`, plus
/// `flags`; its JSON summary.
fn race_in(run: &Path, laps: &str, flags: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "race",
        "--policies",
        s(run),
        "--laps",
        laps,
        "--out",
        s(run),
    ];
    args.extend_from_slice(flags);
    ok(&racing(&args))
}

fn fails_cleanly(args: &[&str], expected: &str) {
    let output = racing(args);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{args:?}: {stderr}");
    assert!(stderr.starts_with("racing: "), "{args:?}: {stderr}");
    assert!(stderr.contains(expected), "{args:?}: {stderr}");
    assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
}

#[test]
fn record_train_race_and_solo_end_to_end() {
    let dir = temp_dir("pipeline");
    let demos = dir.join("demos");
    let summary = ok(&racing(&[
        "record-demos",
        "--laps",
        "1",
        "--seed",
        "3",
        "--out",
        s(&demos),
    ]));
    for car in 0..2 {
        let file = demos.join(format!("demos_car{car}.json"));
        let d = Demonstrations::load(&file).unwrap();
        assert_eq!(d.obs_dim(), 30);
        // `train`'s seven throttle levels and the paper's three steer levels.
        assert_eq!(d.branches().sizes(), [7, 3]);
        assert_eq!(summary["cars"][car]["laps"], 1);
        assert_eq!(summary["cars"][car]["steps"], d.len());
        assert!(*d.dones().last().unwrap());
    }
    assert_eq!(
        json_file(&demos.join("demos.json"))["cars"],
        summary["cars"]
    );

    let run = dir.join("run");
    let train = ok(&racing(&[
        "train",
        "--steps",
        "2048",
        "--envs",
        "2",
        "--demos",
        s(&demos),
        "--select-every",
        "1024",
        "--pair-races",
        "1",
        "--out",
        s(&run),
    ]));
    assert_eq!(train["steps_per_car"], 2048);
    // The pair was chosen from each car's clean validations (each car's best alone if it had
    // none), and both cars' kept policies are the chosen pair's.
    let pairs = &train["pair_selection"];
    assert_eq!(train["pair_races"], 1);
    assert_eq!(
        json_file(&run.join("run.json"))["pair_races"],
        1,
        "a setting other than the default is part of the run's identity"
    );
    for car in 0..2 {
        let candidates = pairs["candidates"][car].as_array().unwrap();
        assert!(!candidates.is_empty(), "{pairs}");
        assert!(
            candidates.contains(&pairs["chosen"][car]["steps"]),
            "{pairs}"
        );
    }
    let raced = pairs["finals"].as_array().unwrap();
    if raced.is_empty() {
        // One candidate per car: nothing to race.
        for car in 0..2 {
            assert_eq!(
                pairs["candidates"][car].as_array().unwrap().len(),
                1,
                "{pairs}"
            );
        }
    } else {
        assert_eq!(
            raced[0]["steps"],
            serde_json::json!([pairs["chosen"][0]["steps"], pairs["chosen"][1]["steps"]])
        );
        assert_eq!(raced[0]["series"]["races"], 5);
    }
    assert_eq!(&json_file(&run.join("pair_selection.json")), pairs);
    // `choose-pair` chooses the same pair again from the run's candidates.
    let again = ok(&racing(&["choose-pair", "--policies", s(&run)]));
    assert_eq!(&again, pairs);
    fails_cleanly(
        &["choose-pair", "--policies", s(&run), "--pair-races", "0"],
        "`--pair-races` takes 1 to 1000 races per pair",
    );
    fails_cleanly(
        &["choose-pair", "--policies", s(&demos)],
        "holds no racing run",
    );
    choose_among_made_up_candidates(&run);
    // Best-policy selection validated both cars after each update; the kept policies are the
    // pair's choice among the clean ones (each car's best when it has no clean one).
    for car in 0..2 {
        let validated: Vec<u64> = train["validations"][car]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v["steps"].as_u64().unwrap())
            .collect();
        assert_eq!(validated, [1024, 2048], "car {car}");
        let best = &train["best_policies"][car];
        assert!(
            validated.contains(&best["steps"].as_u64().unwrap()),
            "{best}"
        );
        // The kept policy has the fewest collisions and missing laps of all the validations.
        let faults = |v: &serde_json::Value| {
            v["collisions"].as_u64().unwrap() + v["missing_laps"].as_u64().unwrap()
        };
        for v in train["validations"][car].as_array().unwrap() {
            assert!(faults(best) <= faults(v), "{best} against {v}");
        }
        assert!(
            best["collisions"].is_u64() && best["missing_laps"].is_u64(),
            "{best}"
        );
        assert_eq!(
            &json_file(&run.join(format!("best_policy_score_car{car}.json"))),
            best
        );
        assert!(run.join(format!("best_policy_car{car}.json")).is_file());
    }
    // Car 1's kept policy as ONNX, into a folder of its own: the interface names the run's
    // observation width (the true speed, 27 beams, the steering feedback and the yaw rate) and
    // the seven-way throttle and three-way steer branches (av-ppo's tests run such models in an
    // ONNX runtime).
    let onnx_dir = run.join("onnx");
    let exported = ok(&racing(&[
        "export",
        "--policy",
        s(&run.join("best_policy_car1.json")),
        "--out",
        s(&onnx_dir),
    ]));
    let model = onnx_dir.join("best_policy_car1.onnx");
    assert_eq!(exported["onnx"], s(&model));
    assert_eq!(exported["input"]["shape"][1], 30, "{exported}");
    assert_eq!(exported["action_branches"], serde_json::json!([7, 3]));
    // An ONNX ModelProto opens with its IR version (field 1, varint 7).
    assert_eq!(std::fs::read(&model).unwrap()[..2], [0x08, 7]);
    assert_eq!(train["updates_per_car"], 2);
    assert!(train["agent_steps_per_s"].as_f64().unwrap() > 0.0);
    // Training shuffles the grid by default, and the run says so.
    assert_eq!(train["shuffle_grid"], true);
    let identity = json_file(&run.join("run.json"));
    assert_eq!(identity["shuffle_grid"], true);
    // The measured extensions are off by default and stay out of the run's identity.
    assert_eq!(train["overtake_reward"], 0.0);
    assert!(identity.get("overtake_reward").is_none(), "{identity}");
    assert_eq!(train["contact_penalty"], 0.0);
    assert!(identity.get("contact_penalty").is_none(), "{identity}");
    assert!(train["top_speed_range"].is_null(), "{train}");
    assert!(identity.get("top_speed_range").is_none(), "{identity}");
    assert_eq!(train["restart_together"], false);
    assert!(identity.get("restart_together").is_none(), "{identity}");
    assert!(train["respawn_ahead"].is_null(), "{train}");
    assert!(identity.get("respawn_ahead").is_none(), "{identity}");
    assert!(train["rewind_s"].is_null(), "{train}");
    assert!(identity.get("rewind_s").is_none(), "{identity}");
    for key in [
        "traffic_friction",
        "lidar_beams",
        "start_practice",
        "opponent_observation",
    ] {
        assert!(identity.get(key).is_none(), "{key}: {identity}");
    }
    // The steering feedback and the yaw rate are observed by default, and the run says so.
    assert_eq!(identity["feedback_observation"], true);
    assert_eq!(train["feedback_observation"], true);
    // So are the seven throttle levels, which `race` reads back (a run without the key chose
    // among the paper's three).
    let seven = serde_json::json!([0.1, 0.15, 0.2, 0.25, 0.3, 0.5, 1.0]);
    assert_eq!(identity["throttle_levels"], seven);
    assert_eq!(train["throttle_levels"], seven);
    assert!(train["traffic_friction"].is_null(), "{train}");
    assert_eq!(train["lidar_beams"], 27);
    assert_eq!(train["start_practice"], 0);
    assert_eq!(train["opponent_observation"], false);
    // `choose-pair` above chose again, the same pair in a time of its own.
    let mut written = json_file(&run.join("train.json"));
    assert!(written["pair_selection_s"].as_f64().is_some(), "{written}");
    written["pair_selection_s"] = train["pair_selection_s"].clone();
    assert_eq!(written, train);
    for car in 0..2 {
        let policy = Policy::load(run.join(format!("policy_car{car}.json"))).unwrap();
        assert_eq!(policy.obs_dim(), 30);
        let csv = std::fs::read_to_string(run.join(format!("metrics_car{car}.csv"))).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], av_examples::CSV_HEADER);
        assert_eq!(lines.len(), 3, "one row per update");
        // BC, GAIL and curiosity all report: their columns are filled.
        let header: Vec<&str> = lines[0].split(',').collect();
        let row: Vec<&str> = lines[1].split(',').collect();
        for column in ["bc_loss", "gail_reward", "curiosity_reward"] {
            let k = header.iter().position(|h| *h == column).unwrap();
            assert!(row[k].parse::<f64>().unwrap().is_finite(), "{column}");
        }
    }

    assert!(run.join("training.png").is_file());
    for car in 0..2 {
        let events = std::fs::read_dir(run.join(format!("car{car}")))
            .unwrap()
            .count();
        assert_eq!(events, 1, "one TensorBoard event file per car");
        assert!(run.join(format!("checkpoint_car{car}.ckpt")).is_file());
    }
    // A finished run resumes as a no-op with the same copies, and refuses other settings.
    let resumed = resume_in(&run, "2");
    assert_eq!(resumed["resumed_at"], 2048);
    // The validation interval is the run's, not the default.
    assert_eq!(train["select_every"], 1024);
    assert_eq!(resumed["select_every"], 1024);
    fails_cleanly(&["train", "--resume", "--out", s(&run)], "cannot resume");
    fails_cleanly(
        &["train", "--resume", "--steps", "5", "--out", s(&run)],
        "drop any of `--steps`",
    );
    fails_cleanly(
        &["train", "--resume", "--select-every", "5", "--out", s(&run)],
        "`--select-every`",
    );

    // A run whose identity names no throttle levels chose among the paper's three: `race`
    // reads it so, and refuses these seven-level policies.
    let identity_file = run.join("run.json");
    let mut paper_levels = json_file(&identity_file);
    paper_levels
        .as_object_mut()
        .unwrap()
        .remove("throttle_levels");
    let saved = std::fs::read(&identity_file).unwrap();
    std::fs::write(&identity_file, paper_levels.to_string()).unwrap();
    fails_cleanly(
        &[
            "race",
            "--laps",
            "1",
            "--policies",
            s(&run),
            "--out",
            s(&run),
        ],
        "action branches [7, 3], a racing car gives 30 and takes [3, 3]",
    );
    std::fs::write(&identity_file, saved).unwrap();
    let race = race_in(&run, "2", &["--snapshots"]);
    assert_eq!(json_file(&run.join("race.json")), race);
    assert_eq!(race["mode"], "head-to-head");
    assert_eq!(race["cars"].as_array().unwrap().len(), 2);
    for key in ["overtakes", "leader_changes", "collisions", "winner"] {
        assert!(race["race"].get(key).is_some(), "{key}");
    }
    // The race's collision log is the cars' logs merged in time order.
    let mut merged: Vec<(f64, String)> = Vec::new();
    for (car, record) in race["cars"].as_array().unwrap().iter().enumerate() {
        for c in record["collisions"]["log"].as_array().unwrap() {
            merged.push((c["time_s"].as_f64().unwrap(), format!("car{car}")));
        }
    }
    merged.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let logged: Vec<(f64, String)> = race["race"]["collision_log"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            (
                c["time_s"].as_f64().unwrap(),
                c["car"].as_str().unwrap().to_owned(),
            )
        })
        .collect();
    assert_eq!(logged, merged);
    for car in race["cars"].as_array().unwrap() {
        let laps = car["laps_completed"].as_u64().unwrap();
        assert!(laps <= 2);
        assert_eq!(car["lap_times_s"].as_array().unwrap().len() as u64, laps);
        assert!(car["collisions"]["wall"].is_u64() && car["collisions"]["opponent"].is_u64());
    }
    // Car 1 starts one grid slot (1 m of race distance) behind car 0: it follows closely at once.
    let following = &race["cars"][1]["following"];
    let closest = following["closest_gap_m"].as_f64().unwrap();
    assert!(closest > 0.0 && closest < 1.5, "{following}");
    // Time close behind is counted exactly when the gap was under 1 m (rounded to the mm).
    if (closest - 1.0).abs() > 1e-3 {
        let close = following["close_behind_s"].as_f64().unwrap();
        assert_eq!(close > 0.0, closest < 1.0, "{following}");
    }
    assert_eq!(race["actions"], "greedy");
    assert_eq!(race["policies"], "best validated");
    // Snapshots: three frames of the first overtake, or none and a message saying why.
    let shots = &race["snapshots"];
    let files = shots["files"].as_array().unwrap();
    if race["race"]["overtakes"] == 0 {
        assert!(files.is_empty() && shots["message"].is_string(), "{shots}");
    } else {
        assert_eq!(files.len(), 3, "{shots}");
        for f in files {
            assert!(Path::new(f.as_str().unwrap()).is_file());
        }
    }
    // The baseline laps Porto cleanly: three laps of about 11 s (a 31 m lap at the
    // friction-limited profile; av-marl's pure-pursuit test); the tuned one is no slower, and
    // the discretised driver laps cleanly too.
    let baseline = &race["baseline"];
    assert_eq!(baseline["lap_times_s"].as_array().unwrap().len(), 3);
    assert_eq!(baseline["collisions"], 0);
    let best = baseline["best_lap_s"].as_f64().unwrap();
    assert!(best > 5.0 && best < 15.0, "{best}");
    assert!(baseline["tuned"]["best_lap_s"].as_f64().unwrap() <= best);
    let discretised = &baseline["discretised"];
    assert_eq!(discretised["throttle_levels"], seven);
    assert_eq!(discretised["lap_times_s"].as_array().unwrap().len(), 3);
    assert_eq!(discretised["collisions"], 0);
    for car in race["cars"].as_array().unwrap() {
        assert!(car["vs"].get("best_lap_vs_tuned_baseline").is_some());
    }

    assert_eq!(race["race"]["pole"], "car0");
    // The reversed grid: car 1 on pole, the same cars listed in car order.
    let reversed = race_in(&run, "1", &["--pole", "1"]);
    assert_eq!(reversed["race"]["pole"], "car1");
    // Listed by car; each car's slot is the environment's.
    for (car, value) in reversed["cars"].as_array().unwrap().iter().enumerate() {
        assert_eq!(value["car"], car);
        assert_eq!(value["grid_slot"], 1 - car);
    }
    fails_cleanly(
        &["race", "--pole", "2", "--policies", s(&run)],
        "pole: a car index below 2, got 2",
    );
    fails_cleanly(
        &["race", "--solo", "--pole", "1", "--policies", s(&run)],
        "drop `--solo`",
    );
    fails_cleanly(
        &["race", "--solo", "--snapshots", "--policies", s(&run)],
        "drop `--solo`",
    );
    // A series of sampled races: one summary per race and the totals over all of them.
    let series = race_in(&run, "1", &["--sample", "--races", "3", "--seed", "7"]);
    assert_eq!(json_file(&run.join("races.json")), series);
    assert_eq!(series["mode"], "head-to-head series");
    let rows = series["races"].as_array().unwrap();
    assert_eq!(
        rows.iter()
            .map(|r| r["seed"].as_u64().unwrap())
            .collect::<Vec<_>>(),
        [7, 8, 9]
    );
    let totals = &series["series"];
    for key in [
        "collisions",
        "wall_collisions",
        "opponent_collisions",
        "laps_driven",
        "overtakes",
    ] {
        let sum: u64 = rows.iter().map(|r| r[key].as_u64().unwrap()).sum();
        assert_eq!(totals[key], sum, "{key}");
    }
    for row in rows {
        let log = row["collision_log"].as_array().unwrap();
        assert_eq!(log.len() as u64, row["collisions"].as_u64().unwrap());
        let walls = log.iter().filter(|c| c["with"] == "wall").count() as u64;
        assert_eq!(row["wall_collisions"].as_u64().unwrap(), walls);
        assert_eq!(
            row["opponent_collisions"].as_u64().unwrap() + walls,
            log.len() as u64
        );
    }
    // The 95 % intervals are those of the series' races (the functions' own properties are unit
    // tested), the bootstrap seeded by the series' first seed, to 4 decimals; null where there
    // is none (the tiny budget's cars may complete no lap).
    let count = |r: &serde_json::Value, key: &str| r[key].as_u64().unwrap() as usize;
    let per_race: Vec<(usize, usize)> = rows
        .iter()
        .map(|r| (count(r, "collisions"), count(r, "laps_driven")))
        .collect();
    let four =
        |interval: Option<[f64; 2]>| serde_json::json!(interval.map(|b| b.map(four_decimals)));
    assert_eq!(
        totals["collisions_per_lap_95"],
        four(collisions_per_lap_interval(&per_race, 7))
    );
    let passed = rows.iter().filter(|r| count(r, "overtakes") > 0).count();
    assert_eq!(
        totals["races_with_an_overtake_95"],
        four(wilson_interval(passed, 3))
    );
    assert!(totals["races_with_an_overtake_95"].is_array(), "{totals}");
    let meeting = rows.iter().filter(|r| r["meets_target"] == true).count();
    assert_eq!(totals["races_meeting_target"], meeting);
    assert_eq!(
        totals["races_meeting_target_95"],
        four(wilson_interval(meeting, 3))
    );
    // Each race of the series is the single race of its seed.
    let single = race_in(&run, "1", &["--sample", "--seed", "8"]);
    for key in [
        "collisions",
        "collisions_per_lap",
        "overtakes",
        "winner",
        "meets_target",
    ] {
        assert_eq!(rows[1][key], single["race"][key], "{key}");
    }
    for car in 0..2 {
        let won = rows
            .iter()
            .filter(|r| r["winner"] == format!("car{car}"))
            .count();
        assert_eq!(totals["wins"][car], won as u64, "car {car}");
    }
    fails_cleanly(
        &["race", "--races", "3", "--policies", s(&run)],
        "add `--sample`",
    );
    fails_cleanly(
        &[
            "race",
            "--sample",
            "--races",
            "3",
            "--snapshots",
            "--policies",
            s(&run),
        ],
        "drop `--solo` and `--snapshots`",
    );
    fails_cleanly(
        &["race", "--races", "0", "--policies", s(&run)],
        "`--races` must be at least 1",
    );
    let solo = race_in(&run, "1", &["--solo", "--sample", "--final"]);
    assert_eq!(json_file(&run.join("solo.json")), solo);
    assert_eq!(solo["mode"], "solo");
    assert_eq!(solo["actions"], "sampled");
    assert_eq!(solo["policies"], "final");
    for car in solo["cars"].as_array().unwrap() {
        assert!(car["clean"].is_boolean());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn train_records_its_own_demonstrations() {
    let dir = temp_dir("auto_demos");
    let train = ok(&racing(&[
        "train",
        "--steps",
        "1024",
        "--envs",
        "1",
        "--shuffle-grid",
        "false",
        "--overtake-reward",
        "0.5",
        "--top-speed-range",
        "3.5,6",
        "--restart-together",
        "--respawn-ahead",
        "1.5,4",
        "--seed",
        "1",
        "--demo-friction",
        "0.33,0.35",
        "--throttle-levels",
        "0.1,0.5,1",
        "--out",
        s(&dir),
    ]));
    assert_eq!(train["updates_per_car"], 1);
    assert_eq!(train["shuffle_grid"], false);
    assert_eq!(train["overtake_reward"], 0.5);
    let identity = json_file(&dir.join("run.json"));
    assert!(identity.get("shuffle_grid").is_none(), "{identity}");
    assert_eq!(identity["overtake_reward"], 0.5);
    assert_eq!(train["top_speed_range"], serde_json::json!([3.5, 6.0]));
    assert_eq!(identity["top_speed_range"], serde_json::json!([3.5, 6.0]));
    assert_eq!(train["restart_together"], true);
    assert_eq!(identity["restart_together"], true);
    assert_eq!(train["respawn_ahead"], serde_json::json!([1.5, 4.0]));
    assert_eq!(identity["respawn_ahead"], serde_json::json!([1.5, 4.0]));
    assert_eq!(identity["demo_friction"], serde_json::json!([0.33, 0.35]));
    assert_eq!(train["demo_friction"], serde_json::json!([0.33, 0.35]));
    // The paper's throttle levels stay out of the identity, as in a run from before the key.
    let paper_levels = serde_json::json!([0.1, 0.5, 1.0]);
    assert!(identity.get("throttle_levels").is_none(), "{identity}");
    assert_eq!(train["throttle_levels"], paper_levels);
    let recorded = json_file(&dir.join("demos/demos.json"));
    // A golden value: seed 1's driver crashes twice in car 0's session (noise on the steering),
    // measured with this driver and vehicle model and the paper's throttle levels (with
    // `train`'s seven it crashed in none of 160 laps, seeds 0-15). Those laps are driven again
    // and the crashes are not in the recording.
    assert_eq!(recorded["cars"][0]["collisions"], 2);
    assert!(recorded["cars"][0]["discarded_steps"].as_u64().unwrap() > 0);
    for car in 0..2 {
        assert_eq!(recorded["cars"][car]["friction"], [0.33, 0.35][car]);
        let d = Demonstrations::load(dir.join(format!("demos/demos_car{car}.json"))).unwrap();
        // Five laps of about 11.5 s at 50 decisions per second.
        assert!(d.len() > 5 * 450, "{}", d.len());
        assert_eq!(d.dones().iter().filter(|&&x| x).count(), 5);
        // No step of a crash: the collision reward (−1 or worse) never shows.
        assert!(d.rewards().iter().all(|&r| r > -0.5), "car {car}");
    }
    // The run resumes with the friction its identity recorded (a no-op: it is finished), and
    // refuses a new one.
    let resumed = resume_in(&dir, "1");
    assert_eq!(resumed["resumed_at"], 1024);
    assert_eq!(resumed["throttle_levels"], paper_levels);
    assert_eq!(resumed["demo_friction"], serde_json::Value::Null);
    fails_cleanly(
        &[
            "train",
            "--resume",
            "--demo-friction",
            "0.4",
            "--out",
            s(&dir),
        ],
        ", `--demo-friction`",
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Training with scripted traffic of two paces in its copies, start practice in one of them, a
/// finer LIDAR, the opponent observation, which GAIL does not see, and no feedback inputs: `race`
/// and `--resume` read the LIDAR and the observations back from the run (the policies' inputs
/// would not fit otherwise) and `race` races two cars, without the traffic.
#[test]
fn train_with_traffic_and_more_beams_then_race() {
    let dir = temp_dir("traffic");
    let train = ok(&racing(&[
        "train",
        "--steps",
        "1024",
        "--envs",
        "2",
        "--select-every",
        "0",
        "--respawn-ahead",
        "1.5,4",
        "--traffic",
        "0.2,0.3",
        "--lidar-beams",
        "9",
        "--start-practice",
        "1",
        "--opponent-observation",
        "--feedback-observation",
        "false",
        "--steer-levels",
        "5",
        "--throttle-levels",
        "0.1,0.2,0.5,1",
        "--lidar-noise",
        "0.02",
        "--rewind",
        "1.5",
        "--contact-penalty",
        "5",
        "--out",
        s(&dir),
    ]));
    let identity = json_file(&dir.join("run.json"));
    assert_eq!(train["contact_penalty"], 5.0);
    assert_eq!(identity["contact_penalty"], 5.0);
    assert_eq!(train["traffic_friction"], serde_json::json!([0.2, 0.3]));
    assert_eq!(train["rewind_s"], 1.5);
    assert_eq!(identity["rewind_s"], 1.5);
    assert_eq!(train["lidar_noise_std"], 0.02);
    // The demonstrations `train` recorded read the same noisy LIDAR.
    assert_eq!(
        json_file(&dir.join("demos").join("demos.json"))["lidar_noise_std"],
        0.02
    );
    assert_eq!(train["start_practice"], 1);
    assert_eq!(train["lidar_beams"], 9);
    assert_eq!(identity["traffic_friction"], serde_json::json!([0.2, 0.3]));
    assert_eq!(identity["lidar_beams"], 9);
    assert_eq!(identity["start_practice"], 1);
    assert_eq!(identity["opponent_observation"], true);
    assert_eq!(train["opponent_observation"], true);
    assert_eq!(identity["steer_levels"], 5);
    assert_eq!(train["steer_levels"], 5);
    let levels = serde_json::json!([0.1, 0.2, 0.5, 1.0]);
    assert_eq!(identity["throttle_levels"], levels);
    assert_eq!(train["throttle_levels"], levels);
    assert_eq!(
        json_file(&dir.join("demos").join("demos.json"))["throttle_levels"],
        levels
    );
    assert_eq!(identity["lidar_noise_std"], 0.02);
    // The paper's observation without the feedback inputs: absent from the identity, which is
    // how a run from before them reads back.
    assert!(identity.get("feedback_observation").is_none(), "{identity}");
    assert_eq!(train["feedback_observation"], false);
    let policy = Policy::load(dir.join("policy_car0.json")).unwrap();
    assert_eq!(policy.obs_dim(), 1 + 9 + 4);
    assert_eq!(policy.branches().sizes(), [4, 5]);
    // The demonstrations are driven alone: GAIL's discriminator must not see the opponent inputs.
    let (trainer, _) = Trainer::load_checkpoint(dir.join("checkpoint_car1.ckpt")).unwrap();
    assert_eq!(trainer.gail().unwrap().observed_inputs(), 1 + 9);
    // With the paper's 27 beams, without the opponent's four inputs, or with the paper's three
    // steer levels, the policies would be refused.
    let race = race_in(&dir, "1", &[]);
    assert!(race["race"]["laps_driven"].as_u64().is_some(), "{race}");
    // Two cars race, without the training's scripted third car, each from its grid slot.
    assert_eq!(race["mode"], "head-to-head");
    let cars = race["cars"].as_array().unwrap();
    assert_eq!(cars.len(), 2, "{race}");
    let mut slots = Vec::new();
    for (car, value) in cars.iter().enumerate() {
        assert_eq!(value["car"], car);
        assert!(value["collisions"]["total"].is_u64(), "{value}");
        slots.push(value["grid_slot"].as_u64().unwrap());
    }
    slots.sort_unstable();
    assert_eq!(slots, [0, 1], "{race}");
    // The run resumes (a no-op: it is finished) with every setting its identity recorded: the
    // checkpoints hold 14-input policies for copies of three cars, without the feedback inputs
    // that `train` observes by default.
    let resumed = resume_in(&dir, "2");
    assert_eq!(resumed["resumed_at"], 1024);
    for key in [
        "traffic_friction",
        "lidar_beams",
        "start_practice",
        "opponent_observation",
        "feedback_observation",
        "steer_levels",
        "throttle_levels",
        "lidar_noise_std",
        "respawn_ahead",
        "rewind_s",
        "contact_penalty",
    ] {
        assert_eq!(resumed[key], train[key], "{key}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn help_on_any_subcommand_prints_the_usage_and_runs_nothing() {
    for args in [
        &["--help"][..],
        &["help"],
        &["train", "--help"],
        &["race", "--solo", "-h"],
        &["record-demos", "--out", "/nonexistent/out", "--help"],
    ] {
        let output = racing(args);
        let stdout = String::from_utf8_lossy(&output.stdout);
        assert_eq!(output.status.code(), Some(0), "{args:?}");
        assert!(stdout.starts_with("usage:"), "{args:?}: {stdout}");
        assert!(stdout.contains("racing train"), "{args:?}: {stdout}");
    }
    assert!(!std::path::Path::new("/nonexistent/out").exists());
}

#[test]
fn bad_input_is_a_clear_error_with_exit_code_2() {
    let dir = temp_dir("errors");
    fails_cleanly(&["drive"], "unknown command `drive`");
    fails_cleanly(&["train", "--stepz", "5"], "unknown option `--stepz`");
    fails_cleanly(&["train", "--steps", "many"], "`--steps` expects a number");
    fails_cleanly(&["race", "--laps", "0"], "at least 1");
    fails_cleanly(&["export"], "needs `--policy FILE`");
    fails_cleanly(
        &["export", "--policy", "/nonexistent/policy_car0.json"],
        "/nonexistent/policy_car0.json",
    );

    fails_cleanly(
        &["record-demos", "--track", "/nonexistent/track"],
        "no such file or folder",
    );
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    fails_cleanly(&["record-demos", "--track", s(&empty)], "holds no map YAML");
    // Every case that gets as far as creating its output folder writes into the scratch folder,
    // never into the source tree.
    let out = dir.join("out");
    fails_cleanly(
        &["race", "--policies", s(&empty), "--out", s(&out)],
        "policy_car0.json",
    );
    fails_cleanly(
        &["train", "--demos", s(&empty), "--out", s(&out)],
        "demos_car0.json",
    );
    fails_cleanly(
        &["train", "--speed-observation", "gps", "--out", s(&out)],
        "takes `true` or `encoder`",
    );
    fails_cleanly(
        &["train", "--collision-penalty", "-1", "--out", s(&out)],
        "non-negative",
    );
    fails_cleanly(
        &["train", "--overtake-reward", "-1", "--out", s(&out)],
        "`--overtake-reward` must be a non-negative number",
    );
    fails_cleanly(
        &["train", "--contact-penalty", "nan", "--out", s(&out)],
        "`--contact-penalty` must be a non-negative number",
    );
    fails_cleanly(
        &["record-demos", "--demo-friction", "0", "--out", s(&out)],
        "`--demo-friction` takes one friction for every car or 2",
    );
    fails_cleanly(
        &["train", "--demo-friction", "0.3,0.3,0.3", "--out", s(&out)],
        "`--demo-friction` takes one friction for every car or 2",
    );
    fails_cleanly(
        &["train", "--demos", s(&empty), "--demo-friction", "0.4"],
        "does not apply to the recorded ones of `--demos`",
    );
    fails_cleanly(
        &["train", "--top-speed-range", "6", "--out", s(&out)],
        "takes LOW,HIGH in m/s",
    );
    fails_cleanly(
        &["train", "--top-speed-range", "6,3", "--out", s(&out)],
        "top_speed_range: needs 0 < low <= high",
    );
    // Demonstrations seen through the default 30 inputs do not fit policies with more.
    let demos = dir.join("demos");
    ok(&racing(&[
        "record-demos",
        "--laps",
        "1",
        "--out",
        s(&demos),
    ]));
    for (flags, inputs) in [
        (&["--lidar-beams", "81"][..], 1 + 81 + 2),
        (&["--opponent-observation"][..], 1 + 27 + 2 + 4),
    ] {
        let mut args = vec![
            "train",
            "--demos",
            s(&demos),
            "--steps",
            "1024",
            "--out",
            s(&out),
        ];
        args.extend_from_slice(flags);
        fails_cleanly(
            &args,
            &format!(
                "demonstrations have obs_dim 30 and branches [7, 3], the trainer {inputs} and \
                 [7, 3] (`--lidar-beams`, `--opponent-observation` and \
                 `--feedback-observation` change the policies' inputs, `--steer-levels` and \
                 `--throttle-levels` their actions: drop `--demos`"
            ),
        );
    }
    // Demonstrations read through other observations of the same width are refused too: the
    // encoders' speed (what `record-demos` recorded before it followed `train`'s defaults), or
    // the paper's observation without the feedback inputs.
    for flags in [
        &["--speed-observation", "encoder"][..],
        &["--feedback-observation", "false"][..],
        &["--steer-levels", "5"][..],
        &["--throttle-levels", "0.1,0.3,0.5,1"][..],
        &["--lidar-noise", "0.02"][..],
    ] {
        let mut args = vec!["train", "--demos", s(&demos), "--out", s(&out)];
        args.extend_from_slice(flags);
        fails_cleanly(&args, "were recorded observing");
    }
    let encoder_demos = dir.join("encoder_demos");
    ok(&racing(&[
        "record-demos",
        "--laps",
        "1",
        "--speed-observation",
        "encoder",
        "--feedback-observation",
        "false",
        "--out",
        s(&encoder_demos),
    ]));
    let recorded = json_file(&encoder_demos.join("demos.json"));
    assert_eq!(recorded["speed_observation"], "encoder");
    assert_eq!(recorded["feedback_observation"], false);
    fails_cleanly(
        &["train", "--demos", s(&encoder_demos), "--out", s(&out)],
        "were recorded observing",
    );
    // With the observations they were recorded with, they train.
    let matched = dir.join("matched");
    let with_encoder_demos = [
        "train",
        "--demos",
        s(&encoder_demos),
        "--speed-observation",
        "encoder",
        "--feedback-observation",
        "false",
    ];
    let mut args = with_encoder_demos.to_vec();
    args.extend(["--steps", "1024", "--envs", "2", "--select-every", "0"]);
    args.extend(["--out", s(&matched)]);
    let trained = ok(&racing(&args));
    assert_eq!(trained["feedback_observation"], false);
    assert_eq!(trained["speed_observation"], "encoder");
    // One from before the steer levels were recorded chose among three, and is checked as such.
    let mut three_levels = recorded.clone();
    three_levels.as_object_mut().unwrap().remove("steer_levels");
    three_levels
        .as_object_mut()
        .unwrap()
        .remove("throttle_levels");
    std::fs::write(encoder_demos.join("demos.json"), three_levels.to_string()).unwrap();
    // Each rule alone: the paper's throttle levels with five steer levels, then other throttle
    // levels with the paper's three steer levels.
    for flags in [
        ["--throttle-levels", "0.1,0.5,1", "--steer-levels", "5"],
        ["--throttle-levels", "0.1,0.3,0.5,1", "--steer-levels", "3"],
    ] {
        let mut args = with_encoder_demos.to_vec();
        args.extend(flags);
        args.extend(["--out", s(&out)]);
        fails_cleanly(&args, "were recorded observing");
    }
    // A `demos.json` from before the observations were recorded is not checked.
    let mut old = recorded;
    old.as_object_mut().unwrap().remove("speed_observation");
    old.as_object_mut().unwrap().remove("feedback_observation");
    std::fs::write(encoder_demos.join("demos.json"), old.to_string()).unwrap();
    fails_cleanly(
        &["train", "--demos", s(&encoder_demos), "--out", s(&out)],
        "demonstrations have obs_dim 28",
    );
    fails_cleanly(
        &["train", "--feedback-observation", "yes", "--out", s(&out)],
        "`--feedback-observation` takes `true` or `false`, got `yes`",
    );
    fails_cleanly(
        &["train", "--shuffle-grid", "--out", s(&out)],
        "`--shuffle-grid` needs a value",
    );
    fails_cleanly(
        &["train", "--shuffle-grid", "yes", "--out", s(&out)],
        "`--shuffle-grid` takes `true` or `false`, got `yes`",
    );
    fails_cleanly(
        &["train", "--start-practice", "9", "--out", s(&out)],
        "more copies than the 8 of `--envs`",
    );
    fails_cleanly(
        &["train", "--traffic", "0.2", "--out", s(&out)],
        "give both",
    );
    fails_cleanly(
        &["train", "--traffic", "0.3,0.2", "--out", s(&out)],
        "with LOW <= HIGH, got `0.3,0.2`",
    );
    fails_cleanly(
        &[
            "train",
            "--traffic",
            "0.2,0.3",
            "--respawn-ahead",
            "1.5,4",
            "--envs",
            "1",
            "--out",
            s(&out),
        ],
        "with one copy give one friction",
    );
    fails_cleanly(
        &["train", "--lidar-beams", "0", "--out", s(&out)],
        "lidar_beams: at least one beam",
    );
    fails_cleanly(
        &["record-demos", "--lidar-noise", "-0.01", "--out", s(&out)],
        "lidar_noise_std: a finite standard deviation >= 0 m, got -0.01",
    );
    fails_cleanly(
        &["race", "--lidar-noise", "0.02", "--out", s(&out)],
        "`--lidar-noise`",
    );
    for levels in ["4", "1"] {
        fails_cleanly(
            &["record-demos", "--steer-levels", levels, "--out", s(&out)],
            "steer_levels: an odd number from 3 to 101",
        );
    }
    for levels in ["0.5,0.1", "0.5", "0.1,1.5"] {
        fails_cleanly(
            &["train", "--throttle-levels", levels, "--out", s(&out)],
            "throttle_levels: 2 to 16 throttles in [0, 1], strictly increasing",
        );
    }
    fails_cleanly(
        &[
            "record-demos",
            "--throttle-levels",
            "0.1,fast",
            "--out",
            s(&out),
        ],
        "`--throttle-levels` takes throttles such as 0.1,0.5,1.0, got `0.1,fast`",
    );
    fails_cleanly(
        &["train", "--respawn-ahead", "2,x", "--out", s(&out)],
        "`--respawn-ahead` takes LOW,HIGH in m",
    );
    fails_cleanly(
        &["train", "--respawn-ahead", "2,40", "--out", s(&out)],
        "respawn_ahead: high 40 m is not below half a lap",
    );
    for seconds in ["0.01", "11"] {
        fails_cleanly(
            &["train", "--rewind", seconds, "--out", s(&out)],
            "rewind_s: needs one decision (0.02 s) <= seconds <= 10",
        );
    }
    fails_cleanly(
        &["train", "--rewind", "x", "--out", s(&out)],
        "`--rewind` expects a number, got `x`",
    );

    // A policy of the other study: the intersection's 14 observations and one steer branch.
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let spec = EnvSpec {
        obs_dim: 14,
        branches: ActionBranches::new(vec![3]).unwrap(),
        n_agents: 1,
    };
    let trainer = Trainer::new(PpoConfig::default(), spec, None, &mut rng).unwrap();
    let foreign = dir.join("foreign");
    std::fs::create_dir_all(&foreign).unwrap();
    for car in 0..2 {
        trainer
            .policy()
            .save(foreign.join(format!("policy_car{car}.json")))
            .unwrap();
    }
    fails_cleanly(
        &["race", "--policies", s(&foreign)],
        "is it an intersection policy, or one trained with other",
    );
    // An intersection run folder: one shared `policy.json`.
    let intersection_run = dir.join("intersection_run");
    std::fs::create_dir_all(&intersection_run).unwrap();
    trainer
        .policy()
        .save(intersection_run.join("policy.json"))
        .unwrap();
    fails_cleanly(
        &["race", "--policies", s(&intersection_run)],
        "is it an intersection run?",
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Update rows in the run's `metrics_car0.csv` (0 before the first update).
fn update_rows(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("metrics_car0.csv"))
        .map_or(0, |t| t.lines().count().saturating_sub(1))
}

/// Sends SIGINT to `child` once its run in `dir` has logged more than `rows` updates, and waits
/// for it. Polling the log instead of sleeping a fixed time keeps the test independent of the
/// machine's speed and load; a child that exits first is returned as it is.
fn interrupt_after_update(mut child: std::process::Child, dir: &Path, rows: usize) -> Output {
    while update_rows(dir) <= rows {
        if child.try_wait().unwrap().is_some() {
            return child.wait_with_output().unwrap();
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    child.wait_with_output().unwrap()
}

#[test]
fn ctrl_c_saves_checkpoints_and_resume_continues() {
    let dir = temp_dir("interrupt");
    let spawn = |extra: &[&str]| {
        let mut args = vec!["train", "--envs", "1", "--out", s(&dir)];
        args.extend_from_slice(extra);
        Command::new(env!("CARGO_BIN_EXE_racing"))
            .args(&args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let first = interrupt_after_update(spawn(&["--steps", "100000000"]), &dir, 0);
    let stdout = String::from_utf8_lossy(&first.stdout);
    assert!(first.status.success(), "{stdout}");
    assert!(stdout.contains("interrupted at"), "{stdout}");
    // The hint repeats what the run's identity checks (`--envs`) and drops what resume refuses.
    let hint = format!(
        "continue with `racing train --envs 1 --out {} --resume`",
        s(&dir)
    );
    assert!(stdout.contains(&hint), "{stdout}");
    let saved = Trainer::load_checkpoint(dir.join("checkpoint_car0.ckpt"))
        .unwrap()
        .0
        .steps();
    assert!(saved > 0);
    let logged = update_rows(&dir);
    let second = interrupt_after_update(spawn(&["--resume"]), &dir, logged);
    let stdout = String::from_utf8_lossy(&second.stdout);
    assert!(second.status.success(), "{stdout}");
    let resumed = Trainer::load_checkpoint(dir.join("checkpoint_car1.ckpt"))
        .unwrap()
        .0
        .steps();
    assert!(resumed > saved, "{resumed} after {saved}");
    let _ = std::fs::remove_dir_all(&dir);
}
