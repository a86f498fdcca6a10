//! The dashboard end to end over a real WebSocket, against a server on an ephemeral port: hello,
//! frames, overrides reaching the concept layer, the oracle (corrective and overwrite), the live
//! severity, twins, scrubbing, batches, exports, malformed input, limits, security and shutdown.

use intervene_dashboard::client::Client;
use intervene_dashboard::{start, RunningServer, ServerConfig};
use serde_json::{json, Value};
use std::time::Duration;

const T: Duration = Duration::from_secs(20);

async fn server_with(f: impl FnOnce(&mut ServerConfig)) -> RunningServer {
    let mut cfg = ServerConfig::new();
    cfg.addr = "127.0.0.1:0".parse().unwrap();
    f(&mut cfg);
    start(cfg).await.expect("server starts")
}

async fn server() -> RunningServer {
    server_with(|_| {}).await
}

fn url(s: &RunningServer) -> String {
    format!("ws://{}/ws", s.addr)
}

/// Connects and reads the opening: hello, episode, overrides, frame.
async fn open(s: &RunningServer) -> (Client, Value, Value) {
    let mut c = Client::connect(&url(s)).await.unwrap();
    let hello = c.recv(T).await.unwrap();
    assert_eq!(hello["type"], "hello");
    let episode = c.recv(T).await.unwrap();
    assert_eq!(episode["type"], "episode");
    assert_eq!(c.recv(T).await.unwrap()["type"], "overrides");
    let frame = c.recv(T).await.unwrap();
    assert_eq!(frame["type"], "frame");
    assert_eq!(frame["step"], 0);
    (c, hello, episode)
}

/// A new episode on the first model named like `prefix` (hard, soft, base), with a fixed seed.
async fn episode_on(c: &mut Client, hello: &Value, variant: &str, seed: u64) -> Value {
    let model = hello["models"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["variant"] == variant)
        .unwrap()["name"]
        .clone();
    c.send(&json!({"type": "new_episode", "model": model, "seed": seed, "strategy": "left"}))
        .await
        .unwrap();
    let ep = c.recv_type("episode", T).await.unwrap();
    c.recv_type("frame", T).await.unwrap();
    ep
}

async fn step(c: &mut Client) -> Value {
    c.send(&json!({"type": "control", "action": "step"}))
        .await
        .unwrap();
    c.recv_until(T, |m| m["type"] == "frame" && m["pane"] == "main")
        .await
        .unwrap()
}

/// The twin pane's frame of the step just taken (it follows the main pane's).
async fn twin_frame(c: &mut Client) -> Value {
    c.recv_until(T, |m| m["type"] == "frame" && m["pane"] == "twin")
        .await
        .unwrap()
}

fn group<'a>(episode: &'a Value, concept: &str, opponent: Option<usize>) -> &'a Value {
    episode["schema"]["groups"]
        .as_array()
        .unwrap()
        .iter()
        .find(|g| g["concept"] == concept && opponent.is_none_or(|j| g["opponent"] == j))
        .unwrap()
}

