//! The running server: state shared by every request ([`AppState`]), and [`start`], which loads
//! the models, binds and serves [`crate::routes::app`] in the background until shut down.
//!
//! Security in one place: the server binds 127.0.0.1 unless told otherwise, and binding elsewhere
//! needs `public` and a token ([`ServerConfig::validate`]); `/ws` and `/api/*` check `Host`,
//! `Origin` and the token ([`crate::guard`]).

use crate::config::ServerConfig;
use crate::models::Model;
use crate::rerun_log::RerunLog;
use crate::session::Session;
use anyhow::{Context, Result};
use burn::tensor::Device;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use tokio::sync::{watch, Semaphore};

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
    pub(crate) config: ServerConfig,
    pub(crate) models: Arc<Vec<Model>>,
    pub(crate) device: Device,
    /// Live sessions by id (for exports).
    pub(crate) sessions: Mutex<HashMap<String, Arc<Mutex<Session>>>>,
    /// One permit per session slot, reserved at upgrade and held by the session task.
    pub(crate) slots: Arc<Semaphore>,
    pub(crate) rerun: Option<RerunLog>,
    pub(crate) shutdown: watch::Receiver<bool>,
    /// Counters.
    pub stats: Stats,
    id_counter: AtomicU64,
}

impl AppState {
    /// A fresh session id: 16 hex digits, not guessable from the others: SipHash of a counter
    /// under std's `RandomState`, whose keys come from the operating system's random source.
    pub(crate) fn new_session_id(&self) -> String {
        use std::hash::{BuildHasher, Hasher};
        let n = self.id_counter.fetch_add(1, Ordering::Relaxed);
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u64(n);
        format!("{:016x}", h.finish())
    }
}

/// A server running in the background.
pub struct RunningServer {
    /// The bound address.
    pub addr: SocketAddr,
    /// Shared state (statistics).
    pub state: Arc<AppState>,
    stop: watch::Sender<bool>,
    task: tokio::task::JoinHandle<()>,
}

impl RunningServer {
    /// Stops accepting, closes every session (close code 1001), and waits.
    pub async fn shutdown(self) {
        let _ = self.stop.send(true);
        let _ = self.task.await;
        if let Some(r) = &self.state.rerun {
            r.close();
        }
    }
}

/// Validates the config, loads the models, binds, and serves in the background.
pub async fn start(config: ServerConfig) -> Result<RunningServer> {
    config.validate()?;
    let device = config.device.clone();
    let models = Arc::new(crate::models::load_models(&config.models_dir, &device)?);
    let rerun = match &config.rerun {
        Some(target) => Some(RerunLog::open(target)?.with_cap(target, config.rerun_save_max_bytes)),
        None => None,
    };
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
    let app = crate::routes::app(state.clone());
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
            tracing::error!("server error: {e}");
        }
    });
    tracing::info!(%addr, "serving");
    Ok(RunningServer {
        addr,
        state,
        stop,
        task,
    })
}
