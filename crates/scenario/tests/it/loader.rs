//! Map loader: real files, the trinary interpretation, and malformed or corrupted files (errors,
//! never panics).

use std::path::{Path, PathBuf};

use av_scenario::{
    CellState, ColorHandling, LoadOptions, MapError, MapMetadata, MapProblem, OccupancyGrid,
    PORTO_PGM, PORTO_YAML, Track,
};
use proptest::prelude::*;

fn assets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/porto")
}

fn meta() -> MapMetadata {
    MapMetadata::parse(PORTO_YAML, Path::new("Porto.yaml")).unwrap()
}

fn load(bytes: &[u8]) -> Result<OccupancyGrid, MapError> {
    OccupancyGrid::from_image_bytes(&meta(), bytes, Path::new("x.img"), &LoadOptions::default())
}

fn png_bytes(
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut e = png::Encoder::new(&mut out, width, height);
        e.set_color(color);
        e.set_depth(depth);
        let mut w = e.write_header().unwrap();
        w.write_image_data(data).unwrap();
    }
    out
}

struct TempDir(PathBuf);
impl TempDir {
    fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("av-scenario-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&p).unwrap();
        Self(p)
    }
}
impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn loads_the_porto_files_from_disk_like_the_embedded_copy() {
    let from_disk = OccupancyGrid::load(assets().join("Porto.yaml")).unwrap();
    assert_eq!(from_disk, Track::porto_map().unwrap());
}

#[test]
fn pgm_p2_and_png_give_the_same_grid_as_p5() {
    let p5 = load(PORTO_PGM).unwrap();
    // The same pixels as P2 and as an 8-bit grayscale PNG.
    let pixels = &PORTO_PGM[PORTO_PGM.len() - 512 * 512..];
    let mut p2 = String::from("P2\n# converted\n512 512\n255\n");
    for row in pixels.chunks(512) {
        let line: Vec<String> = row.iter().map(u8::to_string).collect();
        p2.push_str(&line.join(" "));
        p2.push('\n');
    }
    assert_eq!(load(p2.as_bytes()).unwrap(), p5);
    let png = png_bytes(
        512,
        512,
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        pixels,
    );
    assert_eq!(load(&png).unwrap(), p5);
    // 16-bit: the high byte is kept.
    let wide: Vec<u8> = pixels.iter().flat_map(|&v| [v, 0x7f]).collect();
    let png16 = png_bytes(
        512,
        512,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &wide,
    );
    assert_eq!(load(&png16).unwrap(), p5);
}

#[test]
fn trinary_interpretation_and_row_order() {
    // Image rows top to bottom: [254, 0], [205, 128].
    let img = b"P5 2 2 255\n\xfe\x00\xcd\x80";
    let g = load(img).unwrap();
    // Row 0 of the grid is the image's bottom row.
    assert_eq!(g.state(0, 1), Some(CellState::Free));
    assert_eq!(g.state(1, 1), Some(CellState::Occupied));
    assert_eq!(g.state(0, 0), Some(CellState::Unknown));
    // 128: p = 127/255 = 0.498 < 0.65: unknown under Porto's thresholds.
    assert_eq!(g.state(1, 0), Some(CellState::Unknown));
    // Negated: black is free.
    let mut m = meta();
    m.negate = true;
    let n = OccupancyGrid::from_image_bytes(&m, img, Path::new("x.pgm"), &LoadOptions::default())
        .unwrap();
    assert_eq!(n.state(1, 1), Some(CellState::Free));
    assert_eq!(n.state(0, 1), Some(CellState::Occupied));
    // The origin is the lower-left corner of cell (0, 0).
    let f = g.frame();
    let c = f.cell_center(0, 0);
    assert!((c.x - (-12.824999 + 0.025)).abs() < 1e-9 && (c.y - (-12.824999 + 0.025)).abs() < 1e-9);
}

/// CRC-32 (ISO-HDLC), as PNG chunks carry it.
fn crc32(bytes: &[u8]) -> u32 {
    !bytes.iter().fold(!0u32, |crc, &b| {
        (0..8).fold(crc ^ u32::from(b), |c, _| {
            if c & 1 == 1 {
                (c >> 1) ^ 0xEDB8_8320
            } else {
                c >> 1
            }
        })
    })
}

