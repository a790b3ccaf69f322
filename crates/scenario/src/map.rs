//! ROS `map_server` occupancy-grid maps: the YAML metadata, PGM (P5/P2) and PNG images, and the
//! map server's trinary interpretation.
//!
//! The YAML files map_server reads are flat `key: value` documents; this module parses them with
//! a small strict hand-written parser (no YAML crate): one `key: value` per line, `#` comments,
//! scalars (numbers, `true`/`false`, plain or quoted strings) and one flow sequence
//! (`origin: [x, y, yaw]`). Nested mappings, block sequences, anchors and multi-line values are
//! rejected with a [`MapError`] naming the file and the key. Unknown keys are ignored, as
//! map_server ignores them; a repeated key is an error.

use std::path::{Path, PathBuf};

use nalgebra::{Point2, Vector2};

use crate::image::{DecodedImage, decode_image};

/// What was wrong with a map file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MapProblem {
    /// The file could not be read.
    #[error("cannot read: {0}")]
    Io(#[source] std::io::Error),
    /// A required key or section is missing.
    #[error("missing")]
    Missing,
    /// A key appears twice.
    #[error("given twice (lines {first} and {second})")]
    Duplicate {
        /// Line of the first occurrence (1-based).
        first: usize,
        /// Line of the second occurrence (1-based).
        second: usize,
    },
    /// The value does not have the expected form.
    #[error("line {line}: {message}")]
    Syntax {
        /// Line (1-based), 0 when not line-oriented.
        line: usize,
        /// What was expected.
        message: String,
    },
    /// The value is well-formed but not acceptable.
    #[error("{0}")]
    Invalid(String),
    /// The data ends before it should.
    #[error("truncated: expected {expected} more, found {found}")]
    Truncated {
        /// How many items (bytes, samples) were expected.
        expected: usize,
        /// How many were present.
        found: usize,
    },
    /// The format is recognised but not supported (or not what this operation needs).
    #[error("unsupported: {0}")]
    Unsupported(String),
}

/// An error loading a map: always names the file and the field (YAML key or image part).
#[derive(Debug, thiserror::Error)]
#[error("{}: `{field}`: {problem}", file.display())]
#[non_exhaustive]
pub struct MapError {
    /// The file in which the problem is.
    pub file: PathBuf,
    /// The YAML key (`resolution`, `origin`, ...) or image part (`header`, `pixels`, `IHDR`, ...).
    pub field: String,
    /// What is wrong.
    #[source]
    pub problem: MapProblem,
}

impl MapError {
    pub(crate) fn new(file: &Path, field: impl Into<String>, problem: MapProblem) -> Self {
        Self {
            file: file.to_path_buf(),
            field: field.into(),
            problem,
        }
    }
}

/// How pixel values become occupancy values, as in map_server's `mode` key.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum MapMode {
    /// Occupied (100), free (0) or unknown (-1). map_server's default.
    #[default]
    Trinary,
    /// Occupied (100), free (0), and between the thresholds a linear 1..=99; transparent pixels unknown.
    Scale,
    /// The pixel value itself (0..=255 stored as -128..=127 wrapping like map_server's `int8`).
    Raw,
}

/// What to do with a colour image where a grayscale one is expected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum ColorHandling {
    /// Average the channels as map_server does (in trinary mode the alpha channel is averaged in
    /// too, a map_server quirk kept for fidelity; gray+alpha is treated as RGBA = (g, g, g, a)).
    #[default]
    AverageLikeMapServer,
    /// Reject anything that is not single-channel grayscale with [`MapProblem::Unsupported`].
    Reject,
}

/// Options of [`OccupancyGrid::load_with`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct LoadOptions {
    /// Colour images.
    pub color: ColorHandling,
}

/// Checks a grid's placement in the world: a positive, finite cell size and a finite origin
/// (what both [`MapMetadata::validate`] and [`OccupancyGrid::from_values`] require).
fn check_placement(file: &Path, resolution: f64, origin: &[f64; 3]) -> Result<(), MapError> {
    if !(resolution.is_finite() && resolution > 0.0) {
        return Err(MapError::new(
            file,
            "resolution",
            MapProblem::Invalid(format!(
                "must be a positive number of metres, got {resolution}"
            )),
        ));
    }
    if let Some(v) = origin.iter().find(|v| !v.is_finite()) {
        return Err(MapError::new(
            file,
            "origin",
            MapProblem::Invalid(format!("not finite: `{v}`")),
        ));
    }
    Ok(())
}

