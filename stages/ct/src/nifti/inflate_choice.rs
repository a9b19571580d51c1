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
                core_free(std::fs::read_to_string("/proc/loadavg").ok().as_deref(), cores)
            }
        }
    }
}

/// Whether `/proc/loadavg`'s runnable count (`loadavg`'s fourth field, `R/T`; `R` includes the
/// caller) leaves a core for a second thread.
fn core_free(loadavg: Option<&str>, cores: usize) -> bool {
    let runnable = loadavg
        .and_then(|s| s.split_whitespace().nth(3))
        .and_then(|f| f.split('/').next())
        .and_then(|r| r.parse::<usize>().ok());
    cores >= 2 && runnable.is_none_or(|r| r < cores)
}

#[cfg(test)]
mod tests {
    use super::core_free;

    #[test]
    fn a_second_thread_only_when_fewer_tasks_run_than_there_are_cores() {
        // Ourselves alone on two cores: free; one other task running: busy.
        assert!(core_free(Some("3.90 2.10 1.00 1/245 9876\n"), 2));
        assert!(!core_free(Some("0.10 0.20 0.30 2/245 9876\n"), 2));
        assert!(core_free(Some("0.10 0.20 0.30 3/245 9876"), 4));
        assert!(!core_free(Some("0.10 0.20 0.30 4/245 9876"), 4));
        // One core: never; unknown: free.
        assert!(!core_free(Some("0.00 0.00 0.00 1/245 9876"), 1));
        assert!(core_free(None, 2));
        assert!(core_free(Some("garbage"), 2));
    }
}
