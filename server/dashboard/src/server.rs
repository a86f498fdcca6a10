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
//! `/ws` and `/api/*` then need `?token=`. Against DNS rebinding, `/ws` and `/api/*` answer only
//! requests whose `Host` names this server: a loopback name (`localhost`, `127.0.0.1`, `[::1]`),
//! the bound address (any IP literal when bound to all interfaces: a rebinding page always has a
//! DNS name), or a name given with `allowed_hosts` (`--allow-host`). An `Origin` header, where a
//! browser sends one, must be an `allowed_origins` entry or be http(s) and name the same host and
//! port as `Host` (non-browser clients send none). Anything else gets 403.
//!
//! Reliability: a session slot is reserved at upgrade (a semaphore permit the session task holds
//! to its end), so `max_sessions` holds under a burst. The server pings every `ping_interval`; a
//! client that sends nothing, not even a pong, for `idle_timeout` is closed, and so is one that
//! does not take a message within `write_timeout`, so stalled sockets give their slot back.
//! Close codes: 1001 on shutdown, 1007 on invalid UTF-8, 1009 on a message beyond the hard cap.

use crate::models::Model;
use crate::protocol::{error, parse_client, ErrorCode, Limits, ServerMessage};
use crate::rerun_log::{episode_rrd, RerunLog, RerunTarget};
use crate::session::{Session, SessionLimits};
use anyhow::{bail, Context, Result};
use axum::extract::ws::{close_code, CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path as UrlPath, Query, Request, State};
use axum::http::{header, HeaderMap, StatusCode, Uri};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use burn::tensor::Device;
use futures_util::{SinkExt, StreamExt};
use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch, OwnedSemaphorePermit, Semaphore};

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
    /// Extra host names accepted in the `Host` header (and an `Origin`'s host) besides the
    /// loopback names and the bound address, such as a reverse proxy's name (`--allow-host`).
    pub allowed_hosts: Vec<String>,
    /// Folder of the UI's static files.
    pub web_dir: PathBuf,
    /// Folder of model checkpoints.
    pub models_dir: PathBuf,
    /// Where the policies run (the CPU by default; `intervene_policy::device::by_name`).
    pub device: Device,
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
    /// A session that receives nothing from its client (no message, no pong) for this long is
    /// closed: the read and idle timeout.
    pub idle_timeout: Duration,
    /// How often the server pings each client (well under `idle_timeout`).
    pub ping_interval: Duration,
    /// A session whose client does not take a message within this long is closed.
    pub write_timeout: Duration,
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
            allowed_hosts: Vec::new(),
            web_dir: root.join("web"),
            models_dir: root.join("assets/models"),
            device: intervene_policy::device::cpu(),
            max_sessions: 256,
            max_message_bytes: 16 * 1024,
            max_messages_per_second: 30.0,
            max_batch_episodes: 500,
            max_speed: 30.0,
            rerun: None,
            idle_timeout: Duration::from_secs(60),
            ping_interval: Duration::from_secs(15),
            write_timeout: Duration::from_secs(10),
        }
    }

    /// The most sessions a server may be configured for.
    pub const MAX_SESSIONS: usize = 65_536;
    /// The largest batch comparison a server may be configured for.
    pub const MAX_BATCH_EPISODES: u64 = 100_000;
    /// The highest message rate a server may be configured for, per session and second.
    pub const MAX_MESSAGES_PER_SECOND: f64 = 10_000.0;
    /// The shortest token accepted.
    pub const MIN_TOKEN_CHARS: usize = 16;

    /// Refuses unsafe or meaningless settings; errors name the `intervene serve` flag.
    pub fn validate(&self) -> Result<()> {
        if !self.addr.ip().is_loopback() && !self.public {
            bail!("binding to {} exposes the dashboard beyond this machine: pass --public together with --token", self.addr.ip());
        }
        match &self.token {
            Some(t) if t.chars().count() < Self::MIN_TOKEN_CHARS => bail!(
                "--token (or INTERVENE_TOKEN) must have at least {} characters (it has {})",
                Self::MIN_TOKEN_CHARS,
                t.chars().count()
            ),
            Some(t) if !t.chars().all(|c| c.is_ascii_graphic()) => {
                bail!("--token must be printable ASCII without spaces (it goes in a URL)")
            }
            None if self.public => bail!(
                "--public needs --token with at least {} characters",
                Self::MIN_TOKEN_CHARS
            ),
            _ => {}
        }
        if !(1..=Self::MAX_SESSIONS).contains(&self.max_sessions) {
            bail!(
                "--max-sessions must be in 1..={}, not {}",
                Self::MAX_SESSIONS,
                self.max_sessions
            );
        }
        if !(1..=Self::MAX_BATCH_EPISODES).contains(&self.max_batch_episodes) {
            bail!(
                "--max-batch must be in 1..={}, not {}",
                Self::MAX_BATCH_EPISODES,
                self.max_batch_episodes
            );
        }
        let r = self.max_messages_per_second;
        if !(r.is_finite() && r > 0.0 && r <= Self::MAX_MESSAGES_PER_SECOND) {
            bail!(
                "--max-rate must be a finite number of messages per second in (0, {}], not {r}",
                Self::MAX_MESSAGES_PER_SECOND
            );
        }
        if !(self.max_speed.is_finite() && self.max_speed > 0.0 && self.max_speed <= 1000.0) {
            bail!(
                "max_speed must be a finite number of steps per second in (0, 1000], not {}",
                self.max_speed
            );
        }
        if !(256..=1 << 20).contains(&self.max_message_bytes) {
            bail!(
                "max_message_bytes must be in 256..={}, not {}",
                1 << 20,
                self.max_message_bytes
            );
        }
        for (name, d) in [
            ("idle_timeout", self.idle_timeout),
            ("ping_interval", self.ping_interval),
            ("write_timeout", self.write_timeout),
        ] {
            if d.is_zero() || d > Duration::from_secs(24 * 3600) {
                bail!("{name} must be in (0 s, 24 h], not {d:?}");
            }
        }
        if self.ping_interval >= self.idle_timeout {
            bail!(
                "ping_interval ({:?}) must be shorter than idle_timeout ({:?}), or live clients are closed",
                self.ping_interval,
                self.idle_timeout
            );
        }
        for o in &self.allowed_origins {
            let authority = o
                .strip_prefix("http://")
                .or_else(|| o.strip_prefix("https://"));
            if authority.and_then(host_name).is_none() {
                bail!("--allow-origin takes an origin such as http://localhost:5173 (http or https, a host, an optional port, no path), not `{o}`");
            }
        }
        for h in &self.allowed_hosts {
            if h.is_empty()
                || h.contains("://")
                || !h
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-._[]:".contains(c))
                || host_name(h).as_deref() != Some(h.to_ascii_lowercase().as_str())
            {
                bail!("--allow-host takes a bare host name such as dash.example (no scheme, port or path), not `{h}`");
            }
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
    /// One permit per session slot, reserved at upgrade and held by the session task.
    slots: Arc<Semaphore>,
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
    let device = config.device.clone();
    let models = Arc::new(crate::models::load_models(&config.models_dir, &device)?);
    let rerun = config.rerun.as_ref().map(RerunLog::open).transpose()?;
    let listener = tokio::net::TcpListener::bind(config.addr)
        .await
        .with_context(|| format!("binding {}", config.addr))?;
    let addr = listener.local_addr()?;
    let (stop, shutdown) = watch::channel(false);
    let state = Arc::new(AppState {
        models,
        device,
        sessions: Mutex::new(HashMap::new()),
        slots: Arc::new(Semaphore::new(config.max_sessions)),
        rerun,
        shutdown: shutdown.clone(),
        stats: Stats::default(),
        id_counter: AtomicU64::new(0),
        config,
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

/// The routes; `/ws` and `/api/*` behind the Host and Origin check.
pub fn app(state: Arc<AppState>) -> Router {
    let guarded = Router::new()
        .route("/ws", get(ws_handler))
        .route("/api/health", get(|| async { "ok" }))
        .route("/api/stats", get(stats_handler))
        .route("/api/sessions/{id}/{file}", get(export_handler))
        .route_layer(middleware::from_fn_with_state(state.clone(), host_guard));
    Router::new()
        .merge(guarded)
        .fallback(get(static_handler))
        .with_state(state)
}

/// Refuses, with 403 and a short text, a request whose `Host` or `Origin` does not name this
/// server (DNS rebinding, cross-site WebSockets, extensions).
async fn host_guard(State(state): State<Arc<AppState>>, req: Request, next: Next) -> Response {
    match check_host_and_origin(&state.config, req.headers(), req.uri()) {
        Ok(()) => next.run(req).await,
        Err(why) => (StatusCode::FORBIDDEN, why).into_response(),
    }
}

/// The host part of an authority (`name`, `name:port`, `[v6]`, `[v6]:port`), lower-cased, with
/// IPv6 literals in brackets; `None` when it is not an authority.
fn host_name(authority: &str) -> Option<String> {
    if authority.is_empty()
        || authority
            .chars()
            .any(|c| c.is_whitespace() || c.is_control() || "/\\@?#".contains(c))
    {
        return None;
    }
    let (name, port) = if authority.starts_with('[') {
        let end = authority.find(']')?;
        let rest = &authority[end + 1..];
        match rest.strip_prefix(':') {
            Some(p) => (&authority[..=end], Some(p)),
            None if rest.is_empty() => (&authority[..=end], None),
            None => return None,
        }
    } else {
        match authority.split_once(':') {
            Some((n, p)) => (n, Some(p)),
            None => (authority, None),
        }
    };
    if name.is_empty() || port.is_some_and(|p| p.parse::<u16>().is_err()) {
        return None;
    }
    Some(name.to_ascii_lowercase())
}

/// Whether `name` (from [`host_name`]) is this server: a loopback name, the bound address (any IP
/// literal when bound to all interfaces), or an allowed host.
fn host_allowed(config: &ServerConfig, name: &str) -> bool {
    if ["localhost", "127.0.0.1", "[::1]"].contains(&name)
        || config
            .allowed_hosts
            .iter()
            .any(|h| h.eq_ignore_ascii_case(name))
    {
        return true;
    }
    let literal = name
        .strip_prefix('[')
        .and_then(|n| n.strip_suffix(']'))
        .map_or_else(
            || name.parse::<std::net::Ipv4Addr>().ok().map(IpAddr::V4),
            |v6| v6.parse::<std::net::Ipv6Addr>().ok().map(IpAddr::V6),
        );
    let bound = config.addr.ip();
    literal.is_some_and(|ip| ip == bound || bound.is_unspecified())
}

fn check_host_and_origin(
    config: &ServerConfig,
    headers: &HeaderMap,
    uri: &Uri,
) -> std::result::Result<(), &'static str> {
    let host = match headers.get(header::HOST) {
        Some(h) => h.to_str().ok(),
        None => uri.authority().map(|a| a.as_str()),
    }
    .unwrap_or("");
    if !host_name(host).is_some_and(|n| host_allowed(config, &n)) {
        return Err("forbidden: the Host header does not name this server (pass --allow-host NAME to add one)\n");
    }
    let Some(origin) = headers.get(header::ORIGIN) else {
        return Ok(());
    };
    let origin = origin.to_str().unwrap_or("");
    if config
        .allowed_origins
        .iter()
        .any(|a| a.eq_ignore_ascii_case(origin))
    {
        return Ok(());
    }
    let same_origin = origin.split_once("://").is_some_and(|(scheme, authority)| {
        (scheme.eq_ignore_ascii_case("http") || scheme.eq_ignore_ascii_case("https"))
            && host_name(authority).is_some_and(|n| host_allowed(config, &n))
            && authority.eq_ignore_ascii_case(host)
    });
    if same_origin {
        Ok(())
    } else {
        Err("forbidden: the Origin is not this server's own (pass --allow-origin to add one)\n")
    }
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

async fn ws_handler(
    ws: WebSocketUpgrade,
    State(state): State<Arc<AppState>>,
    Query(query): Query<HashMap<String, String>>,
) -> Response {
    if !token_ok(&state, &query) {
        return (StatusCode::UNAUTHORIZED, "missing or wrong token").into_response();
    }
    // The slot is taken here, atomically, and held by the session task to its end (or given back
    // when the upgrade never completes and the callback is dropped).
    let Ok(slot) = state.slots.clone().try_acquire_owned() else {
        return (
            StatusCode::SERVICE_UNAVAILABLE,
            "too many sessions; try again later",
        )
            .into_response();
    };
    // Messages beyond the protocol limit but under this hard cap get a `too_large` answer; bigger
    // ones end the connection (close code 1009).
    let cap = HARD_MESSAGE_CAP.max(state.config.max_message_bytes);
    ws.max_message_size(cap)
        .on_upgrade(move |socket| run_session(socket, state, slot))
}

/// The largest WebSocket message read at all.
const HARD_MESSAGE_CAP: usize = 1 << 20;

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
        "slots_in_use": state.config.max_sessions - state.slots.available_permits(),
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

/// Sends one message within `limit`; false when the client is gone or too slow.
async fn send_within(
    sink: &mut futures_util::stream::SplitSink<WebSocket, Message>,
    m: Message,
    limit: Duration,
) -> bool {
    matches!(tokio::time::timeout(limit, sink.send(m)).await, Ok(Ok(())))
}

/// The close frame for a read error: 1007 for invalid UTF-8, 1009 for a message beyond the cap.
fn close_for_read_error(e: axum::Error) -> Option<CloseFrame> {
    use tokio_tungstenite::tungstenite::Error as WsError;
    let (code, reason) = match e.into_inner().downcast_ref::<WsError>()? {
        WsError::Utf8(_) => (
            close_code::INVALID,
            "text messages must be valid UTF-8".into(),
        ),
        WsError::Capacity(_) => (
            close_code::SIZE,
            format!("messages are limited to {HARD_MESSAGE_CAP} bytes"),
        ),
        _ => return None,
    };
    Some(CloseFrame {
        code,
        reason: reason.into(),
    })
}

fn close_frame(code: u16, reason: String) -> Option<CloseFrame> {
    Some(CloseFrame {
        code,
        reason: reason.into(),
    })
}

async fn run_session(socket: WebSocket, state: Arc<AppState>, slot: OwnedSemaphorePermit) {
    // Held to the end of the session: the slot is free again once this function returns.
    let _slot = slot;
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
    let (ctl_tx, mut ctl_rx) = mpsc::channel::<Message>(256);
    let (frame_tx, mut frame_rx) = watch::channel::<Arc<Vec<String>>>(Arc::new(Vec::new()));
    // The close frame the writer sends once the session ends (none when the client is gone).
    let close = Arc::new(Mutex::new(None::<CloseFrame>));
    let write_timeout = state.config.write_timeout;
    let mut writer = tokio::spawn({
        let close = close.clone();
        async move {
            loop {
                tokio::select! {
                    biased;
                    m = ctl_rx.recv() => match m {
                        Some(m) => if !send_within(&mut sink, m, write_timeout).await { return },
                        None => break,
                    },
                    changed = frame_rx.changed() => {
                        if changed.is_err() { break }
                        let frames = frame_rx.borrow_and_update().clone();
                        for f in frames.iter() {
                            if !send_within(&mut sink, Message::Text(f.clone().into()), write_timeout).await { return }
                        }
                    }
                }
            }
            let frame = close.lock().expect("close lock").take();
            send_within(&mut sink, Message::Close(frame), write_timeout).await;
        }
    });
    let send = |m: &ServerMessage| {
        if ctl_tx.try_send(Message::Text(encode(m).into())).is_err() {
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
    let idle_timeout = state.config.idle_timeout;
    let mut last_heard = tokio::time::Instant::now();
    let mut pinger = tokio::time::interval_at(
        last_heard + state.config.ping_interval,
        state.config.ping_interval,
    );
    pinger.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut writer_done = false;
    let set_close = |frame: Option<CloseFrame>| *close.lock().expect("close lock") = frame;
    loop {
        let playing = session.lock().expect("session lock").playing;
        tokio::select! {
            msg = stream.next() => {
                if matches!(msg, Some(Ok(_))) {
                    last_heard = tokio::time::Instant::now();
                }
                let text = match msg {
                    Some(Ok(Message::Text(t))) => t,
                    Some(Ok(Message::Binary(_))) => { send(&error(ErrorCode::BadMessage, "binary messages are not part of the protocol; send JSON text")); continue }
                    Some(Ok(Message::Ping(_) | Message::Pong(_))) => continue,
                    Some(Err(e)) => { set_close(close_for_read_error(e)); break }
                    Some(Ok(Message::Close(_))) | None => break,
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
                    let text = |m: &ServerMessage| Message::Text(encode(m).into());
                    tokio::task::spawn_blocking(move || {
                        let mut last = Instant::now();
                        let result = job.run(&device, &mut |done, total| {
                            if last.elapsed() > Duration::from_millis(200) || done == total {
                                last = Instant::now();
                                let _ = tx.try_send(text(&ServerMessage::BatchProgress { done, total }));
                            }
                        }, &|| cancel.load(Ordering::SeqCst));
                        if let Some(r) = result {
                            let _ = tx.blocking_send(text(&ServerMessage::BatchResult(r)));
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
                others.into_iter().for_each(|o| { if ctl_tx.try_send(Message::Text(o.into())).is_err() { state.stats.dropped.fetch_add(1, Ordering::Relaxed); } });
                if !frames.is_empty() {
                    let _ = frame_tx.send(Arc::new(frames));
                }
            }
            _ = pinger.tick() => {
                // Dropped when the queue is full: such a client is not reading, and the idle or
                // write timeout ends it.
                let _ = ctl_tx.try_send(Message::Ping(axum::body::Bytes::from_static(b"intervene")));
            }
            _ = tokio::time::sleep_until(last_heard + idle_timeout) => {
                set_close(close_frame(close_code::NORMAL, format!("nothing received for {} s (not even a pong)", idle_timeout.as_secs_f64())));
                break;
            }
            _ = &mut writer, if !writer_done => {
                // The client did not take a message within the write timeout, or is gone.
                writer_done = true;
                break;
            }
            _ = shutdown.changed() => {
                set_close(close_frame(close_code::AWAY, "the server is shutting down".into()));
                break;
            }
        }
    }
    cancel_batch.store(true, Ordering::SeqCst);
    state.sessions.lock().expect("sessions lock").remove(&id);
    drop(ctl_tx);
    drop(frame_tx);
    // The writer flushes what is queued and the close frame; a stalled client gets
    // `write_timeout` for all of it.
    if !writer_done
        && tokio::time::timeout(write_timeout, &mut writer)
            .await
            .is_err()
    {
        writer.abort();
    }
}
