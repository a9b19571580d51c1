//! [`Inflate`]: how a single-file `.nii.gz` is inflated, and the check of whether a second core is
//! free for the two-thread inflate of [`super::parallel_inflate`].

/// How a single-file `.nii.gz` is inflated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Inflate {
    /// Two threads when a second core is free right now, else streaming: the number of runnable
    /// tasks in `/proc/loadavg` (its fourth field, `R/T`, which counts this thread) is below the core
    /// count (unknown counts as free). With every core busy, the kernel's per-session CPU share gives a
    /// second thread no time, and the streaming path costs less CPU (see the README). The 1-minute
    /// load average, used before, lags by a minute: right after a build it chose streaming on an idle
    /// machine.
    #[default]
    Auto,
    /// [`parallel_inflate`](super::parallel_inflate), falling back to streaming when it does not apply.
    TwoThreads,
    /// One thread inflates with flate2/zlib-rs, another converts.
    Streaming,
}

impl Inflate {
    pub(super) fn two_threads(self) -> bool {
        match self {
            Inflate::TwoThreads => true,
            Inflate::Streaming => false,
            Inflate::Auto => {
                let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
                let loadavg = std::fs::read_to_string("/proc/loadavg").ok();
                core_free(loadavg.as_deref(), cores, own_running_threads())
            }
        }
    }
}

/// Whether `/proc/loadavg`'s runnable count (`loadavg`'s fourth field, `R/T`; `R` includes the
/// caller) leaves a core for a second thread. `own` is how many of those runnable tasks are this
/// process's threads (the caller included, so at least 1 when known): a thread pool of ours still
/// spinning after its last job (rayon's workers do, for a moment) is not another process's load, and
/// counting it made inspect's second read in a process take the one-thread path.
fn core_free(loadavg: Option<&str>, cores: usize, own: usize) -> bool {
    let runnable = loadavg
        .and_then(|s| s.split_whitespace().nth(3))
        .and_then(|f| f.split('/').next())
        .and_then(|r| r.parse::<usize>().ok());
    let others = runnable.map(|r| r.saturating_sub(own.max(1)));
    cores >= 2 && others.is_none_or(|o| o + 1 < cores)
}

/// This process's threads in state R (running or runnable), from `/proc/self/task/*/stat`; 1 (the
/// caller) when that cannot be read.
fn own_running_threads() -> usize {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else { return 1 };
    let running = tasks
        .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("stat")).ok())
        .filter(|stat| stat.rfind(')').and_then(|i| stat.get(i + 2..i + 3)) == Some("R"))
        .count();
    running.max(1)
}

#[cfg(test)]
mod tests {
    use super::core_free;

    #[test]
    fn a_second_thread_only_when_fewer_tasks_run_than_there_are_cores() {
        // Ourselves alone on two cores: free; one other task running: busy.
        assert!(core_free(Some("3.90 2.10 1.00 1/245 9876\n"), 2, 1));
        assert!(!core_free(Some("0.10 0.20 0.30 2/245 9876\n"), 2, 1));
        assert!(core_free(Some("0.10 0.20 0.30 3/245 9876"), 4, 1));
        assert!(!core_free(Some("0.10 0.20 0.30 4/245 9876"), 4, 1));
        // Runnable threads of our own (a pool still spinning) are not another process's load.
        assert!(core_free(Some("0.10 0.20 0.30 3/245 9876"), 2, 3));
        assert!(!core_free(Some("0.10 0.20 0.30 3/245 9876"), 2, 2));
        // Unknown own count counts the caller.
        assert!(core_free(Some("0.10 0.20 0.30 1/245 9876"), 2, 0));
        // One core: never; unknown: free.
        assert!(!core_free(Some("0.00 0.00 0.00 1/245 9876"), 1, 1));
        assert!(core_free(None, 2, 1));
        assert!(core_free(Some("garbage"), 2, 1));
        // The caller itself is running while it asks.
        assert!(super::own_running_threads() >= 1);
    }
}
