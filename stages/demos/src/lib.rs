//! `demos`: demonstration recordings → episodes on the camera clock.
//!
//! Takes ROS 2 bags (a `.mcap` file or a rosbag2 directory), ROS 1 `.bag` files, recording
//! folders and JIGSAWS kinematics; gives [`Episode`]s whose frames are the camera's (colour
//! paired with depth), with the 16-value tool state interpolated onto each frame and the action
//! equal to the next frame's state. Guarantees: a malformed or truncated input is an error that
//! names the file (and topic and time where there is one), never a panic; the same input and
//! [`DemoParams`] give the same episodes and the same bytes on disk.
//!
//! Layers, bottom up: [`wire`] and [`messages`] (pure decoding of CDR and ROS 1 bytes),
//! [`pixels`], the containers ([`bag`]: MCAP, rosbag2, ROS 1; [`folder`]; [`jigsaws`]), then
//! [`validate`] and [`sync`] (pure functions over time series), then [`episode`] (types and the
//! on-disk writer) and [`ingest`] which ties them together.

pub mod bag;
mod definitions;
pub mod episode;
pub mod error;
pub mod folder;
mod frames;
pub mod geometry;
pub mod ingest;
pub mod inspect;
pub mod jigsaws;
pub mod mapping;
pub mod messages;
pub mod pixels;
pub mod scene_tf;
pub mod series;
pub mod sync;
pub mod synthetic;
pub mod validate;
pub mod wire;
pub mod wire_write;

pub use episode::{Episode, Frame, STATE_NAMES, write_episode_dir};
pub use error::{DecodeError, DemoError, Result};
pub use ingest::{DemoParams, WrittenEpisode, ingest_path, ingest_to_dir, ingest_to_dir_as, recording_id};
pub use inspect::{BagSummary, TopicSummary, inspect_bag};
pub use mapping::DemoMapping;
pub use pixels::{DepthImage, RgbImage};
pub use sync::{SyncReport, sync_to_camera_clock};

/// Bumped whenever the same inputs and parameters would give different episode bytes.
pub const VERSION: u32 = 2;
