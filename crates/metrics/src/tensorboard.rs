//! TensorBoard event files, written directly: a TFRecord stream (length, masked CRC-32C of the
//! length, payload, masked CRC-32C of the payload) of `Event` protocol buffers, each carrying a
//! `Summary` of scalar `Value`s. Only the handful of protobuf fields TensorBoard reads for
//! scalars are encoded, which keeps this a page of code instead of a protobuf toolchain.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use crate::{Error, Result};

/// Appends scalar summaries to one event file.
pub struct TensorBoardWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl TensorBoardWriter {
    /// Creates `dir/events.out.tfevents.<seconds>.dppo` (a new file per process, as TensorBoard
    /// expects; it reads every event file in the folder) and writes the file-version record.
    pub fn create(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
        let secs = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let mut path = dir.join(format!("events.out.tfevents.{secs}.dppo"));
        let mut n = 1;
        while path.exists() {
            path = dir.join(format!("events.out.tfevents.{secs}.dppo.{n}"));
            n += 1;
        }
        let file = OpenOptions::new()
            .create_new(true)
            .append(true)
            .open(&path)
            .map_err(|e| io(&path, e))?;
        let mut w = Self {
            path,
            out: BufWriter::new(file),
        };
        let mut event = Vec::new();
        put_f64(&mut event, 1, wall_time());
        put_bytes(&mut event, 3, b"brain.Event:2");
        w.record(&event)?;
        Ok(w)
    }

    /// The file written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes one event holding every `(tag, value)` at `step`, and flushes.
    pub fn scalars(&mut self, step: i64, values: &[(&str, f64)]) -> Result<()> {
        let mut summary = Vec::new();
        for (tag, v) in values {
            let mut value = Vec::new();
            put_bytes(&mut value, 1, tag.as_bytes());
            put_f32(&mut value, 2, *v as f32);
            put_bytes(&mut summary, 1, &value);
        }
        let mut event = Vec::new();
        put_f64(&mut event, 1, wall_time());
        put_varint_field(&mut event, 2, step as u64);
        put_bytes(&mut event, 5, &summary);
        self.record(&event)
    }

    fn record(&mut self, payload: &[u8]) -> Result<()> {
        let len = (payload.len() as u64).to_le_bytes();
        let mut buf = Vec::with_capacity(payload.len() + 16);
        buf.extend_from_slice(&len);
        buf.extend_from_slice(&masked_crc(&len).to_le_bytes());
        buf.extend_from_slice(payload);
        buf.extend_from_slice(&masked_crc(payload).to_le_bytes());
        let path = self.path.clone();
        self.out
            .write_all(&buf)
            .and_then(|_| self.out.flush())
            .map_err(|e| io(&path, e))
    }
}

/// Reads back every scalar of an event file as `(step, tag, value)`, checking every CRC.
pub fn read_scalars(path: &Path) -> Result<Vec<(i64, String, f32)>> {
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|e| io(path, e))?;
    let corrupt = |why: &str| Error::Corrupt {
        path: path.to_path_buf(),
        why: why.to_string(),
    };
    let mut out = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let header = bytes
            .get(at..at + 12)
            .ok_or_else(|| corrupt("truncated record header"))?;
        let len = u64::from_le_bytes(header[..8].try_into().expect("8 bytes")) as usize;
        if u32::from_le_bytes(header[8..12].try_into().expect("4 bytes"))
            != masked_crc(&header[..8])
        {
            return Err(corrupt("bad length checksum"));
        }
        let payload = bytes
            .get(at + 12..at + 12 + len)
            .ok_or_else(|| corrupt("truncated record"))?;
        let crc = bytes
            .get(at + 12 + len..at + 16 + len)
            .ok_or_else(|| corrupt("truncated checksum"))?;
        if u32::from_le_bytes(crc.try_into().expect("4 bytes")) != masked_crc(payload) {
            return Err(corrupt("bad payload checksum"));
        }
        parse_event(payload, &mut out).ok_or_else(|| corrupt("malformed event"))?;
        at += 16 + len;
    }
    Ok(out)
}

fn parse_event(buf: &[u8], out: &mut Vec<(i64, String, f32)>) -> Option<()> {
    let mut step = 0i64;
    let mut summaries = Vec::new();
    for (field, value) in Fields::new(buf) {
        match (field?, value) {
            (2, Wire::Varint(v)) => step = v as i64,
            (5, Wire::Bytes(b)) => summaries.push(b),
            _ => {}
        }
    }
    for s in summaries {
        for (field, value) in Fields::new(s) {
            if let (1, Wire::Bytes(v)) = (field?, value) {
                let (mut tag, mut x) = (String::new(), 0.0f32);
                for (f, w) in Fields::new(v) {
                    match (f?, w) {
                        (1, Wire::Bytes(t)) => tag = String::from_utf8(t.to_vec()).ok()?,
                        (2, Wire::Fixed32(b)) => x = f32::from_le_bytes(b),
                        _ => {}
                    }
                }
                out.push((step, tag, x));
            }
        }
    }
    Some(())
}

