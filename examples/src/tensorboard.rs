//! A TensorBoard event-file writer for scalar curves, with no dependency beyond `std`.
//!
//! TensorBoard reads a run folder's `events.out.tfevents.*` files: a sequence of TFRecords, each
//! holding one `tensorflow.Event` protocol-buffer message. This module writes exactly the subset a
//! scalar dashboard needs, hand-encoded, so that the examples do not pull in a protobuf stack or
//! the `tensorboard-rs` tree:
//!
//! - **TFRecord framing** ([`frame_record`]): `u64` payload length (little-endian), the masked
//!   CRC32C of those 8 bytes, the payload, the masked CRC32C of the payload. The mask is
//!   `((crc >> 15) | (crc << 17)) + 0xa282_ead8` (wrapping), as in TensorFlow's `crc32c::Mask`.
//! - **CRC32C** ([`crc32c`]): the Castagnoli polynomial (reflected `0x82F6_3B78`), table driven;
//!   `crc32c(b"123456789") == 0xE306_9283`.
//! - **Events**: the first record is `Event { wall_time, file_version: "brain.Event:2" }`; each
//!   scalar record is `Event { wall_time (1, double), step (2, int64), summary (5): Summary {
//!   value (1): Value { tag (1, string), simple_value (2, float) } } }`. Several scalars of one step
//!   share one event ([`EventWriter::add_scalars`]).
//!
//! [`EventWriter::add_update`] logs one PPO update under the tag names ML-Agents uses
//! (`Environment/Cumulative Reward`, `Policy/Entropy`, `Losses/Policy Loss`, ...), so TensorBoard
//! shows the same panels the paper's figures were cut from.
//!
//! ```no_run
//! # fn main() -> Result<(), av_examples::tensorboard::TensorBoardError> {
//! use av_examples::tensorboard::EventWriter;
//!
//! let mut writer = EventWriter::create(std::path::Path::new("runs/intersection"))?;
//! for step in 0..10_i64 {
//!     writer.add_scalar("Environment/Cumulative Reward", step * 1000, step as f64 * 0.1)?;
//! }
//! writer.flush()?; // then: tensorboard --logdir runs
//! # Ok(())
//! # }
//! ```

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use av_ppo::UpdateMetrics;

use crate::EpisodeWindow;

/// The `file_version` string of the first event; TensorBoard checks it to pick the format.
pub const FILE_VERSION: &str = "brain.Event:2";

