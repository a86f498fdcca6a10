//! The HTTP and WebSocket server (axum + tokio): the UI's static files, one WebSocket session per
//! browser tab, exports, health and statistics.
//!
//! Each session is one task: it reads client messages (size-limited, rate-limited, validated),
//! ticks playback at the chosen speed, and runs every step of the game and the model on tokio's
//! blocking pool, off the async runtime. A writer task sends to the socket: replies through a
//! bounded queue (dropped when full), frames through a `watch` slot that keeps only the newest, so
//! a slow or vanished client never stalls the others nor grows memory.
//!
//! Security: binds 127.0.0.1 unless told otherwise; binding elsewhere needs `public` and a token;
//! `/ws` and `/api/*` then need `?token=`; WebSocket upgrades must come from the server's own
//! origin (or carry no Origin header, as non-browser clients do).

use crate::models::Model;
use crate::protocol::{error, parse_client, ErrorCode, Limits, ServerMessage};
use crate::rerun_log::{episode_rrd, RerunLog, RerunTarget};
use crate::session::{Session, SessionLimits};
use anyhow::{bail, Context, Result};
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path as UrlPath, Query, State};
use axum::http::{header, HeaderMap, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use burn::tensor::Device;
use futures_util::{SinkExt, StreamExt};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};

/// Everything the server is configured with.
#[derive(Clone, Debug)]
pub struct ServerConfig {
    /// Address to bind.
    pub addr: SocketAddr,
    /// Allow binding beyond loopback (requires `token`).
    pub public: bool,
    /// Access token for `/ws` and `/api/*`.
    pub token: Option<String>,
    /// Extra origins allowed to open WebSockets (such as `http://localhost:5173`).
    pub allowed_origins: Vec<String>,
    /// Folder of the UI's static files.
    pub web_dir: PathBuf,
    /// Folder of model checkpoints.
    pub models_dir: PathBuf,
    /// Most concurrent sessions.
    pub max_sessions: usize,
    /// Largest client message answered normally (bigger ones get `too_large`).
    pub max_message_bytes: usize,
    /// Client messages per second per session (bursts of twice this).
    pub max_messages_per_second: f64,
    /// Largest batch comparison.
    pub max_batch_episodes: u64,
    /// Fastest playback, steps per second.
    pub max_speed: f64,
    /// Stream sessions to Rerun.
    pub rerun: Option<RerunTarget>,
}

impl ServerConfig {
    /// Defaults: 127.0.0.1:8080, the source tree's `web/` and `assets/models/`.
    pub fn new() -> Self {
        let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
        Self {
            addr: SocketAddr::from(([127, 0, 0, 1], 8080)),
            public: false,
            token: None,
            allowed_origins: Vec::new(),
            web_dir: root.join("web"),
            models_dir: root.join("assets/models"),
            max_sessions: 256,
            max_message_bytes: 16 * 1024,
            max_messages_per_second: 30.0,
            max_batch_episodes: 500,
            max_speed: 30.0,
            rerun: None,
        }
    }

    /// Refuses unsafe or meaningless settings.
    pub fn validate(&self) -> Result<()> {
        if !self.addr.ip().is_loopback() && !self.public {
            bail!("binding to {} exposes the dashboard beyond this machine: pass --public together with --token", self.addr.ip());
        }
        if self.public && self.token.as_deref().is_none_or(|t| t.len() < 16) {
            bail!("--public needs --token with at least 16 characters");
        }
        if self.max_sessions == 0
            || self.max_message_bytes < 256
            || self.max_messages_per_second <= 0.0
            || self.max_speed <= 0.0
        {
            bail!("session limits must be positive (and messages at least 256 bytes)");
        }
        Ok(())
    }
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self::new()
    }
}

/// Counters for the load benchmark and `/api/stats`.
#[derive(Default)]
pub struct Stats {
    /// Ticks run (one step of every pane of a session).
    pub ticks: AtomicU64,
    /// Nanoseconds spent in ticks: game step + inference + frame building and encoding.
    pub tick_nanos: AtomicU64,
    /// Replies dropped because a client's queue was full.
    pub dropped: AtomicU64,
    /// Sessions opened.
    pub sessions_opened: AtomicU64,
}