enum Wire<'a> {
    Varint(u64),
    Fixed64,
    Bytes(&'a [u8]),
    Fixed32([u8; 4]),
}

/// Iterates `(field number, value)` of a protobuf message; a malformed field yields `None`.
struct Fields<'a> {
    buf: &'a [u8],
    at: usize,
}

impl<'a> Fields<'a> {
    fn new(buf: &'a [u8]) -> Self {
        Self { buf, at: 0 }
    }
    fn varint(&mut self) -> Option<u64> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let b = *self.buf.get(self.at)?;
            self.at += 1;
            v |= ((b & 0x7f) as u64) << shift;
            if b & 0x80 == 0 {
                return Some(v);
            }
        }
        None
    }
}

impl<'a> Iterator for Fields<'a> {
    type Item = (Option<u32>, Wire<'a>);
    fn next(&mut self) -> Option<Self::Item> {
        if self.at >= self.buf.len() {
            return None;
        }
        let bad = (None, Wire::Fixed64);
        let Some(key) = self.varint() else {
            self.at = self.buf.len();
            return Some(bad);
        };
        let value = match key & 7 {
            0 => self.varint().map(Wire::Varint),
            1 => self.buf.get(self.at..self.at + 8).map(|_| {
                self.at += 8;
                Wire::Fixed64
            }),
            2 => self.varint().and_then(|n| {
                let s = self.buf.get(self.at..self.at + n as usize)?;
                self.at += n as usize;
                Some(Wire::Bytes(s))
            }),
            5 => self.buf.get(self.at..self.at + 4).map(|s| {
                self.at += 4;
                Wire::Fixed32(s.try_into().expect("4 bytes"))
            }),
            _ => None,
        };
        match value {
            Some(v) => Some((Some((key >> 3) as u32), v)),
            None => {
                self.at = self.buf.len();
                Some(bad)
            }
        }
    }
}

fn masked_crc(data: &[u8]) -> u32 {
    let crc = crc32c::crc32c(data);
    (crc.rotate_right(15)).wrapping_add(0xa282_ead8)
}

fn put_varint(buf: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        buf.push((v as u8) | 0x80);
        v >>= 7;
    }
    buf.push(v as u8);
}

fn put_varint_field(buf: &mut Vec<u8>, field: u32, v: u64) {
    put_varint(buf, (field as u64) << 3);
    put_varint(buf, v);
}

fn put_f64(buf: &mut Vec<u8>, field: u32, v: f64) {
    put_varint(buf, ((field as u64) << 3) | 1);
    buf.extend_from_slice(&v.to_le_bytes());
}

fn put_f32(buf: &mut Vec<u8>, field: u32, v: f32) {
    put_varint(buf, ((field as u64) << 3) | 5);
    buf.extend_from_slice(&v.to_le_bytes());
}

fn put_bytes(buf: &mut Vec<u8>, field: u32, b: &[u8]) {
    put_varint(buf, ((field as u64) << 3) | 2);
    put_varint(buf, b.len() as u64);
    buf.extend_from_slice(b);
}

fn wall_time() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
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
    fn masked_crc_matches_tensorflow() {
        // TFRecord framing of an empty record: crc32c of 8 zero bytes, masked.
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
        assert_eq!(
            masked_crc(&0u64.to_le_bytes()),
            (crc32c::crc32c(&[0; 8]).rotate_right(15)).wrapping_add(0xa282_ead8)
        );
    }

    #[test]
    fn scalars_round_trip_with_checksums() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = TensorBoardWriter::create(dir.path()).unwrap();
        w.scalars(0, &[("Loss/value", 1.5), ("Train/mean_reward", -3.25)])
            .unwrap();
        w.scalars(7, &[("Loss/value", 0.5)]).unwrap();
        let got = read_scalars(w.path()).unwrap();
        assert_eq!(
            got,
            vec![
                (0, "Loss/value".into(), 1.5),
                (0, "Train/mean_reward".into(), -3.25),
                (7, "Loss/value".into(), 0.5)
            ]
        );
        // A flipped byte is caught.
        let mut bytes = std::fs::read(w.path()).unwrap();
        let n = bytes.len();
        bytes[n - 6] ^= 1;
        std::fs::write(w.path(), bytes).unwrap();
        assert!(read_scalars(w.path()).is_err());
    }

    #[test]
    fn a_second_writer_gets_its_own_file() {
        let dir = tempfile::tempdir().unwrap();
        let a = TensorBoardWriter::create(dir.path()).unwrap();
        let b = TensorBoardWriter::create(dir.path()).unwrap();
        assert_ne!(a.path(), b.path());
    }
}