fn chunk(kind: &[u8; 4], data: &[u8]) -> Vec<u8> {
    let mut out = (data.len() as u32).to_be_bytes().to_vec();
    let body: Vec<u8> = kind.iter().chain(data).copied().collect();
    out.extend(&body);
    out.extend(crc32(&body).to_be_bytes());
    out
}

#[test]
fn a_png_header_claiming_more_than_the_file_can_hold_is_refused_before_decoding() {
    // 16000 x 16000 grey pixels (256 MB decoded, under MAX_PIXELS) in a file of 66 bytes.
    let mut ihdr = 16000u32.to_be_bytes().to_vec();
    ihdr.extend(16000u32.to_be_bytes());
    ihdr.extend([8, 0, 0, 0, 0]);
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.extend(chunk(b"IHDR", &ihdr));
    png.extend(chunk(
        b"IDAT",
        &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
    ));
    png.extend(chunk(b"IEND", &[]));
    let e = load(&png).unwrap_err();
    assert_eq!(e.field, "IDAT", "{e}");
    assert!(
        matches!(e.problem, MapProblem::Truncated { expected, .. } if expected >= 16000 * 16000),
        "{e}"
    );
}

#[test]
fn metadata_built_in_code_is_checked_like_a_yaml_file() {
    let img = b"P5\n2 2\n255\n\x00\xff\x80\xfe";
    let bad = |edit: fn(&mut MapMetadata)| {
        let mut m = meta();
        edit(&mut m);
        OccupancyGrid::from_image_bytes(&m, img, Path::new("x.pgm"), &LoadOptions::default())
            .unwrap_err()
    };
    for (edit, field) in [
        (
            (|m| m.resolution = -0.05) as fn(&mut MapMetadata),
            "resolution",
        ),
        (|m| m.resolution = 0.0, "resolution"),
        (|m| m.resolution = f64::NAN, "resolution"),
        (|m| m.origin[2] = f64::INFINITY, "origin"),
        (|m| m.occupied_thresh = f64::NAN, "occupied_thresh"),
        (|m| m.free_thresh = -0.1, "free_thresh"),
        (|m| m.free_thresh = 0.9, "free_thresh"),
        (|m| m.image = PathBuf::new(), "image"),
    ] {
        let e = bad(edit);
        assert_eq!(e.field, field, "{e}");
        assert!(e.to_string().contains("x.pgm"), "{e}");
    }
}

#[test]
fn colour_is_averaged_like_map_server_or_rejected() {
    // RGB (254, 254, 254) and (0, 0, 255): averages 254 (free) and 85 (p = 0.667: occupied).
    let rgb = png_bytes(
        2,
        1,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &[254, 254, 254, 0, 0, 255],
    );
    let g = load(&rgb).unwrap();
    assert_eq!(g.state(0, 0), Some(CellState::Free));
    assert_eq!(g.state(1, 0), Some(CellState::Occupied));
    let strict = LoadOptions {
        color: ColorHandling::Reject,
    };
    let e =
        OccupancyGrid::from_image_bytes(&meta(), &rgb, Path::new("c.png"), &strict).unwrap_err();
    assert_eq!(e.field, "color type");
    assert!(e.to_string().contains("c.png"));
}

#[test]
fn missing_files_are_named() {
    let dir = TempDir::new("missing");
    let yaml = dir.0.join("m.yaml");
    let e = OccupancyGrid::load(&yaml).unwrap_err();
    assert_eq!(e.file, yaml);
    assert!(matches!(e.problem, MapProblem::Io(_)));
    std::fs::write(&yaml, PORTO_YAML).unwrap();
    let e = OccupancyGrid::load(&yaml).unwrap_err();
    assert_eq!(e.file, dir.0.join("Porto.pgm"));
    assert_eq!(e.field, "file");
    std::fs::write(dir.0.join("Porto.pgm"), &PORTO_PGM[..1000]).unwrap();
    let e = OccupancyGrid::load(&yaml).unwrap_err();
    assert_eq!(e.field, "pixels");
    assert!(matches!(e.problem, MapProblem::Truncated { .. }));
    std::fs::write(dir.0.join("Porto.pgm"), b"GIF89a").unwrap();
    let e = OccupancyGrid::load(&yaml).unwrap_err();
    assert!(matches!(e.problem, MapProblem::Unsupported(_)), "{e}");
}

