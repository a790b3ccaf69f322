//! Feature `serde`: the plain-data types round-trip through JSON.

use std::path::Path;

use av_scenario::{IntersectionConfig, MapMetadata, PORTO_YAML, StartGrid, Track, TrackOptions};

#[test]
fn plain_data_round_trips() {
    let meta = MapMetadata::parse(PORTO_YAML, Path::new("Porto.yaml")).unwrap();
    let back: MapMetadata = serde_json::from_str(&serde_json::to_string(&meta).unwrap()).unwrap();
    assert_eq!(back, meta);
    let config = IntersectionConfig::default();
    let back: IntersectionConfig =
        serde_json::from_str(&serde_json::to_string(&config).unwrap()).unwrap();
    assert_eq!(back, config);
    let options = TrackOptions::default();
    let back: TrackOptions =
        serde_json::from_str(&serde_json::to_string(&options).unwrap()).unwrap();
    assert_eq!(back, options);
    let grid = StartGrid::default();
    let back: StartGrid = serde_json::from_str(&serde_json::to_string(&grid).unwrap()).unwrap();
    assert_eq!(back, grid);
    let track = Track::porto().unwrap();
    let gates = track.checkpoints();
    let json = serde_json::to_string(gates).unwrap();
    // serde_json's default float parsing may differ in the last ulp.
    let back: av_scenario::Checkpoints = serde_json::from_str(&json).unwrap();
    assert_eq!(back.len(), gates.len());
    for (a, b) in back.gates().iter().zip(gates.gates()) {
        assert_eq!(a.name, b.name);
        assert!((a.s - b.s).abs() < 1e-12 && (a.left - b.left).norm() < 1e-12);
    }
}
