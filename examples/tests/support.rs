//! Integration tests of the support modules: PNG charts, TensorBoard event files, Ctrl-C.

use std::path::{Path, PathBuf};

use av_examples::CSV_HEADER;
use av_examples::interrupt;
use av_examples::plot::{
    self, Figure, PALETTE, PlotError, Series, csv_series, figure_from_csv, line_chart,
    moving_average,
};
use av_examples::tensorboard::{self, EventWriter, TensorBoardError, crc32c, masked_crc32c};
use rand::{Rng, SeedableRng};

/// A fresh scratch folder under the system temp dir, removed when the test passes (kept for
/// inspection when it fails).
struct Scratch(PathBuf);

impl std::ops::Deref for Scratch {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for Scratch {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

fn scratch(name: &str) -> Scratch {
    let dir =
        std::env::temp_dir().join(format!("av-examples-support-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    Scratch(dir)
}

fn decode_png(path: &Path) -> (u32, u32, Vec<u8>) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

fn count_color(pixels: &[u8], color: [u8; 3]) -> usize {
    pixels.chunks_exact(3).filter(|p| *p == color).count()
}

fn noisy_curve(rng: &mut impl Rng, n: usize, scale: f64, level: f64) -> Vec<(f64, f64)> {
    (0..n)
        .map(|i| {
            let x = i as f64 * 2048.0;
            let y = level * (1.0 - (-(i as f64) / (n as f64 / 4.0)).exp())
                + scale * (rng.random::<f64>() - 0.5);
            (x, y)
        })
        .collect()
}

// ------------------------------------------------------------------------------------------
// plot

#[test]
fn chart_draws_each_series_in_its_colour_with_a_faint_raw_curve() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let series = [
        Series::new("single-agent", noisy_curve(&mut rng, 300, 0.6, 1.0)),
        Series::new("multi-agent", noisy_curve(&mut rng, 300, 0.6, 0.6)),
    ];
    let image = line_chart("Cumulative reward", "steps", "reward", &series, Some(15));
    assert_eq!(
        (image.width(), image.height()),
        (plot::CHART_WIDTH, plot::CHART_HEIGHT)
    );
    let dir = scratch("chart");
    let path = dir.join("reward.png");
    image.save_png(&path).unwrap();
    let (w, h, pixels) = decode_png(&path);
    assert_eq!((w, h), (image.width(), image.height()));
    assert!(pixels == image.pixels(), "PNG round trip");
    // Line interiors are fully covered: the exact palette colours appear, many times.
    assert!(count_color(&pixels, PALETTE[0]) > 300, "blue line");
    assert!(count_color(&pixels, PALETTE[1]) > 300, "orange line");
    assert_eq!(count_color(&pixels, PALETTE[2]), 0, "no third series");
    // The faint raw curve: 30 % of the colour over white.
    let faint = PALETTE[0].map(|v| (f32::from(v) * 0.3 + 255.0 * 0.7).round() as u8);
    assert!(count_color(&pixels, faint) > 100, "faint raw curve");
    // Anti-aliasing leaves intermediate shades, not just the pure colour and white.
    let distinct: std::collections::HashSet<&[u8]> = pixels.chunks_exact(3).collect();
    assert!(distinct.len() > 50, "{} colours", distinct.len());
    // The background is white: corners untouched.
    assert_eq!(image.pixel(0, 0), Some([255, 255, 255]));
    assert_eq!(image.pixel(w - 1, h - 1), Some([255, 255, 255]));
}

#[test]
fn chart_without_smoothing_has_no_faint_curve() {
    let series = [Series::new(
        "a",
        (0..50).map(|i| (f64::from(i), f64::from(i % 7))).collect(),
    )];
    let image = line_chart("t", "x", "y", &series, None);
    let smoothed = line_chart("t", "x", "y", &series, Some(5));
    let faint = PALETTE[0].map(|v| (f32::from(v) * 0.3 + 255.0 * 0.7).round() as u8);
    // Only anti-aliased edge pixels can have the faint shade without smoothing.
    let (plain_faint, smoothed_faint) = (
        count_color(image.pixels(), faint),
        count_color(smoothed.pixels(), faint),
    );
    assert!(
        plain_faint * 5 < smoothed_faint,
        "{plain_faint} vs {smoothed_faint}"
    );
    assert!(count_color(image.pixels(), PALETTE[0]) > 100);
    // Smoothing of 1 is no smoothing.
    assert!(image == line_chart("t", "x", "y", &series, Some(1)));
}

#[test]
fn empty_and_non_finite_series_render_without_panicking() {
    let cases: Vec<Vec<Series>> = vec![
        vec![],
        vec![Series::new("empty", vec![])],
        vec![Series::new(
            "nan",
            vec![(f64::NAN, 1.0), (1.0, f64::NAN), (f64::INFINITY, 0.0)],
        )],
        vec![Series::new("one point", vec![(5.0, 3.0)])],
        vec![Series::new(
            "flat",
            (0..10).map(|i| (f64::from(i), 0.0)).collect(),
        )],
        vec![Series::new(
            "huge",
            vec![(0.0, -1e308), (1.0, 1e308), (2.0, f64::MAX)],
        )],
        vec![Series::new(
            "tiny",
            (0..10)
                .map(|i| (f64::from(i), 1e-9 * f64::from(i)))
                .collect(),
        )],
        vec![Series::new(
            "gaps",
            vec![
                (0.0, 1.0),
                (1.0, f64::NAN),
                (2.0, 2.0),
                (3.0, 3.0),
                (4.0, f64::NAN),
                (5.0, 1.0),
            ],
        )],
    ];
    for (k, series) in cases.iter().enumerate() {
        for smoothing in [None, Some(3), Some(1000), Some(0)] {
            let image = line_chart("edge case", "x", "y", series, smoothing);
            assert_eq!(image.width(), plot::CHART_WIDTH, "case {k}");
        }
    }
    // A lone finite point still shows as a dot.
    let dot = line_chart("", "", "", &cases[3], None);
    assert!(count_color(dot.pixels(), PALETTE[0]) > 0);
    // "no data" is written in grey in the plot area of an empty chart.
    let empty = line_chart("", "", "", &cases[0], None);
    assert!(count_color(empty.pixels(), [0x99, 0x99, 0x99]) > 20);
}

#[test]
fn tiny_and_huge_sizes_are_clamped() {
    let series = [Series::new("a", vec![(0.0, 0.0), (1.0, 1.0)])];
    let small = plot::Chart::new("t", &series).size(1, 1).render();
    assert_eq!((small.width(), small.height()), (240, 180));
    let wide = plot::Chart::new("t", &series).size(1200, 300).render();
    assert_eq!((wide.width(), wide.height()), (1200, 300));
}

#[test]
fn figure_lays_charts_out_in_a_grid() {
    let series = [Series::new("a", vec![(0.0, 0.0), (1.0, 1.0)])];
    let mut figure = Figure::new(3).with_title("Fig");
    for _ in 0..4 {
        figure.push(plot::Chart::new("c", &series).size(300, 200).render());
    }
    let image = figure.render();
    // Two rows of three 300 × 200 cells with 8 px gaps, plus a title band.
    assert_eq!(image.width(), 3 * 300 + 4 * 8);
    assert!(image.height() > 2 * 200 + 3 * 8);
    assert_eq!(figure.charts().len(), 4);
    let empty = Figure::new(2).render();
    assert!(empty.width() > 0 && empty.height() > 0);
}

/// Darkness drawn in black on white, in pixels: the sum of coverage over the image.
fn ink(image: &plot::Image) -> f64 {
    image
        .pixels()
        .chunks_exact(3)
        .map(|p| 1.0 - f64::from(p[0]) / 255.0)
        .sum()
}

#[test]
fn drawing_primitives_cover_their_area_and_clip() {
    let black = [0, 0, 0];
    let mut image = plot::Image::new(200, 100);
    image.draw_line((20.0, 50.0), (120.0, 50.0), 3.0, black);
    // A 100 × 3 band plus round caps of radius 1.5 (π · 1.5² ≈ 7 px).
    let area = ink(&image);
    assert!((area - (300.0 + 7.07)).abs() < 4.0, "{area}");
    assert_eq!(image.pixel(70, 50), Some(black));
    assert_eq!(image.pixel(70, 45), Some([255, 255, 255]));

    let mut image = plot::Image::new(200, 200);
    // A rectangle 60 × 20 rotated by 30°, as a car seen from above.
    let (cx, cy, a) = (100.0, 100.0, 30_f64.to_radians());
    let corners: Vec<(f64, f64)> = [(-30.0, -10.0), (30.0, -10.0), (30.0, 10.0), (-30.0, 10.0)]
        .iter()
        .map(|&(x, y)| {
            (
                cx + x * a.cos() - y * a.sin(),
                cy + x * a.sin() + y * a.cos(),
            )
        })
        .collect();
    image.fill_polygon(&corners, black);
    let area = ink(&image);
    assert!((area - 1200.0).abs() < 12.0, "{area}");
    assert_eq!(image.pixel(100, 100), Some(black));

    // A small scene to look at: a lane line, the car, a LIDAR ray and its hit, a label.
    let mut scene = plot::Image::new(200, 200);
    scene.draw_line((0.0, 160.0), (200.0, 40.0), 2.0, [0x99, 0x99, 0x99]);
    scene.fill_polygon(&corners, PALETTE[3]);
    scene.draw_line((100.0, 100.0), (170.0, 30.0), 1.0, PALETTE[0]);
    scene.fill_circle((170.0, 30.0), 3.5, PALETTE[0]);
    scene.draw_text(6, 6, "t = 2.4 s", 2, black);
    let dir = scratch("primitives");
    scene.save_png(&dir.join("scene.png")).unwrap();

    let mut image = plot::Image::new(100, 100);
    image.fill_circle((50.0, 50.0), 20.0, black);
    let area = ink(&image);
    let expected = std::f64::consts::PI * 400.0;
    assert!(
        (area - expected).abs() < 0.01 * expected,
        "{area} vs {expected}"
    );

    let mut image = plot::Image::new(100, 40);
    image.draw_text(2, 2, "Lap 3: 41.2 s", 2, black);
    assert!(ink(&image) > 100.0);
    assert_eq!(plot::text_width("ab", 2), 22);

    // Nothing panics or draws outside; degenerate input draws nothing.
    let mut image = plot::Image::new(50, 50);
    image.fill_rect(i64::MIN, i64::MIN, i64::MAX, i64::MAX, black);
    image.fill_rect(-10, -10, 5, 5, [9, 9, 9]);
    image.stroke_rect(40, 40, 1000, 1000, black);
    let mut clean = plot::Image::new(50, 50);
    clean.draw_line((f64::NAN, 0.0), (10.0, 10.0), 2.0, black);
    clean.draw_line((0.0, 0.0), (10.0, 10.0), f64::NAN, black);
    clean.fill_polygon(&[(0.0, 0.0), (10.0, 0.0)], black);
    clean.fill_polygon(&[(0.0, 0.0), (10.0, 0.0), (f64::INFINITY, 5.0)], black);
    clean.fill_circle((25.0, 25.0), -1.0, black);
    clean.blend_pixel(5, 5, black, f32::NAN);
    assert!(
        clean == plot::Image::new(50, 50),
        "degenerate input drew something"
    );
    clean.draw_line((-1e9, -1e9), (1e9, 1e9), 2.0, black);
    clean.fill_polygon(&[(-1e9, -1e9), (1e9, -1e9), (0.0, 1e9)], black);
    clean.draw_text(-1000, 1000, "off image", 3, black);
    assert_eq!(clean.pixel(25, 25), Some(black));
}

#[test]
fn moving_average_keeps_length_gaps_and_range() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for trial in 0..200 {
        let n = rng.random_range(0..60);
        let points: Vec<(f64, f64)> = (0..n)
            .map(|i| {
                let y = if rng.random::<f64>() < 0.1 {
                    f64::NAN
                } else {
                    rng.random_range(-5.0..5.0)
                };
                (f64::from(i), y)
            })
            .collect();
        let window = rng.random_range(0..12);
        let smooth = moving_average(&points, window);
        assert_eq!(smooth.len(), points.len(), "trial {trial}");
        let finite: Vec<f64> = points
            .iter()
            .map(|p| p.1)
            .filter(|y| y.is_finite())
            .collect();
        let lo = finite.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = finite.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        for (raw, s) in points.iter().zip(&smooth) {
            assert_eq!(raw.0, s.0);
            assert_eq!(
                raw.1.is_nan(),
                s.1.is_nan(),
                "gaps stay gaps (trial {trial})"
            );
            if s.1.is_finite() {
                assert!(s.1 >= lo - 1e-12 && s.1 <= hi + 1e-12);
            }
        }
    }
    let constant: Vec<(f64, f64)> = (0..30).map(|i| (f64::from(i), 2.5)).collect();
    for (_, y) in moving_average(&constant, 7) {
        assert!((y - 2.5).abs() < 1e-12);
    }
    // Centred: a window of 3 over a ramp leaves the interior unchanged.
    let ramp: Vec<(f64, f64)> = (0..10).map(|i| (f64::from(i), f64::from(i))).collect();
    let smoothed = moving_average(&ramp, 3);
    for (i, point) in smoothed.iter().enumerate().take(9).skip(1) {
        assert!((point.1 - i as f64).abs() < 1e-12);
    }
}

/// Writes a CSV in the binaries' format; `None` cells are left empty.
fn write_csv(path: &Path, rows: &[(u64, f64, Option<f64>)]) {
    let columns = CSV_HEADER.split(',').count();
    let mut text = format!("{CSV_HEADER}\n");
    for (update, &(steps, entropy, gail)) in rows.iter().enumerate() {
        let mut cells = vec![String::new(); columns];
        let set = |cells: &mut Vec<String>, name: &str, v: String| {
            let i = CSV_HEADER.split(',').position(|c| c == name).unwrap();
            cells[i] = v;
        };
        set(&mut cells, "update", (update + 1).to_string());
        set(&mut cells, "steps", steps.to_string());
        set(&mut cells, "entropy", entropy.to_string());
        set(&mut cells, "mean_return", format!("{:.6}", entropy * 2.0));
        if let Some(g) = gail {
            set(&mut cells, "gail_reward", g.to_string());
        }
        text.push_str(&cells.join(","));
        text.push('\n');
    }
    std::fs::write(path, text).unwrap();
}

#[test]
fn csv_series_skips_empty_cells_and_resumed_overlaps() {
    let dir = scratch("csv");
    let path = dir.join("log.csv");
    let rows = [
        (1000, 1.0, Some(0.5)),
        (2000, 0.9, None),
        (3000, 0.8, Some(0.4)),
        // Resumed from the checkpoint at 2000: the row for 3000 is superseded.
        (3000, 0.7, Some(0.3)),
        (4000, 0.6, None),
    ];
    write_csv(&path, &rows);
    let data = csv_series(&path, "steps", &["entropy", "gail_reward"]).unwrap();
    assert_eq!(
        data[0],
        vec![(1000.0, 1.0), (2000.0, 0.9), (3000.0, 0.7), (4000.0, 0.6)]
    );
    assert_eq!(data[1], vec![(1000.0, 0.5), (3000.0, 0.3)]);
}

#[test]
fn figure_from_csv_writes_a_png_and_reports_bad_files() {
    let dir = scratch("figure");
    let single = dir.join("single.csv");
    let multi = dir.join("multi.csv");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let rows = |rng: &mut rand_chacha::ChaCha8Rng, n: u64, level: f64| -> Vec<_> {
        (1..=n)
            .map(|i| {
                let e = level * (-(i as f64) / 80.0).exp() + 0.1 * rng.random::<f64>();
                (i * 2048, e, (i % 3 != 0).then_some(0.01 * i as f64))
            })
            .collect()
    };
    write_csv(&single, &rows(&mut rng, 488, 1.4));
    write_csv(&multi, &rows(&mut rng, 300, 1.2));
    let out = dir.join("fig3.png");
    let columns = [
        ("mean_return", "Cumulative reward"),
        ("entropy", "Policy entropy"),
        ("gail_reward", "GAIL reward"),
        ("bc_loss", "BC loss (never logged)"),
    ];
    figure_from_csv(
        &[("single-agent", &single), ("multi-agent", &multi)],
        &columns,
        "steps",
        &out,
    )
    .unwrap();
    let (w, h, pixels) = decode_png(&out);
    assert!(
        w > 3 * 500 && h > 2 * 350,
        "{w} × {h}: three columns, two rows"
    );
    assert!(count_color(&pixels, PALETTE[0]) > 500);
    assert!(count_color(&pixels, PALETTE[1]) > 500);

    let missing = dir.join("missing.csv");
    let err = figure_from_csv(&[("x", &missing)], &columns, "steps", &out).unwrap_err();
    assert!(matches!(err, PlotError::Read { .. }), "{err}");
    assert!(err.to_string().contains("missing.csv"));

    let err =
        figure_from_csv(&[("x", &single)], &[("entropi", "typo")], "steps", &out).unwrap_err();
    assert!(
        matches!(&err, PlotError::MissingColumn { column, .. } if column == "entropi"),
        "{err}"
    );
    let err = figure_from_csv(&[("x", &single)], &columns, "step", &out).unwrap_err();
    assert!(
        matches!(&err, PlotError::MissingColumn { column, .. } if column == "step"),
        "{err}"
    );

    let garbage = dir.join("garbage.csv");
    std::fs::write(&garbage, "steps,entropy\n1,0.5\n2,abc\n").unwrap();
    let err = figure_from_csv(&[("x", &garbage)], &[("entropy", "e")], "steps", &out).unwrap_err();
    assert!(
        matches!(&err, PlotError::NotANumber { line: 3, text, .. } if text == "abc"),
        "{err}"
    );

    let empty = dir.join("empty.csv");
    std::fs::write(&empty, "").unwrap();
    let err = figure_from_csv(&[("x", &empty)], &[("entropy", "e")], "steps", &out).unwrap_err();
    assert!(matches!(err, PlotError::EmptyCsv { .. }), "{err}");

    let err = figure_from_csv(&[], &columns, "steps", &out).unwrap_err();
    assert!(matches!(err, PlotError::NothingToPlot));

    let unwritable = dir.join("no-such-dir").join("fig.png");
    let err = figure_from_csv(&[("x", &single)], &columns, "steps", &unwritable).unwrap_err();
    assert!(matches!(err, PlotError::Write { .. }), "{err}");
}

// ------------------------------------------------------------------------------------------
// tensorboard

#[test]
fn crc32c_matches_known_vectors() {
    // RFC 3720 (iSCSI) appendix B.4 and the common check value.
    assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    assert_eq!(crc32c(b""), 0);
    assert_eq!(crc32c(&[0_u8; 32]), 0x8A91_36AA);
    assert_eq!(crc32c(&[0xFF_u8; 32]), 0x62A8_AB43);
    let ascending: Vec<u8> = (0..32).collect();
    assert_eq!(crc32c(&ascending), 0x46DD_794E);
    let descending: Vec<u8> = (0..32).rev().collect();
    assert_eq!(crc32c(&descending), 0x113F_DB5C);
    assert_eq!(
        crc32c(b"The quick brown fox jumps over the lazy dog"),
        0x2262_0404
    );
}

/// Bit-by-bit CRC32C, independent of the table-driven one under test.
fn crc32c_bitwise(data: &[u8]) -> u32 {
    let mut crc = !0_u32;
    for &byte in data {
        crc ^= u32::from(byte);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0x82F6_3B78
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

#[allow(clippy::manual_rotate, reason = "spelled as TensorFlow's crc32c::Mask")]
fn mask(crc: u32) -> u32 {
    ((crc >> 15) | (crc << 17)).wrapping_add(0xa282_ead8)
}

#[test]
fn table_crc_agrees_with_bitwise_on_random_data() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    for len in 0..300 {
        let data: Vec<u8> = (0..len).map(|_| rng.random()).collect();
        assert_eq!(crc32c(&data), crc32c_bitwise(&data), "len {len}");
        assert_eq!(masked_crc32c(&data), mask(crc32c_bitwise(&data)));
    }
}

/// Splits a TFRecord file into payloads, checking every length and CRC.
fn read_records(bytes: &[u8]) -> Vec<Vec<u8>> {
    let mut records = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let header = &bytes[at..at + 12];
        let length = u64::from_le_bytes(header[..8].try_into().unwrap()) as usize;
        let length_crc = u32::from_le_bytes(header[8..12].try_into().unwrap());
        assert_eq!(
            length_crc,
            mask(crc32c_bitwise(&header[..8])),
            "length CRC at {at}"
        );
        let payload = &bytes[at + 12..at + 12 + length];
        let footer = &bytes[at + 12 + length..at + 16 + length];
        assert_eq!(
            u32::from_le_bytes(footer.try_into().unwrap()),
            mask(crc32c_bitwise(payload)),
            "payload CRC at {at}"
        );
        records.push(payload.to_vec());
        at += 16 + length;
    }
    assert_eq!(at, bytes.len(), "no trailing bytes");
    records
}

#[derive(Debug)]
enum Field {
    Varint(u64),
    Fixed64([u8; 8]),
    Bytes(Vec<u8>),
    Fixed32([u8; 4]),
}

fn read_varint(bytes: &[u8], at: &mut usize) -> u64 {
    let mut value = 0_u64;
    for shift in (0..64).step_by(7) {
        let b = bytes[*at];
        *at += 1;
        value |= u64::from(b & 0x7F) << shift;
        if b & 0x80 == 0 {
            return value;
        }
    }
    panic!("varint too long");
}

/// Decodes one protobuf message into (field number, value) pairs.
fn fields(bytes: &[u8]) -> Vec<(u64, Field)> {
    let mut out = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let key = read_varint(bytes, &mut at);
        let field = match key & 7 {
            0 => Field::Varint(read_varint(bytes, &mut at)),
            1 => {
                at += 8;
                Field::Fixed64(bytes[at - 8..at].try_into().unwrap())
            }
            2 => {
                let len = read_varint(bytes, &mut at) as usize;
                at += len;
                Field::Bytes(bytes[at - len..at].to_vec())
            }
            5 => {
                at += 4;
                Field::Fixed32(bytes[at - 4..at].try_into().unwrap())
            }
            other => panic!("unexpected wire type {other}"),
        };
        out.push((key >> 3, field));
    }
    assert_eq!(at, bytes.len());
    out
}

#[derive(Debug, Default)]
struct Event {
    wall_time: f64,
    step: i64,
    file_version: Option<String>,
    values: Vec<(String, f32)>,
}

fn decode_event(payload: &[u8]) -> Event {
    let mut event = Event::default();
    for (number, field) in fields(payload) {
        match (number, field) {
            (1, Field::Fixed64(b)) => event.wall_time = f64::from_le_bytes(b),
            (2, Field::Varint(v)) => event.step = v as i64,
            (3, Field::Bytes(b)) => event.file_version = Some(String::from_utf8(b).unwrap()),
            (5, Field::Bytes(summary)) => {
                for (n, value) in fields(&summary) {
                    let (1, Field::Bytes(value)) = (n, value) else {
                        panic!("unexpected summary field {n}");
                    };
                    let (mut tag, mut simple) = (None, None);
                    for (vn, vf) in fields(&value) {
                        match (vn, vf) {
                            (1, Field::Bytes(t)) => tag = Some(String::from_utf8(t).unwrap()),
                            (2, Field::Fixed32(f)) => simple = Some(f32::from_le_bytes(f)),
                            (other, _) => panic!("unexpected value field {other}"),
                        }
                    }
                    event.values.push((tag.unwrap(), simple.unwrap()));
                }
            }
            (other, f) => panic!("unexpected event field {other}: {f:?}"),
        }
    }
    event
}

fn read_events(path: &Path) -> Vec<Event> {
    read_records(&std::fs::read(path).unwrap())
        .iter()
        .map(|p| decode_event(p))
        .collect()
}

#[test]
fn event_file_round_trips_through_an_independent_reader() {
    let scratch_dir = scratch("tensorboard");
    let dir = scratch_dir.join("run"); // created by the writer
    let before = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    let mut writer = EventWriter::create(&dir).unwrap();
    let name = writer
        .path()
        .file_name()
        .unwrap()
        .to_str()
        .unwrap()
        .to_owned();
    assert!(name.starts_with("events.out.tfevents."), "{name}");
    let secs: u64 = name.split('.').nth(3).unwrap().parse().unwrap();
    assert!(secs as f64 >= before.floor());
    for step in 0..50_i64 {
        writer
            .add_scalar(
                "Environment/Cumulative Reward",
                step * 1000,
                step as f64 * 0.25 - 3.0,
            )
            .unwrap();
    }
    writer
        .add_scalars(
            1_000_000_000_000,
            &[("a", 1.5), ("b/c d", f64::NAN), ("é", -1e30)],
        )
        .unwrap();
    writer.add_scalars_at(1234.5, -7, &[("neg", 2.0)]).unwrap();
    writer.flush().unwrap();
    let path = writer.path().to_path_buf();
    drop(writer);

    let events = read_events(&path);
    assert_eq!(events.len(), 1 + 50 + 2);
    assert_eq!(
        events[0].file_version.as_deref(),
        Some(tensorboard::FILE_VERSION)
    );
    assert_eq!(events[0].file_version.as_deref(), Some("brain.Event:2"));
    assert!(events[0].wall_time >= before - 1.0 && events[0].values.is_empty());
    for (step, event) in events[1..51].iter().enumerate() {
        assert_eq!(event.step, step as i64 * 1000);
        assert!(event.wall_time >= events[0].wall_time);
        assert_eq!(
            event.values,
            vec![(
                "Environment/Cumulative Reward".to_owned(),
                (step as f64 * 0.25 - 3.0) as f32
            )]
        );
    }
    let multi = &events[51];
    assert_eq!(multi.step, 1_000_000_000_000);
    assert_eq!(multi.values.len(), 3);
    assert_eq!(multi.values[0], ("a".to_owned(), 1.5));
    assert_eq!(multi.values[1].0, "b/c d");
    assert!(multi.values[1].1.is_nan());
    assert_eq!(multi.values[2], ("é".to_owned(), -1e30_f32));
    assert_eq!(events[52].step, -7);
    assert_eq!(events[52].wall_time, 1234.5);
}

#[test]
fn update_metrics_use_ml_agents_tags() {
    let dir = scratch("tensorboard-update");
    let mut writer = EventWriter::create(&dir).unwrap();
    let metrics = av_ppo::UpdateMetrics {
        update: 3,
        steps: 6144,
        entropy: 1.25,
        policy_loss: -0.01,
        gail_reward: Some(0.5),
        bc_loss: Some(0.125),
        ..Default::default()
    };
    let mut window = av_examples::EpisodeWindow {
        episodes: 4,
        total_return: 10.0,
        total_length: 400.0,
        ..Default::default()
    };
    window.metrics.push(("success".to_owned(), 3.0));
    writer.add_update(&metrics, &window).unwrap();
    // Without finished episodes, the episode panels are left out.
    writer
        .add_update(
            &av_ppo::UpdateMetrics {
                steps: 8192,
                ..Default::default()
            },
            &Default::default(),
        )
        .unwrap();
    writer.flush().unwrap();
    let events = read_events(writer.path());
    assert_eq!(events.len(), 3);
    let value =
        |event: &Event, tag: &str| event.values.iter().find(|(t, _)| t == tag).map(|(_, v)| *v);
    let first = &events[1];
    assert_eq!(first.step, 6144);
    assert_eq!(value(first, "Environment/Cumulative Reward"), Some(2.5));
    assert_eq!(value(first, "Environment/Episode Length"), Some(100.0));
    assert_eq!(value(first, "Environment/Success Rate"), Some(0.75));
    assert_eq!(value(first, "Policy/Entropy"), Some(1.25));
    assert_eq!(value(first, "Losses/Policy Loss"), Some(-0.01));
    assert_eq!(value(first, "Policy/GAIL Reward"), Some(0.5));
    assert_eq!(value(first, "Losses/Pretraining Loss"), Some(0.125));
    assert_eq!(value(first, "Policy/Curiosity Reward"), None);
    let second = &events[2];
    assert_eq!(second.step, 8192);
    assert_eq!(value(second, "Environment/Cumulative Reward"), None);
    assert_eq!(value(second, "Environment/Success Rate"), None);
    assert_eq!(value(second, "Policy/Entropy"), Some(0.0));
}

#[test]
fn writers_in_one_folder_get_distinct_files_and_errors_are_typed() {
    let dir = scratch("tensorboard-two");
    let a = EventWriter::create(&dir).unwrap();
    let b = EventWriter::create(&dir).unwrap();
    assert_ne!(a.path(), b.path());
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 2);