#[test]
fn every_truncation_of_the_pgm_is_an_error() {
    for len in (0..PORTO_PGM.len())
        .step_by(997)
        .chain(PORTO_PGM.len() - 3..PORTO_PGM.len())
    {
        let e = load(&PORTO_PGM[..len]).unwrap_err();
        assert!(!e.field.is_empty());
    }
}

#[test]
fn every_truncation_of_a_png_is_an_error() {
    let pixels: Vec<u8> = (0..64 * 64).map(|i| (i * 7 % 256) as u8).collect();
    let png = png_bytes(
        64,
        64,
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        &pixels,
    );
    assert!(load(&png).is_ok());
    // The IEND chunk (last 12 bytes) is not needed to decode the pixels.
    for len in 0..png.len() - 12 {
        assert!(
            load(&png[..len]).is_err(),
            "truncated at {len} of {}",
            png.len()
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn corrupted_pgm_never_panics(pos in 0usize..200, byte in any::<u8>(), cut in 0usize..400) {
        let small = b"P5\n# c\n16 12\n255\n".iter().copied()
            .chain((0..16 * 12).map(|i| (i * 13 % 256) as u8)).collect::<Vec<u8>>();
        let mut b = small.clone();
        let p = pos % b.len();
        b[p] = byte;
        b.truncate(b.len().min(cut.max(1)));
        let _ = load(&b);
        // P2 as well.
        let mut t = b"P2 3 2 255 1 2 3 4 5 6".to_vec();
        let p = pos % t.len();
        t[p] = byte;
        let _ = load(&t);
    }

    #[test]
    fn corrupted_png_never_panics(pos in 0usize..2000, byte in any::<u8>(), cut in 0usize..4000) {
        let pixels: Vec<u8> = (0..40 * 30 * 3).map(|i| (i * 31 % 256) as u8).collect();
        let mut b = png_bytes(40, 30, png::ColorType::Rgb, png::BitDepth::Eight, &pixels);
        let p = pos % b.len();
        b[p] = byte;
        b.truncate(cut.max(1).min(b.len()));
        let _ = load(&b);
    }

    #[test]
    fn corrupted_yaml_never_panics(pos in 0usize..200, byte in 0u8..128, cut in 0usize..250) {
        let mut b = PORTO_YAML.as_bytes().to_vec();
        let p = pos % b.len();
        b[p] = byte;
        b.truncate(cut.min(b.len()));
        let text = String::from_utf8_lossy(&b);
        if let Err(e) = MapMetadata::parse(&text, Path::new("f.yaml")) {
            prop_assert!(!e.field.is_empty());
            prop_assert!(e.to_string().starts_with("f.yaml"));
        }
    }
}

#[test]
fn scale_raw_and_alpha_modes_follow_map_server() {
    use av_scenario::MapMode;
    // Pixels 254 (free), 0 (occupied), 153 (p = 0.4: between Porto's thresholds 0.196 and 0.65).
    let img = b"P5 3 1 255\n\xfe\x00\x99";
    let mut m = meta();
    m.mode = MapMode::Scale;
    let g = OccupancyGrid::from_image_bytes(&m, img, Path::new("s.pgm"), &LoadOptions::default())
        .unwrap();
    // 1 + 98 · (0.4 − 0.196) / (0.65 − 0.196) = 45.03 → 45.
    assert_eq!(g.values(), &[0, 100, 45]);
    m.mode = MapMode::Raw;
    let g = OccupancyGrid::from_image_bytes(&m, img, Path::new("r.pgm"), &LoadOptions::default())
        .unwrap();
    assert_eq!(g.values(), &[254u8 as i8, 0, 153u8 as i8]);
    // Gray + alpha in trinary mode: map_server averages (g, g, g, a), so a transparent white
    // pixel (255, 0) averages 191.25: p = 0.25, unknown; opaque white is free.
    let ga = png_bytes(
        2,
        1,
        png::ColorType::GrayscaleAlpha,
        png::BitDepth::Eight,
        &[255, 0, 255, 255],
    );
    let g = load(&ga).unwrap();
    assert_eq!(g.state(0, 0), Some(CellState::Unknown));
    assert_eq!(g.state(1, 0), Some(CellState::Free));
}
