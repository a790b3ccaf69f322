//! Shared helpers.

use std::path::PathBuf;

/// The f1tenth_racetracks maps, read from `../shared/tracks` beside the workspace (GPL-3.0: never
/// copied into this repository). `None` (with a message) if the folder is missing.
pub fn shared_tracks() -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/tracks");
    if dir.is_dir() {
        Some(dir)
    } else {
        println!(
            "skipping: {} not found (the GPL f1tenth_racetracks maps are not in this repository)",
            dir.display()
        );
        None
    }
}

/// The published f1tenth_racetracks tracks.
pub const TRACKS: [&str; 6] = [
    "Austin",
    "Catalunya",
    "Monza",
    "Oschersleben",
    "Silverstone",
    "Spielberg",
];
