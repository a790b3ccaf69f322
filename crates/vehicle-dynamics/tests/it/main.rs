//! Integration tests of the full model and the reduced models: physics oracles, invariants and a
//! golden trajectory. One binary, so the crate links once.

mod common;
mod golden;
mod invariants;
mod oracles;
mod reduced;
#[cfg(feature = "serde")]
mod serde_files;