/// The contents of a map_server YAML file.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct MapMetadata {
    /// The image file as written (relative paths are relative to the YAML's folder).
    pub image: PathBuf,
    /// Size of one cell, m.
    pub resolution: f64,
    /// Pose of the lower-left pixel's lower-left corner in the world: x, m; y, m; yaw, rad.
    pub origin: [f64; 3],
    /// If true, white is occupied and black free.
    pub negate: bool,
    /// Occupancy probability above which a cell is occupied, in [0, 1].
    pub occupied_thresh: f64,
    /// Occupancy probability below which a cell is free, in [0, 1].
    pub free_thresh: f64,
    /// Pixel interpretation.
    pub mode: MapMode,
}

struct Entry<'a> {
    line: usize,
    value: &'a str,
}

fn strip_comment(line: &str) -> &str {
    let mut in_single = false;
    let mut in_double = false;
    for (i, c) in line.char_indices() {
        match c {
            '\'' if !in_double => in_single = !in_single,
            '"' if !in_single => in_double = !in_double,
            // YAML: a comment starts at `#` preceded by whitespace or at the line start.
            '#' if !in_single && !in_double && (i == 0 || line[..i].ends_with([' ', '\t'])) => {
                return &line[..i];
            }
            _ => {}
        }
    }
    line
}

impl MapMetadata {
    /// Parses the text of a map YAML file; `file` only names the file in errors.
    pub fn parse(text: &str, file: &Path) -> Result<Self, MapError> {
        let err = |field: &str, problem| MapError::new(file, field, problem);
        let mut entries: Vec<(&str, Entry<'_>)> = Vec::new();
        for (index, raw) in text.lines().enumerate() {
            let line = index + 1;
            let content = strip_comment(raw);
            if content.trim().is_empty() || content.trim() == "---" || content.trim() == "..." {
                continue;
            }
            if content.starts_with([' ', '\t']) {
                return Err(err(
                    "document",
                    MapProblem::Syntax {
                        line,
                        message: "indented line: nested values are not supported in a map YAML"
                            .into(),
                    },
                ));
            }
            let Some((key, value)) = content.split_once(':') else {
                return Err(err(
                    "document",
                    MapProblem::Syntax {
                        line,
                        message: format!("expected `key: value`, found `{}`", content.trim()),
                    },
                ));
            };
            let key = key.trim();
            if key.is_empty() || key.contains(['[', ']', '{', '}', '"', '\'']) {
                return Err(err(
                    "document",
                    MapProblem::Syntax {
                        line,
                        message: format!("not a plain key: `{key}`"),
                    },
                ));
            }
            if let Some((_, first)) = entries.iter().find(|(k, _)| *k == key) {
                return Err(err(
                    key,
                    MapProblem::Duplicate {
                        first: first.line,
                        second: line,
                    },
                ));
            }
            entries.push((
                key,
                Entry {
                    line,
                    value: value.trim(),
                },
            ));
        }
        let get = |key: &str| -> Result<&Entry<'_>, MapError> {
            entries
                .iter()
                .find(|(k, _)| *k == key)
                .map(|(_, e)| e)
                .ok_or_else(|| err(key, MapProblem::Missing))
        };
        let number = |key: &str, e: &Entry<'_>, text: &str| -> Result<f64, MapError> {
            parse_number(text).ok_or_else(|| {
                err(
                    key,
                    MapProblem::Syntax {
                        line: e.line,
                        message: format!("not a number: `{text}`"),
                    },
                )
            })
        };

        let image_entry = get("image")?;
        let image = parse_string(image_entry.value).ok_or_else(|| {
            err(
                "image",
                MapProblem::Syntax {
                    line: image_entry.line,
                    message: format!("not a file name: `{}`", image_entry.value),
                },
            )
        })?;

        let e = get("resolution")?;
        let resolution = number("resolution", e, e.value)?;

