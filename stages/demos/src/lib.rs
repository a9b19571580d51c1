//! `demos`: demonstration recordings → episodes on the camera clock.
//!
//! Takes ROS 2 bags (a `.mcap` file or a rosbag2 directory), ROS 1 `.bag` files, recording
//! folders and JIGSAWS kinematics; gives [`Episode`]s whose frames are the camera's (colour
//! paired with depth), with the 16-value tool state interpolated onto each frame and the action
//! equal to the next frame's state; with the camera pose and instrument buttons on the same clock
//! when mapped. A recording with no image role mapped gives kinematic-only episodes, on the camera
//! pose's (else the cauter's) clock. Guarantees: a malformed or truncated input is an error that
//! names the file (and topic and time where there is one), never a panic; the same input and
//! [`DemoParams`] give the same episodes and the same bytes on disk.
//!
//! Layers, bottom up: `wire` and [`messages`] (pure decoding of CDR and ROS 1 bytes),
//! [`pixels`], the containers ([`bag`]: MCAP, rosbag2 with its metadata.yaml, ROS 1; `folder`;
//! `jigsaws`), then `validate` and `sync` (pure functions over time series), then [`episode`] (the
//! episode directory's one owner: types, writer and reader), `ingest` which ties them together, and
//! [`stage`], the demos stage's contract. Public are only the modules other crates use; the rest
//! is re-exported by name below.

pub mod bag;
mod bag_reader;
mod definitions;
pub mod episode;
mod episode_plan;
mod error;
mod folder;
mod frames;
pub mod geometry;
mod ingest;
mod inspect;
mod jigsaws;
mod lerobot;
pub mod lerobot_info;
pub mod mapping;
pub mod messages;
mod params;
pub mod pixels;
pub mod scene_tf;
mod series;
pub mod stage;
mod sync;
pub mod synthetic;
mod validate;
mod wire;
pub use wire::WireFormat;
mod wire_write;

pub use episode::{Episode, Frame, STATE_NAMES, write_episode_dir};
pub use error::{DecodeError, DemoError, Result};
pub use ingest::{WrittenEpisode, ingest_path, ingest_to_dir, ingest_to_dir_as, ingest_to_dir_labelled, recording_id};
pub use inspect::{BagSummary, TopicSummary, inspect_bag};
pub use lerobot::{LeRobotSource, is_lerobot_dir};
pub use mapping::DemoMapping;
pub use pixels::{DepthImage, RgbImage};
pub use series::{Recording, Track};
pub use stage::{DemoParams, DemosStage, NAME, VERSION};
pub use sync::{SyncParams, SyncReport, ToolTracks, sync_to_camera_clock};
pub use validate::{Finding, FindingKind, ValidationParams};
