//! Checkpoints resume bit for bit; damaged or mismatched files are typed errors.

use crate::imitation::{K, expert_demos, small};
use av_ppo::checkpoint::CheckpointError;
use av_ppo::policy::Policy;
use av_ppo::{MatchEnv, PpoConfig, Runner, Trainer, VecEnv};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn setup(seed: u64) -> (Trainer, MatchEnv, Runner, ChaCha8Rng) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut config = small(PpoConfig::racing());
    config.reward_signals.gail.as_mut().unwrap().encoding_size = 16;
    config
        .reward_signals
        .curiosity
        .as_mut()
        .unwrap()
        .encoding_size = 16;
    config.network_settings.normalize = true;
    let mut env = MatchEnv::new(4, K, 16);
    let trainer = Trainer::new(config, env.spec(), Some(expert_demos(300, 3)), &mut rng).unwrap();
    let runner = Runner::new(&mut env, &mut rng).unwrap();
    (trainer, env, runner, rng)
}

/// A file path in a scratch folder of its own (per process and name); the folder is removed when
/// the guard drops.
struct TempFile(std::path::PathBuf);

impl std::ops::Deref for TempFile {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        &self.0
    }
}

impl AsRef<std::path::Path> for TempFile {
    fn as_ref(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        if let Some(dir) = self.0.parent() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

fn tmp(name: &str) -> TempFile {
    let dir = std::env::temp_dir().join(format!("av-ppo-test-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    TempFile(dir.join(name))
}

fn bits(t: &Trainer) -> Vec<u32> {
    let mut v: Vec<u32> = t
        .policy()
        .actor()
        .params()
        .iter()
        .map(|x| x.to_bits())
        .collect();
    v.extend(t.critic().params().iter().map(|x| x.to_bits()));
    v
}

#[test]
fn resumed_run_continues_bit_for_bit() {
    // Uninterrupted: 5 updates' worth of steps (saving mid-rollout at an odd step count).
    let (mut t, mut env, mut runner, mut rng) = setup(4);
    runner.run(&mut t, &mut env, 64 * 5, &mut rng).unwrap();
    let straight = bits(&t);

    let (mut t, mut env, mut runner, mut rng) = setup(4);
    runner.run(&mut t, &mut env, 64 * 2 + 17, &mut rng).unwrap();
    let path = tmp("resume.ckpt");
    t.save_checkpoint(&path, &rng).unwrap();
    drop(t);
    let (mut t, mut rng) = Trainer::load_checkpoint_for(&path, &env.spec()).unwrap();
    runner.run(&mut t, &mut env, 64 * 3 - 17, &mut rng).unwrap();
    assert_eq!(t.updates(), 5);
    assert_eq!(bits(&t), straight);
}

#[test]
fn damaged_and_mismatched_files_are_typed_errors() {
    let (mut t, mut env, mut runner, mut rng) = setup(5);
    runner.run(&mut t, &mut env, 70, &mut rng).unwrap();
    let path = tmp("damaged.ckpt");
    t.save_checkpoint(&path, &rng).unwrap();
    let good = std::fs::read(&path).unwrap();

    // One altered digit in the payload.
    let mut bad = good.clone();
    let pos = bad.iter().rposition(|b| b.is_ascii_digit()).unwrap();
    bad[pos] = if bad[pos] == b'1' { b'2' } else { b'1' };
    std::fs::write(&path, &bad).unwrap();
    assert!(matches!(
        Trainer::load_checkpoint(&path),
        Err(CheckpointError::Corrupted { .. })
    ));

    // Truncated.
    std::fs::write(&path, &good[..good.len() / 2]).unwrap();
    assert!(matches!(
        Trainer::load_checkpoint(&path),
        Err(CheckpointError::Corrupted { .. })
    ));

    // A policy file is not a checkpoint.
    let policy_path = tmp("policy.json");
    t.export_policy(&policy_path).unwrap();
    assert!(matches!(
        Trainer::load_checkpoint(&policy_path),
        Err(CheckpointError::WrongKind { .. })
    ));

    // Valid, but for other agents.
    std::fs::write(&path, &good).unwrap();
    let other = av_ppo::EnvSpec {
        n_agents: 3,
        ..env.spec()
    };
    assert!(matches!(
        Trainer::load_checkpoint_for(&path, &other),
        Err(CheckpointError::Mismatch { .. })
    ));
    assert!(Trainer::load_checkpoint_for(&path, &env.spec()).is_ok());
    assert!(matches!(
        Trainer::load_checkpoint(tmp("missing.ckpt")),
        Err(CheckpointError::Io { .. })
    ));
}

#[test]
fn exported_policy_acts_like_the_trainer() {
    let (mut t, mut env, mut runner, mut rng) = setup(6);
    runner.run(&mut t, &mut env, 64 * 2, &mut rng).unwrap();
    let path = tmp("export.policy");
    t.export_policy(&path).unwrap();
    let mut p = Policy::load(&path).unwrap();
    let mut obs = vec![0.0; 4 * K];
    env.reset(&mut obs, &mut rng).unwrap();
    let (mut a, mut b) = (vec![0; 4], vec![0; 4]);
    t.policy_mut().act_greedy(&obs, &mut a).unwrap();
    p.act_greedy(&obs, &mut b).unwrap();
    assert_eq!(a, b);
    let (mut r1, mut r2) = (ChaCha8Rng::seed_from_u64(1), ChaCha8Rng::seed_from_u64(1));
    t.policy_mut().act(&obs, &mut a, None, &mut r1).unwrap();
    p.act(&obs, &mut b, None, &mut r2).unwrap();
    assert_eq!(a, b);
}

/// FNV-1a, 64 bits: the checkpoint header's hash of its payload.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// An edit of a checkpoint's JSON payload.
type Edit = fn(&mut serde_json::Value);

/// A checkpoint edited by hand with its hash made right again still loads only if its contents
/// hang together: each edit below is refused as corrupted, naming what is wrong.
#[test]
fn a_rehashed_checkpoint_with_inconsistent_contents_is_refused() {
    let (mut t, mut env, mut runner, mut rng) = setup(6);
    runner.run(&mut t, &mut env, 70, &mut rng).unwrap();
    let path = tmp("edited.ckpt");
    t.save_checkpoint(&path, &rng).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let (header, payload) = text.split_once('\n').unwrap();
    let kind = header.rsplit_once(' ').unwrap().0.to_string();
    let saved: serde_json::Value = serde_json::from_str(payload).unwrap();
    let edits: [(Edit, &str); 5] = [
        (
            |v| v["trainer"]["config"]["hyperparameters"]["batch_size"] = 0.into(),
            "batch_size",
        ),
        (
            |v| {
                v["trainer"]["actor_opt"]["m"].as_array_mut().unwrap().pop();
                v["trainer"]["actor_opt"]["v"].as_array_mut().unwrap().pop();
            },
            // Both moments shortened alike: read back, then caught by the trainer's own check.
            "actor_opt has",
        ),
        // The buffers no longer fit the row count.
        (|v| v["trainer"]["rollout"]["rows"] = 0.into(), "expected 0"),
        (
            |v| {
                v["trainer"]["curiosity"]["optimizers"][1]["m"]
                    .as_array_mut()
                    .unwrap()
                    .pop();
            },
            "Adam's moments differ in length",
        ),
        // The encoder no longer reads the observations the module says it does.
        (
            |v| v["trainer"]["curiosity"]["obs_dim"] = 7.into(),
            "the curiosity encoder maps",
        ),
    ];
    for (edit, says) in edits {
        let mut v = saved.clone();
        edit(&mut v);
        let payload = serde_json::to_string(&v).unwrap();
        let file = format!("{kind} {:016x}\n{payload}", fnv1a(payload.as_bytes()));
        std::fs::write(&path, file).unwrap();
        match Trainer::load_checkpoint(&path) {
            Err(CheckpointError::Corrupted { why, .. }) => {
                assert!(why.contains(says), "{says}: {why}")
            }
            other => panic!("{says}: {:?}", other.map(|_| ())),
        }
    }
}