        let e = get("origin")?;
        let inner = e
            .value
            .strip_prefix('[')
            .and_then(|v| v.strip_suffix(']'))
            .ok_or_else(|| {
                err(
                    "origin",
                    MapProblem::Syntax {
                        line: e.line,
                        message: format!("expected `[x, y, yaw]`, found `{}`", e.value),
                    },
                )
            })?;
        let parts: Vec<&str> = inner.split(',').map(str::trim).collect();
        if parts.len() != 3 {
            return Err(err(
                "origin",
                MapProblem::Syntax {
                    line: e.line,
                    message: format!("expected 3 numbers [x, y, yaw], found {}", parts.len()),
                },
            ));
        }
        let mut origin = [0.0; 3];
        for (slot, part) in origin.iter_mut().zip(&parts) {
            *slot = number("origin", e, part)?;
        }

        let negate = match entries.iter().find(|(k, _)| *k == "negate") {
            None => false,
            Some((_, e)) => match e.value {
                "0" | "false" | "False" | "FALSE" => false,
                "1" | "true" | "True" | "TRUE" => true,
                other => {
                    return Err(err(
                        "negate",
                        MapProblem::Syntax {
                            line: e.line,
                            message: format!("expected 0, 1, true or false, found `{other}`"),
                        },
                    ));
                }
            },
        };

        let threshold = |key: &str| -> Result<f64, MapError> {
            let e = get(key)?;
            number(key, e, e.value)
        };
        let occupied_thresh = threshold("occupied_thresh")?;
        let free_thresh = threshold("free_thresh")?;

        let mode = match entries.iter().find(|(k, _)| *k == "mode") {
            None => MapMode::Trinary,
            Some((_, e)) => match parse_string(e.value).as_deref() {
                Some("trinary") => MapMode::Trinary,
                Some("scale") => MapMode::Scale,
                Some("raw") => MapMode::Raw,
                _ => {
                    return Err(err(
                        "mode",
                        MapProblem::Syntax {
                            line: e.line,
                            message: format!("expected trinary, scale or raw, found `{}`", e.value),
                        },
                    ));
                }
            },
        };

        let meta = Self {
            image: PathBuf::from(image),
            resolution,
            origin,
            negate,
            occupied_thresh,
            free_thresh,
            mode,
        };
        meta.validate(file)?;
        Ok(meta)
    }

    /// Checks the values: a positive, finite resolution, a finite origin, thresholds that are
    /// probabilities in [0, 1] with `free_thresh <= occupied_thresh`, and an image name. `file`
    /// only names the source in errors. [`Self::parse`] and [`OccupancyGrid::from_image_bytes`]
    /// call it, so metadata built in code is held to the same rules as a YAML file.
    pub fn validate(&self, file: &Path) -> Result<(), MapError> {
        let err = |field: &str, message: String| {
            Err(MapError::new(file, field, MapProblem::Invalid(message)))
        };
        if self.image.as_os_str().is_empty() {
            return err("image", "empty file name".into());
        }
        check_placement(file, self.resolution, &self.origin)?;
        for (key, v) in [
            ("occupied_thresh", self.occupied_thresh),
            ("free_thresh", self.free_thresh),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return err(key, format!("must be a probability in [0, 1], got {v}"));
            }
        }
        if self.free_thresh > self.occupied_thresh {
            return err(
                "free_thresh",
                format!(
                    "free_thresh {} exceeds occupied_thresh {}",
                    self.free_thresh, self.occupied_thresh
                ),
            );
        }
        Ok(())
    }
}

fn parse_number(text: &str) -> Option<f64> {
    let t = text.trim();
    if t.is_empty() || t.contains(char::is_whitespace) {
        return None;
    }
    match t {
        ".inf" | "+.inf" | ".Inf" => return Some(f64::INFINITY),
        "-.inf" | "-.Inf" => return Some(f64::NEG_INFINITY),
        ".nan" | ".NaN" => return Some(f64::NAN),
        _ => {}
    }
    // Rust's parser accepts "inf"/"nan" spelled out, which YAML does not: reject letters other
    // than an exponent.
    if t.chars()
        .any(|c| c.is_ascii_alphabetic() && c != 'e' && c != 'E')
    {
        return None;
    }
    t.parse::<f64>().ok()
}

fn parse_string(value: &str) -> Option<String> {
    let v = value.trim();
    if v.is_empty() {
        return Some(String::new());
    }
    for q in ['"', '\''] {
        if let Some(rest) = v.strip_prefix(q) {
            return rest.strip_suffix(q).map(str::to_string);
        }
    }
    if v.starts_with(['[', '{', '&', '*', '!', '|', '>']) {
        return None;
    }
    Some(v.to_string())
}