fn nodes(frame: &Value, d: usize, key: &str, g: &Value) -> Vec<f64> {
    let (o, n) = (
        g["offset"].as_u64().unwrap() as usize,
        g["len"].as_u64().unwrap() as usize,
    );
    frame["defenders"][d][key].as_array().unwrap()[o..o + n]
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[tokio::test]
async fn hello_lists_models_with_their_schema_and_frames_arrive_when_playing() {
    let s = server().await;
    let (mut c, hello, episode) = open(&s).await;
    assert_eq!(hello["protocol"], 1);
    let models = hello["models"].as_array().unwrap();
    for v in ["hard", "soft", "base"] {
        assert!(models.iter().any(|m| m["variant"] == v), "a {v} model");
    }
    assert_eq!(hello["actions"].as_array().unwrap().len(), 6);
    assert!(episode["arena"]["fort_radius"].as_f64().unwrap() > 0.0);
    c.send(&json!({"type": "control", "action": "play", "speed": 30}))
        .await
        .unwrap();
    let mut steps = Vec::new();
    while steps.len() < 5 {
        let f = c.recv_type("frame", T).await.unwrap();
        assert_eq!(f["agents"].as_array().unwrap().len(), 4);
        assert_eq!(f["defenders"][0]["probs"].as_array().unwrap().len(), 6);
        if f["outcome"].is_object() {
            break;
        }
        steps.push(f["step"].as_u64().unwrap());
    }
    assert!(steps.windows(2).all(|w| w[1] > w[0]), "{steps:?}");
    s.shutdown().await;
}

#[tokio::test]
async fn a_strategy_override_reaches_the_concept_layer_by_the_next_frame_and_changes_the_actions() {
    let s = server().await;
    let (mut c, hello, _) = open(&s).await;
    let ep = episode_on(&mut c, &hello, "hard", 11).await;
    let g = group(&ep, "strategy", None).clone();
    // Twins first, so that the override is the only difference between the panes.
    c.send(&json!({"type": "fork"})).await.unwrap();
    c.recv_type("forked", T).await.unwrap();
    c.send(&json!({"type": "override", "defender": 0, "concept": "strategy", "value": "random"}))
        .await
        .unwrap();
    let o = c.recv_type("overrides", T).await.unwrap();
    assert_eq!(o["overrides"][0]["value"], "random");
    let main = step(&mut c).await;
    let twin = twin_frame(&mut c).await;
    assert_eq!(nodes(&main, 0, "applied", &g), [0.0, 0.0, 1.0]);
    assert_eq!(
        main["defenders"][0]["overridden"][g["offset"].as_u64().unwrap() as usize],
        true,
        "marked as forced"
    );
    assert_ne!(
        nodes(&twin, 0, "applied", &g),
        [0.0, 0.0, 1.0],
        "the twin runs without the override"
    );
    assert_eq!(
        main["agents"], twin["agents"],
        "same state at the step the override entered"
    );
    let tv = main["twin"]["action_tv"][0].as_f64().unwrap();
    assert!(
        tv > 1e-4,
        "the override changed defender 0's action distribution (tv {tv})"
    );
    assert_eq!(
        main["twin"]["action_tv"][1].as_f64().unwrap(),
        0.0,
        "defender 1 was not overridden"
    );
    s.shutdown().await;
}

#[tokio::test]
async fn forcing_range_for_all_defenders_raises_the_tag_probability() {
    // The paper's behavioural check (Section 6): Range = in range makes the trained hard model tag.
    let s = server().await;
    let (mut c, hello, _) = open(&s).await;
    let ep = episode_on(&mut c, &hello, "hard", 5).await;
    c.send(&json!({"type": "fork"})).await.unwrap();
    c.recv_type("forked", T).await.unwrap();
    for j in 0..2 {
        c.send(&json!({"type": "override", "concept": "range", "opponent": j, "value": true}))
            .await
            .unwrap();
        c.recv_type("overrides", T).await.unwrap();
    }
    let main = step(&mut c).await;
    let twin = twin_frame(&mut c).await;
    let tag = hello["actions"]
        .as_array()
        .unwrap()
        .iter()
        .position(|a| a == "tag")
        .unwrap();
    for d in 0..2 {
        for j in 0..2 {
            assert_eq!(
                nodes(&main, d, "applied", group(&ep, "range", Some(j))),
                [0.0, 1.0],
                "defender {d}, opponent {j}"
            );
        }
        let (forced, free) = (
            main["defenders"][d]["probs"][tag].as_f64().unwrap(),
            twin["defenders"][d]["probs"][tag].as_f64().unwrap(),
        );
        assert!(
            forced > free + 0.05,
            "defender {d}: P(tag) {forced} with Range forced vs {free} without"
        );
    }
    s.shutdown().await;
}

#[tokio::test]
async fn the_oracle_zeroes_the_concept_error_of_its_groups() {
    let s = server().await;
    let (mut c, hello, _) = open(&s).await;
    episode_on(&mut c, &hello, "hard", 3).await;
    c.send(&json!({"type": "oracle", "concepts": ["range", "strategy", "target"]}))
        .await
        .unwrap();
    let o = c.recv_type("overrides", T).await.unwrap();
    assert_eq!(o["oracle"], json!(["range", "strategy", "target"]));
    assert_eq!(
        o["oracle_mode"], "corrective",
        "the paper's protocol by default"
    );
    for _ in 0..3 {
        let f = step(&mut c).await;
        for concept in ["range", "strategy", "target"] {
            assert_eq!(
                f["concept_errors"][concept], 0.0,
                "{concept}: {}",
                f["concept_errors"]
            );
        }
        let d = &f["defenders"][0];
        let forced = d["overridden"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|x| **x == true)
            .count();
        assert!(
            forced <= 4 + 3 + 2,
            "at most Range 2x2, Strategy 3, Target 2 nodes forced ({forced})"
        );
    }
    // The oracle on a concept the model lacks is refused.
    episode_on(&mut c, &hello, "soft", 3).await;
    c.send(&json!({"type": "oracle", "concepts": ["orientation"]}))
        .await
        .unwrap();
    let e = c.recv_type("error", T).await.unwrap();
    assert_eq!(e["code"], "unsupported");
    s.shutdown().await;
}

/// Whether the oracle has a true value for group `g` of defender `d`: not where the defender is
/// tagged, nor for a tagged opponent's Range, Orientation and Position (constants the model is not
/// trained to predict, which the oracle leaves alone).
fn has_truth(frame: &Value, d: usize, g: &Value) -> bool {
    let alive = |team: &str, i: u64| {
        frame["agents"]
            .as_array()
            .unwrap()
            .iter()
            .find(|a| a["team"] == team && a["index"] == i)
            .unwrap()["alive"]
            == true
    };
    alive("defender", d as u64) && g["opponent"].as_u64().is_none_or(|j| alive("attacker", j))
}

/// Whether the frame's prediction of group `g` for defender `d` is wrong, as the corrective
/// oracle judges it (arg-max for discrete groups; Orientation off by more than pi/10, Position by
/// more than 0.1); `None` when a continuous error sits too close to the tolerance to call.
fn mispredicted(frame: &Value, d: usize, g: &Value) -> Option<bool> {
    let (p, o) = (
        nodes(frame, d, "predicted", g),
        nodes(frame, d, "oracle", g),
    );
    let argmax = |v: &[f64]| (0..v.len()).fold(0, |best, i| if v[i] > v[best] { i } else { best });
    if g["kind"] == "discrete" {
        return Some(argmax(&p) != argmax(&o));
    }
    let tol = if g["concept"] == "orientation" {
        std::f64::consts::PI / 10.0
    } else {
        0.1
    };
    let err = (p[0] - o[0]).abs();
    ((err - tol).abs() > 1e-4).then_some(err > tol)
}

#[tokio::test]
async fn the_corrective_oracle_forces_only_mispredicted_groups_and_overwrite_forces_all() {
    let s = server().await;
    let (mut c, hello, _) = open(&s).await;
    let model = hello["models"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["variant"] == "hard")
        .unwrap()["name"]
        .clone();
    // On `real` the hard model mispredicts often enough to see both kinds of group.
    c.send(&json!({"type": "new_episode", "model": model, "severity": 1.0, "seed": 9, "strategy": "left"}))
        .await
        .unwrap();
    let ep = c.recv_type("episode", T).await.unwrap();
    c.recv_type("frame", T).await.unwrap();
    let groups = ep["schema"]["groups"].as_array().unwrap().clone();
    let j = ep["schema"]["node_labels"].as_array().unwrap().len();
    let all = json!(["range", "strategy", "target", "orientation", "position"]);
    c.send(&json!({"type": "oracle", "concepts": all}))
        .await
        .unwrap();
    assert_eq!(
        c.recv_type("overrides", T).await.unwrap()["oracle_mode"],
        "corrective"
    );
    let (mut corrected, mut left_alone) = (0, 0);
    for _ in 0..8 {
        let f = step(&mut c).await;
        for d in 0..2 {
            let forced = f["defenders"][d]["overridden"].as_array().unwrap();
            for g in &groups {
                let Some(wrong) = mispredicted(&f, d, g) else {
                    continue;
                };
                let wrong = wrong && has_truth(&f, d, g);
                let (o, n) = (
                    g["offset"].as_u64().unwrap() as usize,
                    g["len"].as_u64().unwrap() as usize,
                );
                let marks: Vec<bool> = forced[o..o + n].iter().map(|x| x == true).collect();
                assert!(
                    marks.iter().all(|&m| m == wrong),
                    "step {}, defender {d}, {}: forced {marks:?}, mispredicted {wrong}",
                    f["step"],
                    g["label"]
                );
                let applied = nodes(&f, d, "applied", g);
                let want = nodes(&f, d, if wrong { "oracle" } else { "predicted" }, g);
                for (a, w) in applied.iter().zip(&want) {
                    assert!((a - w).abs() < 1e-5, "{}: applied {applied:?}", g["label"]);
                }
                if wrong {
                    corrected += 1;
                } else {
                    left_alone += 1;
                }
            }
        }
    }
    assert!(
        left_alone > 0 && corrected > 0,
        "both kinds of group were seen: corrected {corrected}, left to the model {left_alone}"
    );
    // Overwrite: every node of every group that has a true value, every step.
    c.send(&json!({"type": "oracle", "concepts": all, "mode": "overwrite"}))
        .await
        .unwrap();
    assert_eq!(
        c.recv_type("overrides", T).await.unwrap()["oracle_mode"],
        "overwrite"
    );
    // A bad mode is refused naming the field, and the oracle stays as it was.
    for (bad, code) in [
        (json!("sometimes"), "out_of_range"),
        (json!(3), "bad_message"),
    ] {
        c.send(&json!({"type": "oracle", "concepts": ["range"], "mode": bad}))
            .await
            .unwrap();
        let e = c.recv_type("error", T).await.unwrap();
        assert_eq!(e["code"], code, "{e}");
        assert!(e["message"].as_str().unwrap().contains("mode"), "{e}");
    }
    let f = step(&mut c).await;
    for d in 0..2 {
        let forced = f["defenders"][d]["overridden"].as_array().unwrap();
        assert_eq!(forced.len(), j);
        for g in &groups {
            let (o, n) = (
                g["offset"].as_u64().unwrap() as usize,
                g["len"].as_u64().unwrap() as usize,
            );
            let want = has_truth(&f, d, g);
            assert!(
                forced[o..o + n].iter().all(|x| *x == want),
                "overwrite, defender {d}, {}: forced {:?}",
                g["label"],
                &forced[o..o + n]
            );
        }
    }
    s.shutdown().await;
}

#[tokio::test]
async fn severity_is_set_live_and_bad_values_are_refused_naming_the_field() {
    let s = server().await;
    let (mut c, hello, episode) = open(&s).await;
    assert_eq!(hello["max_severity"], 2.0);
    assert_eq!(episode["severity"], 0.0);
    assert_eq!(episode["profile"], "sim");
    for (msg, profile, severity) in [
        (
            json!({"type": "new_episode", "severity": 1.5}),
            "real@1.5",
            1.5,
        ),
        (
            json!({"type": "new_episode", "profile": "real"}),
            "real",
            1.0,
        ),
        (json!({"type": "new_episode", "severity": 0}), "sim", 0.0),
        (
            json!({"type": "new_episode", "profile": "sim", "severity": 1}),
            "real",
            1.0,
        ),
        (
            json!({"type": "new_episode", "severity": 0.5}),
            "real@0.5",
            0.5,
        ),
    ] {
        c.send(&msg).await.unwrap();
        let ep = c.recv_type("episode", T).await.unwrap();
        assert_eq!(ep["profile"], profile, "{msg}");
        assert_eq!(ep["severity"], severity, "{msg}");
        c.recv_type("frame", T).await.unwrap();
    }
    for (bad, code) in [
        (json!(3.0), "out_of_range"),
        (json!(-1), "out_of_range"),
        (json!(2.0001), "out_of_range"),
        (json!("high"), "bad_message"),
        (json!([1]), "bad_message"),
    ] {
        c.send(&json!({"type": "new_episode", "severity": bad}))
            .await
            .unwrap();
        let e = c.recv_type("error", T).await.unwrap();
        assert_eq!(e["code"], code, "severity {bad}: {e}");
        assert!(
            e["message"].as_str().unwrap().contains("severity"),
            "names the field: {e}"
        );
    }
    // The session survives, still at the last good severity.
    let f = step(&mut c).await;
    assert_eq!(f["step"], 1);
    c.send(&json!({"type": "new_episode"})).await.unwrap();
    let ep = c.recv_type("episode", T).await.unwrap();
    assert_eq!(ep["severity"], 0.5);
    assert_eq!(ep["profile"], "real@0.5");
    s.shutdown().await;
}

#[tokio::test]
async fn twins_without_overrides_stay_identical() {
    let s = server().await;
    let (mut c, hello, _) = open(&s).await;
    episode_on(&mut c, &hello, "soft", 21).await;
    step(&mut c).await;
    c.send(&json!({"type": "fork"})).await.unwrap();
    assert_eq!(c.recv_type("forked", T).await.unwrap()["step"], 1);
    for _ in 0..15 {
        let main = step(&mut c).await;
        let twin = twin_frame(&mut c).await;
        assert_eq!(main["agents"], twin["agents"]);
        assert_eq!(main["defenders"], twin["defenders"]);
        assert!(main["twin"]["diverged_at"].is_null());
        assert!(main["twin"]["action_tv"]
            .as_array()
            .unwrap()
            .iter()
            .all(|x| x.as_f64().unwrap() == 0.0));
        if main["outcome"].is_object() {
            break;
        }
    }
    c.send(&json!({"type": "unfork"})).await.unwrap();
    c.recv_type("unforked", T).await.unwrap();
    s.shutdown().await;
}

#[tokio::test]
async fn every_malformed_message_gets_an_error_and_the_session_survives() {
    let s = server().await;
    let (mut c, hello, _) = open(&s).await;
    episode_on(&mut c, &hello, "hard", 1).await;
    let bad: Vec<(String, &str)> = vec![
        ("{".into(), "bad_message"),
        ("[]".into(), "bad_message"),
        (r#"{"type":"warp"}"#.into(), "bad_message"),
        (r#"{"type":"seek"}"#.into(), "bad_message"),
        (r#"{"type":"seek","step":"three"}"#.into(), "bad_message"),
        (r#"{"type":"fork","now":true}"#.into(), "bad_message"),
        (
            r#"{"type":"override","defender":7,"concept":"strategy","value":"left"}"#.into(),
            "out_of_range",
        ),
        (
            r#"{"type":"override","defender":0,"concept":"range","opponent":9,"value":true}"#
                .into(),
            "out_of_range",
        ),
        (
            r#"{"type":"override","defender":0,"concept":"strategy","value":"sideways"}"#.into(),
            "out_of_range",
        ),
        (
            r#"{"type":"override","defender":0,"concept":"position","opponent":0,"value":4.5}"#
                .into(),
            "out_of_range",
        ),
        (
            r#"{"type":"override","defender":0,"concept":"target","value":-1}"#.into(),
            "out_of_range",
        ),
        (
            r#"{"type":"control","action":"play","speed":1e9}"#.into(),
            "out_of_range",
        ),
        (r#"{"type":"seek","step":5000}"#.into(), "out_of_range"),
        (
            r#"{"type":"new_episode","model":"nope"}"#.into(),
            "out_of_range",
        ),
        (
            r#"{"type":"new_episode","profile":"mars"}"#.into(),
            "out_of_range",
        ),
        (
            r#"{"type":"batch","episodes":100000}"#.into(),
            "out_of_range",
        ),
        (r#"{"type":"unfork"}"#.into(), "unsupported"),
        (
            format!(r#"{{"type":"fork","pad":"{}"}}"#, "x".repeat(20_000)),
            "too_large",
        ),
    ];
    for (text, code) in &bad {
        c.send_text(text).await.unwrap();
        let e = c.recv_type("error", T).await.unwrap();
        assert_eq!(e["code"], *code, "{}", &text[..text.len().min(80)]);
        assert!(!e["message"].as_str().unwrap().is_empty());
    }
    c.send_binary(vec![1, 2, 3]).await.unwrap();
    assert_eq!(
        c.recv_type("error", T).await.unwrap()["code"],
        "bad_message"
    );
    // The session still works, and nothing it held was corrupted.
    let f = step(&mut c).await;
    assert_eq!(f["step"], 1);
    let o = json!({"type": "override", "defender": 0, "concept": "strategy", "value": "left"});
    c.send(&o).await.unwrap();
    let state = c.recv_type("overrides", T).await.unwrap();
    assert_eq!(state["overrides"].as_array().unwrap().len(), 1);
    s.shutdown().await;
}

#[tokio::test]
async fn a_flood_is_rate_limited_without_closing_the_session() {
    let s = server_with(|c| c.max_messages_per_second = 10.0).await;
    let (mut c, _, _) = open(&s).await;
    for _ in 0..60 {
        c.send(&json!({"type": "control", "action": "pause"}))
            .await
            .unwrap();
    }
    let e = c.recv_type("error", T).await.unwrap();
    assert_eq!(e["code"], "rate_limited");
    tokio::time::sleep(Duration::from_millis(1200)).await;
    // Drain, then the session answers again.
    while let Ok(m) = c.recv(Duration::from_millis(200)).await {
        let _ = m;
    }
    let f = step(&mut c).await;
    assert_eq!(f["type"], "frame");
    s.shutdown().await;
}

#[tokio::test]
async fn seek_replays_recorded_steps() {
    let s = server().await;
    let (mut c, hello, _) = open(&s).await;
    episode_on(&mut c, &hello, "base", 8).await;
    let mut live = Vec::new();
    for _ in 0..3 {
        live.push(step(&mut c).await);
    }
    c.send(&json!({"type": "seek", "step": 2})).await.unwrap();
    let f = c.recv_type("frame", T).await.unwrap();
    assert_eq!(f["live"], false);
    assert_eq!(f["step"], 2);
    assert_eq!(f["agents"], live[1]["agents"]);
    s.shutdown().await;
}

#[tokio::test]
async fn a_batch_compares_the_intervention_with_the_plain_policy() {
    let s = server().await;
    let (mut c, hello, _) = open(&s).await;
    episode_on(&mut c, &hello, "hard", 2).await;
    c.send(&json!({"type": "oracle", "concepts": ["range", "strategy", "target", "orientation", "position"]})).await.unwrap();
    c.recv_type("overrides", T).await.unwrap();
    c.send(&json!({"type": "batch", "episodes": 6, "seed": 4}))
        .await
        .unwrap();
    c.send(&json!({"type": "batch", "episodes": 6, "seed": 4}))
        .await
        .unwrap();
    let busy = c.recv_type("error", T).await.unwrap();
    assert_eq!(busy["code"], "busy");
    let r = c
        .recv_type("batch_result", Duration::from_secs(120))
        .await
        .unwrap();
    assert_eq!(r["episodes"], 6);
    assert_eq!(r["intervened"]["trials"], 6);
    assert_eq!(r["predicted"]["trials"], 6);
    assert!(r["intervention"].as_str().unwrap().contains("oracle"));
    let p = r["fisher_p"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&p));
    s.shutdown().await;
}

#[tokio::test]
async fn exports_give_the_episode_as_json_lines_and_rrd() {
    let s = server().await;
    let (mut c, hello, _) = open(&s).await;
    episode_on(&mut c, &hello, "hard", 6).await;
    for _ in 0..4 {
        step(&mut c).await;
    }
    let id = hello["session"].as_str().unwrap();
    let jsonl = http_get(s.addr, &format!("/api/sessions/{id}/export.jsonl")).await;
    assert!(jsonl.0.starts_with("HTTP/1.1 200"), "{}", jsonl.0);
    let lines: Vec<Value> = jsonl
        .1
        .split(|&b| b == b'\n')
        .filter(|l| !l.is_empty())
        .map(|l| serde_json::from_slice(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 5);
    assert_eq!(lines[4]["step"], 4);
    let rrd = http_get(s.addr, &format!("/api/sessions/{id}/export.rrd")).await;
    assert!(rrd.0.starts_with("HTTP/1.1 200"));
    assert!(rrd.1.len() > 1000 && &rrd.1[..4] == b"RRF2", "an rrd file");
    assert!(http_get(s.addr, "/api/sessions/nobody/export.jsonl")
        .await
        .0
        .starts_with("HTTP/1.1 404"));
    s.shutdown().await;
}

#[tokio::test]
async fn tokens_and_origins_are_checked() {
    let token = "0123456789abcdef-token";
    let s = server_with(|c| c.token = Some(token.into())).await;
    assert!(Client::connect(&url(&s)).await.is_err(), "no token");
    assert!(Client::connect(&format!("{}?token=wrong", url(&s)))
        .await
        .is_err());
    let mut ok = Client::connect(&format!("{}?token={token}", url(&s)))
        .await
        .unwrap();
    assert_eq!(ok.recv(T).await.unwrap()["type"], "hello");
    assert!(
        Client::connect_with_origin(&format!("{}?token={token}", url(&s)), "http://evil.example")
            .await
            .is_err(),
        "foreign origin"
    );
    let same = format!("http://{}", s.addr);
    assert!(
        Client::connect_with_origin(&format!("{}?token={token}", url(&s)), &same)
            .await
            .is_ok(),
        "own origin"
    );
    assert!(http_get(s.addr, "/api/stats")
        .await
        .0
        .starts_with("HTTP/1.1 401"));
    s.shutdown().await;
    // Binding beyond loopback needs --public and a token.
    let mut cfg = ServerConfig::new();
    cfg.addr = "0.0.0.0:0".parse().unwrap();
    assert!(start(cfg.clone())
        .await
        .err()
        .unwrap()
        .to_string()
        .contains("--public"));
    cfg.public = true;
    assert!(start(cfg)
        .await
        .err()
        .unwrap()
        .to_string()
        .contains("--token"));
}

#[tokio::test]
async fn vanished_clients_free_their_sessions_and_do_not_stall_others() {
    let s = server().await;
    let mut keep = open(&s).await.0;
    keep.send(&json!({"type": "control", "action": "play", "speed": 20}))
        .await
        .unwrap();
    for _ in 0..5 {
        let (mut c, _, _) = open(&s).await;
        c.send(&json!({"type": "control", "action": "play", "speed": 30}))
            .await
            .unwrap();
        drop(c); // no close handshake
    }
    // A client that never reads: the server keeps only its newest frame.
    let (mut silent, _, _) = open(&s).await;
    silent
        .send(&json!({"type": "control", "action": "play", "speed": 30}))
        .await
        .unwrap();
    let mut seen = 0;
    let t0 = std::time::Instant::now();
    while seen < 10 && t0.elapsed() < Duration::from_secs(10) {
        let f = keep.recv(T).await.unwrap();
        if f["type"] == "frame" {
            seen += 1;
            if f["outcome"].is_object() {
                keep.send(&json!({"type": "new_episode"})).await.unwrap();
                keep.send(&json!({"type": "control", "action": "play", "speed": 20}))
                    .await
                    .unwrap();
            }
        }
    }
    assert!(seen >= 10, "the kept session streamed on ({seen} frames)");
    let mut sessions = 99;
    for _ in 0..50 {
        let stats: Value = serde_json::from_slice(&http_get(s.addr, "/api/stats").await.1).unwrap();
        sessions = stats["sessions"].as_u64().unwrap();
        if sessions == 2 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!(sessions, 2, "the five vanished sessions were freed");
    drop(silent);
    s.shutdown().await;
}

#[tokio::test]
async fn shutdown_closes_open_sessions() {
    let s = server().await;
    let (mut c, _, _) = open(&s).await;
    s.shutdown().await;
    let end = c.recv(Duration::from_secs(5)).await;
    assert!(end.is_err(), "closed: {end:?}");
}

#[tokio::test]
async fn the_ui_is_served_and_paths_cannot_escape_it() {
    let s = server().await;
    let (head, body) = http_get(s.addr, "/").await;
    assert!(
        head.starts_with("HTTP/1.1 200") && head.to_lowercase().contains("text/html"),
        "{head}"
    );
    assert!(String::from_utf8_lossy(&body).contains("<html"));
    assert!(http_get(s.addr, "/../Cargo.toml")
        .await
        .0
        .starts_with("HTTP/1.1 404"));
    assert!(http_get(s.addr, "/%2e%2e/Cargo.toml")
        .await
        .0
        .starts_with("HTTP/1.1 404"));
    assert_eq!(http_get(s.addr, "/api/health").await.1, b"ok");
    s.shutdown().await;
}

async fn http_get(addr: std::net::SocketAddr, path: &str) -> (String, Vec<u8>) {
    intervene_dashboard::client::http_get(addr, path)
        .await
        .unwrap()
}
