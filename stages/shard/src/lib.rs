//! `shard`: episodes → versioned parquet shards, one MCAP per episode, dataset.json, splits, stats.
//!
//! Not built yet (issue 8).