/// State shared by every request.
pub struct AppState {
    config: ServerConfig,
    models: Arc<Vec<Model>>,
    device: Device,
    sessions: Mutex<HashMap<String, Arc<Mutex<Session>>>>,
    rerun: Option<RerunLog>,
    shutdown: watch::Receiver<bool>,
    /// Counters.
    pub stats: Stats,
    id_counter: AtomicU64,
}

/// A server running in the background (for tests and benchmarks).
pub struct RunningServer {
    /// The bound address.
    pub addr: SocketAddr,
    /// Shared state (statistics).
    pub state: Arc<AppState>,
    stop: watch::Sender<bool>,
    task: tokio::task::JoinHandle<()>,
}

impl RunningServer {
    /// Stops accepting, closes every session, and waits.
    pub async fn shutdown(self) {
        let _ = self.stop.send(true);
        let _ = self.task.await;
        if let Some(r) = &self.state.rerun {
            r.close();
        }
    }
}

/// Loads the models, binds, and serves in the background.
pub async fn start(config: ServerConfig) -> Result<RunningServer> {
    config.validate()?;
    let device = intervene_policy::device::cpu();
    let models = Arc::new(crate::models::load_models(&config.models_dir, &device)?);
    let rerun = config.rerun.as_ref().map(RerunLog::open).transpose()?;
    let listener = tokio::net::TcpListener::bind(config.addr)
        .await
        .with_context(|| format!("binding {}", config.addr))?;
    let addr = listener.local_addr()?;
    let (stop, shutdown) = watch::channel(false);
    let state = Arc::new(AppState {
        config,
        models,
        device,
        sessions: Mutex::new(HashMap::new()),
        rerun,
        shutdown: shutdown.clone(),
        stats: Stats::default(),
        id_counter: AtomicU64::new(0),
    });
    let app = app(state.clone());
    let mut stopped = shutdown;
    let task = tokio::spawn(async move {
        let graceful = async move {
            while !*stopped.borrow() {
                if stopped.changed().await.is_err() {
                    break;
                }
            }
        };
        if let Err(e) = axum::serve(listener, app)
            .with_graceful_shutdown(graceful)
            .await
        {
            eprintln!("server error: {e}");
        }
    });
    Ok(RunningServer {
        addr,
        state,
        stop,
        task,
    })
}

/// The routes.
pub fn app(state: Arc<AppState>) -> Router {
    Router::new()
        .route("/ws", get(ws_handler))
        .route("/api/health", get(|| async { "ok" }))
        .route("/api/stats", get(stats_handler))
        .route("/api/sessions/{id}/{file}", get(export_handler))
        .fallback(get(static_handler))
        .with_state(state)
}

fn token_ok(state: &AppState, query: &HashMap<String, String>) -> bool {
    match &state.config.token {
        None => true,
        Some(t) => query.get("token").is_some_and(|q| {
            q.len() == t.len()
                && q.bytes()
                    .zip(t.bytes())
                    .fold(0u8, |acc, (a, b)| acc | (a ^ b))
                    == 0
        }),
    }
}

fn origin_ok(state: &AppState, headers: &HeaderMap) -> bool {
    let Some(origin) = headers.get(header::ORIGIN).and_then(|o| o.to_str().ok()) else {
        return true;
    };
    if state.config.allowed_origins.iter().any(|a| a == origin) {
        return true;
    }
    let host = headers
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .unwrap_or("");
    let origin_host = origin.split_once("://").map_or("", |(_, rest)| rest);
    !host.is_empty() && origin_host == host
}

async fn ws_handler(
    ws: WebSocketUpgrade,
    State(state): State<Arc<AppState>>,
    Query(query): Query<HashMap<String, String>>,
    headers: HeaderMap,
) -> Response {
    if !token_ok(&state, &query) {
        return (StatusCode::UNAUTHORIZED, "missing or wrong token").into_response();
    }
    if !origin_ok(&state, &headers) {
        return (
            StatusCode::FORBIDDEN,
            "WebSocket connections are accepted from this server's own origin only",
        )
            .into_response();
    }
    if state.sessions.lock().expect("sessions lock").len() >= state.config.max_sessions {
        return (
            StatusCode::SERVICE_UNAVAILABLE,
            "too many sessions; try again later",
        )
            .into_response();
    }
    // Messages beyond the protocol limit but under this hard cap get a `too_large` answer; bigger
    // ones end the connection.
    ws.max_message_size(state.config.max_message_bytes.max(1 << 20))
        .on_upgrade(move |socket| run_session(socket, state))
}

