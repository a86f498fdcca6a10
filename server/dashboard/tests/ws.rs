//! The dashboard end to end over a real WebSocket, against a server on an ephemeral port: hello,
//! frames, overrides reaching the concept layer, the oracle (corrective and overwrite), the live
//! severity, twins, scrubbing, batches, exports, malformed input, limits, security and shutdown.

#[path = "common/client.rs"]
mod client;
use client::Client;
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

/// Connects and reads the opening: hello, episode, overrides, branches, frame.
async fn open(s: &RunningServer) -> (Client, Value, Value) {
    let mut c = Client::connect(&url(s)).await.unwrap();
    let hello = c.recv(T).await.unwrap();
    assert_eq!(hello["type"], "hello");
    let episode = c.recv(T).await.unwrap();
    assert_eq!(episode["type"], "episode");
    assert_eq!(c.recv(T).await.unwrap()["type"], "overrides");
    let tree = c.recv(T).await.unwrap();
    assert_eq!(tree["type"], "branches");
    assert_eq!(
        tree["branches"].as_array().unwrap().len(),
        1,
        "the episode alone"
    );
    let frame = c.recv(T).await.unwrap();
    assert_eq!(frame["type"], "frame");
    assert_eq!(frame["step"], 0);
    (c, hello, episode)
}

/// The name of the first model of `variant` (hard, soft, base) in `hello`.
fn model_of(hello: &Value, variant: &str) -> Value {
    hello["models"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["variant"] == variant)
        .unwrap()["name"]
        .clone()
}

/// A new episode on the first model of `variant` (hard, soft, base), with a fixed seed.
async fn episode_on(c: &mut Client, hello: &Value, variant: &str, seed: u64) -> Value {
    let model = model_of(hello, variant);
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
    main_frame(c).await
}

