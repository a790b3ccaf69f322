//! Image decoding for maps: PGM (P5 binary, P2 ASCII; hand-written) and PNG (the `png` crate).
//!
//! Output is 8-bit samples, top row first, 1 to 4 channels. 16-bit data is reduced to 8 bits:
//! PGM samples are scaled by `255 / maxval` (rounded), PNG keeps the high byte (`STRIP_16`), which
//! is what SDL_image hands map_server. Palettes and low bit depths are expanded to 8-bit gray,
//! RGB or RGBA (`EXPAND`).

use std::path::Path;

use crate::map::{MapError, MapProblem};

/// Largest image accepted, in pixels (a corrupted header must not trigger a huge allocation).
pub const MAX_PIXELS: usize = 1 << 28;

/// A decoded image: 8-bit samples, top row first, `channels` interleaved samples per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct DecodedImage {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub samples: Vec<u8>,
}

pub(crate) fn decode_image(bytes: &[u8], file: &Path) -> Result<DecodedImage, MapError> {
    if bytes.starts_with(&[0x89, b'P', b'N', b'G']) {
        decode_png(bytes, file)
    } else if bytes.starts_with(b"P5") || bytes.starts_with(b"P2") {
        decode_pgm(bytes, file)
    } else if bytes.is_empty() {
        Err(MapError::new(
            file,
            "header",
            MapProblem::Truncated {
                expected: 2,
                found: 0,
            },
        ))
    } else {
        let magic: String = bytes
            .iter()
            .take(4)
            .map(|&b| if b.is_ascii_graphic() { b as char } else { '?' })
            .collect();
        Err(MapError::new(
            file,
            "header",
            MapProblem::Unsupported(format!(
                "image format with magic `{magic}`: expected PGM (P5, P2) or PNG"
            )),
        ))
    }
}

fn check_size(width: usize, height: usize, file: &Path) -> Result<usize, MapError> {
    let n = width
        .checked_mul(height)
        .filter(|&n| n > 0 && n <= MAX_PIXELS);
    n.ok_or_else(|| {
        MapError::new(
            file,
            "size",
            MapProblem::Invalid(format!(
                "{width} x {height} pixels: must be non-empty and at most {MAX_PIXELS} pixels"
            )),
        )
    })
}

/// Reads PGM header tokens (with `#` comments) from `pos`.
struct PgmTokens<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl PgmTokens<'_> {
    fn next_token(&mut self) -> Option<&[u8]> {
        loop {
            while self.pos < self.bytes.len() && self.bytes[self.pos].is_ascii_whitespace() {
                self.pos += 1;
            }
            if self.pos < self.bytes.len() && self.bytes[self.pos] == b'#' {
                while self.pos < self.bytes.len() && self.bytes[self.pos] != b'\n' {
                    self.pos += 1;
                }
                continue;
            }
            break;
        }
        let start = self.pos;
        while self.pos < self.bytes.len()
            && !self.bytes[self.pos].is_ascii_whitespace()
            && self.bytes[self.pos] != b'#'
        {
            self.pos += 1;
        }
        (self.pos > start).then(|| &self.bytes[start..self.pos])
    }

    fn number(&mut self, file: &Path, field: &str, max: u64) -> Result<u64, MapError> {
        let token = self.next_token().ok_or_else(|| {
            MapError::new(
                file,
                field,
                MapProblem::Truncated {
                    expected: 1,
                    found: 0,
                },
            )
        })?;
        let text = std::str::from_utf8(token).unwrap_or("?");
        let v: u64 = text.parse().map_err(|_| {
            MapError::new(
                file,
                field,
                MapProblem::Syntax {
                    line: 0,
                    message: format!("not a non-negative integer: `{text}`"),
                },
            )
        })?;
        if v > max {
            return Err(MapError::new(
                file,
                field,
                MapProblem::Invalid(format!("{v} exceeds {max}")),
            ));
        }
        Ok(v)
    }
}

