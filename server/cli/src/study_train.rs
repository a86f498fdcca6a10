//! `intervene study --train`: the study's training runs, resumable and in parallel.
//!
//! The plan (issue "The reproduction study"):
//! - 2v2 hard, soft and base, 5 seeds, 3M environment steps (6M samples);
//! - 3v3 and 5v5 hard, soft and base, 3 seeds, 2M environment steps (6M and 10M samples);
//! - Table 3's concept ablations (R,S,T; R,T,P,O; P,O) on 2v2 and 3v3, 3 seeds;
//! - the observation-frame ablation (world frame), hard and base on 2v2, 3 seeds;
//!
//! every ablation as long as the full models of its team size (3M or 2M environment steps), so
//! that Table 3 and the frame table compare equal budgets.
//!
//! Each job is `intervene train` in a child process on `RUNS/<teams>/<name>/seed-<k>/`, with
//! its output in `seed-<k>.log` beside the folder. A finished job leaves `done` in its folder and
//! is skipped from then on. A job that holds a checkpoint resumes from it, so an interrupted study
//! picks up where it stopped. `workers` jobs run at once, each on `threads` threads.

use anyhow::{bail, Context, Result};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;

/// One training run of the plan.
#[derive(Clone, Debug, PartialEq)]
pub struct Job {
    /// Team sizes, such as `2v2`.
    pub teams: String,
    /// The run's model name in the layout (`hard`, `abl-rst`, `hard-world`, ...).
    pub name: String,
    /// Training seed.
    pub seed: u64,
    /// Samples to train for (environment steps x defenders).
    pub samples: u64,
    /// The model's `intervene train` arguments.
    pub model_args: Vec<String>,
}

impl Job {
    /// `<teams>/<name>/seed-<k>`.
    pub fn key(&self) -> String {
        format!("{}/{}/seed-{}", self.teams, self.name, self.seed)
    }
}

/// Every run of the study, in the order they are started: the main table's first three seeds of
/// every team size (so that an interrupted study already gives every setup over seeds), then the
/// 2v2 seeds 4 and 5, then the ablations.
pub fn plan() -> Vec<Job> {
    let job = |teams: &str, name: &str, seed: u64, env_steps: u64, args: &[&str]| {
        let defenders = teams
            .parse::<intervene_sim::Teams>()
            .map_or(1, |t| t.defenders as u64);
        Job {
            teams: teams.into(),
            name: name.into(),
            seed,
            samples: env_steps * defenders,
            model_args: args.iter().map(|s| s.to_string()).collect(),
        }
    };
    // Environment steps per run: the ablations train as long as the full models they are
    // compared with.
    let env_steps = |teams: &str| if teams == "2v2" { 3_000_000 } else { 2_000_000 };
    let mut jobs = Vec::new();
    for (teams, seeds) in [
        ("2v2", 1..=3),
        ("3v3", 1..=3),
        ("5v5", 1..=3),
        ("2v2", 4..=5),
    ] {
        for seed in seeds {
            for model in ["hard", "base", "soft"] {
                jobs.push(job(
                    teams,
                    model,
                    seed,
                    env_steps(teams),
                    &["--model", model],
                ));
            }
        }
    }
    for teams in ["2v2", "3v3"] {
        for seed in 1..=3 {
            for (name, concepts) in [
                ("abl-rst", "range,strategy,target"),
                ("abl-rtpo", "range,target,position,orientation"),
                ("abl-po", "position,orientation"),
            ] {
                jobs.push(job(
                    teams,
                    name,
                    seed,
                    env_steps(teams),
                    &["--model", "hard", "--concepts", concepts],
                ));
            }
        }
    }
    for seed in 1..=3 {
        for model in ["hard", "base"] {
            let name = format!("{model}-world");
            jobs.push(job(
                "2v2",
                &name,
                seed,
                env_steps("2v2"),
                &["--model", model, "--frame", "world"],
            ));
        }
    }
    jobs
}

/// How to run the plan.
pub struct TrainPlan {
    /// Root of the runs.
    pub runs: PathBuf,
    /// Jobs at once.
    pub workers: usize,
    /// Threads per job (`train --threads`).
    pub threads: usize,
    /// Replaces every job's samples (a smoke test of the plan).
    pub samples: Option<u64>,
    /// Only the jobs whose key starts with one of these (all when empty).
    pub only: Vec<String>,
}

