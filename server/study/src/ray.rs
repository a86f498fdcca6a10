//! `intervene study --train --ray ADDRESS`: the plan's runs as Ray tasks on a cluster (issue
//! "The study on a cluster").
//!
//! This side picks the runs to do (`plan::pending`, as the one-machine scheduler does), checks
//! that `INTERVENE_PYTHON` (default `python3`) can import Ray, and runs `ray_driver.py` (built
//! into the program) with that Python, handing it the runs as JSON. The driver submits one task
//! per run (`num_cpus` = `--threads`, retried `--retries` times); each task runs
//! `intervene study-task` for its run on its node, which is `plan::train_one`: a new run, or the
//! resumption of one from its `latest/` checkpoint. So the nodes need the same program at the
//! same path, and the runs' root on storage that every node shares (README "The study on a
//! cluster"). The driver's events come back as JSON lines and are printed here as each run's
//! status; Ctrl-C is forwarded to the driver, which cancels the tasks, and every trainer saves its
//! checkpoint before it exits.

use crate::plan::{pending, Job, TrainPlan};
use anyhow::{bail, Context, Result};
use serde::Deserialize;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::process::CommandExt;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};

/// The Ray version the tests and the README's install line use.
pub const RAY_VERSION: &str = "2.60.0";

/// The driver the cluster's Python runs.
const DRIVER: &str = include_str!("ray_driver.py");

/// Where and how to run the plan on Ray.
pub struct RayPlan {
    /// The cluster: `auto`, `HOST:6379` or `ray://HOST:10001` (anything `ray.init(address=)` takes).
    pub address: String,
    /// The Python that has Ray (`INTERVENE_PYTHON`, default `python3`).
    pub python: String,
    /// Retries of a task whose run failed or whose node was lost.
    pub retries: u32,
}

/// What became of the runs.
#[derive(Debug, Default, Deserialize, PartialEq)]
pub struct RaySummary {
    /// Runs that reached their samples.
    pub done: Vec<String>,
    /// Runs whose every attempt failed.
    pub failed: Vec<String>,
    /// Runs stopped by Ctrl-C (with their checkpoints saved), or not started because of it.
    pub stopped: Vec<String>,
    /// Runs that needed more than one attempt.
    pub retried: Vec<String>,
}

/// One line of the driver's output.
#[derive(Debug, Deserialize)]
struct Event {
    run: Option<String>,
    status: Option<String>,
    attempt: Option<u32>,
    node: Option<String>,
    log: Option<String>,
    error: Option<String>,
    summary: Option<RaySummary>,
}

/// The log of a run (`seed-<k>.log` beside its folder), as `plan::run_job` writes it.
fn log_of(root: &std::path::Path, job: &Job) -> std::path::PathBuf {
    root.join(&job.teams)
        .join(&job.name)
        .join(format!("seed-{}.log", job.seed))
}

/// Runs every job of the plan that `req` selects and that is not done on the Ray cluster of
/// `ray`; returns the summary. `stop` (set on Ctrl-C or SIGTERM) cancels the tasks; each run
/// saves its checkpoint.
pub fn train_on_ray(req: &TrainPlan, ray: &RayPlan, stop: &AtomicBool) -> Result<RaySummary> {
    if req.threads == 0 {
        bail!("--threads must be at least 1");
    }
    let jobs = pending(req);
    if jobs.is_empty() {
        println!("study --train: every selected run is done");
        return Ok(RaySummary::default());
    }
    check_python(&ray.python)?;
    std::fs::create_dir_all(&req.runs)
        .with_context(|| format!("creating {}", req.runs.display()))?;
    // Absolute paths: the tasks run on other machines, in other folders.
    let root = req
        .runs
        .canonicalize()
        .with_context(|| format!("resolving {}", req.runs.display()))?;
    let exe = std::env::current_exe()
        .and_then(|e| e.canonicalize())
        .context("finding the intervene program")?;
    println!(
        "study --train --ray: {} runs to do on the Ray cluster at {}, {} CPU(s) each",
        jobs.len(),
        ray.address,
        req.threads
    );
    let spec = serde_json::json!({
        "address": ray.address,
        "exe": exe,
        "runs": root,
        "samples": req.samples,
        "retries": ray.retries,
        "ray_version": RAY_VERSION,
        "jobs": jobs.iter().map(|j| serde_json::json!({
            "key": j.key(),
            "threads": req.threads,
            "log": log_of(&root, j),
        })).collect::<Vec<_>>(),
    });
    let mut cmd = Command::new(&ray.python);
    cmd.args(["-c", DRIVER])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        // Its own process group: Ctrl-C reaches this process, which forwards one SIGINT.
        .process_group(0);
    let mut child = cmd
        .spawn()
        .with_context(|| format!("starting {}", ray.python))?;
    {
        let mut stdin = child.stdin.take().expect("piped");
        stdin
            .write_all(spec.to_string().as_bytes())
            .context("handing the plan to the Ray driver")?;
    }
    let pid = child.id();
    let stdout = child.stdout.take().expect("piped");
    let finished = AtomicBool::new(false);
    let summary = std::thread::scope(|s| {
        s.spawn(|| {
            let mut signalled = false;
            while !finished.load(Ordering::SeqCst) {
                if stop.load(Ordering::SeqCst) && !signalled {
                    // SAFETY: kill(2) on the driver this function spawned and has not reaped.
                    unsafe {
                        libc::kill(pid as libc::pid_t, libc::SIGINT);
                    }
                    signalled = true;
                }
                std::thread::sleep(std::time::Duration::from_millis(100));
            }
        });
        let summary = report(BufReader::new(stdout));
        finished.store(true, Ordering::SeqCst);
        summary
    });
    let status = child.wait().context("waiting for the Ray driver")?;
    if !status.success() {
        bail!(
            "the Ray driver ({}) exited with {status}; its error is above",
            ray.python
        );
    }
    summary.context("the Ray driver ended without its summary")
}

