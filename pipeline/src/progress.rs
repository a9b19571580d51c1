//! How a run reports itself: a progress bar on a terminal, one line per finished stage otherwise, or
//! JSON events (one object per line on stdout) with `--json`.

use indicatif::{ProgressBar, ProgressStyle};
use std::io::{IsTerminal, Write};
use std::sync::Mutex;

/// Something that happened during a run.
#[derive(Debug, Clone, serde::Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    Start {
        patients: usize,
        stages: Vec<String>,
        out: String,
    },
    /// A stage's result was already there with the right key.
    Cached {
        patient: String,
        stage: String,
        key: String,
    },
    Done {
        patient: String,
        stage: String,
        key: String,
        seconds: f64,
    },
    Failed {
        patient: String,
        stage: String,
        error: String,
    },
    /// A stage finished but says something deserves a look (its record's `warnings`).
    Warning {
        patient: String,
        stage: String,
        message: String,
    },
    /// The patient is locked by another run and `--wait` was not given.
    Locked {
        patient: String,
        holder: String,
    },
    /// Waiting for another run's lock.
    Waiting {
        patient: String,
        holder: String,
    },
    Finished {
        ran: usize,
        cached: usize,
        failed: usize,
        seconds: f64,
    },
}

pub enum Reporter {
    Json,
    Bar(ProgressBar),
    Lines,
    /// Plain lines on stderr: for a run inside a command whose stdout is its own result.
    StderrLines,
}

impl Reporter {
    pub fn new(json: bool, total: u64) -> Self {
        if json {
            Reporter::Json
        } else if std::io::stderr().is_terminal() {
            let bar = ProgressBar::new(total);
            if let Ok(style) = ProgressStyle::with_template("{bar:40} {pos}/{len} stages  {elapsed_precise}  {msg}") {
                bar.set_style(style);
            }
            Reporter::Bar(bar)
        } else {
            Reporter::Lines
        }
    }

    /// A reporter that leaves stdout alone: a bar where stderr is a terminal, lines on stderr otherwise.
    pub fn on_stderr(total: u64) -> Self {
        match Reporter::new(false, total) {
            Reporter::Lines => Reporter::StderrLines,
            other => other,
        }
    }

    pub fn emit(&self, event: &Event) {
        static OUT: Mutex<()> = Mutex::new(());
        let _guard = OUT.lock();
        match self {
            Reporter::Json => {
                if let Ok(line) = serde_json::to_string(event) {
                    let mut out = std::io::stdout().lock();
                    let _ = writeln!(out, "{line}");
                }
            }
            Reporter::Bar(bar) => match event {
                Event::Cached { .. } => bar.inc(1),
                Event::Done { patient, stage, .. } => {
                    bar.inc(1);
                    bar.set_message(format!("{patient} {stage}"));
                }
                Event::Failed { .. } | Event::Warning { .. } | Event::Locked { .. } | Event::Waiting { .. } => {
                    bar.println(plain(event));
                }
                Event::Finished { .. } => {
                    bar.finish_and_clear();
                    eprintln!("{}", plain(event));
                }
                Event::Start { .. } => {}
            },
            Reporter::Lines => match event {
                Event::Cached { .. } | Event::Start { .. } => {}
                _ => println!("{}", plain(event)),
            },
            Reporter::StderrLines => match event {
                Event::Cached { .. } | Event::Start { .. } => {}
                _ => eprintln!("{}", plain(event)),
            },
        }
    }
}

fn plain(event: &Event) -> String {
    match event {
        Event::Start { patients, .. } => format!("{patients} patients"),
        Event::Cached { patient, stage, .. } => format!("{patient} {stage}: up to date"),
        Event::Done { patient, stage, seconds, .. } => format!("{patient} {stage}: done in {seconds:.2} s"),
        Event::Failed { patient, stage, error } => format!("{patient} {stage}: FAILED: {error}"),
        Event::Warning { patient, stage, message } => format!("{patient} {stage}: warning: {message}"),
        Event::Locked { patient, holder } => {
            format!("{patient}: locked by {holder}; skipped (run with --wait to wait for it)")
        }
        Event::Waiting { patient, holder } => format!("{patient}: waiting for the lock held by {holder}"),
        Event::Finished { ran, cached, failed, seconds } => {
            if *ran == 0 && *failed == 0 {
                format!("nothing to do: all {cached} stage results are up to date ({seconds:.2} s)")
            } else {
                format!("{ran} stages ran, {cached} up to date, {failed} patients failed ({seconds:.2} s)")
            }
        }
    }
}