/// What a cell is, in map_server's trinary terms.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum CellState {
    /// Occupancy value 0.
    Free,
    /// Occupancy value -1.
    Unknown,
    /// Any other occupancy value (100 in trinary mode; 1..=99 in scale mode count as occupied).
    Occupied,
}

/// An occupancy grid as `nav_msgs/OccupancyGrid` holds it: row 0 is the bottom (min y) row,
/// values -1 (unknown) or 0..=100 (occupancy %).
///
/// Frames: cell `(col, row)` covers local `[col, col+1) × [row, row+1)` times `resolution`; the
/// local frame is placed in the world by `origin` (the pose of the lower-left pixel's corner).
/// In the image, row 0 is the top, so image row `r` is grid row `height - 1 - r`.
///
/// With the `serde` feature a saved grid is checked as it is read back, as
/// [`OccupancyGrid::from_values`] checks its arguments.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(try_from = "OccupancyGridData"))]
pub struct OccupancyGrid {
    width: usize,
    height: usize,
    resolution: f64,
    origin: [f64; 3],
    data: Vec<i8>,
}

/// What a saved [`OccupancyGrid`] holds, before its checks.
#[cfg(feature = "serde")]
#[derive(serde::Deserialize)]
struct OccupancyGridData {
    width: usize,
    height: usize,
    resolution: f64,
    origin: [f64; 3],
    data: Vec<i8>,
}

#[cfg(feature = "serde")]
impl TryFrom<OccupancyGridData> for OccupancyGrid {
    type Error = MapError;

    fn try_from(d: OccupancyGridData) -> Result<Self, MapError> {
        Self::from_values(d.width, d.height, d.resolution, d.origin, d.data)
    }
}

impl OccupancyGrid {
    /// Loads a map from its YAML file (and the image it names) with default options.
    pub fn load(yaml: impl AsRef<Path>) -> Result<Self, MapError> {
        Self::load_with(yaml, &LoadOptions::default())
    }

    /// Loads a map from its YAML file (and the image it names).
    pub fn load_with(yaml: impl AsRef<Path>, options: &LoadOptions) -> Result<Self, MapError> {
        let yaml = yaml.as_ref();
        let text =
            std::fs::read(yaml).map_err(|e| MapError::new(yaml, "file", MapProblem::Io(e)))?;
        let text = String::from_utf8(text).map_err(|e| {
            MapError::new(
                yaml,
                "file",
                MapProblem::Invalid(format!("not UTF-8 text: {e}")),
            )
        })?;
        let meta = MapMetadata::parse(&text, yaml)?;
        let image_path = if meta.image.is_absolute() {
            meta.image.clone()
        } else {
            yaml.parent().unwrap_or(Path::new("")).join(&meta.image)
        };
        let bytes = std::fs::read(&image_path)
            .map_err(|e| MapError::new(&image_path, "file", MapProblem::Io(e)))?;
        // `parse` has checked the metadata.
        Self::from_checked_image_bytes(&meta, &bytes, &image_path, options)
    }

    /// Builds a grid from metadata and the image file's bytes (PGM P5/P2 or PNG, detected by their
    /// magic bytes); `image_file` only names the image in errors. The metadata is checked first
    /// ([`MapMetadata::validate`]; its errors name `image_file` too).
    pub fn from_image_bytes(
        meta: &MapMetadata,
        bytes: &[u8],
        image_file: &Path,
        options: &LoadOptions,
    ) -> Result<Self, MapError> {
        meta.validate(image_file)?;
        Self::from_checked_image_bytes(meta, bytes, image_file, options)
    }

    /// [`Self::from_image_bytes`] for metadata already checked (by [`MapMetadata::parse`]).
    pub(crate) fn from_checked_image_bytes(
        meta: &MapMetadata,
        bytes: &[u8],
        image_file: &Path,
        options: &LoadOptions,
    ) -> Result<Self, MapError> {
        let image = decode_image(bytes, image_file)?;
        if image.channels > 1 && options.color == ColorHandling::Reject {
            return Err(MapError::new(
                image_file,
                "color type",
                MapProblem::Unsupported(format!(
                    "{} channels where a single-channel grayscale image is needed",
                    image.channels
                )),
            ));
        }
        Ok(Self::interpret(meta, &image))
    }

