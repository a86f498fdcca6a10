//! End-to-end tests of the `intervene` program: every subcommand run as a user would.

use std::path::PathBuf;
use std::process::{Command, Output};

fn intervene(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_intervene"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("intervene-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn every_subcommand_has_help() {
    let top = intervene(&["--help"]);
    assert!(top.status.success());
    for sub in [
        "rollout",
        "calibrate",
        "config",
        "train",
        "eval",
        "serve",
        "study",
        "export",
        "blame",
        "replay",
    ] {
        assert!(stdout(&top).contains(sub), "{sub} listed");
        let o = intervene(&[sub, "--help"]);
        assert!(o.status.success(), "{sub} --help");
        assert!(stdout(&o).contains("Usage: intervene"), "{sub}");
    }
}

#[test]
fn rollout_prints_win_rate_with_interval_and_strategy_split() {
    let o = intervene(&[
        "rollout",
        "--policy",
        "heuristic",
        "--episodes",
        "60",
        "--seed",
        "3",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(out.contains("defender win rate"), "{out}");
    assert!(out.contains("95% Wilson interval"));
    assert!(out.contains("mean episode length"));
    for s in ["left", "right", "random"] {
        assert!(out.contains(&format!("vs {s}")), "{out}");
    }
}

#[test]
fn rollout_json_summary_is_consistent() {
    let o = intervene(&[
        "rollout",
        "--policy",
        "noop",
        "--teams",
        "3v3",
        "--profile",
        "real",
        "-n",
        "40",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["episodes"], 40);
    assert_eq!(v["teams"], "3v3");
    assert_eq!(v["profile"], "real");
    let by: u64 = v["by_strategy"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["win_rate"]["trials"].as_u64().unwrap())
        .sum();
    assert_eq!(by, 40);
    let ends = v["fort_reached"].as_u64().unwrap()
        + v["all_tagged"].as_u64().unwrap()
        + v["time_limit"].as_u64().unwrap();
    assert_eq!(ends, 40);
    let rate = v["win_rate"]["rate"].as_f64().unwrap();
    assert!(
        v["win_rate"]["low"].as_f64().unwrap() <= rate
            && rate <= v["win_rate"]["high"].as_f64().unwrap()
    );
}

#[test]
fn rollout_writes_every_step_as_json_lines() {
    let path = scratch("steps.jsonl");
    let o = intervene(&[
        "rollout",
        "--policy",
        "heuristic",
        "-n",
        "3",
        "--strategy",
        "left",
        "--steps",
        path.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // One line per step plus the spawn, per episode.
    let mean_len = summary["mean_length"].as_f64().unwrap();
    assert_eq!(lines.len() as f64, 3.0 * mean_len + 3.0);
    let first = &lines[0];
    assert_eq!(first["step"], 0);
    assert_eq!(first["strategy"], "left");
    assert_eq!(first["agents"].as_array().unwrap().len(), 4);
    for key in [
        "pos", "vel", "heading", "alive", "chosen", "executed", "tag",
    ] {
        assert!(first["agents"][0].get(key).is_some(), "agent field {key}");
    }
    assert_eq!(first["concepts"][0]["nodes"].as_array().unwrap().len(), 13);
    for key in [
        "orientation",
        "miss",
        "tagged",
        "lose",
        "tag",
        "win",
        "total",
    ] {
        assert!(first["rewards"][0].get(key).is_some(), "reward term {key}");
    }
    let ends: Vec<&serde_json::Value> = lines.iter().filter(|l| !l["outcome"].is_null()).collect();
    assert_eq!(ends.len(), 3);
    assert!(ends.iter().all(|l| l["defenders_win"].is_boolean()));
}

#[test]
fn rollout_to_stdout_keeps_the_summary_on_stderr_and_is_repeatable() {
    let run = |seed: &str| {
        intervene(&[
            "rollout", "--policy", "random", "-n", "2", "--seed", seed, "--steps", "-",
        ])
    };
    let (a, b, c) = (run("5"), run("5"), run("6"));
    assert!(a.status.success());
    assert!(stderr(&a).contains("defender win rate"));
    assert!(stdout(&a)
        .lines()
        .all(|l| serde_json::from_str::<serde_json::Value>(l).is_ok()));
    assert_eq!(a.stdout, b.stdout, "same seed, same episodes");
    assert_ne!(a.stdout, c.stdout);
}

#[test]
fn bad_inputs_get_clear_errors() {
    let bad_config = scratch("bad.json");
    std::fs::write(&bad_config, r#"{"world": {"dt": -1}}"#).unwrap();
    for (args, needle) in [
        (
            vec!["rollout", "--config", bad_config.to_str().unwrap()],
            "world.dt",
        ),
        (
            vec!["rollout", "--config", "/nonexistent/game.json"],
            "cannot read",
        ),
        (vec!["rollout", "--teams", "2x2"], "should look like 2v2"),
        (vec!["rollout", "--profile", "moon"], "unknown profile"),
        (vec!["rollout", "--policy", "clever"], "unknown defender"),
        (vec!["rollout", "--strategy", "up"], "unknown strategy"),
        (
            vec!["train", "--frame", "polar", "--out", "/tmp/never"],
            "unknown observation frame",
        ),
        (
            vec![
                "eval",
                "--checkpoint",
                "assets/models/hard-2v2",
                "--oracle-mode",
                "sometimes",
            ],
            "unknown oracle mode",
        ),
        (vec!["calibrate", "--severity", "2.5"], "reality.severity"),
    ] {
        let o = intervene(&args);
        assert!(!o.status.success(), "{args:?} should fail");
        assert!(stderr(&o).contains(needle), "{args:?}: {}", stderr(&o));
    }
}

#[test]
fn config_prints_complete_json_that_loads_back() {
    let o = intervene(&["config", "--profile", "real"]);
    assert!(o.status.success());
    let path = scratch("real.json");
    std::fs::write(&path, stdout(&o)).unwrap();
    let again = intervene(&["config", "--file", path.to_str().unwrap()]);
    assert!(again.status.success(), "{}", stderr(&again));
    assert_eq!(stdout(&o), stdout(&again));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["reality"]["severity"], 1.0);
    assert_eq!(v["observation"]["frame"], "egocentric");
}

#[test]
fn shipped_config_files_match_the_built_in_profiles() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    for profile in ["sim", "real"] {
        let file = root.join(format!("assets/configs/{profile}.json"));
        let shipped = intervene(&["config", "--file", file.to_str().unwrap()]);
        assert!(shipped.status.success(), "{}", stderr(&shipped));
        assert_eq!(
            stdout(&shipped),
            stdout(&intervene(&["config", "--profile", profile])),
            "{profile}"
        );
    }
}

#[test]
fn calibrate_prints_the_table() {
    let o = intervene(&["calibrate", "-n", "10"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(out.contains("| profile | teams | noop | random | spin-tag | heuristic |"));
    assert_eq!(
        out.lines()
            .filter(|l| l.starts_with("| sim ") || l.starts_with("| real "))
            .count(),
        6
    );
    // At chosen severities instead of the two profiles: one row per severity and team size.
    let o = intervene(&["calibrate", "-n", "10", "--severity", "0,0.5"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    assert_eq!(out.lines().filter(|l| l.starts_with("| sim ")).count(), 3);
    assert_eq!(
        out.lines().filter(|l| l.starts_with("| real@0.5 ")).count(),
        3
    );
}

#[test]
fn train_resume_and_eval_run_end_to_end() {
    let dir = scratch("run");
    let _ = std::fs::remove_dir_all(&dir);
    let small = scratch("small-train.json");
    std::fs::write(&small, r#"{"batch_steps": 640, "seq_len": 20, "minibatch_seqs": 8, "epochs": 1, "eval_every": 1, "eval_episodes": 2, "checkpoint_every": 1}"#).unwrap();
    let d = dir.to_str().unwrap();
    let rrd = scratch("train.rrd");
    let o = intervene(&[
        "train",
        "--out",
        d,
        "--model",
        "soft",
        "--steps",
        "1280",
        "--config",
        small.to_str().unwrap(),
        "--seed",
        "4",
        "--rerun-save",
        rrd.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        std::fs::metadata(&rrd).unwrap().len() > 1000,
        "metrics logged to Rerun"
    );
    assert!(stdout(&o).contains("finished"));
    for f in [
        "config.json",
        "metrics.jsonl",
        "curves.svg",
        "best/model.json",
        "latest/state.json",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
    let svg = std::fs::read_to_string(dir.join("curves.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("win rate") && svg.contains("polyline"));
    // Resume to more steps: the metrics go on from where they were.
    let o = intervene(&["train", "--out", d, "--resume", "--steps", "2560"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let lines = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    let iterations: Vec<u64> = lines
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["iteration"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert_eq!(iterations, [1, 2, 3, 4]);
    // A new run in a used folder is refused.
    let again = intervene(&["train", "--out", d, "--steps", "640"]);
    assert!(!again.status.success() && stderr(&again).contains("--resume"));
    // Evaluate the run (its best/) against itself: a table, JSON, and Fisher's test for two.
    let json = scratch("eval.json");
    let o = intervene(&[
        "eval",
        "--checkpoint",
        d,
        "--checkpoint",
        d,
        "-n",
        "4",
        "--oracle",
        "all",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("| soft 2v2 | none |")
            && stdout(&o).contains("oracle (corrective): range, strategy, target")
    );
    assert!(stdout(&o).contains("Fisher's exact test"));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["results"][0]["plain"]["episodes"], 4);
    assert!(
        (v["fisher_p_value"].as_f64().unwrap() - 1.0).abs() < 1e-9,
        "identical models"
    );
    // A folder that is no checkpoint.
    let o = intervene(&["eval", "--checkpoint", "/nonexistent/run"]);
    assert!(!o.status.success() && stderr(&o).contains("is not a checkpoint"));
}

#[test]
fn the_shipped_models_evaluate() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    for v in ["hard", "soft", "base"] {
        let dir = root.join(format!("assets/models/{v}-2v2"));
        let o = intervene(&[
            "eval",
            "--checkpoint",
            dir.to_str().unwrap(),
            "-n",
            "3",
            "--oracle",
            "none",
        ]);
        assert!(o.status.success(), "{v}: {}", stderr(&o));
        assert!(stdout(&o).contains(&format!("| {v} 2v2 | none |")));
    }
}

#[test]
fn a_severity_sweep_writes_its_table_json_and_plot_and_refuses_bad_severities() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let hard = root.join("assets/models/hard-2v2");
    let base = root.join("assets/models/base-2v2");
    let (md, json, svg) = (
        scratch("sweep.md"),
        scratch("sweep.json"),
        scratch("sweep.svg"),
    );
    let o = intervene(&[
        "eval",
        "--checkpoint",
        hard.to_str().unwrap(),
        "--checkpoint",
        base.to_str().unwrap(),
        "--severity",
        "0,1.5",
        "-n",
        "3",
        "--markdown",
        md.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
        "--plot",
        svg.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = stdout(&o);
    for row in [
        "| hard 2v2 | 0 | sim |",
        "| hard 2v2 | 1.5 | real@1.5 |",
        "| base 2v2 | 0 | sim |",
        "| base 2v2 | 1.5 | real@1.5 |",
    ] {
        assert!(table.contains(row), "{row} in:\n{table}");
    }
    assert!(table.contains("intervened win rate [95% CI]"), "{table}");
    assert_eq!(std::fs::read_to_string(&md).unwrap(), table);
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["oracle_mode"], "corrective");
    assert_eq!(v["severities"], serde_json::json!([0.0, 1.5]));
    let models = v["models"].as_array().unwrap();
    assert_eq!(models.len(), 2);
    let hard_real = &models[0]["points"][1];
    assert_eq!(hard_real["severity"], 1.5);
    assert_eq!(hard_real["plain"]["win_rate"]["trials"], 3);
    assert_eq!(hard_real["intervened"]["win_rate"]["trials"], 3);
    assert_eq!(
        hard_real["intervened"]["oracle"].as_array().unwrap().len(),
        5
    );
    assert!(hard_real["mcnemar_p_value"].as_f64().is_some());
    assert!(
        models[1]["points"][0]["intervened"].is_null(),
        "base has no concepts to intervene on"
    );
    let plot = std::fs::read_to_string(&svg).unwrap();
    assert!(plot.starts_with("<svg") && plot.trim_end().ends_with("</svg>"));
    assert!(svg.with_extension("png").exists(), "a PNG beside the SVG");
    for part in [
        "hard 2v2 plain",
        "hard 2v2 intervened (oracle, corrective)",
        "base 2v2 plain",
        "95% Wilson",
        "severity (dimensionless",
        "win rate (fraction",
    ] {
        assert!(plot.contains(part), "{part} in the plot");
    }
    // Every severity is checked as the game config checks it.
    for bad in ["3", "-1", "NaN", "0,abc", "2.5,1"] {
        let o = intervene(&[
            "eval",
            "--checkpoint",
            hard.to_str().unwrap(),
            "--severity",
            bad,
            "-n",
            "1",
        ]);
        assert!(!o.status.success(), "--severity {bad} refused");
        assert!(
            stderr(&o).contains("reality.severity"),
            "--severity {bad}: {}",
            stderr(&o)
        );
    }
    // A single severity is the ordinary evaluation on that game.
    let o = intervene(&[
        "eval",
        "--checkpoint",
        hard.to_str().unwrap(),
        "--severity",
        "0.5",
        "-n",
        "2",
        "--oracle",
        "none",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("`real@0.5`"), "{}", stdout(&o));
}

#[test]
fn serve_refuses_to_bind_beyond_loopback_without_a_token() {
    let o = intervene(&["serve", "--host", "0.0.0.0", "--port", "0"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--public"), "{}", stderr(&o));
    let o = intervene(&[
        "serve", "--host", "0.0.0.0", "--port", "0", "--public", "--token", "short",
    ]);
    assert!(!o.status.success() && stderr(&o).contains("--token"));
}

/// Runs `intervene` with `args` for at most `limit`; a run still going then is killed (a server
/// that started), and its status has no exit code.
fn intervene_for(args: &[&str], limit: std::time::Duration) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_intervene"))
        .args(args)
        .env_remove("INTERVENE_TOKEN")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the binary runs");
    let t0 = std::time::Instant::now();
    while child.try_wait().unwrap().is_none() && t0.elapsed() < limit {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let _ = child.kill();
    child.wait_with_output().unwrap()
}

#[test]
fn serve_refuses_bad_numbers_and_short_tokens_naming_the_flag() {
    let empty_models = scratch("no-models");
    std::fs::create_dir_all(&empty_models).unwrap();
    let models = empty_models.to_str().unwrap();
    for (flag, value) in [
        ("--max-rate", "NaN"),
        ("--max-rate", "inf"),
        ("--max-rate", "0"),
        ("--max-rate", "-1"),
        ("--max-rate", "1e308"),
        ("--max-batch", "0"),
        ("--max-batch", "100000000"),
        ("--max-sessions", "0"),
        ("--max-sessions", "100000000"),
        ("--token", "short"),
        ("--token", "fifteen-chars-x"),
        ("--token", ""),
        ("--allow-host", "http://evil.example"),
        ("--allow-origin", "chrome-extension://abc"),
    ] {
        let arg = format!("{flag}={value}");
        let o = intervene_for(
            &["serve", "--port", "0", "--models", models, &arg],
            std::time::Duration::from_secs(20),
        );
        assert!(
            o.status.code().is_some_and(|c| c != 0),
            "{arg} should be refused at once, not start a server: {}",
            stdout(&o)
        );
        assert!(stderr(&o).contains(flag), "{arg}: {}", stderr(&o));
    }
    // Valid values still start the server (killed once it prints its address).
    let o = intervene_for(
        &[
            "serve",
            "--port",
            "0",
            "--models",
            models,
            "--max-rate",
            "5",
            "--max-batch",
            "1",
            "--token",
            "0123456789abcdef",
            "--allow-host",
            "dash.example",
        ],
        std::time::Duration::from_secs(8),
    );
    assert!(
        stdout(&o).contains("Intervene dashboard: http://"),
        "{}{}",
        stdout(&o),
        stderr(&o)
    );
}

/// A copy of a shipped 2v2 model as `runs/2v2/<variant>/seed-<k>` with its training metrics.
fn study_run(root: &std::path::Path, variant: &str, seed: u64) {
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let dir = study_copy(
        root,
        "2v2",
        variant,
        seed,
        &format!("assets/models/{variant}-2v2"),
    );
    std::fs::copy(
        repo.join(format!("docs/results/metrics-{variant}-2v2.jsonl")),
        dir.join("metrics.jsonl"),
    )
    .unwrap();
}

/// A copy of the checkpoint `source` (relative to the repository) as
/// `runs/<teams>/<name>/seed-<k>/best`; returns the run folder.
fn study_copy(root: &std::path::Path, teams: &str, name: &str, seed: u64, source: &str) -> PathBuf {
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let dir = root.join(teams).join(name).join(format!("seed-{seed}"));
    let best = dir.join("best");
    std::fs::create_dir_all(&best).unwrap();
    for entry in std::fs::read_dir(repo.join(source)).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), best.join(entry.file_name())).unwrap();
    }
    dir
}

#[test]
fn study_writes_table1_and_figure3_from_runs_over_seeds() {
    let root = scratch("study-runs");
    let out = scratch("study-out");
    let _ = std::fs::remove_dir_all(&root);
    let _ = std::fs::remove_dir_all(&out);
    for variant in ["hard", "soft", "base"] {
        study_run(&root, variant, 1);
    }
    // A second hard seed (the same checkpoint) so that the table has a spread to compute.
    study_run(&root, "hard", 2);
    // Hard 3v3 (Figure 4's Strategy plot), the concept ablations and the observation frame.
    study_copy(&root, "3v3", "hard", 1, "assets/models/hard-3v3");
    for (name, source) in [
        ("abl-rst", "hard-2v2-rst"),
        ("abl-rtpo", "hard-2v2-rtpo"),
        ("abl-po", "hard-2v2-po"),
        ("hard-world", "hard-2v2-world"),
        ("base-world", "base-2v2-world"),
    ] {
        study_copy(&root, "2v2", name, 1, &format!("assets/ablations/{source}"));
    }
    // A run still training is left out, and the summary says so.
    std::fs::create_dir_all(root.join("2v2/soft/seed-2/latest")).unwrap();
    let readme = out.with_extension("README.md");
    std::fs::write(
        &readme,
        "# Title\n\nbefore\n<!-- intervene study: begin -->\nold results\n<!-- intervene study: end -->\nafter\n",
    )
    .unwrap();
    let shipped = out.with_extension("shipped");
    let _ = std::fs::remove_dir_all(&shipped);
    let study = |episodes: &str| {
        intervene(&[
            "study",
            "--runs",
            root.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "-n",
            episodes,
            "--readme",
            readme.to_str().unwrap(),
            "--ship",
            shipped.to_str().unwrap(),
        ])
    };
    let o = study("6");
    assert!(o.status.success(), "{}", stderr(&o));
    // Shipping chose between the two hard seeds on fresh episodes (equal checkpoints: the lower
    // seed), and copied each model with its config and provenance.
    let provenance: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(shipped.join("hard-2v2/provenance.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(provenance["seed"], 1, "{provenance}");
    let scores = &provenance["seed_choice"]["win_rate_by_seed"];
    assert!(
        scores["1"].is_number() && scores["1"] == scores["2"],
        "{provenance}"
    );
    assert_eq!(provenance["seed_choice"]["episodes"], 6);
    for model in ["hard-2v2", "soft-2v2", "base-2v2", "hard-3v3"] {
        assert!(shipped.join(model).join("weights.bpk").exists(), "{model}");
    }
    assert!(
        stdout(&o).contains("study: shipped hard-2v2: seed 1 of 2"),
        "{}",
        stdout(&o)
    );
    // Every table and plot is written.
    for file in [
        "table1.md",
        "table1.json",
        "fig3.md",
        "fig3-2v2.svg",
        "fig3-2v2.png",
        "claims.md",
        "summary.md",
        "table3-interventions.md",
        "table3-concepts.md",
        "frame.md",
        "fig4.md",
        "fig4-strategy.svg",
        "fig4-strategy.png",
        "budget.md",
        "budget.svg",
        "budget.png",
        "blame.md",
        "blame.json",
    ] {
        let len = std::fs::metadata(out.join(file)).map_or(0, |m| m.len());
        assert!(len > 0, "study wrote no {file}");
    }
    let concepts = std::fs::read_to_string(out.join("table3-concepts.md")).unwrap();
    for want in [
        "| 2v2 | `sim` | abl-rst | R, S, T |",
        "| 2v2 | `real` | abl-po | P, O |",
    ] {
        assert!(
            concepts.contains(want),
            "table3-concepts.md lacks {want}:\n{concepts}"
        );
    }
    // A one-seed model has no spread: "-", not 0.
    let line_of = |text: &str, start: &str| {
        text.lines()
            .find(|l| l.starts_with(start))
            .unwrap_or_else(|| panic!("no line {start}:\n{text}"))
            .to_string()
    };
    let one_seed = line_of(&concepts, "| 2v2 | `sim` | abl-rst | R, S, T | 1 |");
    assert!(one_seed.contains("(-)"), "{one_seed}");
    let frame = std::fs::read_to_string(out.join("frame.md")).unwrap();
    assert!(frame.contains("| 2v2 | `sim` | hard |") && frame.contains("| 2v2 | `real` | base |"));
    let world = line_of(&frame, "| 2v2 | `sim` | hard |");
    assert!(world.contains("(-), 1 seed |"), "{world}");
    let fig4 = std::fs::read_to_string(out.join("fig4.md")).unwrap();
    assert!(
        fig4.contains("Range") && fig4.contains("Target") && fig4.contains("Strategy"),
        "{fig4}"
    );
    // Blame over the hard seeds: two of 2v2, one of 3v3, on both profiles.
    let blame = std::fs::read_to_string(out.join("blame.md")).unwrap();
    for want in [
        "| hard 2v2 | `sim` |",
        "| hard 2v2 | `real` |",
        "| hard 3v3 | `real` |",
    ] {
        assert!(blame.contains(want), "blame.md lacks {want}:\n{blame}");
    }
    let blamed: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("blame.json")).unwrap()).unwrap();
    let real2 = blamed
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["model"] == "hard 2v2" && c["profile"] == "real")
        .unwrap();
    assert_eq!(real2["seeds"], serde_json::json!([1, 2]));
    assert!(real2["lost"]
        .as_array()
        .unwrap()
        .iter()
        .all(|l| l.as_u64().unwrap() > 0));
    // The README's section comes from summary.md, and nothing around it changes.
    let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(
        summary.contains("Still training, so left out: 2v2/soft/seed-2"),
        "{summary}"
    );
    assert!(summary.contains("| 2v2 | hard | 2 |"), "{summary}");
    assert!(
        summary.contains("| hard beats base | 2v2 `sim` |"),
        "{summary}"
    );
    let rewritten = std::fs::read_to_string(&readme).unwrap();
    assert!(rewritten.starts_with("# Title\n\nbefore\n<!-- intervene study: begin -->\n"));
    assert!(rewritten.ends_with("<!-- intervene study: end -->\nafter\n"));
    assert!(rewritten.contains(summary.trim_end()) && !rewritten.contains("old results"));
    std::fs::write(&readme, "no markers\n").unwrap();
    let o = study("2");
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("has no study section"),
        "{}",
        stderr(&o)
    );
    let table = std::fs::read_to_string(out.join("table1.md")).unwrap();
    for want in [
        "## 2v2, `sim`",
        "## 2v2, `real`",
        "| hard | 2 |",
        "| soft | 1 |",
        "| base | 1 |",
        "IQM [95% CI]",
        "Each checkpoint (one seed; McNemar",
    ] {
        assert!(table.contains(want), "table1.md lacks {want}:\n{table}");
    }
    // Nothing pools episodes over seeds to compare models.
    assert!(!table.contains("pooled"), "{table}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("table1.json")).unwrap()).unwrap();
    // Every seed's figures are there, and each checkpoint's McNemar p is a probability.
    let rows = json["rows"].as_array().unwrap();
    let hard = rows
        .iter()
        .find(|r| r["variant"] == "hard" && r["teams"] == "2v2" && r["profile"] == "sim")
        .unwrap();
    assert_eq!(hard["seeds"].as_array().unwrap().len(), 2);
    assert!(rows
        .iter()
        .flat_map(|r| r["seeds"].as_array().unwrap())
        .all(|s| {
            s["mcnemar_p"].is_null() || (0.0..=1.0).contains(&s["mcnemar_p"].as_f64().unwrap())
        }));
    // One seed an arm gives no seed-level comparison.
    assert!(json["comparisons"].as_array().unwrap().is_empty(), "{json}");
    let cell = json["cells"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["variant"] == "hard" && c["teams"] == "2v2" && c["profile"] == "sim")
        .unwrap();
    let mean = &cell["plain"]["mean"];
    assert!(mean["low"].as_f64().unwrap() <= mean["value"].as_f64().unwrap());
    let fig = std::fs::read_to_string(out.join("fig3.md")).unwrap();
    assert!(fig.contains("| 2v2 | hard | 2 |") && fig.contains("| 2v2 | base | 1 |"));
    let one_seed = line_of(&fig, "| 2v2 | base | 1 |");
    assert!(one_seed.contains("(-)"), "{one_seed}");
    let svg = std::fs::read_to_string(out.join("fig3-2v2.svg")).unwrap();
    assert!(
        svg.contains("environment steps")
            && svg.contains("hard (2 seeds)")
            && svg.contains("base (1 seed)")
    );
    let png = std::fs::read(out.join("fig3-2v2.png")).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
    let claims = std::fs::read_to_string(out.join("claims.md")).unwrap();
    for want in [
        "| hard beats base | 2v2 `sim` |",
        "| base holds up better than plain hard under the shift | 2v2 `real` |",
        "| hard beats soft | 2v2 `real` |",
        "| hard learns faster than base | 2v2 `sim` |",
        "| intervention helps more under the shift | 2v2 hard |",
        "| under the shift the oracle lifts hard more than soft | 2v2 `real` |",
        "| dropping Orientation and Position hurts most | 2v2 `sim` |",
    ] {
        assert!(claims.contains(want), "claims.md lacks {want}:\n{claims}");
    }
    // The paper claims hard above base in simulation only; under the shift it saw the opposite.
    assert!(
        !claims.contains("| hard beats base | 2v2 `real` |"),
        "{claims}"
    );
    // "Hurts most" is tested against the lower of the other two ablations.
    let ablation_claim = claims
        .lines()
        .find(|l| l.starts_with("| dropping Orientation and Position hurts most | 2v2 `sim` |"))
        .unwrap();
    assert!(
        ablation_claim.contains("(the lower of the others)"),
        "{ablation_claim}"
    );
    // A claim with one seed in an arm is untestable, never reproduced.
    let hard_base = claims
        .lines()
        .find(|l| l.starts_with("| hard beats base | 2v2 `sim` |"))
        .unwrap();
    assert!(hard_base.contains("untestable"), "{hard_base}");
    let claims_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("claims.json")).unwrap()).unwrap();
    for c in claims_json["claims"].as_array().unwrap() {
        let n = |arm: &str| c[arm]["values"].as_array().unwrap().len();
        if n("x") < 2 || n("y") < 2 {
            assert_eq!(c["verdict"], "untestable", "{c}");
        }
    }
    // The paper's concept ablations are in simulation only.
    assert!(
        !claims.contains("| dropping Orientation and Position hurts most | 2v2 `real` |"),
        "{claims}"
    );
    let ablation = std::fs::read_to_string(out.join("table3-interventions.md")).unwrap();
    assert!(ablation.contains("| 2v2 | `sim` | 2 |") && ablation.contains("| 2v2 | `real` | 2 |"));
    assert!(ablation.contains("R, T, P, O"), "{ablation}");
    let one_seed = line_of(&ablation, "| 3v3 | `sim` | 1 |");
    assert!(
        one_seed.contains("(-)") && !one_seed.contains("(0.000)"),
        "{one_seed}"
    );

    let empty = scratch("study-empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = intervene(&[
        "study",
        "--runs",
        empty.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("holds no runs"), "{}", stderr(&o));
}

/// Every file of `dir`, by name, with its bytes.
fn files_of(dir: &std::path::Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect()
}

#[test]
fn study_from_its_cache_writes_the_same_tables_and_plays_only_what_is_new() {
    let root = scratch("study-cache-runs");
    let cache = scratch("study-cache");
    for dir in [&root, &cache] {
        let _ = std::fs::remove_dir_all(dir);
    }
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    // Two hard 2v2 seeds and a soft one: Table 1, Figure 4's 2v2 arms, the budget and blame.
    study_run(&root, "hard", 1);
    let run = study_copy(&root, "2v2", "hard", 2, "assets/study/2v2/hard/seed-2/best");
    std::fs::copy(
        repo.join("assets/study/2v2/hard/seed-2/metrics.jsonl"),
        run.join("metrics.jsonl"),
    )
    .unwrap();
    study_run(&root, "soft", 1);
    // One output folder for every study, so that summary.md (which names it) can match.
    let out = scratch("study-cache-out");
    let study = |label: &str, cached: bool| {
        eprintln!("{label}");
        let _ = std::fs::remove_dir_all(&out);
        let mut args = vec![
            "study".to_string(),
            "--runs".into(),
            root.to_str().unwrap().into(),
            "--out".into(),
            out.to_str().unwrap().into(),
            "-n".into(),
            "4".into(),
        ];
        if cached {
            args.extend(["--cache".into(), cache.to_str().unwrap().into()]);
        }
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = intervene(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        (files_of(&out), stdout(&o), stderr(&o))
    };
    let reuse_line = |text: &str| {
        text.lines()
            .find(|l| l.starts_with("study: evaluation cache "))
            .unwrap_or_else(|| panic!("no cache line:\n{text}"))
            .to_string()
    };
    let counts = |line: &str| {
        // "...: R of T evaluations reused, P played"
        let words: Vec<&str> = line.rsplit(": ").next().unwrap().split(' ').collect();
        let n = |i: usize| words[i].trim_end_matches(',').parse::<u64>().unwrap();
        (n(0), n(2), n(5))
    };
    let (plain, out, _) = study("study-cache-plain", false);
    assert!(!out.contains("evaluation cache"), "{out}");
    let (first, out, _) = study("study-cache-first", true);
    // Within one study some evaluations repeat (the budget's calibration is one per checkpoint
    // and profile, for every pick), and the cache plays them once.
    let (reused, total, played) = counts(&reuse_line(&out));
    assert!(
        reused < total / 4 && played + reused == total && total > 20,
        "{out}"
    );
    let (second, out, _) = study("study-cache-second", true);
    assert_eq!(counts(&reuse_line(&out)), (total, total, 0), "{out}");
    // Written from the cache, every table, JSON and figure is byte for byte the uncached one.
    assert_eq!(
        plain.keys().collect::<Vec<_>>(),
        second.keys().collect::<Vec<_>>()
    );
    for (name, bytes) in &plain {
        assert!(&first[name] == bytes, "{name} differs with a fresh cache");
        assert!(
            &second[name] == bytes,
            "{name} differs when read from the cache"
        );
    }

    // One more seed: only its evaluations are played, and the tables match an uncached study.
    let run = study_copy(&root, "2v2", "hard", 3, "assets/study/2v2/hard/seed-3/best");
    std::fs::copy(
        repo.join("assets/study/2v2/hard/seed-3/metrics.jsonl"),
        run.join("metrics.jsonl"),
    )
    .unwrap();
    let (grown, out, _) = study("study-cache-grown", true);
    let (reused, total_grown, played) = counts(&reuse_line(&out));
    assert!(
        reused >= total && played > 0 && played <= total_grown - total,
        "{out}"
    );
    // A damaged entry is said and evaluated again; nothing else changes.
    let entries: Vec<PathBuf> =
        std::fs::read_dir(cache.read_dir().unwrap().next().unwrap().unwrap().path())
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
    std::fs::write(&entries[0], b"not an entry").unwrap();
    let (repaired, out, err) = study("study-cache-repaired", true);
    assert!(err.contains("is damaged"), "{err}");
    assert_eq!(counts(&reuse_line(&out)).2, 1, "{out}");
    let (fresh, _, _) = study("study-cache-fresh", false);
    for (name, bytes) in &fresh {
        assert!(
            &grown[name] == bytes,
            "{name}: the grown study differs from an uncached one"
        );
        assert!(
            &repaired[name] == bytes,
            "{name}: the repaired study differs"
        );
    }

    // A cache that cannot be made is refused before anything is evaluated.
    let blocked = scratch("study-cache-blocked");
    std::fs::write(&blocked, "a file").unwrap();
    let o = intervene(&[
        "study",
        "--runs",
        root.to_str().unwrap(),
        "--out",
        scratch("study-cache-refused").to_str().unwrap(),
        "-n",
        "4",
        "--cache",
        blocked.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("creating the evaluation cache"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn study_train_runs_the_plan_resumably_then_writes_the_tables() {
    let root = scratch("study-train-runs");
    let out = scratch("study-train-out");
    let _ = std::fs::remove_dir_all(&root);
    let args = |extra: &[&str]| {
        let mut v = vec![
            "study",
            "--train",
            "--runs",
            root.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--only",
            "2v2/hard/seed-1",
            "--only",
            "2v2/base/seed-1",
            "--samples",
            "2000",
            "-n",
            "4",
        ];
        v.extend_from_slice(extra);
        v.into_iter().map(String::from).collect::<Vec<_>>()
    };
    let run = |extra: &[&str]| {
        let a = args(extra);
        intervene(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let o = run(&[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("2 runs to do"), "{}", stdout(&o));
    for model in ["hard", "base"] {
        let dir = root.join("2v2").join(model).join("seed-1");
        assert!(dir.join("done").exists(), "{model} finished");
        assert!(dir.join("best/model.json").exists() && dir.join("metrics.jsonl").exists());
        assert!(root.join("2v2").join(model).join("seed-1.log").exists());
    }
    assert!(out.join("table1.md").exists() && out.join("fig3-2v2.svg").exists());
    // A second call trains nothing: every selected run is done.
    let o = run(&[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("every selected run is done"),
        "{}",
        stdout(&o)
    );
    let o = run(&["--workers", "0"]);
    assert!(!o.status.success());
}

#[test]
fn study_train_stopped_by_sigterm_saves_every_running_run_and_resumes_them() {
    let root = scratch("study-train-stop");
    let out = scratch("study-train-stop-out");
    let _ = std::fs::remove_dir_all(&root);
    let args = |samples: &str| {
        [
            "study",
            "--train",
            "--runs",
            root.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--only",
            "2v2/hard/seed-1",
            "--only",
            "2v2/soft/seed-1",
            "--samples",
            samples,
            "-n",
            "4",
        ]
        .map(String::from)
    };
    let coordinator = Command::new(env!("CARGO_BIN_EXE_intervene"))
        .args(args("2000000"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the binary runs");
    let runs = ["hard", "soft"].map(|m| root.join("2v2").join(m).join("seed-1"));
    // Wait until both runs are training (an iteration in their metrics) and the pid file names
    // the coordinator.
    let started = std::time::Instant::now();
    let trained = |dir: &PathBuf| {
        std::fs::read_to_string(dir.join("metrics.jsonl")).is_ok_and(|m| m.lines().count() >= 1)
    };
    while !runs.iter().all(trained) {
        assert!(started.elapsed().as_secs() < 120, "the runs never started");
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    let pid = std::fs::read_to_string(root.join("study-train.pid")).unwrap();
    assert_eq!(pid.trim(), coordinator.id().to_string());
    let kill = Command::new("kill")
        .args(["-TERM", pid.trim()])
        .status()
        .unwrap();
    assert!(kill.success());
    let o = coordinator.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("stopped; run it again to resume"),
        "{}",
        stdout(&o)
    );
    assert!(
        !root.join("study-train.pid").exists(),
        "the pid file is removed"
    );
    // Every run saved a whole checkpoint, is not done, and no trainer goes on writing.
    let steps = |dir: &PathBuf| -> u64 {
        let state = std::fs::read_to_string(dir.join("latest/state.json")).unwrap();
        serde_json::from_str::<serde_json::Value>(&state).unwrap()["global_step"]
            .as_u64()
            .unwrap()
    };
    let saved: Vec<u64> = runs.iter().map(steps).collect();
    for (dir, s) in runs.iter().zip(&saved) {
        assert!(*s > 0 && !dir.join("done").exists(), "{}", dir.display());
        assert!(!dir.join("latest.tmp").exists());
    }
    std::thread::sleep(std::time::Duration::from_secs(2));
    assert_eq!(
        runs.iter().map(steps).collect::<Vec<_>>(),
        saved,
        "nothing trains after the stop"
    );
    // Run again with a total the checkpoints already reached: both resume, finish and are done.
    let target = saved.iter().max().unwrap().to_string();
    let a = args(&target);
    let o = intervene(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    for dir in &runs {
        assert!(dir.join("done").exists(), "{} is done", dir.display());
        let log = std::fs::read_to_string(dir.parent().unwrap().join("seed-1.log")).unwrap();
        assert!(log.contains("checkpoint saved"), "{log}");
    }
}

#[test]
fn export_writes_safetensors_beside_the_config_and_refuses_a_missing_checkpoint() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let out = scratch("export-soft-3v3");
    let o = intervene(&[
        "export",
        "--checkpoint",
        root.join("assets/models/soft-3v3").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let bytes = std::fs::read(out.join("model.safetensors")).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let data = bytes.len() - 8 - n;
    let mut covered = 0;
    for (name, t) in header.as_object().unwrap() {
        if name == "__metadata__" {
            assert_eq!(t["format"], "intervene-export/1");
            continue;
        }
        assert_eq!(t["dtype"], "F32", "{name}");
        let shape: usize = t["shape"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| d.as_u64().unwrap() as usize)
            .product();
        let [a, b] = [0, 1].map(|i| t["data_offsets"][i].as_u64().unwrap() as usize);
        assert_eq!(b - a, 4 * shape, "{name}");
        covered += b - a;
    }
    assert_eq!(covered, data, "the tensors tile the data");
    assert_eq!(
        header["norm.running_whitening"]["shape"],
        serde_json::json!([64, 64])
    );
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("config.json")).unwrap()).unwrap();
    assert_eq!(config["model"]["variant"], "soft");
    assert!(config["schema"]["groups"].is_array());
    let o = intervene(&[
        "export",
        "--checkpoint",
        "/nonexistent",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("loading checkpoint /nonexistent"),
        "{}",
        stderr(&o)
    );
}

/// The `eval --json` report of one checkpoint on `-n 100` `real` episodes from seed 7.
fn eval_json(checkpoint: &std::path::Path, name: &str) -> serde_json::Value {
    let json = scratch(name);
    let o = intervene(&[
        "eval",
        "--checkpoint",
        checkpoint.to_str().unwrap(),
        "--profile",
        "real",
        "-n",
        "100",
        "--seed",
        "7",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap()
}

#[test]
fn import_turns_an_export_back_into_the_same_checkpoint_and_refuses_what_does_not_fit() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let original = root.join("assets/models/hard-3v3");
    let (exported, imported, again) = (
        scratch("import-exp"),
        scratch("import-ck"),
        scratch("import-exp2"),
    );
    let (p1, p2) = (scratch("import-p1.json"), scratch("import-p2.json"));
    let run = |args: &[&str]| {
        let o = intervene(args);
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
        stdout(&o)
    };
    let s = |p: &PathBuf| p.to_str().unwrap().to_string();
    run(&[
        "export",
        "--checkpoint",
        &s(&original),
        "--out",
        &s(&exported),
        "--parity",
        &s(&p1),
    ]);
    let said = run(&["import", "--from", &s(&exported), "--out", &s(&imported)]);
    assert!(said.contains("imported 25 tensors"), "{said}");
    run(&[
        "export",
        "--checkpoint",
        &s(&imported),
        "--out",
        &s(&again),
        "--parity",
        &s(&p2),
    ]);
    // The same weights, so the same outputs on the parity inputs, bit for bit...
    assert_eq!(
        std::fs::read(exported.join("model.safetensors")).unwrap(),
        std::fs::read(again.join("model.safetensors")).unwrap()
    );
    assert_eq!(std::fs::read(&p1).unwrap(), std::fs::read(&p2).unwrap());
    // ...and the same games on the same episodes.
    let (a, b) = (
        eval_json(&original, "import-e1.json"),
        eval_json(&imported, "import-e2.json"),
    );
    let report = |v: &serde_json::Value| v["results"][0]["plain"].clone();
    assert_eq!(report(&a)["wins"], report(&b)["wins"]);
    assert_eq!(report(&a)["win_rate"], report(&b)["win_rate"]);
    // A writer that prints the layout's f32 bounds shorter (Python's json) is read alike.
    let short = scratch("import-short");
    std::fs::create_dir_all(&short).unwrap();
    std::fs::copy(
        exported.join("model.safetensors"),
        short.join("model.safetensors"),
    )
    .unwrap();
    let config = std::fs::read_to_string(exported.join("config.json")).unwrap();
    assert!(config.contains("3.1415927410125732"));
    std::fs::write(
        short.join("config.json"),
        config.replace("3.1415927410125732", "3.1415927"),
    )
    .unwrap();
    run(&[
        "import",
        "--from",
        &s(&short),
        "--out",
        &s(&short.join("ck")),
    ]);
    // What does not fit is refused, naming the tensor or the field.
    let bytes = std::fs::read(exported.join("model.safetensors")).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let config = std::fs::read_to_string(exported.join("config.json")).unwrap();
    let broken = |name: &str, header: &serde_json::Value, data: &[u8], config: &str| {
        let dir = scratch(name);
        std::fs::create_dir_all(&dir).unwrap();
        let head = serde_json::to_vec(header).unwrap();
        let mut file = (head.len() as u64).to_le_bytes().to_vec();
        file.extend(head);
        file.extend(data);
        std::fs::write(dir.join("model.safetensors"), file).unwrap();
        std::fs::write(dir.join("config.json"), config).unwrap();
        let o = intervene(&["import", "--from", &s(&dir), "--out", &s(&dir.join("ck"))]);
        assert!(!o.status.success(), "{name} was imported");
        assert!(!dir.join("ck").exists(), "{name}: nothing written");
        stderr(&o)
    };
    let data = &bytes[8 + n..];
    let mut missing = header.clone();
    missing.as_object_mut().unwrap().remove("bottleneck.bias");
    assert!(broken("imp-missing", &missing, data, &config)
        .contains("tensor `bottleneck.bias` [18] is missing"));
    let mut extra = header.clone();
    extra["decoder.weight"] = header["bottleneck.bias"].clone();
    assert!(broken("imp-extra", &extra, data, &config)
        .contains("tensor `decoder.weight` is not part of the model"));
    let mut shape = header.clone();
    shape["fc1.bias"]["shape"] = serde_json::json!([2, 128]);
    assert!(broken("imp-shape", &shape, data, &config).contains("tensor `fc1.bias`: offsets"));
    let mut half = header.clone();
    half["fc1.bias"]["dtype"] = serde_json::json!("F16");
    assert!(broken("imp-dtype", &half, data, &config).contains("tensor `fc1.bias` is F16"));
    assert!(
        broken("imp-short", &header, &data[..100], &config).contains("within 100 bytes of data")
    );
    let bad_config = config.replace("\"format\": 1", "\"format\": 2");
    assert!(broken("imp-format", &header, data, &bad_config)
        .contains("format 2 is not the supported 1"));
    let bad_model = config.replace("\"hidden\": 128", "\"hidden\": 0");
    assert!(
        broken("imp-model", &header, data, &bad_model).contains("model:"),
        "{}",
        broken("imp-model2", &header, data, &bad_model)
    );
}

#[test]
fn every_correction_blame_reports_replays_to_a_win_and_the_uncorrected_replay_loses() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let hard = root.join("assets/models/hard-2v2");
    let hard = hard.to_str().unwrap();
    let base = root.join("assets/models/base-2v2");
    let json = scratch("blame.json");
    let md = scratch("blame.md");
    let o = intervene(&[
        "blame",
        "--checkpoint",
        hard,
        "--profile",
        "real",
        "-n",
        "8",
        "--seed",
        "2027",
        "--json",
        json.to_str().unwrap(),
        "--markdown",
        md.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("lost; one correction rescues"),
        "{}",
        stdout(&o)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let episodes = report["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 8);
    let markdown = std::fs::read_to_string(&md).unwrap();
    assert!(markdown.contains("lost episodes rescued by"), "{markdown}");
    let replay = |seed: &str, corrections: &[&str]| -> serde_json::Value {
        let mut args = vec![
            "replay",
            "--checkpoint",
            hard,
            "--profile",
            "real",
            "--episode-seed",
            seed,
        ];
        for c in corrections {
            args.extend(["--correct", c]);
        }
        let o = intervene(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        serde_json::from_str(&stdout(&o)).unwrap()
    };
    let (mut lost, mut checked) = (0, 0);
    for e in episodes {
        let seed = e["seed"].as_u64().unwrap().to_string();
        let plain = replay(&seed, &[]);
        assert_eq!(plain["outcome"], e["outcome"], "seed {seed}");
        assert_eq!(plain["length"], e["length"], "seed {seed}");
        if e["outcome"] != "fort_reached" {
            assert!(e["corrections"].as_array().unwrap().is_empty());
            continue;
        }
        lost += 1;
        assert_eq!(plain["won"], false);
        for c in e["corrections"].as_array().unwrap().iter().take(3) {
            for key in ["defender", "concept", "from_step", "to_step", "outcome"] {
                assert!(c.get(key).is_some(), "{key} in {c}");
            }
            let r = replay(&seed, &[c["correct"].as_str().unwrap()]);
            assert_eq!(r["won"], true, "seed {seed}, {c}");
            assert_eq!(r["outcome"], c["outcome"]);
            assert_eq!(r["departs_at"], c["departs_at"]);
            checked += 1;
        }
    }
    assert!(lost > 0, "plain hard loses on real");
    assert!(checked > 0, "some lost episode has a rescue");
    // Bad input names the field: a model without concepts, a correction that does not fit.
    let o = intervene(&["blame", "--checkpoint", base.to_str().unwrap(), "-n", "1"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("no concepts to correct"),
        "{}",
        stderr(&o)
    );
    for (bad, field) in [
        ("5:target:1-3", "defender"),
        ("0:range.7:1-3", "opponent"),
        ("0:speed:1-3", "concept"),
        ("0:target:9-3", "steps"),
    ] {
        let o = intervene(&[
            "replay",
            "--checkpoint",
            hard,
            "--episode-seed",
            "1",
            "--correct",
            bad,
        ]);
        assert!(!o.status.success(), "{bad}");
        assert!(stderr(&o).contains(field), "{bad}: {}", stderr(&o));
    }
}

#[test]
fn study_on_ray_and_its_task_refuse_bad_input_clearly() {
    let root = scratch("study-ray-bad");
    let _ = std::fs::remove_dir_all(&root);
    // --ray belongs to --train.
    let o = intervene(&["study", "--runs", root.to_str().unwrap(), "--ray", "auto"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--train"), "{}", stderr(&o));
    // A Python without Ray is named, with the line that installs it, before anything starts.
    let o = Command::new(env!("CARGO_BIN_EXE_intervene"))
        .args([
            "study",
            "--train",
            "--runs",
            root.to_str().unwrap(),
            "--ray",
            "auto",
        ])
        .args(["--only", "2v2/hard/seed-1", "--samples", "10240"])
        .env("INTERVENE_PYTHON", "/nonexistent/python3")
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("cannot start `/nonexistent/python3`")
            && stderr(&o).contains("pip install 'ray==2.60.0'"),
        "{}",
        stderr(&o)
    );
    assert!(!root.join("2v2").exists(), "no run started");
    // The task a node runs names a run of the plan, or says what a key looks like.
    let o = intervene(&[
        "study-task",
        "--runs",
        root.to_str().unwrap(),
        "--key",
        "2v2/hard/seed-99",
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("no run `2v2/hard/seed-99` in the study's plan"),
        "{}",
        stderr(&o)
    );
}