/// Prints each event of the driver as a run's status; returns the summary line's.
fn report(lines: impl BufRead) -> Option<RaySummary> {
    let mut summary = None;
    for line in lines.lines() {
        let Ok(line) = line else { break };
        let Ok(e) = serde_json::from_str::<Event>(&line) else {
            println!("{line}");
            continue;
        };
        if let Some(s) = e.summary {
            println!(
                "study --train --ray: {} done, {} failed, {} stopped; {} needed a retry{}",
                s.done.len(),
                s.failed.len(),
                s.stopped.len(),
                s.retried.len(),
                if s.retried.is_empty() {
                    String::new()
                } else {
                    format!(" ({})", s.retried.join(", "))
                }
            );
            for run in &s.failed {
                eprintln!("study --train --ray: failed: {run}");
            }
            summary = Some(s);
            continue;
        }
        let run = e.run.unwrap_or_default();
        let log = e.log.unwrap_or_default();
        match e.status.as_deref().unwrap_or("") {
            "queued" => println!("study --train --ray: {run} queued"),
            "running" => println!(
                "study --train --ray: {run} running (attempt {}, node {})",
                e.attempt.unwrap_or(1),
                e.node.unwrap_or_default()
            ),
            "retrying" => println!(
                "study --train --ray: {run} retrying (attempt {}), from its checkpoint",
                e.attempt.unwrap_or(2)
            ),
            "done" => println!("study --train --ray: {run} done"),
            "stopped" => println!(
                "study --train --ray: {run} stopped with its checkpoint saved; `study --train` again resumes it"
            ),
            "not_started" => {
                println!("study --train --ray: {run} not started (the stop came first)")
            }
            "failed" => eprintln!(
                "study --train --ray: {run} failed: {} (log: {log})",
                e.error.unwrap_or_default()
            ),
            other => println!("study --train --ray: {run} {other}"),
        }
    }
    summary
}

/// Checks that `python` starts and imports Ray, with the fix in the error.
fn check_python(python: &str) -> Result<()> {
    let out = Command::new(python)
        .args(["-c", "import ray; print(ray.__version__)"])
        .stdin(Stdio::null())
        .output();
    let hint = format!(
        "install Ray with `{python} -m pip install 'ray=={RAY_VERSION}'`, or name a Python that has it in INTERVENE_PYTHON"
    );
    match out {
        Err(e) => bail!("study --train --ray: cannot start `{python}` (INTERVENE_PYTHON, default python3): {e}; {hint}"),
        Ok(o) if !o.status.success() => bail!(
            "study --train --ray: `{python}` cannot import ray ({}); {hint}",
            String::from_utf8_lossy(&o.stderr).trim().lines().last().unwrap_or("no output")
        ),
        Ok(_) => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_python_without_ray_is_refused_with_the_install_line() {
        let err = check_python("/nonexistent/python3")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("cannot start") && err.contains("pip install 'ray==2.60.0'"),
            "{err}"
        );
        // `true` starts and exits 0 without importing anything; `false` stands for a Python
        // whose import fails.
        let err = check_python("false").unwrap_err().to_string();
        assert!(
            err.contains("cannot import ray") && err.contains("INTERVENE_PYTHON"),
            "{err}"
        );
    }

    #[test]
    fn the_driver_s_events_become_statuses_and_a_summary() {
        let lines = [
            r#"{"run": "2v2/hard/seed-1", "status": "queued", "log": "/r/2v2/hard/seed-1.log"}"#,
            r#"{"run": "2v2/hard/seed-1", "status": "running", "attempt": 1, "node": "10.0.0.2"}"#,
            "a stray line",
            r#"{"summary": {"done": ["2v2/hard/seed-1"], "failed": [], "stopped": [], "retried": ["2v2/hard/seed-1"]}}"#,
        ]
        .join("\n");
        let s = report(std::io::Cursor::new(lines)).unwrap();
        assert_eq!(s.done, vec!["2v2/hard/seed-1"]);
        assert_eq!(s.retried, vec!["2v2/hard/seed-1"]);
        assert!(report(std::io::Cursor::new("{}\n")).is_none());
    }
}