    /// map_server's `loadMapFromFile` pixel loop.
    fn interpret(meta: &MapMetadata, image: &DecodedImage) -> Self {
        let (w, h, n) = (image.width, image.height, image.channels);
        let has_alpha = n == 2 || n == 4;
        let mut data = vec![-1i8; w * h];
        for img_row in 0..h {
            let grid_row = h - 1 - img_row;
            for col in 0..w {
                let p = &image.samples[(img_row * w + col) * n..(img_row * w + col + 1) * n];
                // Gray+alpha is averaged as map_server sees it after SDL's conversion: (g, g, g, a).
                let (sum, count) = match (n, meta.mode) {
                    (2, MapMode::Trinary) => (3.0 * f64::from(p[0]) + f64::from(p[1]), 4.0),
                    (2, _) => (f64::from(p[0]), 1.0),
                    (4, MapMode::Trinary) => (p.iter().map(|&v| f64::from(v)).sum(), 4.0),
                    (4, _) => (p[..3].iter().map(|&v| f64::from(v)).sum(), 3.0),
                    _ => (p.iter().map(|&v| f64::from(v)).sum(), n as f64),
                };
                let mut color_avg = sum / count;
                let alpha = if has_alpha {
                    f64::from(p[n - 1])
                } else {
                    255.0
                };
                if meta.negate {
                    color_avg = 255.0 - color_avg;
                }
                let value: i8 = match meta.mode {
                    // map_server stores the (int) value into an int8 array.
                    MapMode::Raw => (color_avg as i32) as u8 as i8,
                    _ => {
                        let occ = (255.0 - color_avg) / 255.0;
                        if occ > meta.occupied_thresh {
                            100
                        } else if occ < meta.free_thresh {
                            0
                        } else if meta.mode == MapMode::Trinary || alpha < 1.0 {
                            -1
                        } else {
                            let ratio = (occ - meta.free_thresh)
                                / (meta.occupied_thresh - meta.free_thresh);
                            (1.0 + 98.0 * ratio) as i8
                        }
                    }
                };
                data[grid_row * w + col] = value;
            }
        }
        Self {
            width: w,
            height: h,
            resolution: meta.resolution,
            origin: meta.origin,
            data,
        }
    }

    /// A grid from occupancy values (row 0 = bottom, -1 unknown, 0..=100 occupancy %), e.g. a
    /// synthetic test map. Errors if the sizes disagree, a value is out of range or the geometry
    /// is not finite and positive.
    pub fn from_values(
        width: usize,
        height: usize,
        resolution: f64,
        origin: [f64; 3],
        data: Vec<i8>,
    ) -> Result<Self, MapError> {
        let here = Path::new("<memory>");
        if width == 0 || height == 0 || width.checked_mul(height) != Some(data.len()) {
            return Err(MapError::new(
                here,
                "data",
                MapProblem::Invalid(format!(
                    "{} values for a {width} x {height} grid",
                    data.len()
                )),
            ));
        }
        check_placement(here, resolution, &origin)?;
        if let Some(v) = data.iter().find(|&&v| !(-1..=100).contains(&v)) {
            return Err(MapError::new(
                here,
                "data",
                MapProblem::Invalid(format!("occupancy value {v} outside -1..=100")),
            ));
        }
        Ok(Self {
            width,
            height,
            resolution,
            origin,
            data,
        })
    }

    /// Columns.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Rows.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Cell size, m.
    pub fn resolution(&self) -> f64 {
        self.resolution
    }

    /// Pose of the lower-left corner of cell (0, 0): x, m; y, m; yaw, rad.
    pub fn origin(&self) -> [f64; 3] {
        self.origin
    }

    /// Occupancy values, row 0 = bottom: -1 unknown, 0..=100 occupancy %.
    pub fn values(&self) -> &[i8] {
        &self.data
    }

    /// Occupancy value of a cell; `None` outside the grid.
    pub fn value(&self, col: usize, row: usize) -> Option<i8> {
        (col < self.width && row < self.height).then(|| self.data[row * self.width + col])
    }