/// Runs every job of the plan that is not done; returns how many it ran and how many failed.
pub fn train_all(req: &TrainPlan) -> Result<(usize, usize)> {
    if req.workers == 0 || req.threads == 0 {
        bail!("--workers and --threads must be at least 1");
    }
    let exe = std::env::current_exe().context("finding the intervene program")?;
    let jobs: VecDeque<Job> = plan()
        .into_iter()
        .filter(|j| req.only.is_empty() || req.only.iter().any(|o| j.key().starts_with(o.as_str())))
        .map(|mut j| {
            if let Some(s) = req.samples {
                j.samples = s;
            }
            j
        })
        .filter(|j| !req.runs.join(j.key()).join("done").exists())
        .collect();
    if jobs.is_empty() {
        println!("study --train: every selected run is done");
        return Ok((0, 0));
    }
    println!(
        "study --train: {} runs to do, {} at a time",
        jobs.len(),
        req.workers
    );
    let queue = Mutex::new(jobs);
    let failed = Mutex::new(Vec::new());
    let ran = Mutex::new(0usize);
    std::thread::scope(|s| {
        for _ in 0..req.workers {
            s.spawn(|| loop {
                let Some(job) = queue.lock().unwrap_or_else(|e| e.into_inner()).pop_front() else {
                    break;
                };
                let result = run_job(&exe, &req.runs, &job, req.threads);
                *ran.lock().unwrap_or_else(|e| e.into_inner()) += 1;
                match result {
                    Ok(()) => println!("study --train: {} done", job.key()),
                    Err(e) => {
                        eprintln!("study --train: {} failed: {e:#}", job.key());
                        failed
                            .lock()
                            .unwrap_or_else(|e| e.into_inner())
                            .push(job.key());
                    }
                }
            });
        }
    });
    let failed = failed.into_inner().unwrap_or_default();
    Ok((ran.into_inner().unwrap_or(0), failed.len()))
}

/// One job: a new run, or the resumption of an interrupted one; `done` on success.
fn run_job(exe: &Path, root: &Path, job: &Job, threads: usize) -> Result<()> {
    let dir = root.join(job.key());
    let parent = dir.parent().expect("a run folder has a parent");
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let log_path = parent.join(format!("seed-{}.log", job.seed));
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("opening {}", log_path.display()))?;
    let mut cmd = Command::new(exe);
    cmd.arg("train").arg("--out").arg(&dir);
    cmd.args([
        "--steps",
        &job.samples.to_string(),
        "--threads",
        &threads.to_string(),
    ]);
    if checkpoint_state(&dir).is_some() {
        cmd.arg("--resume");
    } else {
        if dir.exists() {
            // A run that died before its first checkpoint: start it again.
            std::fs::remove_dir_all(&dir).with_context(|| format!("clearing {}", dir.display()))?;
        }
        cmd.args(["--teams", &job.teams, "--seed", &job.seed.to_string()]);
        cmd.args(&job.model_args);
    }
    let status = cmd
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .status()
        .with_context(|| format!("starting {}", exe.display()))?;
    if !status.success() {
        bail!(
            "intervene train exited with {status} (see {})",
            log_path.display()
        );
    }
    // A train stopped by a signal saves its checkpoint and exits successfully too: only a run
    // that reached its samples is done.
    let reached = trained_samples(&dir)?;
    if reached < job.samples {
        bail!(
            "stopped at {reached} of {} samples (interrupted); `study --train` again resumes it",
            job.samples
        );
    }
    std::fs::write(dir.join("done"), "")?;
    Ok(())
}

/// The state file of a run's checkpoint: `latest/state.json`, or `latest.old/state.json` where a
/// save was cut off between its two renames (which `train --resume` resumes from too).
pub fn checkpoint_state(dir: &Path) -> Option<PathBuf> {
    ["latest", "latest.old"]
        .iter()
        .map(|name| dir.join(name).join("state.json"))
        .find(|p| p.exists())
}

