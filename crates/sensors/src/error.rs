//! Typed errors of the sensor constructors and buffer-filling calls.

/// A sensor configuration or call that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SensorError {
    /// A parameter is NaN or infinite where a finite value is required.
    #[error("sensor parameter `{name}` must be finite, got {value}")]
    NotFinite {
        /// The parameter's name.
        name: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// A parameter that must be strictly positive is zero or negative.
    #[error("sensor parameter `{name}` must be > 0, got {value}")]
    NotPositive {
        /// The parameter's name.
        name: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// A parameter that must be non-negative is negative.
    #[error("sensor parameter `{name}` must be >= 0, got {value}")]
    Negative {
        /// The parameter's name.
        name: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// An interval whose lower end is not below its upper end.
    #[error("sensor interval `{name}` must have min < max, got [{min}, {max}]")]
    EmptyInterval {
        /// The interval's name.
        name: &'static str,
        /// Its lower end.
        min: f64,
        /// Its upper end.
        max: f64,
    },
    /// A LIDAR's beams span a whole turn or more, so that some would repeat others.
    #[error(
        "LIDAR beams span {span} rad ((beam_count - 1) x angle_increment): less than 2π needed"
    )]
    SpanOverOneTurn {
        /// The span from the first beam to the last, rad.
        span: f64,
    },
    /// A saved sensor state (read back with the `serde` feature) holds a value beyond what its
    /// configuration allows.
    #[error("saved sensor state `{name}` is {value}, at most {max} allowed")]
    StateOutOfRange {
        /// The state's field name.
        name: &'static str,
        /// The rejected value.
        value: f64,
        /// The largest allowed.
        max: f64,
    },
    /// A count is larger than the sensor allows (a configuration mistake, which would otherwise
    /// allocate that many beams or pixels).
    #[error("sensor parameter `{name}` is {value}, at most {max} allowed")]
    TooLarge {
        /// The parameter's name.
        name: &'static str,
        /// The count asked for (saturated for counts beyond `usize`).
        value: usize,
        /// The largest allowed.
        max: usize,
    },
    /// A polyline for [`checked_polyline`](crate::checked_polyline) has fewer than 2 points (3
    /// closed), a non-finite point, or spans less than a micrometre in x and y (parry's tree
    /// building divides by the spread of its segments).
    #[error(
        "polyline of {points} points is degenerate (too few, non-finite, or under a micrometre)"
    )]
    DegeneratePolyline {
        /// Its number of points.
        points: usize,
    },
    /// A count that must be at least one is zero.
    #[error("sensor parameter `{name}` must be at least 1")]
    Zero {
        /// The parameter's name.
        name: &'static str,
    },
    /// A [`SegmentGrid`](crate::SegmentGrid) would need too many cells (the map is too large for
    /// the cell size).
    #[error("segment grid would need {cells} cells (at most 2^24): use larger cells")]
    GridTooLarge {
        /// The cells the grid would need.
        cells: usize,
    },
    /// A caller's buffer has the wrong length.
    #[error("buffer `{name}` must hold {expected} values, got {actual}")]
    BufferLength {
        /// Which buffer.
        name: &'static str,
        /// The length the sensor needs.
        expected: usize,
        /// The length passed.
        actual: usize,
    },
}

pub(crate) fn finite(name: &'static str, value: f64) -> Result<f64, SensorError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(SensorError::NotFinite { name, value })
    }
}

pub(crate) fn positive(name: &'static str, value: f64) -> Result<f64, SensorError> {
    if finite(name, value)? > 0.0 {
        Ok(value)
    } else {
        Err(SensorError::NotPositive { name, value })
    }
}

pub(crate) fn non_negative(name: &'static str, value: f64) -> Result<f64, SensorError> {
    if finite(name, value)? >= 0.0 {
        Ok(value)
    } else {
        Err(SensorError::Negative { name, value })
    }
}

pub(crate) fn interval(name: &'static str, min: f64, max: f64) -> Result<(), SensorError> {
    finite(name, min)?;
    finite(name, max)?;
    if min < max {
        Ok(())
    } else {
        Err(SensorError::EmptyInterval { name, min, max })
    }
}

pub(crate) fn buffer(
    name: &'static str,
    expected: usize,
    actual: usize,
) -> Result<(), SensorError> {
    if expected == actual {
        Ok(())
    } else {
        Err(SensorError::BufferLength {
            name,
            expected,
            actual,
        })
    }
}
