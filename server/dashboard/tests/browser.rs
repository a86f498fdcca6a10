//! The dashboard in a real browser: headless Chromium (Debian's package) driven by Playwright
//! (`tests/browser/e2e.mjs`, playwright-core from `tests/browser/package-lock.json`), against a
//! server on an ephemeral port. `.ci/run` installs Chromium and the npm package first.
//! The screenshot is written to `target/e2e/dashboard.png`. The researcher's view
//! (`tests/browser/e2e-researcher.mjs`: roster, previews, the plain distribution, stale batches,
//! the URL, accessibility) runs against its own server, and the JavaScript protocol and UI unit
//! tests against the shared fixtures and the generated schema, here too.

use intervene_dashboard::{start, ServerConfig};
use std::path::PathBuf;
use std::process::Command;

/// Runs `script` (in `tests/browser`) with node against a server on an ephemeral port, with
/// `envs` set; the script's output when it fails.
async fn run_in_chromium(script: &'static str, envs: Vec<(&'static str, PathBuf)>) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let browser_dir = root.join("tests/browser");
    assert!(
        browser_dir.join("node_modules/playwright-core").exists(),
        "playwright-core is not installed: run `npm ci` in tests/browser (as .ci/run does)"
    );
    let mut cfg = ServerConfig::new();
    cfg.addr = "127.0.0.1:0".parse().unwrap();
    let server = start(cfg).await.unwrap();
    let url = format!("http://{}", server.addr);
    let out = tokio::task::spawn_blocking(move || {
        Command::new("node")
            .arg(script)
            .current_dir(&browser_dir)
            .env("INTERVENE_URL", url)
            .envs(envs)
            .output()
            .expect("node runs")
    })
    .await
    .unwrap();
    server.shutdown().await;
    let log = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{script} failed:\n{log}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_loads_renders_frames_applies_a_click_override_and_forks() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let shot = root.join("target/e2e/dashboard.png");
    std::fs::create_dir_all(shot.parent().unwrap()).unwrap();
    run_in_chromium("e2e.mjs", vec![("SCREENSHOT", shot.clone())]).await;
    assert!(shot.exists(), "screenshot written");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_researchers_view_works_in_a_real_browser() {
    run_in_chromium("e2e-researcher.mjs", Vec::new()).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lost_episode_asked_why_opens_the_decisive_branch_and_it_wins_in_a_real_browser() {
    run_in_chromium("e2e-blame.mjs", Vec::new()).await;
}

#[test]
fn the_javascript_protocol_agrees_with_the_shared_fixtures_and_schema() {
    // `web/js/protocol.js` against `tests/fixtures/protocol/` and `docs/protocol.schema.json`,
    // which `protocol_fixtures.rs` checks against the Rust types (node's own test runner).
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/browser");
    let out = Command::new("node")
        .args(["--test", "protocol.test.mjs", "ui.test.mjs"])
        .current_dir(&dir)
        .output()
        .expect("node runs");
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}
