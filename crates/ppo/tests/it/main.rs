//! The crate's integration tests (one binary, as the workspace's guide asks).

mod cartpole;
mod checkpoint;
mod imitation;
