//! What can go wrong reading or writing a record.

use std::path::PathBuf;

/// Each error names the file; CSV errors also the line and, where known, the column.
#[derive(Debug, thiserror::Error)]
pub enum RecordsError {
    #[error("{path}: {error}")]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    /// A CSV line that does not parse; `line` counts from 1 (the header).
    #[error("{path}, line {line}: {message}")]
    Csv {
        path: PathBuf,
        line: u64,
        message: String,
    },
    #[error("{path}: {message}")]
    Json { path: PathBuf, message: String },
    /// A file that parses but contradicts itself (named in the message).
    #[error("{path}: {message}")]
    Data { path: PathBuf, message: String },
}

impl RecordsError {
    pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> RecordsError + '_ {
        move |error| RecordsError::Io {
            path: path.to_path_buf(),
            error,
        }
    }
}
