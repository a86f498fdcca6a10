//! `intervene study --train`: the study's training runs, resumable and in parallel.
//!
//! The plan, fixed before any of its later results were looked at (issues "The reproduction
//! study" and "The study at the seed level"):
//! - Table 1's cells, hard, soft and base on 2v2, 3v3 and 5v5: 10 seeds each; 2v2 to 3M
//!   environment steps (6M samples), 3v3 and 5v5 to 2M (6M and 10M samples);
//! - Table 3's concept ablations (R,S,T; R,T,P,O; P,O) on 2v2 and 3v3: 6 seeds each;
//! - the observation-frame ablation (world frame), hard and base on 2v2: 6 seeds each;
//!
//! every ablation as long as the full models of its team size (3M or 2M environment steps), so
//! that Table 3 and the frame table compare equal budgets. The seeds are the unit of replication
//! of every comparison the study makes (Henderson et al. 2018; Agarwal et al. 2021).
//!
//! The runs are ordered as they were started: the first study's 57 (Table 1's seeds 1-3, the
//! 2v2 seeds 4 and 5, the ablations' and frame runs' seeds 1-3), then the seed-level study's in
//! rounds of one more seed for every cell that still lacks it, so that a study stopped halfway
//! has every cell grown alike.
//!
//! Each job is `intervene train` in a child process on `RUNS/<teams>/<name>/seed-<k>/`, with
//! its output in `seed-<k>.log` beside the folder. A finished job leaves `done` in its folder and
//! is skipped from then on. A job that holds a checkpoint resumes from it, so an interrupted study
//! picks up where it stopped. `workers` jobs run at once, each on `threads` threads. A run's
//! trainer holds `seed-<k>.lock` beside its folder (which holds its process id), so that two coordinators (or a cluster task
//! and its retry, `ray`) never train one run at once, and gets SIGTERM (saving its checkpoint) if
//! the process that started it dies.

use anyhow::{bail, Context, Result};
use intervene_train::RunDir;
use std::collections::VecDeque;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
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

    /// Whether `--only PATTERN` picks this job: the pattern is its key or the key's first path
    /// segments (`2v2`, `2v2/hard`, `2v2/hard/seed-1`; never `seed-10` for `seed-1`).
    pub fn selected_by(&self, pattern: &str) -> bool {
        let key = self.key();
        let pattern = pattern.trim_end_matches('/');
        key == pattern || key.starts_with(&format!("{pattern}/"))
    }
}

/// Seeds per cell of Table 1 (hard, soft and base on every team size).
pub const TABLE1_SEEDS: u64 = 10;
/// Seeds per cell of the concept ablations and the world-frame runs.
pub const ABLATION_SEEDS: u64 = 6;

/// The concept ablations of Table 3: run name and `--concepts`.
const ABLATIONS: [(&str, &str); 3] = [
    ("abl-rst", "range,strategy,target"),
    ("abl-rtpo", "range,target,position,orientation"),
    ("abl-po", "position,orientation"),
];

