//! CPU time of the whole process, shared by the timing examples.

/// CPU time of all this process's threads (rayon's included), ns, from Linux's schedstat (0
/// elsewhere): comparable with Python's `time.process_time` on the peers' side.
pub fn process_cpu_ns() -> u64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else { return 0 };
    tasks
        .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("schedstat")).ok())
        .filter_map(|s| s.split_whitespace().next()?.parse::<u64>().ok())
        .sum()
}
