//! Videos from RGB frames: animated GIFs (anyone can open them, no encoder to install) and,
//! where `ffmpeg` is on the PATH, H.264 MP4s (smaller, full colour). No Rust crate encodes
//! H.264 without building a C codec of its own, so MP4 goes through the system's encoder.
//!
//! Frames are quantised to a 256-colour palette each (NeuQuant, the `gif` crate's); the file is
//! written under a temporary name and renamed when finished, so a killed run leaves no
//! half-written video.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// Writes RGB frames of one size to a looping GIF.
pub struct GifWriter {
    encoder: Option<gif::Encoder<BufWriter<File>>>,
    path: PathBuf,
    tmp: PathBuf,
    width: u16,
    height: u16,
    delay_cs: u16,
    frames: usize,
}

impl GifWriter {
    /// A GIF of `width × height` frames shown `1/fps` s each (rounded to GIF's 10 ms steps).
    pub fn create(path: &Path, width: usize, height: usize, fps: f64) -> Result<Self> {
        let corrupt = |why: String| Error::Corrupt {
            path: path.to_path_buf(),
            why,
        };
        let (Ok(w), Ok(h)) = (u16::try_from(width), u16::try_from(height)) else {
            return Err(corrupt(format!("{width}×{height} is too large for a GIF")));
        };
        if !(fps > 0.0 && fps <= 100.0) {
            return Err(corrupt(format!(
                "{fps} frames per second: must be in (0, 100]"
            )));
        }
        let tmp = path.with_extension("gif.tmp");
        let file = File::create(&tmp).map_err(|source| Error::Io {
            path: tmp.clone(),
            source,
        })?;
        let mut encoder = gif::Encoder::new(BufWriter::new(file), w, h, &[])
            .map_err(|e| corrupt(e.to_string()))?;
        encoder
            .set_repeat(gif::Repeat::Infinite)
            .map_err(|e| corrupt(e.to_string()))?;
        Ok(Self {
            encoder: Some(encoder),
            path: path.to_path_buf(),
            tmp,
            width: w,
            height: h,
            delay_cs: (100.0 / fps).round().max(1.0) as u16,
            frames: 0,
        })
    }

    /// Appends one frame: `width × height × 3` bytes, RGB, top row first.
    pub fn push_rgb(&mut self, rgb: &[u8]) -> Result<()> {
        let expected = self.width as usize * self.height as usize * 3;
        let corrupt = |why: String| Error::Corrupt {
            path: self.path.clone(),
            why,
        };
        if rgb.len() != expected {
            return Err(corrupt(format!(
                "frame has {} bytes, expected {expected}",
                rgb.len()
            )));
        }
        // Speed 30, NeuQuant's fastest sampling: flat-shaded scenes of a few dozen colours lose
        // nothing visible to it.
        let mut frame = gif::Frame::from_rgb_speed(self.width, self.height, rgb, 30);
        frame.delay = self.delay_cs;
        let encoder = self.encoder.as_mut().expect("not finished");
        encoder
            .write_frame(&frame)
            .map_err(|e| corrupt(e.to_string()))?;
        self.frames += 1;
        Ok(())
    }

    /// Frames written so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Ends the file and moves it to its name.
    pub fn finish(mut self) -> Result<()> {
        let encoder = self.encoder.take().expect("finished once");
        let writer = encoder.into_inner().map_err(|source| Error::Io {
            path: self.tmp.clone(),
            source,
        })?;
        writer
            .into_inner()
            .map_err(|e| Error::Io {
                path: self.tmp.clone(),
                source: e.into_error(),
            })?
            .sync_all()
            .map_err(|source| Error::Io {
                path: self.tmp.clone(),
                source,
            })?;
        std::fs::rename(&self.tmp, &self.path).map_err(|source| Error::Io {
            path: self.path.clone(),
            source,
        })
    }
}

/// Writes RGB frames of one size to an H.264 MP4 through `ffmpeg` (frames piped in raw), under
/// a temporary name that is renamed when the encoder finished cleanly.
pub struct Mp4Writer {
    child: Option<std::process::Child>,
    path: PathBuf,
    tmp: PathBuf,
    frame_bytes: usize,
    frames: usize,
}

