//! The cost of a what-if preview on 5v5 (issue goal: at most 2 ms of server time): a session on
//! the shipped hard 5v5 model, a few steps in, answers `preview` for every concept group of
//! every defender; prints the median and the 95th percentile per request, per group kind.
//!
//! Run: `cargo bench --workspace --bench preview`.

use intervene_dashboard::models::load_models;
use intervene_dashboard::protocol::parse_client;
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
    let groups = s.schema().groups.clone();
    for kind in ["discrete", "continuous"] {
        let mut times = Vec::new();
        for _ in 0..20 {
            for g in groups
                .iter()
                .filter(|g| format!("{:?}", g.kind).to_lowercase() == kind)
            {
                for d in 0..5 {
                    let opponent = g.opponent.map_or("null".to_string(), |j| j.to_string());
                    let text = format!(
                        r#"{{"type":"preview","defender":{d},"concept":"{}","opponent":{opponent}}}"#,
                        g.concept
                    );
                    let m = msg(&text);
                    let t0 = Instant::now();
                    let r = s.handle(m);
                    times.push(t0.elapsed().as_secs_f64() * 1e3);
                    assert_eq!(r.messages.len(), 1);
                }
            }
        }
        times.sort_by(f64::total_cmp);
        let at = |q: f64| times[((times.len() - 1) as f64 * q) as usize];
        println!(
            "preview hard 5v5, {kind} groups: {} requests, median {:.3} ms, p95 {:.3} ms, max {:.3} ms",
            times.len(),
            at(0.5),
            at(0.95),
            at(1.0)
        );
    }
}