/// Every run of the study, in the order they are started (see the module's docs).
pub fn plan() -> Vec<Job> {
    let job = |teams: &str, name: &str, seed: u64, args: &[&str]| {
        let defenders = teams
            .parse::<intervene_sim::Teams>()
            .map_or(1, |t| t.defenders as u64);
        // Environment steps per run: the ablations train as long as the full models they are
        // compared with.
        let env_steps = if teams == "2v2" { 3_000_000 } else { 2_000_000 };
        Job {
            teams: teams.into(),
            name: name.into(),
            seed,
            samples: env_steps * defenders,
            model_args: args.iter().map(|s| s.to_string()).collect(),
        }
    };
    let table1 = |jobs: &mut Vec<Job>, teams: &str, seed: u64| {
        for model in ["hard", "base", "soft"] {
            jobs.push(job(teams, model, seed, &["--model", model]));
        }
    };
    let ablations = |jobs: &mut Vec<Job>, teams: &str, seed: u64| {
        for (name, concepts) in ABLATIONS {
            jobs.push(job(
                teams,
                name,
                seed,
                &["--model", "hard", "--concepts", concepts],
            ));
        }
    };
    let world = |jobs: &mut Vec<Job>, seed: u64| {
        for model in ["hard", "base"] {
            let name = format!("{model}-world");
            jobs.push(job(
                "2v2",
                &name,
                seed,
                &["--model", model, "--frame", "world"],
            ));
        }
    };
    let mut jobs = Vec::new();
    // The first study's 57 runs, in their original order.
    for (teams, seeds) in [
        ("2v2", 1..=3),
        ("3v3", 1..=3),
        ("5v5", 1..=3),
        ("2v2", 4..=5),
    ] {
        for seed in seeds {
            table1(&mut jobs, teams, seed);
        }
    }
    for teams in ["2v2", "3v3"] {
        for seed in 1..=3 {
            ablations(&mut jobs, teams, seed);
        }
    }
    for seed in 1..=3 {
        world(&mut jobs, seed);
    }
    // The seed-level study's runs: round r adds seed 4 + r to every cell that lacks it (the
    // 2v2 Table 1 cells, which had 5 seeds, get seed 6 + r).
    for round in 0..TABLE1_SEEDS - 3 {
        let seed = 4 + round;
        for teams in ["3v3", "5v5"] {
            table1(&mut jobs, teams, seed);
        }
        if seed + 2 <= TABLE1_SEEDS {
            table1(&mut jobs, "2v2", seed + 2);
        }
        if seed <= ABLATION_SEEDS {
            for teams in ["2v2", "3v3"] {
                ablations(&mut jobs, teams, seed);
            }
            world(&mut jobs, seed);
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

/// The jobs of the plan that `req` selects (`only`, with `samples` applied) and that are not
/// done, in the plan's order.
pub fn pending(req: &TrainPlan) -> Vec<Job> {
    plan()
        .into_iter()
        .filter(|j| req.only.is_empty() || req.only.iter().any(|o| j.selected_by(o)))
        .map(|mut j| {
            if let Some(s) = req.samples {
                j.samples = s;
            }
            j
        })
        .filter(|j| !RunDir::new(req.runs.join(j.key())).is_done())
        .collect()
}

/// Trains (or resumes) the one job `key` of the plan in `runs`, as `train_all` runs each of its
/// jobs: `intervene study-task`, what a cluster's task runs on its node (`ray`). Done is `Ok`;
/// a failure or a stop before the job's samples is an error. `stop` forwards one SIGTERM to the
/// trainer, which saves its checkpoint.
pub fn train_one(
    runs: &Path,
    key: &str,
    threads: usize,
    samples: Option<u64>,
    stop: &AtomicBool,
) -> Result<()> {
    if threads == 0 {
        bail!("--threads must be at least 1");
    }
    let Some(mut job) = plan().into_iter().find(|j| j.key() == key) else {
        bail!("no run `{key}` in the study's plan (keys are <teams>/<name>/seed-<k>, such as 2v2/hard/seed-1)");
    };
    if let Some(s) = samples {
        job.samples = s;
    }
    if RunDir::new(runs.join(key)).is_done() {
        return Ok(());
    }
    let exe = std::env::current_exe().context("finding the intervene program")?;
    let children: Mutex<Vec<u32>> = Mutex::new(Vec::new());
    let finished = AtomicBool::new(false);
    std::thread::scope(|s| {
        s.spawn(|| forward_stop(stop, &children, || !finished.load(Ordering::SeqCst)));
        let result = run_job(&exe, runs, &job, threads, &children);
        finished.store(true, Ordering::SeqCst);
        result
    })
}

/// The coordinator's process id, in the runs root while `study --train` runs, so that scripts
/// (`scripts/study-save`, `scripts/study-stop`) signal this process and its children by id.
pub const PID_FILE: &str = "study-train.pid";

/// Runs every job of the plan that is not done; returns how many it ran and how many failed.
///
/// `stop` asks it to stop: no job starts after it is set, and every running `intervene train`
/// child gets SIGTERM, saves its checkpoint and exits (its run resumes next time). Set it from a
/// signal handler (the CLI does, for Ctrl-C and SIGTERM).
pub fn train_all(req: &TrainPlan, stop: &AtomicBool) -> Result<(usize, usize)> {
    if req.workers == 0 || req.threads == 0 {
        bail!("--workers and --threads must be at least 1");
    }
    let exe = std::env::current_exe().context("finding the intervene program")?;
    let jobs: VecDeque<Job> = pending(req).into();
    if jobs.is_empty() {
        println!("study --train: every selected run is done");
        return Ok((0, 0));
    }
    println!(
        "study --train: {} runs to do, {} at a time",
        jobs.len(),
        req.workers
    );
    std::fs::create_dir_all(&req.runs)
        .with_context(|| format!("creating {}", req.runs.display()))?;
    let pid_file = req.runs.join(PID_FILE);
    std::fs::write(&pid_file, format!("{}\n", std::process::id()))
        .with_context(|| format!("writing {}", pid_file.display()))?;
    let queue = Mutex::new(jobs);
    let failed = Mutex::new(Vec::new());
    let ran = Mutex::new(0usize);
    let working = AtomicUsize::new(req.workers);
    let children: Mutex<Vec<u32>> = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..req.workers {
            s.spawn(|| {
                loop {
                    if stop.load(Ordering::SeqCst) {
                        break;
                    }
                    let next = queue.lock().unwrap_or_else(|e| e.into_inner()).pop_front();
                    let Some(job) = next else {
                        break;
                    };
                    let result = run_job(&exe, &req.runs, &job, req.threads, &children);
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
                }
                working.fetch_sub(1, Ordering::SeqCst);
            });
        }
        // Ends when every worker has.
        s.spawn(|| forward_stop(stop, &children, || working.load(Ordering::SeqCst) > 0));
    });
    let _ = std::fs::remove_file(&pid_file);
    let failed = failed.into_inner().unwrap_or_default();
    Ok((ran.into_inner().unwrap_or(0), failed.len()))
}

/// While `running()`, forwards a stop to every child in `children` once, a child started just as
/// the stop came included.
fn forward_stop(stop: &AtomicBool, children: &Mutex<Vec<u32>>, running: impl Fn() -> bool) {
    let mut signalled: Vec<u32> = Vec::new();
    while running() {
        if stop.load(Ordering::SeqCst) {
            for &pid in children.lock().unwrap_or_else(|e| e.into_inner()).iter() {
                if !signalled.contains(&pid) {
                    terminate(pid);
                    signalled.push(pid);
                }
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
}

/// Sends SIGTERM to process `pid` (an `intervene train` child, which saves and exits on it).
fn terminate(pid: u32) {
    // SAFETY: kill(2) on a process id this program spawned and has not yet reaped (the id is
    // removed from the list before `wait` returns it to the system); it touches no memory.
    unsafe {
        libc::kill(pid as libc::pid_t, libc::SIGTERM);
    }
}

/// One job: a new run, or the resumption of an interrupted one; `done` on success (written by
/// `train` itself, and checked here against the samples the job asked for).
fn run_job(
    exe: &Path,
    root: &Path,
    job: &Job,
    threads: usize,
    children: &Mutex<Vec<u32>>,
) -> Result<()> {
    let run = RunDir::new(root.join(job.key()));
    let dir = run.path();
    let parent = dir.parent().expect("a run folder has a parent");
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let log_path = parent.join(format!("seed-{}.log", job.seed));
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("opening {}", log_path.display()))?;
    // One trainer per run, whoever started it: a retry of a job whose last trainer is still
    // saving waits for it. The trainer inherits the lock, so it is held until the trainer too
    // has exited.
    let lock_path = parent.join(format!("seed-{}.lock", job.seed));
    let lock = lock_run(&lock_path)?;
    let mut cmd = Command::new(exe);
    cmd.arg("train").arg("--out").arg(dir);
    cmd.args([
        "--steps",
        &job.samples.to_string(),
        "--threads",
        &threads.to_string(),
    ]);
    if run.checkpoint().is_some() {
        cmd.arg("--resume");
    } else {
        if dir.exists() {
            // A run that died before its first checkpoint: start it again.
            std::fs::remove_dir_all(dir).with_context(|| format!("clearing {}", dir.display()))?;
        }
        cmd.args(["--teams", &job.teams, "--seed", &job.seed.to_string()]);
        cmd.args(&job.model_args);
    }
    // Its own process group: a Ctrl-C at the terminal reaches the coordinator only, which
    // forwards one SIGTERM (a second signal would make `train` abort without saving).
    cmd.process_group(0);
    let lock_fd = std::os::fd::AsRawFd::as_raw_fd(&lock);
    // SAFETY: between fork and exec only async-signal-safe calls (fcntl, prctl) on this
    // process's own descriptor and settings.
    unsafe {
        cmd.pre_exec(move || {
            // Keep the run's lock open in the trainer.
            let flags = libc::fcntl(lock_fd, libc::F_GETFD);
            if flags < 0 || libc::fcntl(lock_fd, libc::F_SETFD, flags & !libc::FD_CLOEXEC) < 0 {
                return Err(std::io::Error::last_os_error());
            }
            // If this process dies (a killed coordinator or cluster task), the trainer gets one
            // SIGTERM: it saves its checkpoint and exits rather than train on unsupervised.
            #[cfg(target_os = "linux")]
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) < 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    let pid = child.id();
    // The lock file names its holder: the trainer's process id.
    let mut holder = &lock;
    let _ = holder.set_len(0).and_then(|()| {
        use std::io::Write;
        writeln!(holder, "{pid}")
    });
    children.lock().unwrap_or_else(|e| e.into_inner()).push(pid);
    // Wait without reaping (WNOWAIT), so that the id stays this child's, and no other process's,
    // until it has left the list a stop is forwarded to.
    let waited = wait_without_reaping(pid);
    children
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .retain(|p| *p != pid);
    waited.with_context(|| format!("waiting for {}", exe.display()))?;
    let status = child
        .wait()
        .with_context(|| format!("waiting for {}", exe.display()))?;
    if !status.success() {
        bail!(
            "intervene train exited with {status} (see {})",
            log_path.display()
        );
    }
    // A train stopped by a signal saves its checkpoint and exits successfully too: only a run
    // that reached its samples is done.
    let reached = run.progress()?.global_step;
    if reached < job.samples {
        run.clear_done()?;
        bail!(
            "stopped at {reached} of {} samples (interrupted); `study --train` again resumes it",
            job.samples
        );
    }
    if !run.is_done() {
        run.mark_done()?;
    }
    Ok(())
}

/// Takes the exclusive lock of a run (`flock` on `path`), waiting for a previous holder (a
/// trainer that is still saving) for up to ten minutes.
fn lock_run(path: &Path) -> Result<std::fs::File> {
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    let fd = std::os::fd::AsRawFd::as_raw_fd(&file);
    let started = std::time::Instant::now();
    loop {
        // SAFETY: flock(2) on a descriptor this function owns.
        if unsafe { libc::flock(fd, libc::LOCK_EX | libc::LOCK_NB) } == 0 {
            return Ok(file);
        }
        let err = std::io::Error::last_os_error();
        if err.raw_os_error() != Some(libc::EWOULDBLOCK) {
            return Err(err).with_context(|| format!("locking {}", path.display()));
        }
        if started.elapsed() > std::time::Duration::from_secs(600) {
            bail!(
                "another trainer has held {} for ten minutes; is a second `study --train` running on this run?",
                path.display()
            );
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
}

/// Blocks until child `pid` has exited, leaving it for [`std::process::Child::wait`] to reap.
fn wait_without_reaping(pid: u32) -> std::io::Result<()> {
    loop {
        // SAFETY: waitid(2) writes only into the zeroed `info` we own.
        let mut info: libc::siginfo_t = unsafe { std::mem::zeroed() };
        let rc = unsafe {
            libc::waitid(
                libc::P_PID,
                pid as libc::id_t,
                &mut info,
                libc::WEXITED | libc::WNOWAIT,
            )
        };
        if rc == 0 {
            return Ok(());
        }
        let err = std::io::Error::last_os_error();
        if err.kind() != std::io::ErrorKind::Interrupted {
            return Err(err);
        }
    }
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
        for teams in ["2v2", "3v3", "5v5"] {
            for model in ["hard", "soft", "base"] {
                assert_eq!(count(teams, model), 10, "{teams} {model}");
            }
        }
        for abl in ["abl-rst", "abl-rtpo", "abl-po"] {
            assert_eq!(count("2v2", abl), 6);
            assert_eq!(count("3v3", abl), 6);
        }
        assert_eq!(count("2v2", "hard-world"), 6);
        assert_eq!(count("2v2", "base-world"), 6);
        assert_eq!(jobs.len(), 90 + 36 + 12);
        // Seeds are 1..=n in every cell, with none skipped.
        for j in &jobs {
            let n = count(&j.teams, &j.name) as u64;
            assert!((1..=n).contains(&j.seed), "{}", j.key());
        }
        // The first study's 57 runs keep their places at the head of the plan.
        let first: Vec<String> = jobs[..57].iter().map(Job::key).collect();
        assert_eq!(first[0], "2v2/hard/seed-1");
        assert_eq!(first[56], "2v2/base-world/seed-3");
        assert!(jobs[57..].iter().all(|j| j.seed >= 4));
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
    fn only_picks_whole_path_segments() {
        let job = plan()
            .into_iter()
            .find(|j| j.key() == "2v2/hard/seed-10")
            .unwrap();
        for yes in ["2v2", "2v2/", "2v2/hard", "2v2/hard/seed-10"] {
            assert!(job.selected_by(yes), "{yes}");
        }
        for no in ["2v2/hard/seed-1", "2v2/ha", "3v3", "2v2/hard-world"] {
            assert!(!job.selected_by(no), "{no}");
        }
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
        let err = run_job(&fake(500), &root, &job, 1, &Mutex::new(Vec::new())).unwrap_err();
        assert!(err.to_string().contains("stopped at 500 of 1000"), "{err}");
        assert!(!dir.join("done").exists());
        run_job(&fake(1020), &root, &job, 1, &Mutex::new(Vec::new())).unwrap();
        assert!(dir.join("done").exists());
        let _ = std::fs::remove_dir_all(&root);
    }
}
