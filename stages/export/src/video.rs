//! MP4 video through the system's `ffmpeg`: colour as LeRobot encodes it (libsvtav1, yuv420p, g 2,
//! crf 30, preset 12), depth as LeRobot 0.6 does (HEVC, gray12le, log-quantised 12-bit codes). One
//! ffmpeg process per open file; frames go in as raw pixels on its stdin, so a file holding several
//! episodes is one continuous constant-rate stream and episode `e` starts at
//! `frames before e / fps` (LeRobot's `from_timestamp`).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use crate::error::{ExportError, Result};
use crate::params::VideoParams;
pub use surgforge_demos::lerobot_info::{DEPTH_QMAX, DepthQuantizer};

/// The quantiser of a depth video made with these settings.
pub fn quantizer(v: &VideoParams) -> DepthQuantizer {
    DepthQuantizer {
        min_mm: v.depth_min_m * 1000.0,
        max_mm: v.depth_max_m * 1000.0,
        shift_mm: v.depth_shift_m * 1000.0,
        use_log: v.depth_use_log,
    }
}

/// What a video stream holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VideoKind {
    Color,
    Depth,
}

/// One mp4 being written.
pub(crate) struct Encoder {
    child: Child,
    pub path: PathBuf,
    pub frames: u64,
    width: u32,
    height: u32,
}

fn missing(program: &str, e: std::io::Error) -> ExportError {
    ExportError::Video(format!(
        "cannot run `{program}` ({e}); video export needs ffmpeg with libsvtav1 and libx265 on PATH (Debian: apt-get install ffmpeg), or export images into parquet (`--images parquet`, the default)"
    ))
}

/// Checks that the encoder exists and has the codecs, before any work is done.
pub fn check_ffmpeg(v: &VideoParams) -> Result<()> {
    let out = Command::new(&v.ffmpeg)
        .args(["-hide_banner", "-encoders"])
        .stdin(Stdio::null())
        .output()
        .map_err(|e| missing(&v.ffmpeg, e))?;
    let text = String::from_utf8_lossy(&out.stdout);
    for codec in [&v.vcodec, &v.depth_vcodec] {
        if !text.split_whitespace().any(|w| w == codec.as_str()) {
            return Err(ExportError::Video(format!(
                "`{}` has no `{codec}` encoder (see `ffmpeg -encoders`)",
                v.ffmpeg
            )));
        }
    }
    Ok(())
}

impl Encoder {
    pub fn start(v: &VideoParams, kind: VideoKind, path: &Path, width: u32, height: u32, fps: u32) -> Result<Encoder> {
        if kind == VideoKind::Color && v.vcodec == "libsvtav1" && height < 64 {
            return Err(ExportError::Video(format!(
                "libsvtav1 needs frames at least 64 pixels high; these are {width}×{height} (use `--images parquet` or `video.vcodec = \"libx264\"`)"
            )));
        }
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(crate::error::io_err(dir))?;
        }
        let size = format!("{width}x{height}");
        let rate = fps.to_string();
        let (in_fmt, codec, pix_fmt) = match kind {
            VideoKind::Color => ("rgb24", v.vcodec.as_str(), v.pix_fmt.as_str()),
            VideoKind::Depth => ("gray12le", v.depth_vcodec.as_str(), v.depth_pix_fmt.as_str()),
        };
        let mut args: Vec<String> =
            ["-hide_banner", "-nostdin", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", in_fmt, "-s"]
                .iter()
                .map(|s| s.to_string())
                .collect();
        args.extend([size, "-framerate".into(), rate.clone(), "-i".into(), "pipe:0".into()]);
        args.extend(["-c:v".into(), codec.into(), "-pix_fmt".into(), pix_fmt.into()]);
        args.extend(["-g".into(), v.g.to_string(), "-crf".into(), v.crf.to_string()]);
        if codec == "libsvtav1" {
            args.extend(["-preset".into(), v.preset.to_string()]);
        }
        if codec == "libx265" {
            // No B-frames: frame k keeps pts k / fps with no reordering delay (LeRobot seeks by timestamp).
            args.extend(["-x265-params".into(), "log-level=error:bframes=0".into()]);
        }
        args.extend(["-r".into(), rate, "-an".into(), "-map_metadata".into(), "-1".into()]);
        args.extend([
            "-fflags".into(),
            "+bitexact".into(),
            "-movflags".into(),
            "+faststart".into(),
            "-f".into(),
            "mp4".into(),
        ]);
        args.push(path.display().to_string());
        let child = Command::new(&v.ffmpeg)
            .args(&args)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| missing(&v.ffmpeg, e))?;
        Ok(Encoder { child, path: path.to_path_buf(), frames: 0, width, height })
    }

    /// One frame: RGB8 for colour (`w*h*3` bytes), 12-bit codes little-endian for depth (`w*h*2`).
    pub fn push(&mut self, pixels: &[u8]) -> Result<()> {
        let stdin = self.child.stdin.as_mut().ok_or_else(|| ExportError::Video("ffmpeg's input is closed".into()))?;
        debug_assert!(pixels.len().is_multiple_of((self.width * self.height) as usize));
        if let Err(e) = stdin.write_all(pixels) {
            let detail = self.finish_err();
            return Err(ExportError::Video(format!(
                "{}: writing frames to ffmpeg: {e}; {detail}",
                self.path.display()
            )));
        }
        self.frames += 1;
        Ok(())
    }

    /// Why ffmpeg stopped taking frames: closes its input, waits, and returns its status and stderr.
    fn finish_err(&mut self) -> String {
        use std::io::Read;
        drop(self.child.stdin.take());
        let mut err = String::new();
        if let Some(mut e) = self.child.stderr.take() {
            let _ = e.read_to_string(&mut err);
        }
        match self.child.wait() {
            Ok(status) => format!("ffmpeg {status}: {}", err.trim()),
            Err(e) => e.to_string(),
        }
    }

    /// Closes the input and waits for the file.
    pub fn finish(mut self) -> Result<PathBuf> {
        drop(self.child.stdin.take());
        let out = self.child.wait_with_output().map_err(|e| ExportError::Video(e.to_string()))?;
        if !out.status.success() {
            return Err(ExportError::Video(format!(
                "{}: ffmpeg failed ({}): {}",
                self.path.display(),
                out.status,
                String::from_utf8_lossy(&out.stderr).trim()
            )));
        }
        Ok(self.path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_quantiser_inverts_within_a_code() {
        let q = quantizer(&VideoParams::default());
        assert_eq!(q.quantize(10), 0);
        assert_eq!(q.quantize(10_000), 4095);
        assert_eq!(q.quantize(60_000), 4095);
        for mm in [50u16, 120, 300, 1000, 2500, 9000] {
            let c = q.quantize(mm);
            let back = q.dequantize(c);
            // One code spans at most (ln(13.5) - ln(3.51)) / 4095 of ln(d + shift): < 0.04 % of d + shift.
            assert!((back - mm as f64).abs() <= (mm as f64 + 3500.0) * 4e-4, "{mm} → {c} → {back}");
        }
    }
}