/// The samples a run's latest checkpoint has trained on.
fn trained_samples(dir: &Path) -> Result<u64> {
    let path = checkpoint_state(dir).with_context(|| {
        format!(
            "{} holds no checkpoint (no latest/state.json)",
            dir.display()
        )
    })?;
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let state: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    state["global_step"]
        .as_u64()
        .with_context(|| format!("{}: no global_step", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plan_has_every_run_of_the_study_once() {
        let jobs = plan();
        let count = |teams: &str, name: &str| {
            jobs.iter()
                .filter(|j| j.teams == teams && j.name == name)
                .count()
        };
        for model in ["hard", "soft", "base"] {
            assert_eq!(count("2v2", model), 5);
            assert_eq!(count("3v3", model), 3);
            assert_eq!(count("5v5", model), 3);
        }
        for abl in ["abl-rst", "abl-rtpo", "abl-po"] {
            assert_eq!(count("2v2", abl), 3);
            assert_eq!(count("3v3", abl), 3);
        }
        assert_eq!(count("2v2", "hard-world"), 3);
        let keys: std::collections::BTreeSet<String> = jobs.iter().map(Job::key).collect();
        assert_eq!(keys.len(), jobs.len(), "no run twice");
        let hard_2v2 = jobs.iter().find(|j| j.key() == "2v2/hard/seed-1").unwrap();
        assert_eq!(
            hard_2v2.samples, 6_000_000,
            "3M environment steps of 2 defenders"
        );
        let hard_5v5 = jobs.iter().find(|j| j.key() == "5v5/hard/seed-1").unwrap();
        assert_eq!(
            hard_5v5.samples, 10_000_000,
            "2M environment steps of 5 defenders"
        );
        // Every ablation trains as long as the full models of its team size.
        for j in &jobs {
            let full = jobs
                .iter()
                .find(|f| f.teams == j.teams && f.name == "hard")
                .unwrap();
            assert_eq!(j.samples, full.samples, "{}", j.key());
        }
    }

    #[test]
    fn a_save_cut_off_between_its_renames_still_resumes() {
        let dir = std::env::temp_dir().join(format!("intervene-cut-save-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        assert!(checkpoint_state(&dir).is_none());
        std::fs::create_dir_all(dir.join("latest.old")).unwrap();
        std::fs::write(dir.join("latest.old/state.json"), r#"{"global_step": 42}"#).unwrap();
        assert_eq!(
            checkpoint_state(&dir),
            Some(dir.join("latest.old/state.json"))
        );
        assert_eq!(trained_samples(&dir).unwrap(), 42);
        std::fs::create_dir_all(dir.join("latest")).unwrap();
        std::fs::write(dir.join("latest/state.json"), r#"{"global_step": 43}"#).unwrap();
        assert_eq!(
            trained_samples(&dir).unwrap(),
            43,
            "latest/ wins over latest.old/"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_run_stopped_early_is_not_marked_done() {
        use std::os::unix::fs::PermissionsExt;
        let root =
            std::env::temp_dir().join(format!("intervene-study-train-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        // A stand-in for `intervene train` that exits successfully after `steps` samples, as a
        // train stopped by a signal does.
        let fake = |steps: u64| {
            let exe = root.join(format!("fake-train-{steps}"));
            let script = format!(
                "#!/bin/sh\nwhile [ \"$1\" != --out ]; do shift; done\nmkdir -p \"$2/latest\"\necho '{{\"global_step\": {steps}}}' > \"$2/latest/state.json\"\n"
            );
            std::fs::write(&exe, script).unwrap();
            std::fs::set_permissions(&exe, std::fs::Permissions::from_mode(0o755)).unwrap();
            exe
        };
        let mut job = plan().into_iter().next().unwrap();
        job.samples = 1000;
        let dir = root.join(job.key());
        let err = run_job(&fake(500), &root, &job, 1).unwrap_err();
        assert!(err.to_string().contains("stopped at 500 of 1000"), "{err}");
        assert!(!dir.join("done").exists());
        run_job(&fake(1020), &root, &job, 1).unwrap();
        assert!(dir.join("done").exists());
        let _ = std::fs::remove_dir_all(&root);
    }
}