    let mut a = a;
    assert!(matches!(
        a.add_scalar("", 0, 1.0),
        Err(TensorBoardError::EmptyTag)
    ));

    let file = dir.join("a-file");
    std::fs::write(&file, "x").unwrap();
    let err = EventWriter::create(&file.join("run")).unwrap_err();
    assert!(matches!(err, TensorBoardError::Create { .. }), "{err}");
    assert!(err.to_string().contains("a-file"));
}

#[test]
fn frame_record_is_length_crc_payload_crc() {
    let record = tensorboard::frame_record(b"hello");
    assert_eq!(record.len(), 5 + 16);
    let payloads = read_records(&record);
    assert_eq!(payloads, vec![b"hello".to_vec()]);
    assert_eq!(
        read_records(&tensorboard::frame_record(b"")),
        vec![Vec::<u8>::new()]
    );
}

// ------------------------------------------------------------------------------------------
// interrupt

#[test]
fn install_twice_shares_one_flag_and_a_signal_sets_it() {
    let first = interrupt::install().unwrap();
    let second = interrupt::install().unwrap();
    assert!(!first.requested() && !second.requested());
    let detached = interrupt::Interrupt::detached();

    #[cfg(unix)]
    {
        signal_self("INT");
        // The handler runs on ctrlc's own thread; wait for it (bounded, not timed).
        for _ in 0..1000 {
            if first.requested() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        assert!(first.requested(), "SIGINT sets the flag");
        assert!(second.requested(), "both handles share it");
        assert!(interrupt::install().unwrap().requested());
    }
    #[cfg(not(unix))]
    {
        first.request();
        assert!(second.requested());
    }
    assert!(!detached.requested(), "a detached flag hears no signal");
}

#[test]
fn six_panel_figure_handles_mixed_scales() {
    // Fig. 5's panels: losses near zero, rewards of both signs, learning-rate-sized values.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let mut figure = Figure::new(3).with_title("Racing training (Fig. 5)");
    let curves: [(&str, f64, f64); 6] = [
        ("BC loss", 0.8, 0.0),
        ("GAIL reward", -0.5, 0.2),
        ("Curiosity reward", 2e-3, 1e-4),
        ("Extrinsic reward", 12.0, -3.0),
        ("Policy entropy", -1.0, 2.8),
        ("Episode length", 900.0, 300.0),
    ];
    for (title, amplitude, offset) in curves {
        let series: Vec<Series> = ["car 1", "car 2"]
            .iter()
            .enumerate()
            .map(|(k, name)| {
                let mut points = noisy_curve(&mut rng, 400, amplitude.abs() * 0.3, amplitude);
                for p in &mut points {
                    p.1 = p.1 * (1.0 - 0.2 * k as f64) + offset;
                }
                Series::new(*name, points)
            })
            .collect();
        figure.push(
            plot::Chart::new(title, &series)
                .x_label("steps")
                .smoothing(Some(15))
                .size(520, 360)
                .render(),
        );
    }
    let image = figure.render();
    assert_eq!(image.width(), 3 * 520 + 4 * 8);
    assert!(image.height() > 2 * 360 + 3 * 8);
    let dir = scratch("six-panel");
    figure.save_png(&dir.join("fig5.png")).unwrap();
    let (_, _, pixels) = decode_png(&dir.join("fig5.png"));
    assert!(pixels == image.pixels(), "PNG round trip");
}

/// Sends `signal` (a `kill` name such as `INT`) to this process.
#[cfg(unix)]
fn signal_self(signal: &str) {
    let status = std::process::Command::new("kill")
        .args([&format!("-{signal}"), &std::process::id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

/// The child half of `second_interrupt_exits_at_once`; does nothing unless started by it.
#[cfg(unix)]
#[test]
#[ignore = "run as a child process by second_interrupt_exits_at_once"]
fn interrupt_child_process() {
    if std::env::var_os("AV_EXAMPLES_INTERRUPT_CHILD").is_none() {
        return;
    }
    let flag = interrupt::install().unwrap();
    signal_self("TERM");
    for _ in 0..1000 {
        if flag.requested() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    assert!(flag.requested(), "SIGTERM sets the flag too");
    signal_self("INT");
    std::thread::sleep(std::time::Duration::from_secs(10));
    // Not reached when the second signal exits the process.
    std::process::exit(3);
}

#[cfg(unix)]
#[test]
fn second_interrupt_exits_at_once() {
    let status = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--ignored",
            "--exact",
            "interrupt_child_process",
            "--test-threads=1",
        ])
        .env("AV_EXAMPLES_INTERRUPT_CHILD", "1")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
    assert_eq!(status.code(), Some(interrupt::FORCED_EXIT_CODE));
}
