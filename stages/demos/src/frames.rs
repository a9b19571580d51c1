//! Camera frames decoded — and, when an episode directory is the goal, PNG-encoded — off the
//! thread that reads the bag.
//!
//! The reader copies a camera message's bytes once out of the (decompressed) chunk, hands them to
//! [`FrameJobs::spawn`] and goes on with the next message; a rayon task converts the image to RGB
//! or millimetres and, for [`FrameOutput::Png`], encodes it with the episode writer's fixed
//! settings, so that decompression and PNG encoding keep both cores busy. At most a few frames
//! per thread wait at a time (the reader runs waiting tasks itself when too many do), so memory
//! does not grow with a reader that is faster than the encoder.
//!
//! Results are filed by (camera, index in its track), so the outcome does not depend on which
//! task finished first; of several failures the earliest in file order is reported, as a
//! sequential reader would have.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use crate::bag::SharedBytes;
use crate::error::{DemoError, Result};
use crate::messages::{ImageMessageView, MsgKind, decode_image_view};
use crate::pixels::{self, DepthImage, RgbImage};
use crate::wire::WireFormat;

/// What the tasks make of each frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum FrameOutput {
    /// RGB / millimetre pixels, for [`crate::Episode`]s.
    Pixels,
    /// The PNG bytes that [`crate::write_episode_dir`] would write.
    Png,
}

/// One decoded frame.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum FramePayload {
    Rgb(RgbImage),
    Depth(DepthImage),
    Png(Vec<u8>),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Camera {
    Color,
    Depth,
}

/// A camera message waiting to be decoded.
pub(crate) struct FrameJob {
    pub camera: Camera,
    /// Index in its track (the order read).
    pub index: usize,
    /// Position of the message in the bag, for choosing among failures.
    pub seq: u64,
    pub kind: MsgKind,
    pub format: WireFormat,
    /// The serialized message (a range of its decompressed chunk, where it has one).
    pub bytes: SharedBytes,
    pub depth_mm_per_unit: f64,
    pub topic: String,
    pub msg_type: String,
    pub log_time_ns: i64,
}

/// The frames of both camera tracks, by index.
#[derive(Debug, Default)]
pub(crate) struct FrameStore {
    pub color: Vec<Option<FramePayload>>,
    pub depth: Vec<Option<FramePayload>>,
}

impl FrameStore {
    /// A store of frames decoded already (recording folders, JIGSAWS).
    pub fn from_pixels(color: Vec<RgbImage>, depth: Vec<DepthImage>) -> Self {
        Self {
            color: color.into_iter().map(|c| Some(FramePayload::Rgb(c))).collect(),
            depth: depth.into_iter().map(|d| Some(FramePayload::Depth(d))).collect(),
        }
    }
}

/// The tasks of one recording; see the module doc.
pub(crate) struct FrameJobs {
    output: FrameOutput,
    path: PathBuf,
    done: Mutex<Vec<(Camera, usize, FramePayload)>>,
    errors: Mutex<Vec<(u64, DemoError)>>,
    in_flight: AtomicUsize,
    failed: AtomicBool,
}

impl FrameJobs {
    pub fn new(path: PathBuf, output: FrameOutput) -> Self {
        Self {
            output,
            path,
            done: Mutex::new(Vec::new()),
            errors: Mutex::new(Vec::new()),
            in_flight: AtomicUsize::new(0),
            failed: AtomicBool::new(false),
        }
    }

    /// Whether a task has failed (the reader may stop: that error will be reported).
    pub fn failed(&self) -> bool {
        self.failed.load(Ordering::Relaxed)
    }

