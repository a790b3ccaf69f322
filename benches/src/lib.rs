//! Criterion benchmarks of the workspace's hot paths live in `benches/benches/`; run them with
//! `cargo bench -p av-benches`. This library only holds shared fixtures for them.
