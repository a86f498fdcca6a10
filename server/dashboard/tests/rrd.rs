//! The `.rrd` written by `--rerun-save` opens with the official Rerun tooling (`rerun rrd verify`,
//! `rerun rrd print`, from the `rerun-sdk==0.36.3` wheel that `.ci/run` installs) and lists the
//! expected entities; so does the per-episode export.

#[path = "common/client.rs"]
mod client;
use client::Client;
use intervene_dashboard::rerun_log::RerunTarget;
use intervene_dashboard::{start, ServerConfig};
use serde_json::json;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

const T: Duration = Duration::from_secs(20);

fn rerun(args: &[&str]) -> std::process::Output {
    let scratch = std::env::temp_dir().join("intervene-rerun-home");
    Command::new("rerun")
        .args(args)
        .env("RERUN_ANALYTICS", "off")
        .env("XDG_CONFIG_HOME", &scratch)
        .env("XDG_DATA_HOME", &scratch)
        .env("XDG_CACHE_HOME", &scratch)
        .output()
        .expect("the `rerun` command (pip install rerun-sdk==0.36.3) runs")
}

fn verify_and_list(path: &Path) -> String {
    let v = rerun(&["rrd", "verify", path.to_str().unwrap()]);
    assert!(
        v.status.success(),
        "rrd verify: {}{}",
        String::from_utf8_lossy(&v.stdout),
        String::from_utf8_lossy(&v.stderr)
    );
    let p = rerun(&["rrd", "print", path.to_str().unwrap()]);
    assert!(
        p.status.success(),
        "rrd print: {}",
        String::from_utf8_lossy(&p.stderr)
    );
    String::from_utf8_lossy(&p.stdout).into_owned() + &String::from_utf8_lossy(&p.stderr)
}

