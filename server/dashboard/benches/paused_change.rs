//! The cost of a change made while paused (issue goal: at most 10 ms of server time from the
//! message to the updated frame): a session on the shipped hard 5v5 model, a few steps in and
//! paused, handles an override, a clear and an oracle change alternately; each reply re-evaluates
//! the step on screen from its halfway point and builds its frame, with the live suggestion
//! (every group's shifts: one pass of the heads per option). Prints the median, the 95th
//! percentile and the largest time per message, parsing included; before that, how long the
//! suggestion's calibration takes (the WebSocket task runs it off the session), and after it,
//! the time per playback step with the suggestion.
//!
//! Run: `cargo bench --workspace --bench paused_change`.

use intervene_dashboard::models::load_models;
use intervene_dashboard::protocol::{parse_client, ServerMessage};
use intervene_dashboard::session::{Session, SessionLimits};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let device = intervene_policy::device::cpu();
    let models: Vec<_> = load_models(&root.join("assets/models"), &device)
        .expect("the shipped models load")
        .into_iter()
        .filter(|m| m.name == "hard-5v5")
        .collect();
    assert_eq!(models.len(), 1, "the shipped hard-5v5 model");
    let limits = SessionLimits {
        max_batch_episodes: 10,
        max_speed: 30.0,
    };
    let mut s = Session::new("bench".into(), Arc::new(models), device.clone(), limits, 1);
    let msg = |t: &str| parse_client(t, 4096).unwrap();
    let job = s.calibration_job().expect("not calibrated yet");
    let (model, key) = (job.of().0.to_string(), job.of().1.clone());
    let t0 = Instant::now();
    job.run(&device);
    println!(
        "calibration hard 5v5 ({} episodes): {:.2} s",
        intervene_dashboard::calibration::CALIBRATION_EPISODES,
        t0.elapsed().as_secs_f64()
    );
    s.calibrated(&model, &key)
        .expect("the live step, with its suggestion");
    for _ in 0..5 {
        s.handle(msg(r#"{"type":"control","action":"step"}"#));
    }
    let changes = [
        r#"{"type":"override","defender":2,"concept":"range","opponent":1,"value":true}"#,
        r#"{"type":"clear_override"}"#,
        r#"{"type":"oracle","concepts":["range","target","strategy","orientation","position"]}"#,
        r#"{"type":"oracle","concepts":[]}"#,
    ];
    let mut times = Vec::new();
    for k in 0..400 {
        let text = changes[k % changes.len()];
        let t0 = Instant::now();
        let r = s.handle(msg(text));
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        assert!(
            r.messages
                .iter()
                .any(|m| matches!(m, ServerMessage::Frame(_))),
            "a paused change answers with the step on screen"
        );
    }
    report("paused change hard 5v5", "messages", times);
    // Playback steps, with the suggestion on each frame.
    let mut times = Vec::new();
    s.handle(msg(r#"{"type":"oracle","concepts":[]}"#));
    while times.len() < 400 {
        let t0 = Instant::now();
        let out = s.tick();
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        let ended = out
            .iter()
            .any(|m| matches!(m, ServerMessage::Frame(f) if f.outcome.is_some()));
        assert!(out
            .iter()
            .any(|m| matches!(m, ServerMessage::Frame(f) if f.suggestion.is_some())));
        if ended {
            s.handle(msg(r#"{"type":"new_episode"}"#));
        }
    }
    report(
        "playback step hard 5v5 (suggestion included)",
        "steps",
        times,
    );
}

/// Prints the median, 95th percentile and largest of `times` (ms).
fn report(what: &str, unit: &str, mut times: Vec<f64>) {
    times.sort_by(f64::total_cmp);
    let at = |q: f64| times[((times.len() - 1) as f64 * q) as usize];
    println!(
        "{what}: {} {unit}, median {:.3} ms, p95 {:.3} ms, max {:.3} ms",
        times.len(),
        at(0.5),
        at(0.95),
        at(1.0)
    );
}