    /// Trinary state of a cell; `None` outside the grid.
    pub fn state(&self, col: usize, row: usize) -> Option<CellState> {
        self.value(col, row).map(state_of)
    }

    /// Counts of (free, unknown, occupied) cells.
    pub fn census(&self) -> (usize, usize, usize) {
        let mut c = (0, 0, 0);
        for &v in &self.data {
            match state_of(v) {
                CellState::Free => c.0 += 1,
                CellState::Unknown => c.1 += 1,
                CellState::Occupied => c.2 += 1,
            }
        }
        c
    }

    /// The geometry of the grid (its frame in the world).
    pub fn frame(&self) -> GridFrame {
        GridFrame::new(self.width, self.height, self.resolution, self.origin)
    }
}

pub(crate) fn state_of(v: i8) -> CellState {
    match v {
        0 => CellState::Free,
        -1 => CellState::Unknown,
        _ => CellState::Occupied,
    }
}

/// Where a grid lies in the world: size, resolution and origin pose.
///
/// The fields are read through accessors, so that the rotation cached from the origin's yaw
/// cannot go stale: to move or turn a frame, build a new one with [`GridFrame::new`].
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(from = "FrameRecord", into = "FrameRecord")
)]
pub struct GridFrame {
    width: usize,
    height: usize,
    resolution: f64,
    origin: [f64; 3],
    cos: f64,
    sin: f64,
}

/// A [`GridFrame`] as serialised: what it was built from, without the cached rotation.
#[cfg(feature = "serde")]
#[derive(serde::Serialize, serde::Deserialize)]
struct FrameRecord {
    width: usize,
    height: usize,
    resolution: f64,
    origin: [f64; 3],
}

#[cfg(feature = "serde")]
impl From<FrameRecord> for GridFrame {
    fn from(r: FrameRecord) -> Self {
        Self::new(r.width, r.height, r.resolution, r.origin)
    }
}

#[cfg(feature = "serde")]
impl From<GridFrame> for FrameRecord {
    fn from(f: GridFrame) -> Self {
        Self {
            width: f.width,
            height: f.height,
            resolution: f.resolution,
            origin: f.origin,
        }
    }
}

impl GridFrame {
    /// A frame from the grid's size, cell size, m, and origin pose: the lower-left corner of cell
    /// (0, 0) at x, m; y, m; yaw, rad.
    pub fn new(width: usize, height: usize, resolution: f64, origin: [f64; 3]) -> Self {
        Self {
            width,
            height,
            resolution,
            origin,
            cos: origin[2].cos(),
            sin: origin[2].sin(),
        }
    }

    /// Columns.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Rows (row 0 = bottom, min local y).
    pub fn height(&self) -> usize {
        self.height
    }

    /// Cell size, m.
    pub fn resolution(&self) -> f64 {
        self.resolution
    }

    /// Pose of the lower-left corner of cell (0, 0): x, m; y, m; yaw, rad.
    pub fn origin(&self) -> [f64; 3] {
        self.origin
    }

    /// World point of local grid coordinates in cell units (cell (i, j)'s centre is (i+0.5, j+0.5)).
    #[inline]
    pub fn grid_to_world(&self, gx: f64, gy: f64) -> Point2<f64> {
        let (lx, ly) = (gx * self.resolution, gy * self.resolution);
        Point2::new(
            self.origin[0] + self.cos * lx - self.sin * ly,
            self.origin[1] + self.sin * lx + self.cos * ly,
        )
    }

    /// Local grid coordinates, in cell units, of a world point.
    #[inline]
    pub fn world_to_grid(&self, p: Point2<f64>) -> (f64, f64) {
        let (dx, dy) = (p.x - self.origin[0], p.y - self.origin[1]);
        (
            (self.cos * dx + self.sin * dy) / self.resolution,
            (-self.sin * dx + self.cos * dy) / self.resolution,
        )
    }

    /// The cell containing a world point, if inside the grid.
    #[inline]
    pub fn cell_of(&self, p: Point2<f64>) -> Option<(usize, usize)> {
        let (gx, gy) = self.world_to_grid(p);
        if gx >= 0.0 && gy >= 0.0 && gx < self.width as f64 && gy < self.height as f64 {
            Some((gx as usize, gy as usize))
        } else {
            None
        }
    }

