//! The data layer's one error type: every reader, generator and transform of `lidar`
//! reports bad input through [`DataError`], naming the file (or the key) and the numbers.
//!
//! It is not for programming errors: those are `expect("invariant: ...")`.

use std::path::{Path, PathBuf};

/// Everything that can go wrong reading, writing or checking LiDAR data.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// An operating-system error on a file or directory.
    #[error("{op} {path}: {source}")]
    Io {
        /// What was being done ("read", "write", "list", "create").
        op: &'static str,
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },

    /// A binary file whose length is not a whole number of records.
    #[error(
        "{path}: truncated file: {len} bytes is not a multiple of the {record}-byte record \
         ({remainder} stray bytes after {records} whole records)"
    )]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Its length in bytes.
        len: u64,
        /// Bytes per record (16 for KITTI points, 20 for nuScenes points, 4 for labels).
        record: u64,
        /// Number of whole records in the file.
        records: u64,
        /// Bytes left over after the last whole record.
        remainder: u64,
    },

    /// A points file and its label file disagree on the number of points.
    #[error(
        "point/label count mismatch: {points_path} has {points} points but {labels_path} has \
         {labels} labels"
    )]
    CountMismatch {
        /// The points file.
        points_path: PathBuf,
        /// Number of points in it.
        points: u64,
        /// The label file.
        labels_path: PathBuf,
        /// Number of labels in it.
        labels: u64,
    },

    /// A table (nuScenes devkit JSON, a split list) that cannot be parsed or is inconsistent.
    #[error("{path}: bad table: {detail}")]
    BadTable {
        /// The table file.
        path: PathBuf,
        /// What is wrong, with the offending key or row.
        detail: String,
    },

    /// A label file holding a value that is no class id of its dataset.
    #[error(
        "{path}: {count} labels are out of range (the first, at point {point}, is {value}; the \
         largest valid id is {max})"
    )]
    LabelOutOfRange {
        /// The label file.
        path: PathBuf,
        /// Index of the first bad label.
        point: u64,
        /// Its value.
        value: u64,
        /// The largest valid raw id.
        max: u64,
        /// How many labels of the file are out of range.
        count: u64,
    },

    /// Anything else that is invalid: a value out of range, an unknown name, an empty split.
    #[error("invalid {what}: {detail}")]
    Invalid {
        /// What was invalid ("split", "domain", "scan index", ...).
        what: String,
        /// Why, with the numbers.
        detail: String,
    },
}

impl DataError {
    /// An [`DataError::Io`] for `path`.
    pub fn io(op: &'static str, path: impl AsRef<Path>, source: std::io::Error) -> Self {
        DataError::Io { op, path: path.as_ref().to_path_buf(), source }
    }

    /// A [`DataError::BadTable`] for `path`.
    pub fn table(path: impl AsRef<Path>, detail: impl Into<String>) -> Self {
        DataError::BadTable { path: path.as_ref().to_path_buf(), detail: detail.into() }
    }

    /// A [`DataError::Invalid`].
    pub fn invalid(what: impl Into<String>, detail: impl Into<String>) -> Self {
        DataError::Invalid { what: what.into(), detail: detail.into() }
    }

    /// The file this error is about, where there is one (the points file for a count mismatch).
    pub fn path(&self) -> Option<&Path> {
        match self {
            DataError::Io { path, .. }
            | DataError::Truncated { path, .. }
            | DataError::BadTable { path, .. }
            | DataError::LabelOutOfRange { path, .. } => Some(path),
            DataError::CountMismatch { points_path, .. } => Some(points_path),
            DataError::Invalid { .. } => None,
        }
    }
}

/// Shorthand for results of the data layer.
pub type Result<T, E = DataError> = std::result::Result<T, E>;
