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

#[test]
fn saved_grids_and_gates_are_checked_as_they_are_read_back() {
    let grid =
        av_scenario::OccupancyGrid::from_values(2, 2, 0.1, [0.0; 3], vec![0, 100, -1, 0]).unwrap();
    let saved = serde_json::to_value(&grid).unwrap();
    let back: av_scenario::OccupancyGrid = serde_json::from_value(saved.clone()).unwrap();
    assert_eq!(back, grid);
    let read = |edit: fn(&mut serde_json::Value)| {
        let mut v = saved.clone();
        edit(&mut v);
        serde_json::from_value::<av_scenario::OccupancyGrid>(v)
            .unwrap_err()
            .to_string()
    };
    assert!(read(|v| v["width"] = 3.into()).contains("data"));
    assert!(read(|v| v["resolution"] = (-0.1).into()).contains("resolution"));
    assert!(read(|v| v["data"][0] = 101.into()).contains("101"));

    let track = Track::porto().unwrap();
    let mut gates = serde_json::to_value(track.checkpoints()).unwrap();
    gates["gates"] = serde_json::json!([]);
    let e = serde_json::from_value::<av_scenario::Checkpoints>(gates.clone()).unwrap_err();
    assert!(e.to_string().contains("checkpoint"), "{e}");
    let mut gates = serde_json::to_value(track.checkpoints()).unwrap();
    gates["lap_length"] = serde_json::json!(0.0);
    let e = serde_json::from_value::<av_scenario::Checkpoints>(gates).unwrap_err();
    assert!(e.to_string().contains("lap_length"), "{e}");
}

#[test]
fn a_saved_grid_frame_keeps_what_it_was_built_from_and_rebuilds_its_rotation() {
    let frame = av_scenario::GridFrame::new(40, 30, 0.05, [-1.0, 2.0, 0.5]);
    let saved = serde_json::to_value(frame).unwrap();
    assert_eq!(
        saved,
        serde_json::json!({"width": 40, "height": 30, "resolution": 0.05, "origin": [-1.0, 2.0, 0.5]})
    );
    // A frame saved with another yaw turns as that yaw says, not as the yaw it was first built with.
    let mut turned = saved;
    turned["origin"][2] = serde_json::json!(std::f64::consts::FRAC_PI_2);
    let back: av_scenario::GridFrame = serde_json::from_value(turned.clone()).unwrap();
    let corner = back.grid_to_world(1.0, 0.0);
    assert!(
        (corner.x - -1.0).abs() < 1e-12 && (corner.y - 2.05).abs() < 1e-12,
        "{corner}"
    );
    assert_eq!(back.origin(), [-1.0, 2.0, std::f64::consts::FRAC_PI_2]);
    // A frame saved before, with its rotation, loads with the rotation recomputed.
    let mut old = turned;
    old["cos"] = serde_json::json!(1.0);
    old["sin"] = serde_json::json!(0.0);
    let old: av_scenario::GridFrame = serde_json::from_value(old).unwrap();
    assert_eq!(old, back);
}