fn decode_pgm(bytes: &[u8], file: &Path) -> Result<DecodedImage, MapError> {
    let binary = bytes[1] == b'5';
    let mut t = PgmTokens { bytes, pos: 2 };
    if !bytes
        .get(2)
        .is_some_and(|b| b.is_ascii_whitespace() || *b == b'#')
    {
        return Err(MapError::new(
            file,
            "header",
            MapProblem::Syntax {
                line: 1,
                message: "magic number not followed by whitespace".into(),
            },
        ));
    }
    let width = t.number(file, "width", u32::MAX.into())? as usize;
    let height = t.number(file, "height", u32::MAX.into())? as usize;
    let maxval = t.number(file, "maxval", 65535)?;
    if maxval == 0 {
        return Err(MapError::new(
            file,
            "maxval",
            MapProblem::Invalid("must be 1..=65535".into()),
        ));
    }
    let n = check_size(width, height, file)?;
    let scale = |v: u64| -> u8 {
        if maxval == 255 {
            v as u8
        } else {
            ((v * 255 + maxval / 2) / maxval) as u8
        }
    };
    // Room for what the file can hold, not what its header claims: a binary raster is checked
    // below before any sample is read, and an ASCII sample takes at least two bytes.
    let ascii_room = (bytes.len().saturating_sub(t.pos) / 2).saturating_add(1);
    let mut samples = Vec::with_capacity(if binary { 0 } else { n.min(ascii_room) });
    if binary {
        // Exactly one whitespace byte separates maxval from the raster.
        let start = t.pos + 1;
        if t.pos >= bytes.len() || !bytes[t.pos].is_ascii_whitespace() {
            return Err(MapError::new(
                file,
                "pixels",
                MapProblem::Truncated {
                    expected: n,
                    found: 0,
                },
            ));
        }
        let bytes_per = if maxval > 255 { 2 } else { 1 };
        let need = n * bytes_per;
        let raster = bytes.get(start..).unwrap_or(&[]);
        if raster.len() < need {
            return Err(MapError::new(
                file,
                "pixels",
                MapProblem::Truncated {
                    expected: need,
                    found: raster.len(),
                },
            ));
        }
        samples.reserve_exact(n);
        for i in 0..n {
            let v = if bytes_per == 2 {
                u64::from(u16::from_be_bytes([raster[2 * i], raster[2 * i + 1]]))
            } else {
                u64::from(raster[i])
            };
            if v > maxval {
                return Err(MapError::new(
                    file,
                    "pixels",
                    MapProblem::Invalid(format!("sample {v} at pixel {i} exceeds maxval {maxval}")),
                ));
            }
            samples.push(scale(v));
        }
    } else {
        for i in 0..n {
            let Some(token) = t.next_token() else {
                return Err(MapError::new(
                    file,
                    "pixels",
                    MapProblem::Truncated {
                        expected: n,
                        found: i,
                    },
                ));
            };
            let text = std::str::from_utf8(token).unwrap_or("?");
            let v: u64 = text.parse().map_err(|_| {
                MapError::new(
                    file,
                    "pixels",
                    MapProblem::Syntax {
                        line: 0,
                        message: format!("pixel {i}: not an integer: `{text}`"),
                    },
                )
            })?;
            if v > maxval {
                return Err(MapError::new(
                    file,
                    "pixels",
                    MapProblem::Invalid(format!("sample {v} at pixel {i} exceeds maxval {maxval}")),
                ));
            }
            samples.push(scale(v));
        }
    }
    Ok(DecodedImage {
        width,
        height,
        channels: 1,
        samples,
    })
}

fn png_error(file: &Path, field: &str, e: png::DecodingError) -> MapError {
    use png::DecodingError as E;
    let problem = match e {
        E::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => MapProblem::Truncated {
            expected: 1,
            found: 0,
        },
        E::IoError(io) => MapProblem::Io(io),
        E::LimitsExceeded => MapProblem::Invalid("image exceeds the decoder's limits".into()),
        other => MapProblem::Invalid(other.to_string()),
    };
    MapError::new(file, field, problem)
}