impl Mp4Writer {
    /// An MP4 of `width × height` frames at `fps`; an error says so when `ffmpeg` is missing.
    pub fn create(path: &Path, width: usize, height: usize, fps: f64) -> Result<Self> {
        use std::process::{Command, Stdio};
        let corrupt = |why: String| Error::Corrupt {
            path: path.to_path_buf(),
            why,
        };
        if !width.is_multiple_of(2) || !height.is_multiple_of(2) || width == 0 || height == 0 {
            return Err(corrupt(format!(
                "{width}×{height}: H.264 in yuv420p needs even, nonzero sizes"
            )));
        }
        if !(fps > 0.0 && fps.is_finite()) {
            return Err(corrupt(format!("{fps} frames per second: must be > 0")));
        }
        let tmp = path.with_extension("tmp.mp4");
        let child = Command::new("ffmpeg")
            .args([
                "-loglevel",
                "error",
                "-y",
                "-f",
                "rawvideo",
                "-pix_fmt",
                "rgb24",
            ])
            .args(["-s", &format!("{width}x{height}"), "-r", &format!("{fps}")])
            .args(["-i", "-", "-an", "-c:v", "libx264", "-pix_fmt", "yuv420p"])
            .args(["-movflags", "+faststart"])
            .arg(&tmp)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| {
                corrupt(format!(
                    "an MP4 needs ffmpeg on the PATH ({e}; Debian: apt-get install ffmpeg); \
                     a GIF needs nothing"
                ))
            })?;
        Ok(Self {
            child: Some(child),
            path: path.to_path_buf(),
            tmp,
            frame_bytes: width * height * 3,
            frames: 0,
        })
    }

    /// Appends one frame: `width × height × 3` bytes, RGB, top row first.
    pub fn push_rgb(&mut self, rgb: &[u8]) -> Result<()> {
        use std::io::Write;
        if rgb.len() != self.frame_bytes {
            return Err(Error::Corrupt {
                path: self.path.clone(),
                why: format!(
                    "frame has {} bytes, expected {}",
                    rgb.len(),
                    self.frame_bytes
                ),
            });
        }
        let child = self.child.as_mut().expect("not finished");
        let stdin = child.stdin.as_mut().expect("piped");
        stdin.write_all(rgb).map_err(|source| Error::Io {
            path: self.tmp.clone(),
            source,
        })?;
        self.frames += 1;
        Ok(())
    }

    /// Frames written so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Closes the encoder's input, waits for it and moves the file to its name.
    pub fn finish(mut self) -> Result<()> {
        let mut child = self.child.take().expect("finished once");
        drop(child.stdin.take());
        let out = child.wait_with_output().map_err(|source| Error::Io {
            path: self.tmp.clone(),
            source,
        })?;
        if !out.status.success() {
            let _ = std::fs::remove_file(&self.tmp);
            let why = String::from_utf8_lossy(&out.stderr);
            return Err(Error::Corrupt {
                path: self.path.clone(),
                why: format!(
                    "ffmpeg failed ({}): {}",
                    out.status,
                    why.lines().next().unwrap_or("")
                ),
            });
        }
        std::fs::rename(&self.tmp, &self.path).map_err(|source| Error::Io {
            path: self.path.clone(),
            source,
        })
    }
}

impl Drop for Mp4Writer {
    fn drop(&mut self) {
        // Unfinished (an error on the way): stop the encoder and leave no partial file.
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Writes one RGB frame (`width × height × 3` bytes, top row first) as a PNG, under a temporary
/// name first: a still of a video, for documents and quick looks.
pub fn write_png_rgb(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<()> {
    let corrupt = |why: String| Error::Corrupt {
        path: path.to_path_buf(),
        why,
    };
    if rgb.len() != width * height * 3 {
        return Err(corrupt(format!(
            "frame has {} bytes, expected {}",
            rgb.len(),
            width * height * 3
        )));
    }
    let (Ok(w), Ok(h)) = (u32::try_from(width), u32::try_from(height)) else {
        return Err(corrupt(format!("{width}×{height} is too large")));
    };
    let tmp = path.with_extension("png.tmp");
    let io = |source| Error::Io {
        path: tmp.clone(),
        source,
    };
    let file = File::create(&tmp).map_err(io)?;
    let mut encoder = png::Encoder::new(BufWriter::new(file), w, h);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(|e| corrupt(e.to_string()))?;
    writer
        .write_image_data(rgb)
        .map_err(|e| corrupt(e.to_string()))?;
    writer.finish().map_err(|e| corrupt(e.to_string()))?;
    std::fs::rename(&tmp, path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_through_a_gif_decoder() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("v.gif");
        let (w, h) = (32, 16);
        let mut g = GifWriter::create(&p, w, h, 25.0).unwrap();
        for k in 0..3u8 {
            let rgb: Vec<u8> = (0..w * h).flat_map(|_| [80 * k, 200, 30]).collect();
            g.push_rgb(&rgb).unwrap();
        }
        assert!(g.push_rgb(&[0; 5]).is_err());
        g.finish().unwrap();
        let mut opts = gif::DecodeOptions::new();
        opts.set_color_output(gif::ColorOutput::RGBA);
        let mut d = opts.read_info(File::open(&p).unwrap()).unwrap();
        let mut n = 0;
        while let Some(f) = d.read_next_frame().unwrap() {
            assert_eq!((f.width, f.height, f.delay), (32, 16, 4));
            let px = &f.buffer[..4];
            assert!((px[0] as i32 - 80 * n).abs() <= 8 && (px[1] as i32 - 200).abs() <= 8);
            n += 1;
        }
        assert_eq!(n, 3);
    }

    #[test]
    fn a_still_round_trips_through_a_png_decoder() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("still.png");
        let rgb: Vec<u8> = (0..4 * 3 * 3).map(|i| (i * 7) as u8).collect();
        write_png_rgb(&path, 4, 3, &rgb).unwrap();
        let decoder = png::Decoder::new(std::io::BufReader::new(File::open(&path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (4, 3));
        assert_eq!(&buf[..info.buffer_size()], &rgb[..]);
        assert!(write_png_rgb(&path, 5, 3, &rgb).is_err());
    }
}