/// Errors of the event writer.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TensorBoardError {
    /// The run folder or the event file could not be created.
    #[error("cannot create TensorBoard event file in {}: {source}", dir.display())]
    Create {
        /// The run folder.
        dir: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Writing or flushing the event file failed.
    #[error("cannot write TensorBoard event file {}: {source}", path.display())]
    Write {
        /// The event file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A scalar tag was empty (TensorBoard could not show it).
    #[error("empty TensorBoard tag")]
    EmptyTag,
}

/// Appends `events.out.tfevents.<unix_secs>.<hostname>` scalar events in a run folder.
///
/// Records are buffered; call [`flush`](Self::flush) after each update so that a running
/// TensorBoard sees them (dropping the writer flushes too, ignoring errors).
#[derive(Debug)]
pub struct EventWriter {
    file: BufWriter<File>,
    path: PathBuf,
    /// Reused encoding buffers, so that logging allocates nothing once warmed up.
    payload: Vec<u8>,
    scratch: Vec<u8>,
}

impl EventWriter {
    /// Creates `dir` (and its parents) if needed and a new event file in it, and writes the
    /// `file_version` event.
    ///
    /// The file name is `events.out.tfevents.<unix_secs>.<hostname>`; when a file of that name
    /// already exists (two writers in the same second, e.g. a quickly resumed run), `.1`, `.2`, ...
    /// is appended, which TensorBoard still picks up and reads in name order.
    pub fn create(dir: &Path) -> Result<Self, TensorBoardError> {
        let create_error = |source| TensorBoardError::Create {
            dir: dir.to_path_buf(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(create_error)?;
        let secs = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let base = format!("events.out.tfevents.{secs}.{}", hostname());
        let mut attempt = 0_u32;
        let (file, path) = loop {
            let name = if attempt == 0 {
                base.clone()
            } else {
                format!("{base}.{attempt}")
            };
            let path = dir.join(name);
            match OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(file) => break (file, path),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && attempt < 1000 => {
                    attempt += 1;
                }
                Err(e) => return Err(create_error(e)),
            }
        };
        let mut writer = Self {
            file: BufWriter::new(file),
            path,
            payload: Vec::with_capacity(256),
            scratch: Vec::with_capacity(128),
        };
        writer.payload.clear();
        encode_double(&mut writer.payload, 1, wall_time());
        encode_bytes(&mut writer.payload, 3, FILE_VERSION.as_bytes());
        writer.write_payload()?;
        writer.flush()?;
        Ok(writer)
    }

    /// The event file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes one scalar `value` (stored as `f32`, as TensorBoard does) under `tag` at `step`,
    /// stamped with the current wall-clock time. Non-finite values are written as they are;
    /// TensorBoard shows them as gaps.
    pub fn add_scalar(&mut self, tag: &str, step: i64, value: f64) -> Result<(), TensorBoardError> {
        self.add_scalars(step, &[(tag, value)])
    }

    /// Writes several scalars of one `step` as a single event.
    pub fn add_scalars(
        &mut self,
        step: i64,
        scalars: &[(&str, f64)],
    ) -> Result<(), TensorBoardError> {
        self.add_scalars_at(wall_time(), step, scalars)
    }

    /// Like [`add_scalars`](Self::add_scalars) with an explicit wall time, seconds since the
    /// Unix epoch (TensorBoard's "relative" and "wall" x-axes use it).
    pub fn add_scalars_at(
        &mut self,
        wall_time: f64,
        step: i64,
        scalars: &[(&str, f64)],
    ) -> Result<(), TensorBoardError> {
        if scalars.iter().any(|(tag, _)| tag.is_empty()) {
            return Err(TensorBoardError::EmptyTag);
        }
        self.payload.clear();
        encode_double(&mut self.payload, 1, wall_time);
        encode_varint_field(&mut self.payload, 2, step as u64);
        // The summary's length is needed before its bytes, so each value is encoded into
        // `scratch`, and the summary's total length is computed first.
        let summary_len: usize = scalars
            .iter()
            .map(|(tag, _)| {
                let value_len = value_message_len(tag);
                1 + varint_len(value_len as u64) + value_len
            })
            .sum();
        encode_key(&mut self.payload, 5, WIRE_LEN);
        encode_varint(&mut self.payload, summary_len as u64);
        for (tag, value) in scalars {
            self.scratch.clear();
            encode_bytes(&mut self.scratch, 1, tag.as_bytes());
            encode_key(&mut self.scratch, 2, WIRE_FIXED32);
            self.scratch
                .extend_from_slice(&(*value as f32).to_le_bytes());
            encode_key(&mut self.payload, 1, WIRE_LEN);
            encode_varint(&mut self.payload, self.scratch.len() as u64);
            self.payload.extend_from_slice(&self.scratch);
        }
        self.write_payload()
    }

    /// Writes one PPO update at `step = metrics.steps` under ML-Agents' tag names:
    /// `Environment/Cumulative Reward` and `Environment/Episode Length` (when episodes ended in
    /// `window`), `Environment/Success Rate` (when episodes report a `success` metric),
    /// `Policy/Entropy`, `Policy/Learning Rate`, `Policy/Beta`, `Policy/Epsilon`,
    /// `Policy/Extrinsic Reward`, `Policy/GAIL Reward`, `Policy/Curiosity Reward`,
    /// `Losses/Policy Loss`, `Losses/Value Loss`, `Losses/Pretraining Loss` (behavioural
    /// cloning), `Losses/GAIL Loss`, `Losses/Curiosity Forward Loss`,
    /// `Losses/Curiosity Inverse Loss`, `Policy/Approx KL`, `Policy/Clip Fraction`,
    /// `Policy/Explained Variance`; optional signals only when enabled.
    pub fn add_update(
        &mut self,
        metrics: &UpdateMetrics,
        window: &EpisodeWindow,
    ) -> Result<(), TensorBoardError> {
        let m = metrics;
        let mut scalars: Vec<(&str, f64)> = Vec::with_capacity(24);
        if let Some(r) = window.mean_return() {
            scalars.push(("Environment/Cumulative Reward", r));
        }
        if let Some(l) = window.mean_length() {
            scalars.push(("Environment/Episode Length", l));
        }
        if window.episodes > 0
            && let Some(s) = window.mean("success")
        {
            scalars.push(("Environment/Success Rate", s));
        }
        let f = f64::from;
        scalars.extend([
            ("Policy/Entropy", f(m.entropy)),
            ("Policy/Learning Rate", f(m.learning_rate)),
            ("Policy/Beta", f(m.beta)),
            ("Policy/Epsilon", f(m.epsilon)),
            ("Policy/Extrinsic Reward", f(m.extrinsic_reward)),
            ("Policy/Approx KL", f(m.approx_kl)),
            ("Policy/Clip Fraction", f(m.clip_fraction)),
            ("Policy/Explained Variance", f(m.explained_variance)),
            ("Losses/Policy Loss", f(m.policy_loss)),
            ("Losses/Value Loss", f(m.value_loss)),
        ]);
        if let Some(v) = m.gail_reward {
            scalars.push(("Policy/GAIL Reward", f(v)));
        }
        if let Some(v) = m.curiosity_reward {
            scalars.push(("Policy/Curiosity Reward", f(v)));
        }
        if let Some(v) = m.bc_loss {
            scalars.push(("Losses/Pretraining Loss", f(v)));
        }
        if let Some(g) = &m.gail {
            scalars.push(("Losses/GAIL Loss", f(g.loss)));
        }
        if let Some(c) = &m.curiosity {
            scalars.push(("Losses/Curiosity Forward Loss", f(c.forward_loss)));
            scalars.push(("Losses/Curiosity Inverse Loss", f(c.inverse_loss)));
        }
        let step = i64::try_from(m.steps).unwrap_or(i64::MAX);
        self.add_scalars(step, &scalars)
    }

    /// Writes buffered records to the file.
    pub fn flush(&mut self) -> Result<(), TensorBoardError> {
        let path = &self.path;
        self.file.flush().map_err(|source| TensorBoardError::Write {
            path: path.clone(),
            source,
        })
    }

    fn write_payload(&mut self) -> Result<(), TensorBoardError> {
        let header = record_header(&self.payload);
        let footer = masked_crc32c(&self.payload).to_le_bytes();
        let path = &self.path;
        let error = |source| TensorBoardError::Write {
            path: path.clone(),
            source,
        };
        self.file.write_all(&header).map_err(error)?;
        self.file.write_all(&self.payload).map_err(error)?;
        self.file.write_all(&footer).map_err(error)
    }
}

/// Frames `payload` as one TFRecord: length, masked CRC of the length, payload, masked CRC of
/// the payload.
pub fn frame_record(payload: &[u8]) -> Vec<u8> {
    let mut record = Vec::with_capacity(payload.len() + 16);
    record.extend_from_slice(&record_header(payload));
    record.extend_from_slice(payload);
    record.extend_from_slice(&masked_crc32c(payload).to_le_bytes());
    record
}

fn record_header(payload: &[u8]) -> [u8; 12] {
    let length = (payload.len() as u64).to_le_bytes();
    let mut header = [0_u8; 12];
    header[..8].copy_from_slice(&length);
    header[8..].copy_from_slice(&masked_crc32c(&length).to_le_bytes());
    header
}

/// The CRC32C (Castagnoli) lookup table, built at compile time from the reflected polynomial.
const CRC32C_TABLE: [u32; 256] = {
    let mut table = [0_u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = i as u32;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0x82F6_3B78
            } else {
                crc >> 1
            };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
};

/// CRC32C (Castagnoli, iSCSI) of `data`: initial value and final XOR `0xFFFF_FFFF`, reflected.
pub fn crc32c(data: &[u8]) -> u32 {
    let crc = data.iter().fold(!0_u32, |crc, &byte| {
        CRC32C_TABLE[((crc ^ u32::from(byte)) & 0xFF) as usize] ^ (crc >> 8)
    });
    !crc
}

/// TFRecord's masked CRC: `((crc >> 15) | (crc << 17)) + 0xa282_ead8` (wrapping), where `crc` is
/// [`crc32c`] of `data`. The mask keeps a CRC of data that itself contains CRCs well distributed.
pub fn masked_crc32c(data: &[u8]) -> u32 {
    crc32c(data).rotate_right(15).wrapping_add(0xa282_ead8)
}

const WIRE_VARINT: u8 = 0;
const WIRE_FIXED64: u8 = 1;
const WIRE_LEN: u8 = 2;
const WIRE_FIXED32: u8 = 5;

fn encode_varint(out: &mut Vec<u8>, mut value: u64) {
    while value >= 0x80 {
        out.push((value as u8 & 0x7F) | 0x80);
        value >>= 7;
    }
    out.push(value as u8);
}

fn varint_len(value: u64) -> usize {
    (64 - value.leading_zeros() as usize).max(1).div_ceil(7)
}

fn encode_key(out: &mut Vec<u8>, field: u32, wire_type: u8) {
    encode_varint(out, (u64::from(field) << 3) | u64::from(wire_type));
}

fn encode_varint_field(out: &mut Vec<u8>, field: u32, value: u64) {
    encode_key(out, field, WIRE_VARINT);
    encode_varint(out, value);
}

fn encode_double(out: &mut Vec<u8>, field: u32, value: f64) {
    encode_key(out, field, WIRE_FIXED64);
    out.extend_from_slice(&value.to_le_bytes());
}

fn encode_bytes(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    encode_key(out, field, WIRE_LEN);
    encode_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// Encoded length of `Value { tag, simple_value }`.
fn value_message_len(tag: &str) -> usize {
    1 + varint_len(tag.len() as u64) + tag.len() + 1 + 4
}

fn wall_time() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The machine's host name for the file name, restricted to characters safe in a file name.
fn hostname() -> String {
    let raw = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .or_else(|| std::env::var("COMPUTERNAME").ok())
        .unwrap_or_default();
    let name: String = raw
        .trim()
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
        .collect();
    if name.is_empty() {
        "localhost".to_owned()
    } else {
        name
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varint_lengths_match_encoding() {
        for value in [
            0_u64,
            1,
            127,
            128,
            300,
            16_383,
            16_384,
            u64::MAX,
            (-1_i64) as u64,
        ] {
            let mut out = Vec::new();
            encode_varint(&mut out, value);
            assert_eq!(out.len(), varint_len(value), "{value}");
        }
        let mut out = Vec::new();
        encode_varint(&mut out, 300);
        assert_eq!(out, [0xAC, 0x02]);
    }

    #[test]
    #[allow(clippy::manual_rotate, reason = "spelled as TensorFlow's crc32c::Mask")]
    fn masked_crc_matches_tensorflow_formula() {
        let crc = crc32c(b"abc");
        let expected = ((crc >> 15) | (crc << 17)).wrapping_add(0xa282_ead8);
        assert_eq!(masked_crc32c(b"abc"), expected);
    }

    #[test]
    fn hostname_is_file_name_safe() {
        let name = hostname();
        assert!(!name.is_empty());
        assert!(!name.contains('/'));
    }
}
