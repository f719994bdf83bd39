//! The one error type of the core. Bad user input returns one of these; nothing panics.

use thiserror::Error as ThisError;

/// Everything that can go wrong in a core call, by kind, so that the bindings can map each kind to
/// the right Python exception (`ValueError`, `OverflowError`, `IndexError`, `TenextError`).
#[derive(Debug, Clone, PartialEq, ThisError)]
pub enum Error {
    /// An argument has the wrong shape, size or value (a voxel size <= 0, a kernel size of 0, ...).
    #[error("{0}")]
    InvalidArgument(String),
    /// A point coordinate is NaN or infinite.
    #[error("{count} point(s) have non-finite coordinates (NaN or Inf); the first is point {first}")]
    NonFinite {
        /// How many points are affected.
        count: usize,
        /// Index of the first affected point.
        first: usize,
    },
    /// A coordinate (possibly after adding the kernel reach) is outside the packable key range.
    #[error("{what} = {value} is outside the supported range [{min}, {max}]")]
    Overflow {
        /// Which quantity overflowed (e.g. "x coordinate + kernel reach").
        what: String,
        /// The offending value.
        value: i64,
        /// Smallest supported value.
        min: i64,
        /// Largest supported value.
        max: i64,
    },
    /// An index is outside the array it points into.
    #[error("{what} index {index} is out of bounds for length {len}")]
    IndexOutOfBounds {
        /// Which index array.
        what: String,
        /// The offending index.
        index: i64,
        /// The length of the array it indexes.
        len: usize,
    },
    /// A result would need more memory than the documented limit allows.
    #[error("{0}")]
    TooLarge(String),
}

/// Result alias used by every fallible core function.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Shorthand for [`Error::InvalidArgument`].
    pub fn invalid(msg: impl Into<String>) -> Self {
        Error::InvalidArgument(msg.into())
    }
}

/// `rows * cols`, or [`Error::TooLarge`] naming `what` when it overflows.
pub(crate) fn rows_times(what: &str, rows: usize, cols: usize) -> Result<usize> {
    rows.checked_mul(cols).ok_or_else(|| Error::TooLarge(format!("{what}: {rows} x {cols} overflows")))
}

/// A buffer of `want` values: [`Error::InvalidArgument`] naming `what` otherwise.
pub(crate) fn check_len(what: &str, got: usize, want: usize) -> Result<()> {
    if got != want {
        return Err(Error::invalid(format!("{what} has {got} values, expected {want}")));
    }
    Ok(())
}

/// A row-major `rows x cols` buffer: as [`check_len`], with the shape in the message.
pub(crate) fn check_matrix_len(what: &str, got: usize, rows: usize, cols: usize) -> Result<()> {
    let want = rows_times(what, rows, cols)?;
    if got != want {
        return Err(Error::invalid(format!("{what} has {got} values, expected {rows} x {cols} = {want}")));
    }
    Ok(())
}
