//! CSV tables with the `csv` crate: an appending writer that writes the header once, and a
//! reader by header name whose errors name the file, the line and the column.

use crate::RecordsError;
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::fs::{File, OpenOptions};
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Rows appended to one CSV file; a new (or empty) file gets the header first.
pub(crate) struct Appender {
    path: PathBuf,
    writer: csv::Writer<BufWriter<File>>,
    /// The file had no header yet: serialised rows write theirs, cells need [`Self::cells`].
    pub(crate) is_new: bool,
}

impl Appender {
    pub(crate) fn open(path: &Path) -> Result<Appender, RecordsError> {
        let is_new = std::fs::metadata(path)
            .map(|m| m.len() == 0)
            .unwrap_or(true);
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(RecordsError::io(path))?;
        let writer = csv::WriterBuilder::new()
            .has_headers(is_new)
            .from_writer(BufWriter::new(file));
        Ok(Appender {
            path: path.to_path_buf(),
            writer,
            is_new,
        })
    }

    pub(crate) fn append(&mut self, row: &impl Serialize) -> Result<(), RecordsError> {
        self.writer.serialize(row).map_err(|err| self.error(err))
    }

    /// One line of cells as they are (a header, or a row written cell by cell).
    pub(crate) fn cells<T: AsRef<[u8]>>(&mut self, cells: &[T]) -> Result<(), RecordsError> {
        self.writer
            .write_record(cells)
            .map_err(|err| self.error(err))
    }

    pub(crate) fn flush(&mut self) -> Result<(), RecordsError> {
        self.writer.flush().map_err(RecordsError::io(&self.path))
    }

    fn error(&self, err: csv::Error) -> RecordsError {
        match err.into_kind() {
            csv::ErrorKind::Io(error) => RecordsError::Io {
                path: self.path.clone(),
                error,
            },
            other => RecordsError::Data {
                path: self.path.clone(),
                message: format!("cannot write a row: {other:?}"),
            },
        }
    }
}

/// All rows of the CSV file `path`, by header name (any table, not only the run folder's). Columns the type marks `#[serde(default)]` may be
/// absent (files written before they existed); blank lines are skipped.
pub fn read_rows<T: DeserializeOwned>(path: &Path) -> Result<Vec<T>, RecordsError> {
    let text = std::fs::read(path).map_err(RecordsError::io(path))?;
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(text.as_slice());
    let headers = reader
        .headers()
        .map_err(|err| csv_error(path, &text, err, None))?
        .clone();
    if headers.is_empty() {
        return Err(RecordsError::Csv {
            path: path.to_path_buf(),
            line: 1,
            message: "empty file, no header".into(),
        });
    }
    let mut rows = Vec::new();
    for record in reader.records() {
        let record = record.map_err(|err| csv_error(path, &text, err, None))?;
        let row = record
            .deserialize(Some(&headers))
            .map_err(|err| csv_error(path, &text, err, Some((&headers, &record))))?;
        rows.push(row);
    }
    Ok(rows)
}

/// The csv crate's error as ours: the line, and for a bad value its column and the value.
fn csv_error(
    path: &Path,
    text: &[u8],
    err: csv::Error,
    row: Option<(&csv::StringRecord, &csv::StringRecord)>,
) -> RecordsError {
    // The line from the byte offset: csv's own count leaves out the blank lines it skips, and
    // a record's offset is where its skipped blank lines began.
    let line_at = |p: &csv::Position| {
        let mut at = (p.byte() as usize).min(text.len());
        while text.get(at).is_some_and(|b| matches!(b, b'\n' | b'\r')) {
            at += 1;
        }
        1 + text[..at].iter().filter(|&&b| b == b'\n').count() as u64
    };
    let line = err.position().map_or(0, line_at);
    let message = match err.into_kind() {
        csv::ErrorKind::Io(error) => {
            return RecordsError::Io {
                path: path.to_path_buf(),
                error,
            }
        }
        csv::ErrorKind::UnequalLengths {
            expected_len, len, ..
        } => format!("{len} fields, the header has {expected_len} columns"),
        csv::ErrorKind::Deserialize { err, .. } => {
            let field = err.field().and_then(|i| usize::try_from(i).ok());
            match (field, row) {
                (Some(i), Some((headers, record))) => format!(
                    "column {}: {:?} is not valid ({})",
                    headers.get(i).unwrap_or("?"),
                    record.get(i).unwrap_or(""),
                    err.kind()
                ),
                _ => err.kind().to_string(),
            }
        }
        other => format!("{other:?}"),
    };
    let line = match (line, row) {
        (0, Some((_, record))) => record.position().map_or(0, line_at),
        _ => line,
    };
    RecordsError::Csv {
        path: path.to_path_buf(),
        line,
        message,
    }
}