async fn stats_handler(
    State(state): State<Arc<AppState>>,
    Query(query): Query<HashMap<String, String>>,
) -> Response {
    if !token_ok(&state, &query) {
        return (StatusCode::UNAUTHORIZED, "missing or wrong token").into_response();
    }
    let s = &state.stats;
    let body = serde_json::json!({
        "sessions": state.sessions.lock().expect("sessions lock").len(),
        "sessions_opened": s.sessions_opened.load(Ordering::Relaxed),
        "ticks": s.ticks.load(Ordering::Relaxed),
        "tick_nanos": s.tick_nanos.load(Ordering::Relaxed),
        "dropped": s.dropped.load(Ordering::Relaxed),
    });
    (
        [(header::CONTENT_TYPE, "application/json")],
        body.to_string(),
    )
        .into_response()
}

async fn export_handler(
    State(state): State<Arc<AppState>>,
    UrlPath((id, file)): UrlPath<(String, String)>,
    Query(query): Query<HashMap<String, String>>,
) -> Response {
    if !token_ok(&state, &query) {
        return (StatusCode::UNAUTHORIZED, "missing or wrong token").into_response();
    }
    let Some(session) = state
        .sessions
        .lock()
        .expect("sessions lock")
        .get(&id)
        .cloned()
    else {
        return (StatusCode::NOT_FOUND, "no such session").into_response();
    };
    let result = tokio::task::spawn_blocking(move || -> Result<(Vec<u8>, &'static str, String)> {
        let s = session.lock().expect("session lock");
        let seed = s.seed();
        match file.as_str() {
            "export.jsonl" => {
                let mut out = String::new();
                for f in s.history() {
                    out.push_str(&serde_json::to_string(&ServerMessage::Frame(Box::new(
                        f.clone(),
                    )))?);
                    out.push('\n');
                }
                Ok((
                    out.into_bytes(),
                    "application/x-ndjson",
                    format!("episode-{seed}.jsonl"),
                ))
            }
            "export.rrd" => {
                let ServerMessage::Episode(info) = s.episode_info() else {
                    unreachable!("an episode message")
                };
                let actions: Vec<String> = intervene_sim::Action::ALL
                    .iter()
                    .map(|a| a.name().to_string())
                    .collect();
                Ok((
                    episode_rrd(&info, s.history(), &actions)?,
                    "application/octet-stream",
                    format!("episode-{seed}.rrd"),
                ))
            }
            _ => bail!("unknown export `{file}` (export.jsonl or export.rrd)"),
        }
    })
    .await;
    match result {
        Ok(Ok((bytes, mime, name))) => (
            [
                (header::CONTENT_TYPE, mime.to_string()),
                (
                    header::CONTENT_DISPOSITION,
                    format!("attachment; filename=\"{name}\""),
                ),
            ],
            bytes,
        )
            .into_response(),
        Ok(Err(e)) => (StatusCode::BAD_REQUEST, e.to_string()).into_response(),
        Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response(),
    }
}

async fn static_handler(State(state): State<Arc<AppState>>, uri: Uri) -> Response {
    let path = uri.path().trim_start_matches('/');
    let path = if path.is_empty() { "index.html" } else { path };
    if path
        .split('/')
        .any(|part| part == ".." || part.starts_with('.'))
    {
        return (StatusCode::NOT_FOUND, "not found").into_response();
    }
    let file = state.config.web_dir.join(path);
    let mime = match file.extension().and_then(|e| e.to_str()) {
        Some("html") => "text/html; charset=utf-8",
        Some("css") => "text/css; charset=utf-8",
        Some("js" | "mjs") => "text/javascript; charset=utf-8",
        Some("svg") => "image/svg+xml",
        Some("png") => "image/png",
        Some("json") => "application/json",
        _ => "application/octet-stream",
    };
    match tokio::fs::read(&file).await {
        Ok(bytes) => (
            [
                (header::CONTENT_TYPE, mime),
                (header::CACHE_CONTROL, "no-cache"),
            ],
            bytes,
        )
            .into_response(),
        Err(_) => (StatusCode::NOT_FOUND, "not found").into_response(),
    }
}

