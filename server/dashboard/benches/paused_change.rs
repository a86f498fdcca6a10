//! The cost of a change made while paused (issue goal: at most 10 ms of server time from the
//! message to the updated frame): a session on the shipped hard 5v5 model, a few steps in and
//! paused, handles an override, a clear and an oracle change alternately; each reply re-evaluates
//! the step on screen from its halfway point and builds its frame. Prints the median, the 95th
//! percentile and the largest time per message, parsing included.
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
    let mut s = Session::new("bench".into(), Arc::new(models), device, limits, 1);
    let msg = |t: &str| parse_client(t, 4096).unwrap();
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
    times.sort_by(f64::total_cmp);
    let at = |q: f64| times[((times.len() - 1) as f64 * q) as usize];
    println!(
        "paused change hard 5v5: {} messages, median {:.3} ms, p95 {:.3} ms, max {:.3} ms",
        times.len(),
        at(0.5),
        at(0.95),
        at(1.0)
    );
}
