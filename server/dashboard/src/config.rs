//! `intervene serve`'s settings: [`ServerConfig`], its defaults and its validation (each error
//! names the command-line flag to change).

use crate::guard::host_name;
use crate::rerun_log::RerunTarget;
use anyhow::{bail, Result};
use burn::tensor::Device;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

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
    /// The largest a `--rerun-save` file may grow, bytes (`--rerun-save-max-mb`); then logging
    /// to it stops, with a warning.
    pub rerun_save_max_bytes: u64,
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
            rerun_save_max_bytes: 1 << 30,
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
        if !(1 << 20..=1 << 40).contains(&self.rerun_save_max_bytes) {
            bail!(
                "--rerun-save-max-mb must be in 1..={}, not {} MB",
                1 << 20,
                self.rerun_save_max_bytes as f64 / (1 << 20) as f64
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
