//! Placeholder; replaced by the physics demo.
fn main() {}
