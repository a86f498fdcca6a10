//! The protocol's one definition against its shared fixtures (`tests/fixtures/protocol/`) and its
//! committed JSON Schema (`docs/protocol.schema.json`). `tests/browser/protocol.test.mjs` checks
//! the same files from the JavaScript side, so both sides agree through them.
//!
//! - Every client fixture parses; every invalid one is refused as `bad_message`.
//! - The server fixtures are real messages of a real session on the shipped hard and base 2v2
//!   models (fixed seeds), and the committed schema is [`protocol::json_schema`]. Both must match
//!   what the code produces now; after a deliberate protocol change, regenerate them with
//!   `INTERVENE_BLESS=1 cargo test --release --workspace --test protocol_fixtures`.

use intervene_dashboard::models::load_models;
use intervene_dashboard::protocol::{self, ErrorCode, Limits, Request, ServerMessage};
use intervene_dashboard::session::{Session, SessionLimits};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::Arc;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn fixtures(dir: &str) -> Vec<(String, String)> {
    let dir = root().join("tests/fixtures/protocol").join(dir);
    let mut out: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .map(|p| {
            let name = p.file_stem().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read_to_string(&p).unwrap())
        })
        .collect();
    out.sort();
    assert!(!out.is_empty(), "no fixtures in {}", dir.display());
    out
}

fn blessing() -> bool {
    std::env::var_os("INTERVENE_BLESS").is_some()
}

/// Compares `actual` with the committed file, or rewrites it when blessing.
fn check_golden(path: &Path, actual: &str) {
    if blessing() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, actual).unwrap();
        return;
    }
    let committed = std::fs::read_to_string(path).unwrap_or_default();
    assert!(
        committed == actual,
        "{} is not what the code produces now; if the protocol changed on purpose, regenerate \
         it with INTERVENE_BLESS=1 cargo test --release --workspace --test protocol_fixtures",
        path.display()
    );
}

#[test]
fn every_client_fixture_parses_and_every_invalid_one_is_refused() {
    for (name, text) in fixtures("client") {
        protocol::parse_client(&text, 4096).unwrap_or_else(|e| panic!("{name}: {e:?}"));
    }
    for (name, text) in fixtures("client-invalid") {
        match protocol::parse_client(&text, 4096) {
            Err(ServerMessage::Error { code, message }) => {
                assert_eq!(code, ErrorCode::BadMessage, "{name}: {message}");
            }
            other => panic!("{name} was accepted: {other:?}"),
        }
    }
}

#[test]
fn the_committed_json_schema_is_the_one_the_types_give() {
    let schema = protocol::json_schema();
    let defs = &schema["$defs"];
    for def in [
        "ClientMessage",
        "ServerMessage",
        "ConceptSchema",
        "ConceptValue",
    ] {
        assert!(defs.get(def).is_some(), "the schema defines {def}");
    }
    let text = serde_json::to_string_pretty(&schema).unwrap() + "\n";
    check_golden(&root().join("docs/protocol.schema.json"), &text);
}