    /// World centre of cell (col, row).
    #[inline]
    pub fn cell_center(&self, col: usize, row: usize) -> Point2<f64> {
        self.grid_to_world(col as f64 + 0.5, row as f64 + 0.5)
    }

    /// A world direction expressed in the grid's axes (unit length is preserved).
    #[inline]
    pub fn world_dir_to_grid(&self, d: Vector2<f64>) -> Vector2<f64> {
        Vector2::new(
            self.cos * d.x + self.sin * d.y,
            -self.sin * d.x + self.cos * d.y,
        )
    }

    /// World extent (min corner, max corner) of the grid's axis-aligned bounding box.
    pub fn world_bounds(&self) -> (Point2<f64>, Point2<f64>) {
        let corners = [
            self.grid_to_world(0.0, 0.0),
            self.grid_to_world(self.width as f64, 0.0),
            self.grid_to_world(0.0, self.height as f64),
            self.grid_to_world(self.width as f64, self.height as f64),
        ];
        let mut lo = corners[0];
        let mut hi = corners[0];
        for c in &corners[1..] {
            lo = lo.inf(c);
            hi = hi.sup(c);
        }
        (lo, hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PORTO_YAML: &str = "image: Porto.pgm\nresolution: 0.050000\norigin: [-12.824999, -12.824999, 0.000000]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n";

    #[test]
    fn parses_porto_yaml() {
        let m = MapMetadata::parse(PORTO_YAML, Path::new("Porto.yaml")).unwrap();
        assert_eq!(m.image, PathBuf::from("Porto.pgm"));
        assert_eq!(m.resolution, 0.05);
        assert_eq!(m.origin, [-12.824999, -12.824999, 0.0]);
        assert!(!m.negate);
        assert_eq!(m.mode, MapMode::Trinary);
    }

    #[test]
    fn comments_quotes_and_mode() {
        let text = "# map\nimage: \"a b.png\" # the image\nresolution: 1e-1\norigin: [0,0,0]\nnegate: true\noccupied_thresh: 0.6\nfree_thresh: 0.1\nmode: scale\nextra: ignored\n";
        let m = MapMetadata::parse(text, Path::new("x.yaml")).unwrap();
        assert_eq!(m.image, PathBuf::from("a b.png"));
        assert!(m.negate);
        assert_eq!(m.mode, MapMode::Scale);
    }

    fn field_of(text: &str) -> String {
        MapMetadata::parse(text, Path::new("bad.yaml"))
            .unwrap_err()
            .field
    }

    #[test]
    fn every_bad_field_is_named() {
        let ok = PORTO_YAML;
        assert_eq!(field_of(&ok.replace("image: Porto.pgm\n", "")), "image");
        assert_eq!(field_of(&ok.replace("0.050000", "fast")), "resolution");
        assert_eq!(field_of(&ok.replace("0.050000", "-1")), "resolution");
        assert_eq!(field_of(&ok.replace("0.050000", "inf")), "resolution");
        assert_eq!(field_of(&ok.replace(", 0.000000]", "]")), "origin");
        assert_eq!(
            field_of(&ok.replace("[-12.824999,", "-12.824999,")),
            "origin"
        );
        assert_eq!(
            field_of(&ok.replace("negate: 0", "negate: maybe")),
            "negate"
        );
        assert_eq!(field_of(&ok.replace("0.65", "1.5")), "occupied_thresh");
        assert_eq!(field_of(&ok.replace("0.196", "0.9")), "free_thresh");
        assert_eq!(field_of(&format!("{ok}mode: fancy\n")), "mode");
        assert_eq!(field_of(&format!("{ok}resolution: 2\n")), "resolution");
        assert_eq!(field_of(&format!("{ok}  nested: 1\n")), "document");
        let e =
            MapMetadata::parse(&ok.replace("0.050000", "x"), Path::new("bad.yaml")).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("bad.yaml") && msg.contains("resolution"),
            "{msg}"
        );
    }

    #[test]
    fn frame_round_trip_with_yaw() {
        let f = GridFrame::new(10, 10, 0.1, [1.0, 2.0, 0.3]);
        let p = f.grid_to_world(3.5, 7.25);
        let (gx, gy) = f.world_to_grid(p);
        assert!((gx - 3.5).abs() < 1e-12 && (gy - 7.25).abs() < 1e-12);
    }
}