fn decode_png(bytes: &[u8], file: &Path) -> Result<DecodedImage, MapError> {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder
        .read_info()
        .map_err(|e| png_error(file, "IHDR", e))?;
    let (width, height) = {
        let info = reader.info();
        (info.width as usize, info.height as usize)
    };
    let n = check_size(width, height, file)?;
    let (color, depth) = reader.output_color_type();
    if depth != png::BitDepth::Eight {
        return Err(MapError::new(
            file,
            "IHDR",
            MapProblem::Unsupported(format!("output bit depth {depth:?}")),
        ));
    }
    let channels = color.samples();
    let size = n
        .checked_mul(channels)
        .ok_or_else(|| MapError::new(file, "size", MapProblem::Invalid("too large".into())))?;
    // Deflate expands at most about 1032-fold, and the decoder's expansion of 1-bit palette
    // indices to RGBA at most 32-fold more: a header that claims more than the file could hold is
    // refused before the buffer is allocated.
    const MOST_DECODED_PER_BYTE: usize = 1032 * 32;
    let room = bytes.len().saturating_mul(MOST_DECODED_PER_BYTE);
    let wanted = reader.output_buffer_size().max(size);
    if wanted > room {
        return Err(MapError::new(
            file,
            "IDAT",
            MapProblem::Truncated {
                expected: wanted,
                found: room,
            },
        ));
    }
    let mut buf = vec![0u8; wanted];
    let frame = reader
        .next_frame(&mut buf)
        .map_err(|e| png_error(file, "IDAT", e))?;
    if frame.width as usize != width
        || frame.height as usize != height
        || frame.line_size < width * channels
    {
        return Err(MapError::new(
            file,
            "IDAT",
            MapProblem::Invalid("frame size differs from the header".into()),
        ));
    }
    let mut samples = Vec::with_capacity(size);
    for row in 0..height {
        let start = row * frame.line_size;
        samples.extend_from_slice(&buf[start..start + width * channels]);
    }
    Ok(DecodedImage {
        width,
        height,
        channels,
        samples,
    })
}

/// Encodes 8-bit samples (top row first) as a PNG: 1 channel gray, 3 RGB, 4 RGBA.
#[cfg(any(test, feature = "render"))]
pub(crate) fn encode_png(
    width: u32,
    height: u32,
    channels: usize,
    samples: &[u8],
) -> Result<Vec<u8>, png::EncodingError> {
    let mut out = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut out, width, height);
        encoder.set_color(match channels {
            1 => png::ColorType::Grayscale,
            2 => png::ColorType::GrayscaleAlpha,
            3 => png::ColorType::Rgb,
            _ => png::ColorType::Rgba,
        });
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(samples)?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f() -> &'static Path {
        Path::new("t.pgm")
    }

    #[test]
    fn p2_with_comments_and_maxval() {
        let img = decode_pgm(b"P2\n# c\n3 1\n# d\n15\n0 15 7\n", f()).unwrap();
        assert_eq!(img.samples, vec![0, 255, 119]);
    }

    #[test]
    fn p5_sixteen_bit() {
        let mut b = b"P5 2 1 65535\n".to_vec();
        b.extend_from_slice(&[0xff, 0xff, 0x00, 0x00]);
        let img = decode_pgm(&b, f()).unwrap();
        assert_eq!(img.samples, vec![255, 0]);
    }

    #[test]
    fn truncated_raster_is_named() {
        let e = decode_pgm(b"P5 4 4 255\n\x00\x00", f()).unwrap_err();
        assert_eq!(e.field, "pixels");
        assert!(matches!(
            e.problem,
            MapProblem::Truncated {
                expected: 16,
                found: 2
            }
        ));
        assert_eq!(decode_pgm(b"P5 4", f()).unwrap_err().field, "height");
        assert_eq!(
            decode_pgm(b"P2 2 1 255 3 300", f()).unwrap_err().field,
            "pixels"
        );
        assert_eq!(
            decode_pgm(b"P5 99999 99999 255\n", f()).unwrap_err().field,
            "size"
        );
    }

    #[test]
    fn png_round_trip_gray_and_rgb() {
        let bytes = encode_png(2, 1, 1, &[10, 200]).unwrap();
        let img = decode_png(&bytes, Path::new("t.png")).unwrap();
        assert_eq!((img.width, img.height, img.channels), (2, 1, 1));
        assert_eq!(img.samples, vec![10, 200]);
        let bytes = encode_png(1, 2, 3, &[1, 2, 3, 4, 5, 6]).unwrap();
        let img = decode_png(&bytes, Path::new("t.png")).unwrap();
        assert_eq!(img.channels, 3);
        assert_eq!(img.samples, vec![1, 2, 3, 4, 5, 6]);
    }
}