/// Per-session message budget: a token bucket.
struct Bucket {
    tokens: f64,
    capacity: f64,
    rate: f64,
    last: Instant,
}

impl Bucket {
    fn new(rate: f64) -> Self {
        Self {
            tokens: 2.0 * rate,
            capacity: 2.0 * rate,
            rate,
            last: Instant::now(),
        }
    }
    fn take(&mut self) -> bool {
        let now = Instant::now();
        self.tokens =
            (self.tokens + (now - self.last).as_secs_f64() * self.rate).min(self.capacity);
        self.last = now;
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// Sends a session's episode starts, main-pane live frames and override changes to Rerun.
fn log_to_rerun(r: &RerunLog, prefix: &str, session: &Session, messages: &[ServerMessage]) {
    let actions: Vec<String> = intervene_sim::Action::ALL
        .iter()
        .map(|a| a.name().to_string())
        .collect();
    for m in messages {
        match m {
            ServerMessage::Episode(info) => r.episode(prefix, info),
            ServerMessage::Frame(f) if f.pane == crate::protocol::Pane::Main && f.live => {
                r.frame(prefix, f, session.schema(), &actions)
            }
            ServerMessage::Overrides(o) => r.overrides(prefix, o),
            _ => {}
        }
    }
}

fn encode(m: &ServerMessage) -> String {
    serde_json::to_string(m).expect("server messages serialise")
}

fn new_id(state: &AppState) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let n = state.id_counter.fetch_add(1, Ordering::Relaxed);
    format!(
        "{:016x}",
        intervene_sim::rng::derive_seed(nanos ^ (std::process::id() as u64) << 32, n)
    )
}

fn period(speed: f64) -> Duration {
    Duration::from_secs_f64(1.0 / speed.max(1e-3))
}

async fn run_session(socket: WebSocket, state: Arc<AppState>) {
    let id = new_id(&state);
    let limits = SessionLimits {
        max_batch_episodes: state.config.max_batch_episodes,
        max_speed: state.config.max_speed,
    };
    let seed = intervene_sim::rng::derive_seed(u64::from_str_radix(&id, 16).unwrap_or(0), 1);
    let (models, device) = (state.models.clone(), state.device.clone());
    let made = tokio::task::spawn_blocking({
        let id = id.clone();
        move || Session::new(id, models, device, limits, seed)
    })
    .await;
    let Ok(session) = made else { return };
    let session = Arc::new(Mutex::new(session));
    state
        .sessions
        .lock()
        .expect("sessions lock")
        .insert(id.clone(), session.clone());
    state.stats.sessions_opened.fetch_add(1, Ordering::Relaxed);

    let (mut sink, mut stream) = socket.split();
    let (ctl_tx, mut ctl_rx) = mpsc::channel::<String>(256);
    let (frame_tx, mut frame_rx) = watch::channel::<Arc<Vec<String>>>(Arc::new(Vec::new()));
    let writer = tokio::spawn(async move {
        loop {
            tokio::select! {
                biased;
                m = ctl_rx.recv() => match m {
                    Some(text) => if sink.send(Message::Text(text.into())).await.is_err() { break },
                    None => break,
                },
                changed = frame_rx.changed() => {
                    if changed.is_err() { break }
                    let frames = frame_rx.borrow_and_update().clone();
                    for f in frames.iter() {
                        if sink.send(Message::Text(f.clone().into())).await.is_err() { return }
                    }
                }
            }
        }
        let _ = sink.close().await;
    });
    let send = |m: &ServerMessage| {
        if ctl_tx.try_send(encode(m)).is_err() {
            state.stats.dropped.fetch_add(1, Ordering::Relaxed);
        }
    };
    let limits_msg = Limits {
        max_message_bytes: state.config.max_message_bytes,
        max_messages_per_second: state.config.max_messages_per_second,
        max_batch_episodes: state.config.max_batch_episodes,
        max_speed: state.config.max_speed,
    };
    let prefix = format!("sessions/{id}");
    {
        let s = session.lock().expect("session lock");
        send(&s.hello(limits_msg));
        let opening = s.opening();
        if let Some(r) = &state.rerun {
            log_to_rerun(r, &prefix, &s, &opening);
        }
        opening.iter().for_each(&send);
    }

    let mut bucket = Bucket::new(state.config.max_messages_per_second);
    let mut speed = session.lock().expect("session lock").speed;
    let mut ticker = tokio::time::interval(period(speed));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut shutdown = state.shutdown.clone();
    let cancel_batch = Arc::new(AtomicBool::new(false));
    let batch_running = Arc::new(AtomicBool::new(false));
    loop {
        let playing = session.lock().expect("session lock").playing;
        tokio::select! {
            msg = stream.next() => {
                let text = match msg {
                    Some(Ok(Message::Text(t))) => t,
                    Some(Ok(Message::Binary(_))) => { send(&error(ErrorCode::BadMessage, "binary messages are not part of the protocol; send JSON text")); continue }
                    Some(Ok(Message::Ping(_) | Message::Pong(_))) => continue,
                    Some(Ok(Message::Close(_))) | Some(Err(_)) | None => break,
                };
                if !bucket.take() {
                    send(&error(ErrorCode::RateLimited, format!("more than {} messages per second; slow down", state.config.max_messages_per_second)));
                    continue;
                }
                let msg = match parse_client(text.as_str(), state.config.max_message_bytes) {
                    Ok(m) => m,
                    Err(e) => { send(&e); continue }
                };
                if matches!(msg, crate::protocol::ClientMessage::Batch { .. }) && batch_running.load(Ordering::SeqCst) {
                    send(&error(ErrorCode::Busy, "a batch comparison is already running"));
                    continue;
                }
                let s2 = session.clone();
                let st = state.clone();
                let prefix2 = prefix.clone();
                let Ok((reply, new_speed)) = tokio::task::spawn_blocking(move || {
                    let mut s = s2.lock().expect("session lock");
                    let reply = s.handle(msg);
                    if let Some(r) = &st.rerun {
                        log_to_rerun(r, &prefix2, &s, &reply.messages);
                    }
                    (reply, s.speed)
                }).await else { break };
                reply.messages.iter().for_each(&send);
                if new_speed != speed {
                    speed = new_speed;
                    ticker = tokio::time::interval(period(speed));
                    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                }
                if let Some(job) = reply.batch {
                    batch_running.store(true, Ordering::SeqCst);
                    let (tx, device, cancel, running) = (ctl_tx.clone(), state.device.clone(), cancel_batch.clone(), batch_running.clone());
                    tokio::task::spawn_blocking(move || {
                        let mut last = Instant::now();
                        let result = job.run(&device, &mut |done, total| {
                            if last.elapsed() > Duration::from_millis(200) || done == total {
                                last = Instant::now();
                                let _ = tx.try_send(encode(&ServerMessage::BatchProgress { done, total }));
                            }
                        }, &|| cancel.load(Ordering::SeqCst));
                        if let Some(r) = result {
                            let _ = tx.blocking_send(encode(&ServerMessage::BatchResult(r)));
                        }
                        running.store(false, Ordering::SeqCst);
                    });
                }
            }
            _ = ticker.tick(), if playing => {
                let s2 = session.clone();
                let st = state.clone();
                let prefix2 = prefix.clone();
                let Ok((frames, others)) = tokio::task::spawn_blocking(move || {
                    let t0 = Instant::now();
                    let mut s = s2.lock().expect("session lock");
                    let messages = s.tick();
                    let mut frames = Vec::new();
                    let mut others = Vec::new();
                    for m in &messages {
                        match m {
                            ServerMessage::Frame(_) => frames.push(encode(m)),
                            _ => others.push(encode(m)),
                        }
                    }
                    st.stats.tick_nanos.fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
                    st.stats.ticks.fetch_add(1, Ordering::Relaxed);
                    if let Some(r) = &st.rerun {
                        log_to_rerun(r, &prefix2, &s, &messages);
                    }
                    (frames, others)
                }).await else { break };
                others.into_iter().for_each(|o| { if ctl_tx.try_send(o).is_err() { state.stats.dropped.fetch_add(1, Ordering::Relaxed); } });
                if !frames.is_empty() {
                    let _ = frame_tx.send(Arc::new(frames));
                }
            }
            _ = shutdown.changed() => break,
        }
    }
    cancel_batch.store(true, Ordering::SeqCst);
    state.sessions.lock().expect("sessions lock").remove(&id);
    drop(ctl_tx);
    drop(frame_tx);
    let _ = writer.await;
}
