//! Running a manifest on a Slurm cluster: one job array over the patients that are not up to date
//! (each task runs `pipeline run --patient <id>`, the per-patient stages only), then a job that
//! depends on it (`afterany`) and runs `pipeline dataset`, which builds the dataset from the patients
//! whose stages are fresh and lists the others as left out.
//!
//! Everything a submission writes sits under `<out>/slurm/`: `submit-NNN/` with the two sbatch
//! scripts, and `submission.json`, the latest submission's job ids and the patient of each array
//! task, which `pipeline status` reads to show each task's state from `squeue` and `sacct` (or
//! `scontrol`, where the cluster keeps no accounting). Job logs go to `<out>/logs/`. The scripts call
//! this binary and the manifest by absolute path, so both must be on a file system the nodes share.

use crate::store::write_atomic;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

/// How the jobs are asked for.
#[derive(Debug, Clone, Default)]
pub struct SubmitOptions {
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time` of each array task and of the dataset job (Slurm's syntax: `MM`, `HH:MM:SS`, `D-HH`).
    pub time: Option<String>,
    /// At most this many array tasks at once (`--array=0-N%P`).
    pub array_parallel: Option<usize>,
    /// `--cpus-per-task` of each array task.
    pub cpus_per_task: Option<usize>,
    /// Write the scripts and say what would be submitted, without calling `sbatch`.
    pub dry_run: bool,
}

/// The latest submission (`<out>/slurm/submission.json`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Submission {
    /// The job array's id; none when every patient was already up to date.
    pub array_job: Option<String>,
    /// The dataset job's id.
    pub dataset_job: String,
    /// The patient of each array task: `patients[i]` is task `i`.
    pub patients: Vec<String>,
    /// The folder holding the scripts.
    pub scripts: PathBuf,
}

/// Where the submission record sits.
pub fn submission_path(out: &Path) -> PathBuf {
    out.join("slurm").join("submission.json")
}

/// The latest submission, if there is one.
pub fn latest(out: &Path) -> Result<Option<Submission>, String> {
    let path = submission_path(out);
    match std::fs::read(&path) {
        Ok(bytes) => serde_json::from_slice(&bytes).map(Some).map_err(|e| format!("{}: {e}", path.display())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(format!("{}: {e}", path.display())),
    }
}

/// A word for a shell: single-quoted unless it is plainly safe.
fn quote(s: &str) -> String {
    if !s.is_empty() && s.bytes().all(|b| b.is_ascii_alphanumeric() || b"-_./=:,+@%".contains(&b)) {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// The `#SBATCH` lines every script shares.
fn common_headers(opts: &SubmitOptions, name: &str, log: &Path) -> String {
    let mut s = format!(
        "#!/bin/bash\n#SBATCH --job-name={}\n#SBATCH --output={}\n",
        quote(name),
        quote(&log.to_string_lossy())
    );
    if let Some(p) = &opts.partition {
        s += &format!("#SBATCH --partition={}\n", quote(p));
    }
    if let Some(t) = &opts.time {
        s += &format!("#SBATCH --time={}\n", quote(t));
    }
    s
}

/// The job array's script: task `i` runs the per-patient stages of `patients[i]`.
pub fn array_script(
    bin: &Path,
    manifest: &Path,
    name: &str,
    logs: &Path,
    patients: &[String],
    opts: &SubmitOptions,
) -> String {
    let mut s = common_headers(opts, &format!("surgforge-{name}-patients"), &logs.join("patients-%A_%a.log"));
    let last = patients.len().saturating_sub(1);
    match opts.array_parallel {
        Some(p) => s += &format!("#SBATCH --array=0-{last}%{p}\n"),
        None => s += &format!("#SBATCH --array=0-{last}\n"),
    }
    if let Some(c) = opts.cpus_per_task {
        s += &format!("#SBATCH --cpus-per-task={c}\n");
    }
    s += "set -euo pipefail\n";
    s += "patients=(\n";
    for p in patients {
        s += &format!("  {}\n", quote(p));
    }
    s += ")\n";
    s += &format!(
        "exec {} run --manifest {} --patient \"${{patients[$SLURM_ARRAY_TASK_ID]}}\" --wait\n",
        quote(&bin.to_string_lossy()),
        quote(&manifest.to_string_lossy())
    );
    s
}

/// The dataset job's script.
pub fn dataset_script(bin: &Path, manifest: &Path, name: &str, logs: &Path, opts: &SubmitOptions) -> String {
    let mut s = common_headers(opts, &format!("surgforge-{name}-dataset"), &logs.join("dataset-%j.log"));
    s += "set -euo pipefail\n";
    s += &format!(
        "exec {} dataset --manifest {} --wait\n",
        quote(&bin.to_string_lossy()),
        quote(&manifest.to_string_lossy())
    );
    s
}

/// The next free `submit-NNN` folder under `<out>/slurm/`.
fn next_scripts_dir(out: &Path) -> PathBuf {
    let slurm = out.join("slurm");
    let taken = std::fs::read_dir(&slurm)
        .map(|entries| {
            entries
                .flatten()
                .filter_map(|e| e.file_name().to_str()?.strip_prefix("submit-")?.parse::<u32>().ok())
                .max()
                .map_or(0, |n| n + 1)
        })
        .unwrap_or(0);
    slurm.join(format!("submit-{taken:03}"))
}

/// Runs `sbatch --parsable` with `args`; the job id it prints.
fn sbatch(args: &[&str]) -> Result<String, String> {
    let out = Command::new("sbatch").arg("--parsable").args(args).output().map_err(|e| {
        format!(
            "cannot run sbatch ({e}): is this a Slurm login node? `pipeline submit --dry-run` writes the scripts \
             without submitting"
        )
    })?;
    if !out.status.success() {
        return Err(format!("sbatch {} failed: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim()));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    // `<id>` or `<id>;<cluster>`
    let id = text.trim().split(';').next().unwrap_or("").trim().to_string();
    if id.is_empty() || !id.bytes().all(|b| b.is_ascii_digit()) {
        return Err(format!("sbatch printed no job id: {:?}", text.trim()));
    }
    Ok(id)
}

/// What `submit` did (or, with `dry_run`, would do).
#[derive(Debug, Clone, Serialize)]
pub struct SubmitOutcome {
    /// The submission; `None` when nothing needed submitting.
    pub submission: Option<Submission>,
    /// Patients left alone because a task of the latest submission is still pending or running.
    pub queued: Vec<String>,
    pub dry_run: bool,
}

/// Writes the scripts for `to_run` (the patients not up to date, in manifest order) and submits them:
/// the array (when `to_run` is not empty), then the dataset job after it. `dataset_fresh` with an
/// empty `to_run` submits nothing.
pub fn submit(
    manifest_path: &Path,
    name: &str,
    out: &Path,
    to_run: &[String],
    dataset_fresh: bool,
    opts: &SubmitOptions,
) -> Result<SubmitOutcome, String> {
    // Patients whose task of the latest submission has not ended are not submitted again.
    let mut queued = Vec::new();
    let mut to_run: Vec<String> = to_run.to_vec();
    let mut dataset_queued = false;
    let previous = latest(out)?;
    if let Some(prev) = &previous
        && let Ok(states) = query(prev)
    {
        let live: Vec<&String> = prev
            .patients
            .iter()
            .enumerate()
            .filter(|(i, _)| states.tasks.get(i).is_some_and(|s| s.is_live()))
            .map(|(_, p)| p)
            .collect();
        to_run.retain(|p| {
            let is_live = live.contains(&p);
            if is_live {
                queued.push(p.clone());
            }
            !is_live
        });
        dataset_queued = states.dataset.as_ref().is_some_and(JobState::is_live);
    }
    if to_run.is_empty() && (dataset_fresh || dataset_queued) {
        return Ok(SubmitOutcome { submission: None, queued, dry_run: opts.dry_run });
    }
    let bin = std::env::current_exe().map_err(|e| format!("the path of this program: {e}"))?;
    let manifest_abs = manifest_path.canonicalize().map_err(|e| format!("{}: {e}", manifest_path.display()))?;
    let out_abs = out.canonicalize().unwrap_or_else(|_| out.to_path_buf());
    let logs = out_abs.join("logs");
    let scripts = if opts.dry_run { out_abs.join("slurm").join("dry-run") } else { next_scripts_dir(&out_abs) };
    std::fs::create_dir_all(&scripts).map_err(|e| format!("{}: {e}", scripts.display()))?;
    std::fs::create_dir_all(&logs).map_err(|e| format!("{}: {e}", logs.display()))?;
    let array_path = scripts.join("patients.sbatch");
    let dataset_path = scripts.join("dataset.sbatch");
    let write =
        |path: &Path, text: String| write_atomic(path, text.as_bytes()).map_err(|e| format!("{}: {e}", path.display()));
    if !to_run.is_empty() {
        write(&array_path, array_script(&bin, &manifest_abs, name, &logs, &to_run, opts))?;
    }
    write(&dataset_path, dataset_script(&bin, &manifest_abs, name, &logs, opts))?;
    if opts.dry_run {
        let submission = Submission {
            array_job: (!to_run.is_empty()).then(|| "(dry run)".to_string()),
            dataset_job: "(dry run)".to_string(),
            patients: to_run,
            scripts,
        };
        return Ok(SubmitOutcome { submission: Some(submission), queued, dry_run: true });
    }
    let array_job = if to_run.is_empty() { None } else { Some(sbatch(&[&array_path.to_string_lossy()])?) };
    let dependency = array_job.as_ref().map(|id| format!("--dependency=afterany:{id}"));
    let mut args: Vec<&str> = dependency.iter().map(String::as_str).collect();
    let dataset_arg = dataset_path.to_string_lossy();
    args.push(&dataset_arg);
    let dataset_job = match sbatch(&args) {
        Ok(id) => id,
        Err(e) => {
            if let Some(id) = &array_job {
                let _ = Command::new("scancel").arg(id).status();
            }
            return Err(e);
        }
    };
    let submission = Submission { array_job, dataset_job, patients: to_run, scripts };
    let record = serde_json::to_vec_pretty(&submission).map_err(|e| e.to_string())?;
    let record_path = submission_path(&out_abs);
    write_atomic(&record_path, &record).map_err(|e| format!("{}: {e}", record_path.display()))?;
    Ok(SubmitOutcome { submission: Some(submission), queued, dry_run: false })
}

/// A job's (or array task's) state as Slurm names it: PENDING, RUNNING, COMPLETED, FAILED,
/// CANCELLED, TIMEOUT, OUT_OF_MEMORY, NODE_FAIL, ...
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct JobState {
    /// `<array>_<task>` or the job id.
    pub id: String,
    pub state: String,
}

impl JobState {
    /// Not ended yet.
    pub fn is_live(&self) -> bool {
        matches!(
            self.state.as_str(),
            "PENDING" | "RUNNING" | "CONFIGURING" | "COMPLETING" | "REQUEUED" | "RESIZING" | "SUSPENDED" | "STAGE_OUT"
        )
    }
}

/// The states of a submission's jobs.
#[derive(Debug, Clone, Default)]
pub struct QueueStates {
    /// By array task index.
    pub tasks: BTreeMap<usize, JobState>,
    pub dataset: Option<JobState>,
}

/// Asks Slurm for the states of `sub`'s jobs: `squeue -t all` (queued jobs, and ended ones for the
/// cluster's MinJobAge), then `sacct` (clusters with accounting), then `scontrol show job`. A task
/// none of them knows (long gone, or cancelled while still pending) has no state.
pub fn query(sub: &Submission) -> Result<QueueStates, String> {
    let mut ids: Vec<&str> = vec![&sub.dataset_job];
    if let Some(a) = &sub.array_job {
        ids.push(a);
    }
    let mut states: BTreeMap<String, String> = BTreeMap::new();
    let joined = ids.join(",");
    // Every task, queued or ended (`-t all`: ended jobs stay for the cluster's MinJobAge), one line
    // per array task (`-r`). One call per job: squeue fails the whole call for an id it no longer knows.
    let mut asked = false;
    for id in &ids {
        if let Ok(q) = Command::new("squeue").args(["-h", "-t", "all", "-r", "-j", id, "-o", "%i|%T"]).output() {
            asked = true;
            parse_lines(&String::from_utf8_lossy(&q.stdout), &mut states);
        }
    }
    if !asked {
        return Err("cannot run squeue: is this a Slurm login node?".into());
    }
    let want = |states: &BTreeMap<String, String>| {
        let mut missing = Vec::new();
        if !states.contains_key(&sub.dataset_job) {
            missing.push(sub.dataset_job.clone());
        }
        if let Some(a) = &sub.array_job {
            for i in 0..sub.patients.len() {
                if !states.contains_key(&format!("{a}_{i}")) {
                    missing.push(format!("{a}_{i}"));
                }
            }
        }
        missing
    };
    if !want(&states).is_empty() {
        let s = Command::new("sacct").args(["-n", "-P", "-X", "-j", &joined, "-o", "JobID,State"]).output();
        if let Some(s) = s.ok().filter(|s| s.status.success()) {
            parse_lines(&String::from_utf8_lossy(&s.stdout), &mut states);
        }
    }
    if !want(&states).is_empty() {
        for id in &ids {
            if let Ok(o) = Command::new("scontrol").args(["show", "job", "-o", id]).output() {
                parse_scontrol(&String::from_utf8_lossy(&o.stdout), &mut states);
            }
        }
    }
    let mut out = QueueStates::default();
    if let Some(a) = &sub.array_job {
        for i in 0..sub.patients.len() {
            let id = format!("{a}_{i}");
            if let Some(state) = states.get(&id) {
                out.tasks.insert(i, JobState { id, state: state.clone() });
            }
        }
    }
    out.dataset =
        states.get(&sub.dataset_job).map(|state| JobState { id: sub.dataset_job.clone(), state: state.clone() });
    Ok(out)
}

/// `ID|STATE` lines (squeue, sacct). sacct writes `CANCELLED by 0`; only the first word is the
/// state. A pending array's still unsplit tasks come as `123_[4-7%2]`.
fn parse_lines(text: &str, states: &mut BTreeMap<String, String>) {
    for line in text.lines() {
        let Some((id, state)) = line.trim().split_once('|') else { continue };
        let state = state.split_whitespace().next().unwrap_or("").to_string();
        if state.is_empty() {
            continue;
        }
        for id in expand_array_ids(id.trim()) {
            states.entry(id).or_insert_with(|| state.clone());
        }
    }
}

/// `123_[4-7%2]` → `123_4` … `123_7`; `123_[1,3-4]` → `123_1`, `123_3`, `123_4`; others as they are.
fn expand_array_ids(id: &str) -> Vec<String> {
    let Some((job, rest)) = id.split_once("_[") else { return vec![id.to_string()] };
    let body = rest.trim_end_matches(']');
    let body = body.split('%').next().unwrap_or("");
    let mut ids = Vec::new();
    for part in body.split(',') {
        match part.split_once('-') {
            Some((a, b)) => {
                if let (Ok(a), Ok(b)) = (a.parse::<usize>(), b.parse::<usize>()) {
                    ids.extend((a..=b).map(|i| format!("{job}_{i}")));
                }
            }
            None => {
                if let Ok(i) = part.parse::<usize>() {
                    ids.push(format!("{job}_{i}"));
                }
            }
        }
    }
    ids
}

/// `scontrol show job -o`: one line per job or array task, `JobId=.. ArrayJobId=.. ArrayTaskId=..
/// JobState=..`.
fn parse_scontrol(text: &str, states: &mut BTreeMap<String, String>) {
    for line in text.lines() {
        let field = |key: &str| {
            line.split_whitespace()
                .find_map(|w| w.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
                .map(str::to_string)
        };
        let Some(state) = field("JobState") else { continue };
        let id = match (field("ArrayJobId"), field("ArrayTaskId")) {
            (Some(a), Some(t)) => format!("{a}_{t}"),
            _ => match field("JobId") {
                Some(j) => j,
                None => continue,
            },
        };
        for id in expand_array_ids(&id) {
            states.entry(id).or_insert_with(|| state.clone());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn array_ids_expand() {
        assert_eq!(expand_array_ids("12_[0-2%1]"), ["12_0", "12_1", "12_2"]);
        assert_eq!(expand_array_ids("12_[1,3-4]"), ["12_1", "12_3", "12_4"]);
        assert_eq!(expand_array_ids("12_5"), ["12_5"]);
        assert_eq!(expand_array_ids("12"), ["12"]);
    }

    #[test]
    fn sacct_and_squeue_lines_parse() {
        let mut s = BTreeMap::new();
        parse_lines("7_0|RUNNING\n7_[1-2]|PENDING\n8|CANCELLED by 0\nnoise\n", &mut s);
        assert_eq!(s["7_0"], "RUNNING");
        assert_eq!(s["7_2"], "PENDING");
        assert_eq!(s["8"], "CANCELLED");
        assert_eq!(s.len(), 4);
    }

    #[test]
    fn scontrol_lines_parse() {
        let mut s = BTreeMap::new();
        parse_scontrol(
            "JobId=9 ArrayJobId=8 ArrayTaskId=1 JobName=x JobState=CANCELLED Reason=None\n\
             JobId=10 JobName=d JobState=COMPLETED Reason=None\n",
            &mut s,
        );
        assert_eq!(s["8_1"], "CANCELLED");
        assert_eq!(s["10"], "COMPLETED");
    }

    #[test]
    fn scripts_quote_and_index_patients() {
        let opts = SubmitOptions { partition: Some("gpu".into()), array_parallel: Some(3), ..Default::default() };
        let s = array_script(
            Path::new("/opt/sf/pipeline"),
            Path::new("/data/my manifest.toml"),
            "kits",
            Path::new("/data/out/logs"),
            &["case_0".into(), "case_1".into()],
            &opts,
        );
        assert!(s.contains("#SBATCH --array=0-1%3\n"), "{s}");
        assert!(s.contains("#SBATCH --partition=gpu\n"), "{s}");
        assert!(s.contains("#SBATCH --output=/data/out/logs/patients-%A_%a.log\n"), "{s}");
        assert!(s.contains("--manifest '/data/my manifest.toml'"), "{s}");
        assert!(s.contains("  case_1\n"), "{s}");
        assert_eq!(quote("it's"), r"'it'\''s'");
    }

    #[test]
    fn live_states() {
        assert!(JobState { id: "1".into(), state: "PENDING".into() }.is_live());
        assert!(!JobState { id: "1".into(), state: "CANCELLED".into() }.is_live());
    }
}