#[tokio::test]
async fn rerun_save_writes_a_valid_recording_with_the_expected_entities() {
    let dir = std::env::temp_dir().join(format!("intervene-rrd-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let live = dir.join("live.rrd");
    let mut cfg = ServerConfig::new();
    cfg.addr = "127.0.0.1:0".parse().unwrap();
    cfg.rerun = Some(RerunTarget::Save(live.clone()));
    let s = start(cfg).await.unwrap();
    let mut c = Client::connect(&format!("ws://{}/ws", s.addr))
        .await
        .unwrap();
    let hello = c.recv_type("hello", T).await.unwrap();
    let hard = hello["models"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["variant"] == "hard")
        .unwrap()["name"]
        .clone();
    c.send(&json!({"type": "new_episode", "model": hard, "seed": 1}))
        .await
        .unwrap();
    c.recv_type("episode", T).await.unwrap();
    c.send(&json!({"type": "override", "defender": 0, "concept": "strategy", "value": "right"}))
        .await
        .unwrap();
    c.recv_type("overrides", T).await.unwrap();
    for _ in 0..5 {
        c.send(&json!({"type": "control", "action": "step"}))
            .await
            .unwrap();
        c.recv_until(T, |m| {
            m["type"] == "frame" && m["step"].as_u64().unwrap_or(0) > 0
        })
        .await
        .unwrap();
    }
    // A branch from step 2, stepped twice: its frames go under their own entity path.
    c.send(&json!({"type": "branch", "step": 2})).await.unwrap();
    c.recv_type("branches", T).await.unwrap();
    for _ in 0..2 {
        c.send(&json!({"type": "control", "action": "step"}))
            .await
            .unwrap();
        c.recv_until(T, |m| m["type"] == "frame" && m["branch"] == 1)
            .await
            .unwrap();
    }
    // The per-episode export, fetched while the session is open.
    let id = hello["session"].as_str().unwrap().to_string();
    let export = dir.join("export.rrd");
    let bytes = export_bytes(s.addr, &format!("/api/sessions/{id}/export.rrd")).await;
    std::fs::write(&export, bytes).unwrap();
    c.close().await;
    s.shutdown().await;

    let listing = verify_and_list(&live);
    for entity in [
        "arena/defenders",
        "arena/attackers",
        "arena/headings",
        "arena/fort",
        "concepts/defender_1/strategy",
        "concepts/defender_2/range_opponent_2",
        "concepts/defender_1/position_opponent_1",
        "actions/defender_1",
        "events",
        "branch_1/arena/defenders",
        "branch_1/concepts/defender_1/strategy",
    ] {
        assert!(
            listing.contains(entity),
            "{entity} in the live recording:\n{}",
            &listing[..listing.len().min(3000)]
        );
    }
    let listing = verify_and_list(&export);
    assert!(
        listing.contains("episode/arena/defenders")
            && listing.contains("episode/concepts/defender_2"),
        "{}",
        &listing[..listing.len().min(2000)]
    );
}

/// Plays up to `episodes` whole episodes of `model` on one session of a server saving to `path`
/// (capped at `max_mb`), stopping once the server reports the cap reached or `min_steps` steps
/// have been played; returns the steps played and the server's last `/api/stats`.
async fn save_episodes(
    path: &Path,
    model: &str,
    max_mb: u64,
    episodes: u64,
    min_steps: u64,
) -> (u64, serde_json::Value) {
    let mut cfg = ServerConfig::new();
    cfg.addr = "127.0.0.1:0".parse().unwrap();
    cfg.rerun = Some(RerunTarget::Save(path.to_path_buf()));
    cfg.rerun_save_max_bytes = max_mb << 20;
    let s = start(cfg).await.unwrap();
    let mut c = Client::connect(&format!("ws://{}/ws", s.addr))
        .await
        .unwrap();
    c.recv_type("hello", T).await.unwrap();
    let mut steps = 0;
    let mut stats = serde_json::Value::Null;
    for seed in 0..episodes {
        c.send(&json!({"type": "new_episode", "model": model, "seed": seed}))
            .await
            .unwrap();
        c.recv_type("episode", T).await.unwrap();
        c.send(&json!({"type": "control", "action": "play", "speed": 30}))
            .await
            .unwrap();
        let last = c
            .recv_until(Duration::from_secs(120), |m| {
                m["type"] == "frame" && m["pane"] == "main" && !m["outcome"].is_null()
            })
            .await
            .unwrap();
        steps += last["step"].as_u64().unwrap() + 1;
        let (_, body) = client::http_get(s.addr, "/api/stats").await.unwrap();
        stats = serde_json::from_slice(&body).unwrap();
        if stats["rerun_capped"] == true || steps >= min_steps {
            break;
        }
    }
    c.close().await;
    s.shutdown().await;
    (steps, stats)
}

#[tokio::test]
async fn a_saved_5v5_episode_stays_small_and_a_capped_recording_stops_valid() {
    let dir = std::env::temp_dir().join(format!("intervene-rrd-size-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // One multi-series entity per defender and concept group keeps a 5v5 step small.
    let path = dir.join("5v5.rrd");
    // At least 100 steps, so that the recording's fixed part (its header and the first step's
    // static entities) does not dominate the figure when an episode ends early.
    let (steps, stats) = save_episodes(&path, "hard-5v5", 1024, 20, 100).await;
    let bytes = std::fs::metadata(&path).unwrap().len();
    let per_step = bytes / steps;
    println!("{steps} steps of hard 5v5 episodes: {bytes} bytes, {per_step} bytes per step");
    assert!(per_step <= 20_000, "{per_step} bytes per step");
    assert_eq!(stats["rerun_capped"], false);
    verify_and_list(&path);
    // A cap of 1 MB: logging stops near it, the server says so, and the file is still a valid
    // recording.
    let capped = dir.join("capped.rrd");
    let (steps, stats) = save_episodes(&capped, "hard-5v5", 1, 40, u64::MAX).await;
    assert_eq!(
        stats["rerun_capped"], true,
        "the cap is reached after {steps} steps"
    );
    let size = std::fs::metadata(&capped).unwrap().len();
    println!("capped recording: {size} bytes after {steps} steps");
    assert!(size <= (1 << 20) + (1 << 18), "{size} bytes for a 1 MB cap");
    // ... and not long before it: the cap is a limit, not a guess at one.
    assert!(size >= 1 << 19, "only {size} bytes for a 1 MB cap");
    let listing = verify_and_list(&capped);
    assert!(listing.contains("events"));
    let _ = std::fs::remove_dir_all(&dir);
}

async fn export_bytes(addr: std::net::SocketAddr, path: &str) -> Vec<u8> {
    let (head, body) = client::http_get(addr, path).await.unwrap();
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    body
}
