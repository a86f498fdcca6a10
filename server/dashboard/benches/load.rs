//! Load benchmark of the dashboard: many concurrent 5v5 sessions playing at 10 steps/s, each a
//! real WebSocket client on loopback; prints, per number of sessions, the frame rate each client
//! gets, the server's time per session step (game step + inference + frame building and JSON
//! encoding), and the delay from an override to the first frame showing it.
//!
//! Run: `cargo bench --workspace --bench load` (`-- --sessions 50,100 --seconds 10`).

use burn::tensor::Device;
#[path = "../tests/common/client.rs"]
mod client;
use client::Client;
use intervene_dashboard::{start, ServerConfig};
use intervene_policy::{save_policy, ConceptPolicy, ModelConfig, Variant};
use serde_json::json;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn arg(args: &[String], flag: &str) -> Option<String> {
    args.iter()
        .position(|a| a == flag)
        .and_then(|i| args.get(i + 1))
        .cloned()
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let counts: Vec<usize> = arg(&args, "--sessions").map_or(vec![25, 50, 100, 150], |s| {
        s.split(',').map(|x| x.parse().unwrap()).collect()
    });
    let seconds: f64 = arg(&args, "--seconds").map_or(8.0, |s| s.parse().unwrap());
    let stalled: usize = arg(&args, "--stalled").map_or(256, |s| s.parse().unwrap());
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(run(counts, seconds));
    if stalled > 0 {
        runtime.block_on(stalled_clients(stalled, seconds.max(20.0)));
    }
}

/// This process's resident memory, MiB (the server runs in it).
fn rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// `n` clients that ask for frames at 10 steps/s and then never read, beside one that reads:
/// the server's memory over `seconds` (it must stay bounded: a stalled client costs one frame
/// per pane and is closed after the write timeout), the good client's frame rate, and how many
/// stalled sessions are left at the end.
async fn stalled_clients(n: usize, seconds: f64) {
    let server = server_on_a_5v5_model("stalled", n + 8).await;
    let url = format!("ws://{}/ws", server.addr);
    let before = rss_mib();
    let mut stalled = Vec::new();
    for _ in 0..n {
        stalled.push(playing_client(&url).await);
    }
    let mut good = playing_client(&url).await;
    let (t0, mut frames, mut peak) = (Instant::now(), 0u64, before);
    let mut last_sample = Instant::now();
    while t0.elapsed().as_secs_f64() < seconds {
        if let Ok(m) = good.recv(Duration::from_secs(5)).await {
            if m["type"] == "frame" && m["step"].as_u64().unwrap_or(0) > 0 {
                frames += 1;
                if m["outcome"].is_object() {
                    let _ = good.send(&json!({"type": "new_episode"})).await;
                    let _ = good
                        .send(&json!({"type": "control", "action": "play", "speed": 10}))
                        .await;
                }
            }
        }
        if last_sample.elapsed() > Duration::from_secs(1) {
            peak = peak.max(rss_mib());
            last_sample = Instant::now();
        }
    }
    let sessions = server.state.stats.sessions_opened.load(Ordering::Relaxed);
    let (_, body) = client::http_get(server.addr, "/api/stats").await.unwrap();
    let stats: serde_json::Value = serde_json::from_slice(&body).unwrap();
    println!(
        "stalled: {n} clients that stopped reading, beside one that reads, over {seconds:.0} s: server memory {before:.0} MiB before, {peak:.0} MiB at most; the reading client got {:.1} frames/s; {} of {sessions} sessions still open at the end",
        frames as f64 / t0.elapsed().as_secs_f64(),
        stats["sessions"]
    );
    drop(stalled);
    good.close().await;
    server.shutdown().await;
}

/// A server on an ephemeral port whose one model is a 5v5 hard model (freshly initialised: the
/// cost of a step does not depend on the weights), saved under a scratch folder named `tag`.
async fn server_on_a_5v5_model(
    tag: &str,
    max_sessions: usize,
) -> intervene_dashboard::RunningServer {
    let dir = std::env::temp_dir().join(format!("intervene-{tag}-{}", std::process::id()));
    let device = Device::flex();
    let policy = ConceptPolicy::init(ModelConfig::variant(Variant::Hard, 70, 5), &device);
    save_policy(&dir.join("hard-5v5"), &policy).unwrap();
    let mut cfg = ServerConfig::new();
    cfg.addr = "127.0.0.1:0".parse().unwrap();
    cfg.models_dir = dir;
    cfg.max_sessions = max_sessions;
    start(cfg).await.unwrap()
}