    /// Queues `job` on `scope`. Called on a thread of rayon's pool (inside the scope): while too
    /// many tasks wait, it runs waiting ones itself.
    pub fn spawn<'s>(&'s self, scope: &rayon::Scope<'s>, job: FrameJob) {
        let limit = 2 * rayon::current_num_threads() + 2;
        while self.in_flight.load(Ordering::Acquire) >= limit {
            if rayon::yield_now() != Some(rayon::Yield::Executed) {
                std::thread::sleep(std::time::Duration::from_micros(50));
            }
        }
        self.in_flight.fetch_add(1, Ordering::AcqRel);
        scope.spawn(move |_| {
            let (camera, index, seq) = (job.camera, job.index, job.seq);
            match self.run(job) {
                Ok(p) => lock(&self.done).push((camera, index, p)),
                Err(e) => {
                    self.failed.store(true, Ordering::Relaxed);
                    lock(&self.errors).push((seq, e));
                }
            }
            self.in_flight.fetch_sub(1, Ordering::AcqRel);
        });
    }

    fn run(&self, job: FrameJob) -> Result<FramePayload> {
        let derr = |source| DemoError::Decode {
            path: self.path.clone(),
            topic: job.topic.clone(),
            msg_type: job.msg_type.clone(),
            time_ns: job.log_time_ns,
            source: Box::new(source),
        };
        let view = decode_image_view(job.kind, job.format, &job.bytes).map_err(derr)?;
        let Some(view) = view else {
            // The reader only queues image messages.
            return Err(derr(crate::DecodeError::UnsupportedType(job.msg_type.clone())));
        };
        let png_err = |e: image::ImageError| DemoError::Image {
            path: self.path.clone(),
            reason: format!("topic {} at {} ns: PNG encoding: {e}", job.topic, job.log_time_ns),
        };
        Ok(match (job.camera, self.output) {
            (Camera::Color, FrameOutput::Pixels) => FramePayload::Rgb(pixels::message_to_rgb(&view).map_err(derr)?),
            (Camera::Depth, FrameOutput::Pixels) => {
                FramePayload::Depth(pixels::message_to_depth_mm(&view, job.depth_mm_per_unit).map_err(derr)?)
            }
            (Camera::Color, FrameOutput::Png) => {
                if let ImageMessageView::Raw(raw) = &view
                    && let Some(png) = pixels::encode_png_rgb_view(raw)
                {
                    return png.map(FramePayload::Png).map_err(png_err);
                }
                let img = pixels::message_to_rgb(&view).map_err(derr)?;
                FramePayload::Png(pixels::encode_png_rgb(&img).map_err(png_err)?)
            }
            (Camera::Depth, FrameOutput::Png) => {
                if let ImageMessageView::Raw(raw) = &view
                    && let Some(png) = pixels::encode_png_depth_view(raw, job.depth_mm_per_unit)
                {
                    return png.map(FramePayload::Png).map_err(png_err);
                }
                let img = pixels::message_to_depth_mm(&view, job.depth_mm_per_unit).map_err(derr)?;
                FramePayload::Png(pixels::encode_png_depth(&img).map_err(png_err)?)
            }
        })
    }

    /// After the scope: the frames, `n_color` and `n_depth` of them, or the first failure in
    /// file order.
    pub fn finish(self, n_color: usize, n_depth: usize) -> std::result::Result<FrameStore, DemoError> {
        let mut errors = self.errors.into_inner().unwrap_or_else(|e| e.into_inner());
        errors.sort_by_key(|(seq, _)| *seq);
        if let Some((_, e)) = errors.into_iter().next() {
            return Err(e);
        }
        let mut store =
            FrameStore { color: (0..n_color).map(|_| None).collect(), depth: (0..n_depth).map(|_| None).collect() };
        for (camera, i, p) in self.done.into_inner().unwrap_or_else(|e| e.into_inner()) {
            let slots = match camera {
                Camera::Color => &mut store.color,
                Camera::Depth => &mut store.depth,
            };
            if let Some(s) = slots.get_mut(i) {
                *s = Some(p);
            }
        }
        Ok(store)
    }

    /// Whether any task failed; for the caller that must choose between errors.
    pub fn has_errors(&self) -> bool {
        !lock(&self.errors).is_empty()
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A task that panicked cannot leave these vectors half-pushed.
    m.lock().unwrap_or_else(|e| e.into_inner())
}
