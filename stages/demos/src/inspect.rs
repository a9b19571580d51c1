//! `pipeline inspect BAG --json`: a bag's profile and, per topic, its type, count and first and
//! last log times.

use std::collections::BTreeMap;
use std::path::Path;

use crate::bag::{BagProfile, read_bag};
use crate::error::Result;

/// One topic of a bag.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TopicSummary {
    pub topic: String,
    #[serde(rename = "type")]
    pub msg_type: String,
    pub message_encoding: String,
    pub schema_encoding: String,
    pub message_count: u64,
    pub first_log_time_ns: i64,
    pub last_log_time_ns: i64,
}

/// What `inspect` prints for a bag.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct BagSummary {
    pub path: String,
    /// `ros2` (MCAP) or `ros1`.
    pub profile: BagProfile,
    pub message_count: u64,
    /// Sorted by topic.
    pub topics: Vec<TopicSummary>,
}

/// Reads every record of the bag at `path` (a `.mcap`, a rosbag2 directory or a ROS 1 `.bag`);
/// a truncated or corrupt bag is an error naming the file.
pub fn inspect_bag(path: &Path) -> Result<BagSummary> {
    let mut topics: BTreeMap<String, TopicSummary> = BTreeMap::new();
    let profile = read_bag(path, &mut |ch, t, _| {
        let e = topics.entry(ch.topic.clone()).or_insert_with(|| TopicSummary {
            topic: ch.topic.clone(),
            msg_type: ch.msg_type.clone(),
            message_encoding: ch.message_encoding.clone(),
            schema_encoding: ch.schema_encoding.clone(),
            message_count: 0,
            first_log_time_ns: t,
            last_log_time_ns: t,
        });
        e.message_count += 1;
        e.first_log_time_ns = e.first_log_time_ns.min(t);
        e.last_log_time_ns = e.last_log_time_ns.max(t);
        Ok(())
    })?;
    let topics: Vec<TopicSummary> = topics.into_values().collect();
    Ok(BagSummary {
        path: path.display().to_string(),
        profile,
        message_count: topics.iter().map(|t| t.message_count).sum(),
        topics,
    })
}
