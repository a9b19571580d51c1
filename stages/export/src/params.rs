//! [`LeRobotParams`]: how a dataset version becomes a LeRobot v3.0 dataset (`[release.lerobot]` in the
//! manifest, or `pipeline export lerobot`'s flags).

use serde::{Deserialize, Serialize};

/// Where the frames go.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ImageStorage {
    /// Image features inside the data parquet files (LeRobot's `dtype: "image"`): the PNG bytes of the
    /// shards, copied as they are. Needs no external tool; byte-reproducible.
    #[default]
    Parquet,
    /// MP4 video per camera (`dtype: "video"`), encoded by the system's `ffmpeg`.
    Video,
}

/// Which frames the image statistics see.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ImageStats {
    /// Every pixel of every frame (decoding every PNG is then most of the export's time).
    All,
    /// The default: the frames LeRobot's own writer samples (`sample_indices`: `len^0.75` per
    /// episode, at least 100, at most 10,000, evenly spaced) and its downsampling of frames ≥ 300
    /// px, so the image statistics mean what LeRobot's mean; over those pixels they are exact (no
    /// histogram approximation of the quantiles). Numeric features always use every frame.
    #[default]
    Sample,
}

/// The video encoder's settings; the defaults are LeRobot's (`encode_video_frames`: libsvtav1,
/// yuv420p, g = 2, crf = 30, preset 12).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct VideoParams {
    pub vcodec: String,
    pub pix_fmt: String,
    pub g: u32,
    pub crf: u32,
    pub preset: u32,
    /// Depth maps as LeRobot 0.6 stores them (`DepthEncoderConfig`): HEVC, 12-bit grey, quantised
    /// logarithmically between `depth_min_m` and `depth_max_m` with `depth_shift_m`.
    pub depth_vcodec: String,
    pub depth_pix_fmt: String,
    pub depth_min_m: f64,
    pub depth_max_m: f64,
    pub depth_shift_m: f64,
    pub depth_use_log: bool,
    /// The encoder program.
    pub ffmpeg: String,
}

impl Default for VideoParams {
    fn default() -> Self {
        VideoParams {
            vcodec: "libsvtav1".into(),
            pix_fmt: "yuv420p".into(),
            g: 2,
            crf: 30,
            preset: 12,
            depth_vcodec: "libx265".into(),
            depth_pix_fmt: "gray12le".into(),
            depth_min_m: 0.01,
            depth_max_m: 10.0,
            depth_shift_m: 3.5,
            depth_use_log: true,
            ffmpeg: "ffmpeg".into(),
        }
    }
}

/// The export's parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct LeRobotParams {
    pub images: ImageStorage,
    /// Export the depth maps (`observation.images.depth`) when every episode has them.
    pub depth: bool,
    pub image_stats: ImageStats,
    /// Frames per second; by default the camera clock's (the median frame interval, rounded).
    pub fps: Option<u32>,
    /// `robot_type` in info.json.
    pub robot_type: String,
    /// The task every episode performs (`meta/tasks.parquet`, `task_index` 0).
    pub task: String,
    pub chunks_size: u64,
    pub data_files_size_in_mb: u64,
    pub video_files_size_in_mb: u64,
    pub video: VideoParams,
}

impl Default for LeRobotParams {
    fn default() -> Self {
        LeRobotParams {
            images: ImageStorage::Parquet,
            depth: true,
            image_stats: ImageStats::Sample,
            fps: None,
            robot_type: "surgforge_kinematic_two_tool".into(),
            task: "Cut around the tumour clockwise from its left with the cauter, then grasp the freed tumour with the grasper and lift it"
                .into(),
            chunks_size: 1000,
            data_files_size_in_mb: 100,
            video_files_size_in_mb: 200,
            video: VideoParams::default(),
        }
    }
}

impl LeRobotParams {
    pub fn validate(&self) -> Result<(), String> {
        if self.chunks_size == 0 || self.data_files_size_in_mb == 0 || self.video_files_size_in_mb == 0 {
            return Err("chunks_size, data_files_size_in_mb and video_files_size_in_mb must be positive".into());
        }
        if self.fps == Some(0) {
            return Err("fps must be positive".into());
        }
        if self.task.trim().is_empty() {
            return Err("task must not be empty".into());
        }
        let v = &self.video;
        if !(v.depth_max_m > v.depth_min_m && v.depth_min_m + v.depth_shift_m > 0.0) {
            return Err(format!(
                "video.depth_min_m ({}) must be below video.depth_max_m ({}), and depth_min_m + depth_shift_m positive",
                v.depth_min_m, v.depth_max_m
            ));
        }
        Ok(())
    }
}
