//! The error type of jointplan-io.

use std::path::PathBuf;

use jointplan_schemas::RejectReason;

/// Errors of reading and writing jointplan files.
///
/// Every variant that comes from a file names it, and the MCAP variants also give the byte
/// offset where reading stopped, so that a damaged file can be located and cut or recovered.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The operating system failed to open, read, seek or write a file.
    #[error("{}: I/O error: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// An MCAP file ends before it should: inside a record, or before its footer and end
    /// magic (or a record's length field points past the end of the file).
    #[error(
        "{}: MCAP file ends early: the record (or footer) at byte {offset} is incomplete, the \
         file is {file_len} bytes (truncated, or a corrupt length field)",
        path.display()
    )]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Offset of the record (or footer) that is incomplete.
        offset: u64,
        /// Length of the file.
        file_len: u64,
    },
    /// An MCAP file holds bytes that do not parse, fail a CRC, or point outside the file.
    #[error("{}: corrupt MCAP data at byte {offset}: {source}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// Offset of the record in which the fault was found.
        offset: u64,
        /// What the MCAP library reported.
        #[source]
        source: mcap::McapError,
    },
    /// Writing an MCAP file failed.
    #[error("{}: MCAP write failed: {source}", path.display())]
    McapWrite {
        /// The file.
        path: PathBuf,
        /// What the MCAP library reported.
        #[source]
        source: mcap::McapError,
    },
    /// Arrow failed to read or write an IPC file, or to build a batch.
    #[error("{}: Arrow error: {source}", path.display())]
    Arrow {
        /// The file.
        path: PathBuf,
        /// The Arrow error.
        #[source]
        source: arrow::error::ArrowError,
    },
    /// Parquet failed to read or write a file.
    #[error("{}: Parquet error: {source}", path.display())]
    Parquet {
        /// The file.
        path: PathBuf,
        /// The Parquet error.
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// A batch did not convert to or from the record type.
    #[error("{}: {source}", path.display())]
    Schema {
        /// The file.
        path: PathBuf,
        /// The conversion error.
        #[source]
        source: jointplan_schemas::Error,
    },
    /// A file holds records of another type than the one asked for.
    #[error("{}: file holds `{found}` records, `{expected}` were asked for", path.display())]
    WrongRecord {
        /// The file.
        path: PathBuf,
        /// The record type asked for.
        expected: &'static str,
        /// The record type named in the file's schema metadata.
        found: String,
    },
    /// The task map stored in a file is not valid JSON of a [`jointplan_schemas::TaskMap`].
    #[error("{}: task map `{name}` does not decode: {source}", path.display())]
    Task {
        /// The file.
        path: PathBuf,
        /// Metadata record or key holding the task map.
        name: String,
        /// The JSON error.
        #[source]
        source: serde_json::Error,
    },
    /// The task map stored in a file fails its CRC.
    #[error(
        "{}: task map `{name}` is corrupt (CRC-32 saved {saved}, calculated {calculated:08x})",
        path.display()
    )]
    TaskCrc {
        /// The file.
        path: PathBuf,
        /// Metadata record holding the task map.
        name: String,
        /// CRC stored next to it.
        saved: String,
        /// CRC of the JSON read.
        calculated: u32,
    },
    /// A task map record lacks the key that holds the JSON.
    #[error("{}: task map record `{name}` has no key `{key}`", path.display())]
    TaskMissingKey {
        /// The file.
        path: PathBuf,
        /// Metadata record holding the task map.
        name: String,
        /// The missing key.
        key: &'static str,
    },
    /// An observation with a negative time stamp cannot be written as an MCAP log time.
    #[error("observation of robot `{robot}` has negative time stamp {t_ns} ns")]
    NegativeTime {
        /// The robot.
        robot: String,
        /// The time stamp.
        t_ns: i64,
    },
    /// A robot id that cannot be part of a topic name (`/robots/<id>/observation`).
    #[error("robot id `{robot}` is empty or contains `/`")]
    InvalidRobotId {
        /// The robot id.
        robot: String,
    },
    /// An observation that would be rejected on reading is refused on writing.
    #[error("observation of robot `{robot}` at {t_ns} ns is invalid: {reason}")]
    InvalidObservation {
        /// The robot.
        robot: String,
        /// The time stamp.
        t_ns: i64,
        /// Why it is invalid.
        reason: RejectReason,
    },
    /// A time range whose end comes before its start.
    #[error("time range ends ({end_ns} ns) before it starts ({start_ns} ns)")]
    InvalidRange {
        /// Start, ns.
        start_ns: i64,
        /// End, ns.
        end_ns: i64,
    },
    /// The file name's extension names no format this crate reads or writes.
    #[error(
        "{}: unknown file extension (expected .mcap, .arrow, .ipc, .feather or .parquet)",
        path.display()
    )]
    UnknownFormat {
        /// The file.
        path: PathBuf,
    },
}

/// Result with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// The file the error is about, if it is about one.
    pub fn path(&self) -> Option<&std::path::Path> {
        match self {
            Error::Io { path, .. }
            | Error::Truncated { path, .. }
            | Error::Corrupt { path, .. }
            | Error::McapWrite { path, .. }
            | Error::Arrow { path, .. }
            | Error::Parquet { path, .. }
            | Error::Schema { path, .. }
            | Error::WrongRecord { path, .. }
            | Error::Task { path, .. }
            | Error::TaskCrc { path, .. }
            | Error::TaskMissingKey { path, .. }
            | Error::UnknownFormat { path } => Some(path),
            Error::NegativeTime { .. }
            | Error::InvalidRobotId { .. }
            | Error::InvalidObservation { .. }
            | Error::InvalidRange { .. } => None,
        }
    }

    /// The byte offset at which an MCAP file is damaged, for [`Error::Truncated`] and
    /// [`Error::Corrupt`].
    pub fn offset(&self) -> Option<u64> {
        match self {
            Error::Truncated { offset, .. } | Error::Corrupt { offset, .. } => Some(*offset),
            _ => None,
        }
    }
}

/// Attaches a path to I/O errors.
pub(crate) fn io_err(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_path_buf(),
        source,
    }
}
