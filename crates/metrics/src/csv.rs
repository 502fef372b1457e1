//! One CSV row per iteration. The header is fixed by the first row; a resumed run appends to the
//! same file when the header matches and starts a numbered new file when it does not.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// Appends rows of named scalars.
pub struct CsvWriter {
    path: PathBuf,
    file: File,
    columns: Vec<String>,
}

impl CsvWriter {
    /// Opens `path` for the given columns (writing the header if the file is new).
    pub fn open(path: &Path, columns: &[&str]) -> Result<Self> {
        let header = columns.join(",");
        let mut target = path.to_path_buf();
        let mut n = 1;
        while let Ok(f) = File::open(&target) {
            let first = BufReader::new(f)
                .lines()
                .next()
                .transpose()
                .map_err(|e| io(&target, e))?;
            if first.as_deref() == Some(header.as_str()) {
                break;
            }
            target = numbered(path, n);
            n += 1;
        }
        let fresh = !target.exists();
        let mut file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&target)
            .map_err(|e| io(&target, e))?;
        if fresh {
            writeln!(file, "{header}").map_err(|e| io(&target, e))?;
        }
        Ok(Self {
            path: target,
            file,
            columns: columns.iter().map(|c| c.to_string()).collect(),
        })
    }

    /// The file written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one row; `values` follow the column order.
    pub fn row(&mut self, values: &[f64]) -> Result<()> {
        assert_eq!(values.len(), self.columns.len(), "one value per column");
        let line = values
            .iter()
            .map(|v| format!("{v}"))
            .collect::<Vec<_>>()
            .join(",");
        let path = self.path.clone();
        writeln!(self.file, "{line}")
            .and_then(|_| self.file.flush())
            .map_err(|e| io(&path, e))
    }
}

fn numbered(path: &Path, n: usize) -> PathBuf {
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("log");
    path.with_file_name(format!("{stem}.{n}.csv"))
}

fn io(path: &Path, source: std::io::Error) -> Error {
    Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn appends_and_keeps_one_header() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("log.csv");
        CsvWriter::open(&p, &["iteration", "loss"])
            .unwrap()
            .row(&[0.0, 1.5])
            .unwrap();
        CsvWriter::open(&p, &["iteration", "loss"])
            .unwrap()
            .row(&[1.0, 0.5])
            .unwrap();
        assert_eq!(
            std::fs::read_to_string(&p).unwrap(),
            "iteration,loss\n0,1.5\n1,0.5\n"
        );
        let other = CsvWriter::open(&p, &["iteration", "kl"]).unwrap();
        assert_eq!(other.path(), dir.path().join("log.1.csv"));
    }
}