#[test]
fn the_server_fixtures_are_what_a_real_session_sends() {
    let device = intervene_policy::device::cpu();
    let models: Vec<_> = load_models(&root().join("assets/models"), &device)
        .unwrap()
        .into_iter()
        .filter(|m| m.name == "hard-2v2" || m.name == "base-2v2")
        .collect();
    assert_eq!(models.len(), 2, "the shipped hard-2v2 and base-2v2");
    let models = Arc::new(models);
    let limits = SessionLimits {
        max_batch_episodes: 100,
        max_speed: 30.0,
    };
    let mut s = Session::new("fixture".into(), models, device.clone(), limits, 7);
    let msg = |text: &str| -> Request { protocol::parse_client(text, 4096).unwrap() };
    let mut sent: Vec<(&str, ServerMessage)> = Vec::new();
    sent.push((
        "hello",
        s.hello(Limits {
            max_message_bytes: 4096,
            max_messages_per_second: 20.0,
            max_batch_episodes: 100,
            max_speed: 30.0,
            max_branches: intervene_dashboard::session::MAX_BRANCHES,
        }),
    ));
    let reply = |s: &mut Session, text: &str| s.handle(msg(text));
    let r = reply(
        &mut s,
        r#"{"type":"new_episode","model":"hard-2v2","strategy":"left","seed":3}"#,
    );
    let kinds = ["episode", "overrides", "branches", "frame"];
    for (kind, m) in kinds.iter().zip(r.messages) {
        sent.push((kind, m));
    }
    // The live suggestion: `calibrating` in the frame above, then, once the model's miss rates
    // on the game are in (the WebSocket task runs this job off the session), the rule's pick.
    let job = s
        .calibration_job()
        .expect("hard-2v2 on this game is not calibrated yet");
    let (model, key) = (job.of().0.to_string(), job.of().1.clone());
    job.run(&device);
    assert!(s.calibration_job().is_none(), "calibrated once");
    sent.push((
        "suggestion",
        s.calibrated(&model, &key)
            .expect("the live step's suggestion"),
    ));
    let r = reply(
        &mut s,
        r#"{"type":"override","defender":0,"concept":"range","opponent":1,"value":true}"#,
    );
    sent.push(("overrides-range", r.messages.into_iter().next().unwrap()));
    let r = reply(&mut s, r#"{"type":"oracle","concepts":["target"]}"#);
    sent.push(("overrides-oracle", r.messages.into_iter().next().unwrap()));
    let r = reply(&mut s, r#"{"type":"control","action":"step"}"#);
    sent.push(("frame-forced", r.messages.into_iter().last().unwrap()));
    let r = reply(
        &mut s,
        r#"{"type":"preview","defender":0,"concept":"range","opponent":1}"#,
    );
    sent.push(("preview-range", r.messages.into_iter().next().unwrap()));
    // A value out of its bounds is refused at the boundary, as the WebSocket task sends it.
    let refused = protocol::parse_client(
        r#"{"type":"override","defender":0,"concept":"position","opponent":0,"value":3}"#,
        4096,
    )
    .expect_err("a position of 3 is out of [-1, 1]");
    sent.push(("error-out-of-range", refused));
    let r = reply(&mut s, r#"{"type":"fork"}"#);
    sent.push(("forked", r.messages.into_iter().next().unwrap()));
    let r = reply(&mut s, r#"{"type":"control","action":"step"}"#);
    let twin_frame = r
        .messages
        .into_iter()
        .find(|m| matches!(m, ServerMessage::Frame(f) if f.pane == protocol::Pane::Twin))
        .expect("a twin frame");
    sent.push(("frame-twin", twin_frame));
    let r = reply(&mut s, r#"{"type":"unfork"}"#);
    let unforked = r
        .messages
        .into_iter()
        .find(|m| matches!(m, ServerMessage::Unforked {}))
        .expect("unforked");
    sent.push(("unforked", unforked));
    // A branch at step 1 under the overrides in force: the tree, then its first frame.
    let r = reply(&mut s, r#"{"type":"branch","step":1}"#);
    let mut m = r.messages.into_iter();
    sent.push(("branches-after-branch", m.next().unwrap()));
    sent.push(("frame-branch", m.next().unwrap()));
    let r = reply(&mut s, r#"{"type":"branch","step":40}"#);
    sent.push(("error-branch-step", r.messages.into_iter().next().unwrap()));
    let r = reply(&mut s, r#"{"type":"batch","episodes":4,"seed":11}"#);
    sent.push(("batch-progress", r.messages.into_iter().next().unwrap()));
    let job = r.batch.expect("a batch job");
    let result = job.run(&device, &mut |_, _| {}, &|| false).unwrap();
    sent.push(("batch-result", ServerMessage::BatchResult(result)));
    let r = reply(
        &mut s,
        r#"{"type":"new_episode","model":"base-2v2","seed":5}"#,
    );
    sent.push(("episode-base", r.messages.into_iter().next().unwrap()));
    let r = reply(&mut s, r#"{"type":"oracle","concepts":["range"]}"#);
    sent.push(("error-unsupported", r.messages.into_iter().next().unwrap()));
    // "Why did it lose?" on a lost episode on `real`, played without any intervention
    // (the base episode above left none in force).
    reply(
        &mut s,
        r#"{"type":"new_episode","model":"hard-2v2","profile":"real","seed":1}"#,
    );
    while !s.finished() {
        reply(&mut s, r#"{"type":"control","action":"step"}"#);
    }
    let job = reply(&mut s, r#"{"type":"blame"}"#)
        .blame
        .expect("the episode is lost: a blame job");
    sent.push((
        "blame-result",
        ServerMessage::BlameResult(job.run(&device).unwrap()),
    ));

    let dir = root().join("tests/fixtures/protocol/server");
    if blessing() {
        let _ = std::fs::remove_dir_all(&dir);
    }
    let mut names = Vec::new();
    for (name, m) in &sent {
        let value: Value = serde_json::to_value(m).unwrap();
        let kind = value["type"].as_str().unwrap().to_string();
        assert!(
            name.starts_with(kind.split('_').next().unwrap()),
            "{name} is a {kind}"
        );
        let text = serde_json::to_string_pretty(&value).unwrap() + "\n";
        check_golden(&dir.join(format!("{name}.json")), &text);
        names.push(name.to_string());
    }
    names.sort();
    let committed: Vec<String> = fixtures("server").into_iter().map(|(n, _)| n).collect();
    assert_eq!(committed, names, "no stale server fixtures");
}