async fn run(counts: Vec<usize>, seconds: f64) {
    let server = server_on_a_5v5_model("load", 1000).await;
    let url = format!("ws://{}/ws", server.addr);
    println!(
        "{:>9} {:>16} {:>18} {:>20} {:>22}",
        "sessions", "frames/s/client", "server ms/step", "override p50 ms", "override p95 ms"
    );
    for n in counts {
        let frames = Arc::new(AtomicU64::new(0));
        let mut tasks = Vec::new();
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        for _ in 0..n {
            let (url, frames, stop) = (url.clone(), frames.clone(), stop.clone());
            tasks.push(tokio::spawn(async move {
                let mut c = playing_client(&url).await;
                while !stop.load(Ordering::Relaxed) {
                    let Ok(m) = c.recv(Duration::from_secs(5)).await else {
                        break;
                    };
                    if m["type"] == "frame" && m["step"].as_u64().unwrap_or(0) > 0 {
                        frames.fetch_add(1, Ordering::Relaxed);
                        if m["outcome"].is_object() {
                            let _ = c.send(&json!({"type": "new_episode"})).await;
                            let _ = c
                                .send(&json!({"type": "control", "action": "play", "speed": 10}))
                                .await;
                        }
                    }
                }
                c.close().await;
            }));
        }
        tokio::time::sleep(Duration::from_secs(2)).await; // everyone connected and playing
        let (t0, f0) = (
            server.state.stats.tick_nanos.load(Ordering::Relaxed),
            server.state.stats.ticks.load(Ordering::Relaxed),
        );
        let frames0 = frames.load(Ordering::Relaxed);
        let start_t = Instant::now();
        // Meanwhile, an operator: override latency while playing at 10 steps/s.
        let latencies = override_latencies(&url, seconds).await;
        let elapsed = start_t.elapsed().as_secs_f64();
        let got = frames.load(Ordering::Relaxed) - frames0;
        let (t1, f1) = (
            server.state.stats.tick_nanos.load(Ordering::Relaxed),
            server.state.stats.ticks.load(Ordering::Relaxed),
        );
        stop.store(true, Ordering::Relaxed);
        for t in tasks {
            let _ = t.await;
        }
        let ms_per_step = (t1 - t0) as f64 / (f1 - f0).max(1) as f64 / 1e6;
        println!(
            "{:>9} {:>16.2} {:>18.3} {:>20.1} {:>22.1}",
            n,
            got as f64 / n as f64 / elapsed,
            ms_per_step,
            percentile(&latencies, 0.5),
            percentile(&latencies, 0.95)
        );
    }
    server.shutdown().await;
}

/// A client on a new 5v5 hard episode, playing at 10 steps/s.
async fn playing_client(url: &str) -> Client {
    let mut c = Client::connect(url).await.unwrap();
    c.send(&json!({"type": "new_episode", "model": "hard-5v5"}))
        .await
        .unwrap();
    c.send(&json!({"type": "control", "action": "play", "speed": 10}))
        .await
        .unwrap();
    c
}

/// Overrides Strategy back and forth while playing; the time to the first frame that shows it.
async fn override_latencies(url: &str, seconds: f64) -> Vec<f64> {
    let mut c = playing_client(url).await;
    let mut out = Vec::new();
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    let values = ["left", "right"];
    let mut k = 0;
    while Instant::now() < end {
        let value = values[k % 2];
        k += 1;
        let t = Instant::now();
        c.send(&json!({"type": "override", "defender": 0, "concept": "strategy", "value": value}))
            .await
            .unwrap();
        // Strategy nodes of a 5v5 hard model: offset 10, [left, right, random].
        let want = if value == "left" { 10 } else { 11 };
        let seen = c
            .recv_until(Duration::from_secs(5), |m| {
                if m["type"] == "frame" && m["outcome"].is_object() {
                    return true;
                }
                m["type"] == "frame" && m["defenders"][0]["applied"][want].as_f64() == Some(1.0)
            })
            .await;
        match seen {
            Ok(m) if m["outcome"].is_object() => {
                c.send(&json!({"type": "new_episode"})).await.unwrap();
                c.send(&json!({"type": "control", "action": "play", "speed": 10}))
                    .await
                    .unwrap();
            }
            Ok(_) => out.push(t.elapsed().as_secs_f64() * 1e3),
            Err(_) => break,
        }
        tokio::time::sleep(Duration::from_millis(150)).await;
    }
    c.close().await;
    out
}

fn percentile(xs: &[f64], q: f64) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    let mut v = xs.to_vec();
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[((v.len() - 1) as f64 * q).round() as usize]
}