/// The next frame of the main pane.
async fn main_frame(c: &mut Client) -> Value {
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

/// A JSON array of numbers.
fn probs(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn nodes(frame: &Value, d: usize, key: &str, g: &Value) -> Vec<f64> {
    let (o, n) = (
        g["offset"].as_u64().unwrap() as usize,
        g["len"].as_u64().unwrap() as usize,
    );
    probs(&frame["defenders"][d][key])[o..o + n].to_vec()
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
    let model = model_of(&hello, "hard");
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
async fn a_fork_with_an_override_held_gives_a_twin_free_of_it_from_the_fork_on() {
    let s = server().await;
    let (mut c, hello, _) = open(&s).await;
    let ep = episode_on(&mut c, &hello, "hard", 11).await;
    let g = group(&ep, "strategy", None).clone();
    c.send(&json!({"type": "override", "defender": 0, "concept": "strategy", "value": "random"}))
        .await
        .unwrap();
    c.recv_type("overrides", T).await.unwrap();
    let before = step(&mut c).await;
    assert_eq!(nodes(&before, 0, "applied", &g), [0.0, 0.0, 1.0]);
    c.send(&json!({"type": "fork"})).await.unwrap();
    c.recv_type("forked", T).await.unwrap();
    let main = main_frame(&mut c).await;
    let twin = twin_frame(&mut c).await;
    assert_eq!(main["agents"], twin["agents"], "the same state at the fork");
    // The twin's step at the fork is the plain policy's: nothing forced, the distribution the
    // main pane shows as its un-intervened one.
    let t0 = &twin["defenders"][0];
    assert!(t0["overridden"]
        .as_array()
        .unwrap()
        .iter()
        .all(|x| x == false));
    assert!(t0["probs_plain"].is_null());
    assert_eq!(t0["probs"], main["defenders"][0]["probs_plain"]);
    assert_eq!(t0["predicted"], main["defenders"][0]["predicted"]);
    assert_eq!(t0["applied"], t0["predicted"]);
    assert_ne!(nodes(&twin, 0, "applied", &g), [0.0, 0.0, 1.0]);
    assert!(main["twin"]["action_tv"][0].as_f64().unwrap() > 1e-4);
    assert_eq!(
        twin["defenders"][1], main["defenders"][1],
        "defender 1 was not forced"
    );
    s.shutdown().await;
}

#[tokio::test]
async fn after_unforked_comes_the_main_frame_and_no_twin_frame() {
    let s = server().await;
    let (mut c, hello, _) = open(&s).await;
    for round in 0..5 {
        episode_on(&mut c, &hello, "hard", 40 + round).await;
        c.send(&json!({"type": "fork"})).await.unwrap();
        c.recv_type("forked", T).await.unwrap();
        c.send(&json!({"type": "control", "action": "play", "speed": 30}))
            .await
            .unwrap();
        twin_frame(&mut c).await;
        c.send(&json!({"type": "unfork"})).await.unwrap();
        c.recv_type("unforked", T).await.unwrap();
        let next = c.recv(T).await.unwrap();
        assert_eq!(next["type"], "frame", "{next}");
        assert_eq!(next["pane"], "main");
        assert!(
            next["twin"].is_null(),
            "the main frame after unforked has no twin"
        );
        // Playing on: only main frames from here.
        let until = std::time::Instant::now() + Duration::from_millis(300);
        while std::time::Instant::now() < until {
            let Ok(m) = c.recv(Duration::from_millis(100)).await else {
                continue;
            };
            assert!(m["pane"] != "twin", "a twin frame after unforked: {m}");
        }
        c.send(&json!({"type": "control", "action": "pause"}))
            .await
            .unwrap();
    }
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
    for test in ["fisher_p", "mcnemar_p"] {
        let p = r[test].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&p), "{test} = {p}");
    }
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
    client::http_get(addr, path).await.unwrap()
}

/// A WebSocket upgrade of `/ws` over a raw socket with this `Host` (and `Origin`, if given): the
/// status code and the body.
async fn upgrade_with(s: &RunningServer, host: &str, origin: Option<&str>) -> (u16, String) {
    let mut headers = vec![
        ("Host", host),
        ("Upgrade", "websocket"),
        ("Connection", "Upgrade"),
        ("Sec-WebSocket-Version", "13"),
        ("Sec-WebSocket-Key", "dGhlIHNhbXBsZSBub25jZQ=="),
    ];
    if let Some(o) = origin {
        headers.push(("Origin", o));
    }
    request_with(s, "/ws", &headers).await
}

async fn request_with(s: &RunningServer, path: &str, headers: &[(&str, &str)]) -> (u16, String) {
    let (head, body) = client::http_request(s.addr, path, headers).await.unwrap();
    let code = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (code, String::from_utf8_lossy(&body).into_owned())
}

#[tokio::test]
async fn dns_rebinding_is_refused_by_host_and_origin_on_ws_and_api() {
    let s = server().await;
    let p = s.addr.port();
    let evil = format!("evil.example:{p}");
    let evil_origin = format!("http://evil.example:{p}");
    let own = format!("127.0.0.1:{p}");
    // A rebinding page controls both Host and Origin.
    for (host, origin) in [
        (evil.as_str(), Some(evil_origin.as_str())),
        (evil.as_str(), None),
        (&format!("localhost.evil.example:{p}"), None),
        (&format!("127.0.0.1.evil.example:{p}"), None),
        ("", None),
    ] {
        let (code, body) = upgrade_with(&s, host, origin).await;
        assert_eq!(code, 403, "Host {host:?}, Origin {origin:?}: {body}");
        assert!(body.len() < 200 && body.contains("Host"), "{body}");
    }
    // The Origin's scheme and host are checked too.
    for origin in [
        format!("chrome-extension://{own}"),
        format!("file://{own}"),
        "null".to_string(),
        format!("http://evil.example:{p}"),
        format!("http://localhost:{}", p.wrapping_add(1)),
    ] {
        let (code, body) = upgrade_with(&s, &own, Some(&origin)).await;
        assert_eq!(code, 403, "Origin {origin}: {body}");
        assert!(body.len() < 200 && body.contains("Origin"), "{body}");
    }
    // `/api/*` checks the Host as `/ws` does.
    for path in [
        "/api/health",
        "/api/stats",
        "/api/sessions/0000000000000000/export.jsonl",
    ] {
        let (code, body) = request_with(&s, path, &[("Host", &evil)]).await;
        assert_eq!(code, 403, "{path}: {body}");
        let (code, body) = request_with(
            &s,
            path,
            &[
                ("Host", &own),
                ("Origin", &format!("chrome-extension://{own}")),
            ],
        )
        .await;
        assert_eq!(code, 403, "{path} from an extension: {body}");
    }
    // Legitimate use: loopback names, with or without a same-origin Origin.
    for (host, origin) in [
        (own.clone(), None),
        (own.clone(), Some(format!("http://{own}"))),
        (
            format!("localhost:{p}"),
            Some(format!("http://localhost:{p}")),
        ),
        (format!("LocalHost:{p}"), None),
        (format!("[::1]:{p}"), Some(format!("http://[::1]:{p}"))),
        ("localhost".to_string(), None),
    ] {
        let (code, body) = upgrade_with(&s, &host, origin.as_deref()).await;
        assert_eq!(code, 101, "Host {host}, Origin {origin:?}: {body}");
    }
    let (code, body) =
        request_with(&s, "/api/health", &[("Host", &format!("localhost:{p}"))]).await;
    assert_eq!((code, body.as_str()), (200, "ok"));
    let (code, _) = request_with(&s, "/api/stats", &[("Host", &own)]).await;
    assert_eq!(code, 200);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_burst_of_upgrades_never_makes_more_than_max_sessions() {
    let s = server_with(|c| c.max_sessions = 5).await;
    let u = url(&s);
    let tasks: Vec<_> = (0..60)
        .map(|_| {
            let u = u.clone();
            tokio::spawn(async move {
                let mut c = Client::connect(&u).await?;
                c.recv_type("hello", T).await?;
                anyhow::Ok(c)
            })
        })
        .collect();
    let (mut open, mut refused) = (Vec::new(), 0);
    for t in tasks {
        match t.await.unwrap() {
            Ok(c) => open.push(c),
            Err(e) => {
                assert!(format!("{e:#}").contains("503"), "refused with 503: {e:#}");
                refused += 1;
            }
        }
    }
    let stats: Value = serde_json::from_slice(&http_get(s.addr, "/api/stats").await.1).unwrap();
    assert_eq!(open.len(), 5, "{refused} refused; stats {stats}");
    assert!(stats["sessions_opened"].as_u64().unwrap() <= 5, "{stats}");
    assert!(stats["sessions"].as_u64().unwrap() <= 5, "{stats}");
    // Closing one frees its slot for the next client.
    open.pop().unwrap().close().await;
    let t0 = std::time::Instant::now();
    let mut again = None;
    while again.is_none() && t0.elapsed() < Duration::from_secs(10) {
        again = Client::connect(&u).await.ok();
        if again.is_none() {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
    assert!(again.is_some(), "a slot was freed");
    assert!(Client::connect(&u).await.is_err(), "still at most 5");
    s.shutdown().await;
}

#[tokio::test]
async fn allowed_hosts_and_the_bound_address_pass_the_host_check() {
    let s = server_with(|c| {
        c.addr = "127.0.0.2:0".parse().unwrap();
        c.allowed_hosts = vec!["dash.example".into()];
    })
    .await;
    let p = s.addr.port();
    for (host, origin, code) in [
        (
            format!("127.0.0.2:{p}"),
            Some(format!("http://127.0.0.2:{p}")),
            101,
        ),
        (
            format!("dash.example:{p}"),
            Some(format!("https://dash.example:{p}")),
            101,
        ),
        (format!("Dash.Example:{p}"), None, 101),
        (format!("localhost:{p}"), None, 101),
        (format!("127.0.0.3:{p}"), None, 403),
        (format!("other.example:{p}"), None, 403),
        (format!("dash.example.evil:{p}"), None, 403),
        (
            format!("dash.example:{p}"),
            Some(format!("http://other.example:{p}")),
            403,
        ),
    ] {
        let (got, body) = upgrade_with(&s, &host, origin.as_deref()).await;
        assert_eq!(got, code, "Host {host}, Origin {origin:?}: {body}");
    }
    let (got, _) = request_with(&s, "/api/stats", &[("Host", &format!("dash.example:{p}"))]).await;
    assert_eq!(got, 200);
    s.shutdown().await;
    // An allowed host is a bare name.
    for bad in [
        "http://dash.example",
        "dash.example:80",
        "dash.example/x",
        "",
    ] {
        let mut cfg = ServerConfig::new();
        cfg.addr = "127.0.0.1:0".parse().unwrap();
        cfg.allowed_hosts = vec![bad.into()];
        let e = start(cfg).await.err().expect(bad).to_string();
        assert!(e.contains("--allow-host"), "{bad}: {e}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stalled_clients_lose_their_slot_and_clients_that_read_keep_theirs() {
    let s = server_with(|c| {
        c.max_sessions = 3;
        c.idle_timeout = Duration::from_millis(1500);
        c.ping_interval = Duration::from_millis(250);
        c.write_timeout = Duration::from_millis(1000);
    })
    .await;
    // Reads (and so answers pings) but sends nothing itself.
    let (mut reader, _, _) = open(&s).await;
    // Upgrades, then neither reads nor sends.
    let (mut silent, _, _) = open(&s).await;
    // Asks for frames at full speed, then stops reading.
    let (mut stopped, _, _) = open(&s).await;
    stopped
        .send(&json!({"type": "control", "action": "play", "speed": 30}))
        .await
        .unwrap();
    assert!(Client::connect(&url(&s)).await.is_err(), "all 3 slots held");
    // A raw socket that sends half an upgrade request holds no slot at all.
    let mut half = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    tokio::io::AsyncWriteExt::write_all(&mut half, b"GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        .await
        .unwrap();
    let t0 = std::time::Instant::now();
    while t0.elapsed() < Duration::from_secs(4) {
        match reader.recv(Duration::from_millis(300)).await {
            // The opening step's suggestion, once the model is calibrated on its game.
            Ok(m) if m["type"] == "suggestion" => {}
            Ok(m) => panic!("nothing was asked for, got {m}"),
            Err(e) => assert!(
                e.to_string().contains("no message within"),
                "the reading client kept its session: {e}"
            ),
        }
    }
    let stats: Value = serde_json::from_slice(&http_get(s.addr, "/api/stats").await.1).unwrap();
    assert_eq!(
        stats["sessions"], 1,
        "the two stalled sessions were closed: {stats}"
    );
    assert_eq!(stats["slots_in_use"], 1, "{stats}");
    let mut fresh = Client::connect(&url(&s)).await.expect("a freed slot");
    assert_eq!(fresh.recv(T).await.unwrap()["type"], "hello");
    // The reading client still works.
    step(&mut reader).await;
    // The silent one finds its connection closed once it reads again.
    assert!(silent.recv_until(T, |_| false).await.is_err());
    assert!(stopped.recv_until(T, |_| false).await.is_err());
    drop(half);
    s.shutdown().await;
}

#[tokio::test]
async fn close_codes_say_why_the_server_closed() {
    let s = server().await;
    let (mut c, _, _) = open(&s).await;
    c.send_invalid_utf8().await.unwrap();
    assert_eq!(c.recv_close(T).await.unwrap(), Some(1007), "invalid UTF-8");
    // Over the protocol's limit but under the hard cap: an error reply, the session lives on.
    let (mut c, _, _) = open(&s).await;
    c.send_text(&"x".repeat(64 * 1024)).await.unwrap();
    assert_eq!(c.recv_type("error", T).await.unwrap()["code"], "too_large");
    // Over the hard cap (1 MiB): closed with 1009.
    c.send_text(&"x".repeat((1 << 20) + 1)).await.unwrap();
    assert_eq!(c.recv_close(T).await.unwrap(), Some(1009), "too big");
    let (mut c, _, _) = open(&s).await;
    s.shutdown().await;
    assert_eq!(c.recv_close(T).await.unwrap(), Some(1001), "shutdown");
}

#[tokio::test]
async fn a_corrupt_model_folder_is_skipped_and_the_server_starts_with_the_rest() {
    use intervene_policy::{save_policy, ConceptPolicy, ModelConfig, Variant};
    let dir = std::env::temp_dir().join(format!("intervene-ws-models-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let device = intervene_policy::device::cpu();
    let policy = ConceptPolicy::init(ModelConfig::variant(Variant::Hard, 28, 2), &device);
    save_policy(&dir.join("good-hard-2v2"), &policy).unwrap();
    let description: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("good-hard-2v2/model.json")).unwrap(),
    )
    .unwrap();
    for (name, field, value) in [
        ("bad-hidden", "hidden", json!(4_000_000)),
        ("bad-variant", "variant", json!("evil")),
        ("bad-opponents", "n_opponents", json!(1_000_000_000u64)),
    ] {
        save_policy(&dir.join(name), &policy).unwrap();
        let mut d = description.clone();
        d["model"][field] = value;
        std::fs::write(dir.join(name).join("model.json"), d.to_string()).unwrap();
    }
    let t0 = std::time::Instant::now();
    let (models, skipped) =
        intervene_dashboard::models::load_models_skipping(&dir, &device).unwrap();
    assert!(t0.elapsed() < Duration::from_secs(10), "fast");
    assert_eq!(skipped.len(), 3, "{skipped:?}");
    for (name, field) in [
        ("bad-hidden", "hidden"),
        ("bad-variant", "variant"),
        ("bad-opponents", "n_opponents"),
    ] {
        assert!(
            skipped
                .iter()
                .any(|w| w.contains(&format!("{name}/model.json"))
                    && w.contains(&format!("`{field}`"))),
            "{name}: {skipped:?}"
        );
    }
    assert!(models
        .iter()
        .any(|m| m.name == "good-hard-2v2" && m.trained));
    // Over a real socket: the server starts and offers the good model, not the bad ones.
    let s = server_with(|c| {
        c.models_dir = dir.clone();
        c.max_speed = 1000.0;
    })
    .await;
    let (_c, hello, _) = open(&s).await;
    let names: Vec<&str> = hello["models"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["name"].as_str().unwrap())
        .collect();
    assert!(names.contains(&"good-hard-2v2"), "{names:?}");
    assert!(!names.iter().any(|n| n.starts_with("bad-")), "{names:?}");
    s.shutdown().await;
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test]
async fn previews_and_the_plain_distribution_show_what_an_override_changes() {
    let s = server().await;
    let (mut c, hello, _) = open(&s).await;
    episode_on(&mut c, &hello, "hard", 3).await;
    step(&mut c).await;
    // Nothing forced: no plain distribution beside the policy's own.
    let f = step(&mut c).await;
    assert!(
        f["defenders"][0]["probs_plain"].is_null(),
        "{}",
        f["defenders"][0]
    );
    // A preview of Range about opponent 1: one option per choice, each a distribution.
    let tag = hello["actions"]
        .as_array()
        .unwrap()
        .iter()
        .position(|a| a == "tag")
        .unwrap();
    c.send(&json!({"type": "preview", "defender": 0, "concept": "range", "opponent": 0}))
        .await
        .unwrap();
    let p = c.recv_type("preview", T).await.unwrap();
    assert_eq!(p["defender"], 0);
    assert_eq!(p["step"], f["step"]);
    let options = p["options"].as_array().unwrap();
    assert_eq!(options.len(), 2);
    assert_eq!(options[1]["value"], true);
    assert_eq!(options[1]["label"], "in range");
    for o in options {
        let sum: f64 = probs(&o["probs"]).iter().sum();
        assert!((sum - 1.0).abs() < 1e-4, "{sum}");
    }
    // Each option is the policy's answer to that override, so the two differ. Which way P(tag)
    // moves in one state is the model's own (hard 2v2 seed 5 here lowers it for opponent 1);
    // over episodes, Range = 1 raises it (Figure 4, `docs/results/study/fig4.md`).
    let (out, inr) = (probs(&options[0]["probs"]), probs(&options[1]["probs"]));
    let moved: f64 = out.iter().zip(&inr).map(|(a, b)| (a - b).abs()).sum();
    assert!(moved > 1e-3, "the override changes nothing: {options:?}");
    assert_ne!(out[tag], inr[tag], "{options:?}");
    // A continuous group gives evenly spaced values over its bounds.
    c.send(&json!({"type": "preview", "defender": 1, "concept": "position", "opponent": 1}))
        .await
        .unwrap();
    let p = c.recv_type("preview", T).await.unwrap();
    let values: Vec<f64> = p["options"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o["value"].as_f64().unwrap())
        .collect();
    assert_eq!(values.len(), 9);
    assert!(
        (values[0] + 1.0).abs() < 1e-6 && (values[8] - 1.0).abs() < 1e-6,
        "{values:?}"
    );
    // Bad previews are refused as overrides are.
    for (bad, code) in [
        (
            json!({"type": "preview", "defender": 0, "concept": "range"}),
            "out_of_range",
        ),
        (
            json!({"type": "preview", "defender": 7, "concept": "strategy"}),
            "out_of_range",
        ),
    ] {
        c.send(&bad).await.unwrap();
        assert_eq!(
            c.recv_type("error", T).await.unwrap()["code"],
            code,
            "{bad}"
        );
    }
    // Forcing Range = in range on defender 1: its frames carry the plain distribution, which
    // differs from the intervened one; defender 2's, untouched, carry none.
    c.send(&json!({"type": "override", "defender": 0, "concept": "range", "opponent": 0, "value": true}))
        .await
        .unwrap();
    c.recv_type("overrides", T).await.unwrap();
    // Paused, the override applies to the step on screen at once (its frame comes with it).
    main_frame(&mut c).await;
    let f = step(&mut c).await;
    let (forced, plain) = (
        probs(&f["defenders"][0]["probs"]),
        probs(&f["defenders"][0]["probs_plain"]),
    );
    assert!(
        forced[tag] > plain[tag],
        "forced {forced:?} plain {plain:?}"
    );
    assert!(f["defenders"][1]["probs_plain"].is_null());
    // Previewing the value already forced gives exactly the frame's distribution.
    c.send(&json!({"type": "preview", "defender": 0, "concept": "range", "opponent": 0}))
        .await
        .unwrap();
    let p = c.recv_type("preview", T).await.unwrap();
    let same = probs(&p["options"][1]["probs"]);
    for (a, b) in same.iter().zip(&forced) {
        assert!((a - b).abs() < 1e-6, "{same:?} vs {forced:?}");
    }
    c.close().await;
    s.shutdown().await;
}

#[tokio::test]
async fn stepping_an_ended_episode_says_so_and_batches_name_their_episode() {
    let s = server().await;
    let (mut c, hello, _) = open(&s).await;
    let ep = episode_on(&mut c, &hello, "hard", 4).await;
    c.send(&json!({"type": "control", "action": "play", "speed": 30}))
        .await
        .unwrap();
    c.recv_until(Duration::from_secs(60), |m| {
        m["type"] == "frame" && !m["outcome"].is_null()
    })
    .await
    .unwrap();
    c.send(&json!({"type": "control", "action": "step"}))
        .await
        .unwrap();
    let e = c.recv_type("error", T).await.unwrap();
    assert_eq!(e["code"], "unsupported");
    assert!(e["message"].as_str().unwrap().contains("ended"), "{e}");
    c.send(&json!({"type": "override", "defender": 1, "concept": "target", "value": 1}))
        .await
        .unwrap();
    c.send(&json!({"type": "batch", "episodes": 4, "seed": 9}))
        .await
        .unwrap();
    let r = c
        .recv_type("batch_result", Duration::from_secs(60))
        .await
        .unwrap();
    assert_eq!(r["episode"], ep["episode"]);
    assert_eq!(r["model"], ep["model"]);
    assert_eq!(r["intervention"], "defender 2: target = opponent 2");
    c.close().await;
    s.shutdown().await;
}

/// A small deterministic generator for the fuzz test (xorshift).
struct Fuzz(u64);

impl Fuzz {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }

    /// One hostile text message, every one of which the protocol refuses.
    fn message(&mut self) -> String {
        let junk = |f: &mut Fuzz, n: usize| -> String {
            (0..n)
                .map(|_| char::from_u32(f.below(0xD7FF) as u32 + 1).unwrap_or('x'))
                .collect()
        };
        match self.below(22) {
            0 => {
                let n = 1 + self.below(200) as usize;
                junk(self, n)
            }
            1 => "[".repeat(2_000 + self.below(10_000) as usize),
            2 => format!("{}1{}", "{\"a\":".repeat(1_000), "}".repeat(1_000)),
            3 => format!(r#"{{"type":"fork","pad":"{}"}}"#, "x".repeat(17_000 + self.below(50_000) as usize)),
            4 => r#"{"type":"control","action":"play","speed":NaN}"#.into(),
            5 => r#"{"type":"control","action":"play","speed":1e308}"#.into(),
            6 => r#"{"type":"seek","step":1e308}"#.into(),
            7 => format!(r#"{{"type":"batch","episodes":{}}}"#, 1_000_000 + self.below(1 << 40)),
            8 => r#"{"type":"fork"}"#.into(), // already forked: refused
            9 => format!(r#"{{"type":"override","defender":{},"concept":"strategy","value":"left"}}"#, 2 + self.below(1 << 30)),
            10 => r#"{"type":"override","defender":0,"concept":"range","opponent":0,"value":"yes"}"#.into(),
            11 => r#"{"type":"override","defender":0,"concept":"position","opponent":0,"value":1e308}"#.into(),
            12 => r#"{"type":"new_episode","seed":-5}"#.into(),
            13 => r#"{"type":"oracle","concepts":"range"}"#.into(),
            14 => format!(r#"{{"type":"{}"}}"#, junk(self, 8).replace(['"', '\\'], "")),
            15 => format!(r#"{{"type":"branch","step":{}}}"#, 1_000 + self.below(1 << 31)),
            16 => format!(r#"{{"type":"switch","branch":{}}}"#, 100 + self.below(1 << 31)),
            17 => r#"{"type":"switch","branch":0,"compare":0}"#.into(),
            18 => r#"{"type":"delete_branch","branch":0}"#.into(),
            19 => r#"{"type":"branch","step":"now"}"#.into(),
            20 => r#"{"type":"blame"}"#.into(), // the episode has not ended: refused
            _ => r#"{"type":"preview","defender":0,"concept":"mood"}"#.into(),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn twenty_thousand_hostile_messages_each_get_an_error_and_a_good_client_keeps_its_rate() {
    let s = server_with(|c| c.max_messages_per_second = 10_000.0).await;
    // The good client: plays at 10 steps per second throughout.
    let (mut good, ghello, _) = open(&s).await;
    episode_on(&mut good, &ghello, "hard", 5).await;
    let watcher = tokio::spawn(async move {
        let mut frames = 0u32;
        let t0 = std::time::Instant::now();
        let mut episodes = 0;
        while t0.elapsed() < Duration::from_secs(8) {
            good.send(&json!({"type": "new_episode", "seed": episodes}))
                .await
                .unwrap();
            episodes += 1;
            good.send(&json!({"type": "control", "action": "play", "speed": 10}))
                .await
                .unwrap();
            // Count frames until the episode ends or the time is up.
            loop {
                let Ok(m) = good.recv(Duration::from_secs(2)).await else {
                    break;
                };
                if m["type"] == "frame" && m["pane"] == "main" {
                    frames += 1;
                    if !m["outcome"].is_null() || t0.elapsed() >= Duration::from_secs(8) {
                        break;
                    }
                }
            }
        }
        (frames, t0.elapsed())
    });
    let (mut c, hello, _) = open(&s).await;
    episode_on(&mut c, &hello, "hard", 1).await;
    c.send(&json!({"type": "fork"})).await.unwrap();
    c.recv_type("forked", T).await.unwrap();
    // The fork's frames, before the fuzz.
    while c.recv(Duration::from_millis(300)).await.is_ok() {}
    let mut fuzz = Fuzz(0x5eed_1234_abcd);
    let (mut sent, mut errors) = (0u32, 0u32);
    let mut codes = std::collections::BTreeMap::<String, u32>::new();
    while sent < 20_000 {
        // In rounds, so that replies are read as they come and none is dropped.
        let round = 50;
        for i in 0..round {
            if (sent + i) % 97 == 0 {
                c.send_binary((0..64).map(|_| fuzz.below(256) as u8).collect())
                    .await
                    .unwrap();
            } else {
                c.send_text(&fuzz.message()).await.unwrap();
            }
        }
        sent += round;
        let mut got = 0;
        while got < round {
            let m = c.recv(T).await.expect("every hostile message is answered");
            if m["type"] == "error" {
                got += 1;
                *codes
                    .entry(m["code"].as_str().unwrap().to_string())
                    .or_default() += 1;
            } else {
                panic!("a hostile message was taken: {m}");
            }
        }
        errors += got;
    }
    assert_eq!(errors, sent);
    println!("{sent} hostile messages, {errors} errors: {codes:?}");
    // The session still works.
    c.send(&json!({"type": "unfork"})).await.unwrap();
    c.recv_type("unforked", T).await.unwrap();
    let f = step(&mut c).await;
    assert_eq!(f["type"], "frame");
    let (frames, elapsed) = watcher.await.unwrap();
    let rate = frames as f64 / elapsed.as_secs_f64();
    println!("the good client got {frames} frames in {elapsed:?}: {rate:.1} per second");
    assert!(rate >= 8.0, "{rate:.1} frames per second beside the fuzz");
    s.shutdown().await;
}

/// A frame's content, without what says where and how it is shown (pane, branch, live, playing,
/// the comparison).
fn content(f: &Value) -> Value {
    let mut f = f.clone();
    // The suggestion is left out: it depends on when the model's calibration came in.
    for k in ["pane", "branch", "live", "playing", "twin", "suggestion"] {
        f.as_object_mut().unwrap().remove(k);
    }
    f
}

#[tokio::test]
async fn a_branch_at_a_recorded_step_without_intervention_replays_the_episode_frame_for_frame() {
    let s = server().await;
    let (mut c, hello, _) = open(&s).await;
    let session = hello["session"].as_str().unwrap().to_string();
    // The main pane's recorded frames, read from the export (streamed frames may be coalesced).
    let recorded = || async {
        let (head, body) = http_get(s.addr, &format!("/api/sessions/{session}/export.jsonl")).await;
        assert!(head.starts_with("HTTP/1.1 200"), "{head}");
        body.split(|&b| b == b'\n')
            .filter(|l| !l.is_empty())
            .map(|l| serde_json::from_slice::<Value>(l).unwrap())
            .collect::<Vec<_>>()
    };
    episode_on(&mut c, &hello, "hard", 9).await;
    let end = last_frame(&mut c, 30).await;
    let original = recorded().await;
    let last = end["step"].as_u64().unwrap();
    assert_eq!(original.len() as u64, last + 1, "every step recorded");
    for (t, f) in original.iter().enumerate() {
        assert_eq!(
            (f["step"].as_u64(), f["branch"].as_u64()),
            (Some(t as u64), Some(0))
        );
    }
    assert!(last > 12, "a long enough episode ({last} steps)");
    for at in [0, 7, last - 3] {
        c.send(&json!({"type": "switch", "branch": 0, "compare": null}))
            .await
            .unwrap();
        c.recv_type("branches", T).await.unwrap();
        c.send(&json!({"type": "branch", "step": at}))
            .await
            .unwrap();
        let tree = c.recv_type("branches", T).await.unwrap();
        let id = tree["active"].as_u64().unwrap();
        assert_eq!(
            tree["compare"], 0,
            "the branch is compared with where it came from"
        );
        let b = tree["branches"]
            .as_array()
            .unwrap()
            .iter()
            .find(|b| b["id"] == id)
            .unwrap();
        assert_eq!(
            (b["start"].as_u64(), b["parent"].as_u64()),
            (Some(at), Some(0))
        );
        assert_eq!(b["intervention"], "none");
        let ended = last_frame(&mut c, 30).await;
        assert_eq!(
            (ended["branch"].as_u64(), ended["step"].as_u64()),
            (Some(id), Some(last))
        );
        // Every step of the branch is the recorded episode's, bit for bit; before its start,
        // its steps are the episode's own.
        let replayed = recorded().await;
        assert_eq!(replayed.len(), original.len(), "branch at {at}");
        for (t, (f, o)) in replayed.iter().zip(&original).enumerate() {
            let owner = if (t as u64) < at { 0 } else { id };
            assert_eq!(f["branch"], owner, "branch at {at}, step {t}");
            assert_eq!(content(f), content(o), "branch at {at}, step {t}");
        }
    }
    s.shutdown().await;
}

#[tokio::test]
async fn branches_are_listed_switched_deleted_and_capped_and_bad_ones_are_refused_by_field() {
    let s = server().await;
    let (mut c, hello, _) = open(&s).await;
    episode_on(&mut c, &hello, "hard", 4).await;
    for _ in 0..3 {
        step(&mut c).await;
    }
    let err = |m: &Value| {
        (
            m["code"].clone(),
            m["message"].as_str().unwrap().to_string(),
        )
    };
    // A step that was never recorded, an unknown branch, comparing a branch with itself.
    for (bad, code, field) in [
        (json!({"type": "branch", "step": 9}), "out_of_range", "step"),
        (
            json!({"type": "switch", "branch": 5}),
            "out_of_range",
            "branch",
        ),
        (
            json!({"type": "switch", "branch": 0, "compare": 0}),
            "out_of_range",
            "compare",
        ),
        (
            json!({"type": "switch", "branch": 0, "compare": 3}),
            "out_of_range",
            "compare",
        ),
        (
            json!({"type": "delete_branch", "branch": 3}),
            "out_of_range",
            "branch",
        ),
        (
            json!({"type": "delete_branch", "branch": 0}),
            "unsupported",
            "branch",
        ),
    ] {
        c.send(&bad).await.unwrap();
        let (got, message) = err(&c.recv_type("error", T).await.unwrap());
        assert_eq!(got, code, "{bad}: {message}");
        assert!(message.starts_with(field), "{bad}: {message}");
    }
    // Branching from the step on screen after a seek: step 1 of branch 0.
    c.send(&json!({"type": "seek", "step": 1})).await.unwrap();
    main_frame(&mut c).await;
    c.send(&json!({"type": "override", "defender": 0, "concept": "strategy", "value": "right"}))
        .await
        .unwrap();
    c.recv_type("overrides", T).await.unwrap();
    c.send(&json!({"type": "branch"})).await.unwrap();
    let tree = c.recv_type("branches", T).await.unwrap();
    let b = &tree["branches"][1];
    assert_eq!(
        (b["start"].as_u64(), b["step"].as_u64()),
        (Some(1), Some(1))
    );
    assert!(
        b["intervention"]
            .as_str()
            .unwrap()
            .contains("strategy = right"),
        "{b}"
    );
    // Up to the cap, then a refusal naming it.
    let cap = tree["cap"].as_u64().unwrap();
    for _ in 2..cap {
        c.send(&json!({"type": "branch", "step": 0})).await.unwrap();
        c.recv_type("branches", T).await.unwrap();
    }
    c.send(&json!({"type": "branch", "step": 0})).await.unwrap();
    let (code, message) = err(&c.recv_type("error", T).await.unwrap());
    assert_eq!(code, "unsupported");
    assert!(
        message.contains(&format!("at most {cap} branches")),
        "{message}"
    );
    // Each branch keeps its own overrides: one more on branch 1 stays on branch 1.
    c.send(&json!({"type": "switch", "branch": 1}))
        .await
        .unwrap();
    c.recv_type("overrides", T).await.unwrap();
    c.send(&json!({"type": "override", "defender": 1, "concept": "target", "value": 0}))
        .await
        .unwrap();
    c.recv_type("overrides", T).await.unwrap();
    c.send(&json!({"type": "switch", "branch": 0, "compare": 1}))
        .await
        .unwrap();
    let o = c.recv_type("overrides", T).await.unwrap();
    assert_eq!(
        o["overrides"].as_array().unwrap().len(),
        1,
        "branch 0's: {o}"
    );
    let tree = c.recv_type("branches", T).await.unwrap();
    assert_eq!(
        (tree["active"].as_u64(), tree["compare"].as_u64()),
        (Some(0), Some(1))
    );
    c.send(&json!({"type": "switch", "branch": 1}))
        .await
        .unwrap();
    let o = c.recv_type("overrides", T).await.unwrap();
    assert_eq!(
        o["overrides"].as_array().unwrap().len(),
        2,
        "branch 1's: {o}"
    );
    c.recv_type("branches", T).await.unwrap();
    // Deleting a branch deletes the branches started from it; the episode is shown instead.
    c.send(&json!({"type": "delete_branch", "branch": 1}))
        .await
        .unwrap();
    let tree = c.recv_type("branches", T).await.unwrap();
    let ids: Vec<u64> = tree["branches"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["id"].as_u64().unwrap())
        .collect();
    // The cap's branches were each started from the one before, from branch 1 on.
    assert_eq!(ids, vec![0], "branch 1 and the chain started from it");
    assert_eq!(
        tree["active"], 0,
        "deleting the branch on screen shows the episode"
    );
    s.shutdown().await;
}

#[tokio::test]
async fn a_change_made_while_paused_applies_to_the_step_on_screen_and_to_the_next_step() {
    let s = server().await;
    let (mut c, hello, _) = open(&s).await;
    episode_on(&mut c, &hello, "hard", 12).await;
    step(&mut c).await;
    let before = step(&mut c).await;
    c.send(&json!({"type": "override", "defender": 0, "concept": "range", "opponent": 0, "value": true}))
        .await
        .unwrap();
    c.recv_type("overrides", T).await.unwrap();
    let now = main_frame(&mut c).await;
    assert_eq!(now["step"], before["step"], "the same step, at once");
    assert_eq!(now["defenders"][0]["overridden"][0], true, "{now}");
    assert_ne!(
        now["defenders"][0]["probs"], before["defenders"][0]["probs"],
        "the shown distribution uses the override"
    );
    assert_eq!(
        now["defenders"][1]["probs"], before["defenders"][1]["probs"],
        "defender 2 is untouched"
    );
    // The next step runs the actions the re-evaluated step chose.
    let next = step(&mut c).await;
    assert_eq!(next["agents"][0]["action"], now["defenders"][0]["action"]);
    assert_eq!(next["agents"][1]["action"], now["defenders"][1]["action"]);
    // The oracle too, and clearing: each answered with the step on screen again.
    c.send(&json!({"type": "clear_override"})).await.unwrap();
    c.recv_type("overrides", T).await.unwrap();
    let cleared = main_frame(&mut c).await;
    assert_eq!(cleared["step"], next["step"]);
    assert!(cleared["defenders"][0]["overridden"]
        .as_array()
        .unwrap()
        .iter()
        .all(|o| o == false));
    s.shutdown().await;
}

/// Plays the main pane to its end at `speed`; its last frame.
async fn last_frame(c: &mut Client, speed: u32) -> Value {
    c.send(&json!({"type": "control", "action": "play", "speed": speed}))
        .await
        .unwrap();
    c.recv_until(T, |m| {
        m["type"] == "frame" && m["pane"] == "main" && !m["outcome"].is_null()
    })
    .await
    .unwrap()
}

#[tokio::test]
async fn why_did_it_lose_finds_a_correction_whose_branch_wins_and_refuses_what_it_cannot_blame() {
    let s = server_with(|c| c.max_speed = 1000.0).await;
    let (mut c, hello, _) = open(&s).await;
    let hard = "hard-2v2";
    assert!(hello["models"]
        .as_array()
        .unwrap()
        .iter()
        .any(|m| m["name"] == hard));
    // Not ended yet: refused.
    c.send(&json!({"type": "new_episode", "model": hard, "profile": "real", "seed": 1}))
        .await
        .unwrap();
    c.recv_type("frame", T).await.unwrap();
    c.send(&json!({"type": "blame"})).await.unwrap();
    let e = c.recv_type("error", T).await.unwrap();
    assert!(e["message"].as_str().unwrap().contains("not ended"), "{e}");
    // Lost episodes on `real` until one has a rescue.
    let mut found = None;
    for seed in 1..60u64 {
        c.send(&json!({"type": "new_episode", "model": hard, "profile": "real", "seed": seed}))
            .await
            .unwrap();
        c.recv_type("frame", T).await.unwrap();
        let end = last_frame(&mut c, 1000).await;
        if end["outcome"]["defenders_win"] == true {
            c.send(&json!({"type": "blame"})).await.unwrap();
            let e = c.recv_type("error", T).await.unwrap();
            assert!(e["message"].as_str().unwrap().contains("won"), "{e}");
            continue;
        }
        c.send(&json!({"type": "blame"})).await.unwrap();
        let r = c.recv_type("blame_result", T).await.unwrap();
        assert_eq!(r["seed"], seed);
        assert_eq!(r["length"], end["step"]);
        if let Some(first) = r["rescues"].as_array().unwrap().first() {
            found = Some((seed, first.clone(), end));
            break;
        }
        assert!(
            r["longest"].is_object() || r["best_pair"].is_object(),
            "{r}"
        );
    }
    let (seed, rescue, end) = found.expect("a rescued episode among the first lost ones");
    println!("seed {seed} on real is rescued by {}", rescue["correct"]);
    assert_eq!(rescue["outcome"]["defenders_win"], true);
    // Opening the decisive correction's branch: it starts at its first step, beside the
    // original, and wins.
    c.send(&json!({"type": "branch", "corrections": rescue["corrections"]}))
        .await
        .unwrap();
    let tree = c.recv_type("branches", T).await.unwrap();
    let id = tree["active"].clone();
    assert_eq!(tree["compare"], 0, "the original beside it");
    let b = tree["branches"]
        .as_array()
        .unwrap()
        .iter()
        .find(|b| b["id"] == id)
        .unwrap()
        .clone();
    assert_eq!(b["start"], rescue["corrections"][0]["from_step"]);
    assert!(
        b["intervention"].as_str().unwrap().starts_with("correct "),
        "{b}"
    );
    let won = last_frame(&mut c, 1000).await;
    assert_eq!(won["branch"], id);
    assert_eq!(
        won["outcome"]["defenders_win"], true,
        "seed {seed}: {rescue}"
    );
    assert_eq!(won["step"], rescue["length"]);
    assert_eq!(won["twin"]["diverged_at"], rescue["departs_at"]);
    assert_eq!(end["outcome"]["defenders_win"], false);
    // A correction that does not fit is refused naming the field.
    c.send(&json!({"type": "branch", "corrections": [{"defender": 7, "concept": "target", "opponent": null, "from_step": 0, "to_step": 3}]}))
        .await
        .unwrap();
    let e = c.recv_type("error", T).await.unwrap();
    assert!(
        e["message"].as_str().unwrap().starts_with("corrections"),
        "{e}"
    );
    // A model without concepts cannot be blamed.
    let base = hello["models"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["variant"] == "base")
        .unwrap()["name"]
        .clone();
    c.send(&json!({"type": "new_episode", "model": base, "profile": "real", "seed": 3}))
        .await
        .unwrap();
    c.recv_type("frame", T).await.unwrap();
    last_frame(&mut c, 1000).await;
    c.send(&json!({"type": "blame"})).await.unwrap();
    let e = c.recv_type("error", T).await.unwrap();
    assert!(
        e["message"].as_str().unwrap().contains("no concepts"),
        "{e}"
    );
    s.shutdown().await;
}

#[tokio::test]
async fn the_live_suggestion_comes_once_calibrated_and_never_names_a_forced_group() {
    let s = server().await;
    let (mut c, hello, _) = open(&s).await;
    // Calibrating at first, then the live step's suggestion (sent once the model's miss rates
    // on this game are in).
    let model = model_of(&hello, "hard");
    c.send(&json!({"type": "new_episode", "model": model, "seed": 21, "strategy": "left"}))
        .await
        .unwrap();
    let ep = c.recv_type("episode", T).await.unwrap();
    // The frame and the suggestion, in either order (frames and other messages travel apart).
    let (mut first, mut f) = (None, None);
    while first.is_none() || f.is_none() {
        let m = c.recv(T).await.unwrap();
        if m["type"] == "frame" && m["pane"] == "main" {
            first.get_or_insert(m);
        } else if m["type"] == "suggestion" && m["episode"] == ep["episode"] {
            f = Some(m);
        }
    }
    let (first, f) = (first.unwrap(), f.unwrap());
    assert_eq!(
        first["suggestion"]["status"], "calibrating",
        "{}",
        first["suggestion"]
    );
    assert_eq!(
        (&f["episode"], &f["branch"], &f["step"]),
        (&ep["episode"], &json!(0), &json!(0)),
        "the step on screen: {f}"
    );
    assert_eq!(f["suggestion"]["status"], "ready");
    let groups = ep["schema"]["groups"].as_array().unwrap();
    let pick = &f["suggestion"]["pick"];
    let (d, gi) = (
        pick["defender"].as_u64().unwrap() as usize,
        pick["group"].as_u64().unwrap() as usize,
    );
    let g = &groups[gi];
    assert!(d < 2, "{pick}");
    assert_eq!(pick["concept"], g["concept"]);
    assert_eq!(pick["label"], g["label"]);
    let (u, shift, score) = (
        pick["uncertainty"].as_f64().unwrap(),
        pick["shift"].as_f64().unwrap(),
        pick["score"].as_f64().unwrap(),
    );
    assert!(
        (0.0..=1.0).contains(&u) && (0.0..=1.0).contains(&shift),
        "{pick}"
    );
    assert!(score > 0.0 && (score - u * shift).abs() < 1e-9, "{pick}");
    // Force the picked group: answered at once (paused) with a pick elsewhere.
    let value = match g["kind"].as_str().unwrap() {
        "discrete" => g["choices"][0]["value"].clone(),
        _ => json!(0.0),
    };
    c.send(&json!({"type": "override", "defender": d, "concept": g["concept"], "opponent": g["opponent"], "value": value}))
        .await
        .unwrap();
    c.recv_type("overrides", T).await.unwrap();
    let forced = main_frame(&mut c).await;
    assert_eq!(forced["step"], 0);
    let again = &forced["suggestion"]["pick"];
    assert_eq!(forced["suggestion"]["status"], "ready");
    assert!(
        again.is_null()
            || (&again["defender"], &again["group"]) != (&pick["defender"], &pick["group"]),
        "a forced group is not suggested: {again}"
    );
    // The twin pane and a model without concepts carry none.
    c.send(&json!({"type": "fork"})).await.unwrap();
    step(&mut c).await;
    let twin = twin_frame(&mut c).await;
    assert!(twin["suggestion"].is_null(), "{}", twin["suggestion"]);
    c.send(&json!({"type": "unfork"})).await.unwrap();
    c.recv_type("unforked", T).await.unwrap();
    episode_on(&mut c, &hello, "base", 21).await;
    let base = step(&mut c).await;
    assert!(base["suggestion"].is_null(), "{}", base["suggestion"]);
    s.shutdown().await;
}

#[tokio::test]
async fn a_model_trained_in_pytorch_is_served_after_import_and_takes_interventions() {
    // The best checkpoint of a `python -m intervene.train_mappo` run (hard 2v2, seed 1, 6M
    // samples; docs/results/python-trainer), as the trainer wrote it: an export folder.
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let export = root.join("tests/fixtures/models/torch-hard-2v2-export");
    let dir = std::env::temp_dir().join(format!("intervene-ws-torch-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let said = intervene_policy::export::import(&export, &dir.join("torch-hard-2v2")).unwrap();
    assert!(said.contains("imported 25 tensors"), "{said}");
    let s = server_with(|c| {
        c.models_dir = dir.clone();
        c.max_speed = 1000.0;
    })
    .await;
    let (mut c, hello, _) = open(&s).await;
    let m = hello["models"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == "torch-hard-2v2")
        .unwrap_or_else(|| panic!("served: {}", hello["models"]))
        .clone();
    assert_eq!(
        (m["variant"].as_str(), m["trained"].as_bool()),
        (Some("hard"), Some(true))
    );
    c.send(
        &json!({"type": "new_episode", "model": "torch-hard-2v2", "seed": 4, "strategy": "left"}),
    )
    .await
    .unwrap();
    let ep = c.recv_type("episode", T).await.unwrap();
    main_frame(&mut c).await;
    // Force defender 1's Range of opponent 1 in range: the step on screen is taken again with it.
    c.send(&json!({"type": "override", "defender": 0, "concept": "range", "opponent": 0, "value": true}))
        .await
        .unwrap();
    c.recv_type("overrides", T).await.unwrap();
    let f = main_frame(&mut c).await;
    let g = group(&ep, "range", Some(0));
    assert_eq!(
        nodes(&f, 0, "applied", g),
        vec![0.0, 1.0],
        "applied: in range"
    );
    assert!(f["defenders"][0]["overridden"][g["offset"].as_u64().unwrap() as usize] == true);
    assert!(
        !f["defenders"][0]["probs_plain"].is_null(),
        "a forced step shows the plain distribution too"
    );
    // And it plays: the episode goes on to its end under the override.
    let last = last_frame(&mut c, 1000).await;
    assert!(
        last["outcome"]["outcome"].is_string(),
        "{}",
        last["outcome"]
    );
    s.shutdown().await;
    let _ = std::fs::remove_dir_all(&dir);
}
