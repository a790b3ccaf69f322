//! Checkpoints of the full training state and inference-only policy files.
//!
//! # File format
//!
//! Both files are a one-line header followed by a JSON payload:
//!
//! ```text
//! av-ppo-checkpoint 1 9f3c2a1b44e0d7c5
//! {"trainer":{...},"rng":{...}}
//! ```
//!
//! The header names the kind (`av-ppo-checkpoint` or `av-ppo-policy`), the format version and the
//! FNV-1a 64-bit hash of the payload in hex, so a truncated or altered file is reported as
//! corrupted rather than half-loaded. A checkpoint holds the whole [`Trainer`] (networks, Adam
//! states, normaliser, GAIL/curiosity modules, demonstrations, the partly filled rollout buffer,
//! counters) and the caller's [`ChaCha8Rng`], so a resumed run continues bit for bit. Files are
//! written atomically: to `<path>.tmp`, flushed, then renamed over `<path>`.

use crate::policy::Policy;
use crate::trainer::{EnvSpec, Trainer};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// Header tag of a checkpoint file.
pub const CHECKPOINT_KIND: &str = "av-ppo-checkpoint";
/// Header tag of an exported policy file.
pub const POLICY_KIND: &str = "av-ppo-policy";
/// Format version written and read.
pub const FORMAT_VERSION: u32 = 1;

/// Why a checkpoint or policy file cannot be written or read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CheckpointError {
    /// Reading or writing failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is damaged: bad header, hash mismatch, invalid JSON or inconsistent contents.
    #[error("{path} is corrupted: {why}")]
    Corrupted {
        /// The file.
        path: String,
        /// What was found.
        why: String,
    },
    /// A different kind of file or an unknown version.
    #[error("{path}: expected `{expected}` version {FORMAT_VERSION}, found `{found}`")]
    WrongKind {
        /// The file.
        path: String,
        /// The kind expected.
        expected: &'static str,
        /// The header found.
        found: String,
    },
    /// A valid checkpoint for different agents than expected.
    #[error("{path} was saved for {found:?}, expected {expected:?}")]
    Mismatch {
        /// The file.
        path: String,
        /// The spec the caller expects.
        expected: Box<EnvSpec>,
        /// The spec in the file.
        found: Box<EnvSpec>,
    },
}

/// FNV-1a, 64 bits.
fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

pub use crate::files::write_atomic;

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.display().to_string(),
        source,
    }
}

fn write_framed<T: serde::Serialize>(
    path: &Path,
    kind: &str,
    value: &T,
) -> Result<(), CheckpointError> {
    let payload = serde_json::to_string(value).map_err(|e| CheckpointError::Corrupted {
        path: path.display().to_string(),
        why: format!("cannot serialise: {e}"),
    })?;
    let mut text = format!(
        "{kind} {FORMAT_VERSION} {:016x}\n",
        fnv1a(payload.as_bytes())
    );
    text.push_str(&payload);
    write_atomic(path, text.as_bytes()).map_err(io(path))
}

fn read_framed<T: serde::de::DeserializeOwned>(
    path: &Path,
    kind: &'static str,
) -> Result<T, CheckpointError> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    let p = path.display().to_string();
    let corrupted = |why: String| CheckpointError::Corrupted {
        path: p.clone(),
        why,
    };
    let newline = bytes
        .iter()
        .position(|&b| b == b'\n')
        .ok_or_else(|| corrupted("no header line".into()))?;
    let header = std::str::from_utf8(&bytes[..newline])
        .map_err(|_| corrupted("header is not text".into()))?;
    let mut parts = header.split(' ');
    let (k, v, h) = (parts.next(), parts.next(), parts.next());
    if k != Some(kind) || v != Some(&FORMAT_VERSION.to_string()) {
        return Err(CheckpointError::WrongKind {
            path: p,
            expected: kind,
            found: header.chars().take(64).collect(),
        });
    }
    let payload = &bytes[newline + 1..];
    let want = h
        .and_then(|h| u64::from_str_radix(h, 16).ok())
        .ok_or_else(|| corrupted("header has no hash".into()))?;
    let got = fnv1a(payload);
    if got != want {
        return Err(corrupted(format!(
            "payload hash {got:016x} differs from header {want:016x} (truncated or altered)"
        )));
    }
    serde_json::from_slice(payload).map_err(|e| corrupted(format!("invalid contents: {e}")))
}

#[derive(serde::Serialize)]
struct CheckpointRef<'a> {
    trainer: &'a Trainer,
    rng: &'a ChaCha8Rng,
}

#[derive(serde::Deserialize)]
struct CheckpointOwned {
    trainer: Trainer,
    rng: ChaCha8Rng,
}

impl Trainer {
    /// Saves the full training state and the run's generator atomically.
    ///
    /// # Errors
    /// [`CheckpointError::Io`] if the file cannot be written.
    pub fn save_checkpoint(
        &self,
        path: impl AsRef<Path>,
        rng: &ChaCha8Rng,
    ) -> Result<(), CheckpointError> {
        write_framed(
            path.as_ref(),
            CHECKPOINT_KIND,
            &CheckpointRef { trainer: self, rng },
        )
    }

    /// Loads a checkpoint written by [`Trainer::save_checkpoint`].
    ///
    /// # Errors
    /// [`CheckpointError`] for unreadable, corrupted or foreign files.
    pub fn load_checkpoint(
        path: impl AsRef<Path>,
    ) -> Result<(Trainer, ChaCha8Rng), CheckpointError> {
        let path = path.as_ref();
        let c: CheckpointOwned = read_framed(path, CHECKPOINT_KIND)?;
        c.trainer
            .check_consistent()
            .map_err(|why| CheckpointError::Corrupted {
                path: path.display().to_string(),
                why,
            })?;
        Ok((c.trainer, c.rng))
    }

    /// Loads a checkpoint and checks that it was saved for `spec`.
    ///
    /// # Errors
    /// As [`Trainer::load_checkpoint`], plus [`CheckpointError::Mismatch`].
    pub fn load_checkpoint_for(
        path: impl AsRef<Path>,
        spec: &EnvSpec,
    ) -> Result<(Trainer, ChaCha8Rng), CheckpointError> {
        let path = path.as_ref();
        let (t, rng) = Self::load_checkpoint(path)?;
        if t.spec() != spec {
            return Err(CheckpointError::Mismatch {
                path: path.display().to_string(),
                expected: Box::new(spec.clone()),
                found: Box::new(t.spec().clone()),
            });
        }
        Ok((t, rng))
    }

    /// Writes the current policy alone (normaliser, actor, heads) for deployment.
    ///
    /// # Errors
    /// [`CheckpointError::Io`] if the file cannot be written.
    pub fn export_policy(&self, path: impl AsRef<Path>) -> Result<(), CheckpointError> {
        self.policy().save(path)
    }
}

impl Policy {
    /// Saves this policy as an inference-only file.
    ///
    /// # Errors
    /// [`CheckpointError::Io`] if the file cannot be written.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), CheckpointError> {
        write_framed(path.as_ref(), POLICY_KIND, self)
    }

    /// Loads a policy file written by [`Policy::save`] or [`Trainer::export_policy`].
    ///
    /// # Errors
    /// [`CheckpointError`] for unreadable, corrupted or foreign files.
    pub fn load(path: impl AsRef<Path>) -> Result<Policy, CheckpointError> {
        // Deserialising checks the parts as `Policy::new` does.
        read_framed(path.as_ref(), POLICY_KIND)
    }
}
