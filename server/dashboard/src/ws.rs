//! One WebSocket per browser tab, one [`Session`] per WebSocket.
//!
//! Each session is one task: it reads client messages (size-limited, rate-limited, validated),
//! ticks playback at the chosen speed, and runs every step of the game and the model on tokio's
//! blocking pool, off the async runtime. A writer task sends to the socket: replies through a
//! bounded queue (dropped when full), frames through a `watch` slot that keeps only the newest, so
//! a slow or vanished client never stalls the others nor grows memory.
//!
//! Reliability: a session slot is reserved at upgrade (a semaphore permit the session task holds
//! to its end), so `max_sessions` holds under a burst. The server pings every `ping_interval`; a
//! client that sends nothing, not even a pong, for `idle_timeout` is closed, and so is one that
//! does not take a message within `write_timeout`, so stalled sockets give their slot back.
//! Close codes: 1001 on shutdown, 1007 on invalid UTF-8, 1009 on a message beyond the hard cap.

use crate::calibration::CalibrationJob;
use crate::error::ApiError;
use crate::protocol::{error, parse_client, ErrorCode, Limits, Pane, Request, ServerMessage};
use crate::rerun_log::RerunLog;
use crate::server::AppState;
use crate::session::{BatchJob, BlameJob, Session, SessionLimits};
use axum::extract::ws::{close_code, CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::extract::State;
use axum::response::Response;
use futures_util::stream::SplitSink;
use futures_util::{SinkExt, StreamExt};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch, OwnedSemaphorePermit};
use tokio::time::{interval, interval_at, Interval, MissedTickBehavior};

/// The largest WebSocket message read at all.
const HARD_MESSAGE_CAP: usize = 1 << 20;

/// `/ws`: takes a session slot, atomically, and upgrades. The slot is held by the session task to
/// its end (or given back when the upgrade never completes and the callback is dropped).
pub async fn ws_handler(
    ws: WebSocketUpgrade,
    State(state): State<Arc<AppState>>,
) -> Result<Response, ApiError> {
    let slot = state
        .slots
        .clone()
        .try_acquire_owned()
        .map_err(|_| ApiError::Busy)?;
    // Messages beyond the protocol limit but under this hard cap get a `too_large` answer; bigger
    // ones end the connection (close code 1009).
    let cap = HARD_MESSAGE_CAP.max(state.config.max_message_bytes);
    Ok(ws
        .max_message_size(cap)
        .on_upgrade(move |socket| run_session(socket, state, slot)))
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
        // Room for two seconds' worth, and never less than one message (a rate below 0.5/s would
        // otherwise refuse everything).
        let capacity = (2.0 * rate).max(1.0);
        Self {
            tokens: capacity,
            capacity,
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

/// Sends a session's episode starts, main-pane live frames and override changes to Rerun; the
/// frames of a branch other than the episode itself go under `<prefix>/branch_<id>`, so that
/// branches played over the same steps do not overwrite each other.
fn log_to_rerun(r: &RerunLog, prefix: &str, session: &Session, messages: &[ServerMessage]) {
    let actions: Vec<String> = intervene_sim::Action::ALL
        .iter()
        .map(|a| a.name().to_string())
        .collect();
    for m in messages {
        match m {
            ServerMessage::Episode(info) => r.episode(prefix, info, &actions),
            ServerMessage::Frame(f) if f.pane == Pane::Main && f.live => match f.branch {
                0 => r.frame(prefix, f, session.schema()),
                b => r.frame(&format!("{prefix}/branch_{b}"), f, session.schema()),
            },
            ServerMessage::Overrides(o) => r.overrides(prefix, o),
            _ => {}
        }
    }
}

fn encode(m: &ServerMessage) -> String {
    serde_json::to_string(m).expect("server messages serialise")
}

fn text(m: &ServerMessage) -> Message {
    Message::Text(encode(m).into())
}

/// A playback ticker at `speed` steps per second.
fn ticker(speed: f64) -> Interval {
    let mut t = interval(Duration::from_secs_f64(1.0 / speed.max(1e-3)));
    t.set_missed_tick_behavior(MissedTickBehavior::Skip);
    t
}

/// Sends one message within `limit`; false when the client is gone or too slow.
async fn send_within(
    sink: &mut SplitSink<WebSocket, Message>,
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
            "text messages must be valid UTF-8".to_string(),
        ),
        WsError::Capacity(_) => (
            close_code::SIZE,
            format!("messages are limited to {HARD_MESSAGE_CAP} bytes"),
        ),
        _ => return None,
    };
    Some(close_frame(code, reason))
}

fn close_frame(code: u16, reason: String) -> CloseFrame {
    CloseFrame {
        code,
        reason: reason.into(),
    }
}

/// The close frame the writer sends once the session ends (none when the client is gone).
type CloseSlot = Arc<Mutex<Option<CloseFrame>>>;

/// The writer task: replies from `ctl`, the newest frames from `frames`, then the close frame.
/// It ends early, dropping the rest, when the client does not take a message within `limit`.
fn spawn_writer(
    mut sink: SplitSink<WebSocket, Message>,
    mut ctl: mpsc::Receiver<Message>,
    mut frames: watch::Receiver<Arc<Vec<String>>>,
    close: CloseSlot,
    limit: Duration,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        loop {
            tokio::select! {
                biased;
                m = ctl.recv() => match m {
                    Some(m) => if !send_within(&mut sink, m, limit).await { return },
                    None => break,
                },
                changed = frames.changed() => {
                    if changed.is_err() { break }
                    let batch = frames.borrow_and_update().clone();
                    for f in batch.iter() {
                        if !send_within(&mut sink, Message::Text(f.clone().into()), limit).await {
                            return;
                        }
                    }
                }
            }
        }
        let frame = close.lock().expect("close lock").take();
        send_within(&mut sink, Message::Close(frame), limit).await;
    })
}

/// What the session loop does next.
enum Flow {
    Go,
    Stop,
}

/// One live session: its state, where its messages go, and its batch comparison.
struct Live {
    state: Arc<AppState>,
    session: Arc<Mutex<Session>>,
    /// `sessions/<id>`, the session's Rerun entity path.
    prefix: String,
    ctl: mpsc::Sender<Message>,
    frames: watch::Sender<Arc<Vec<String>>>,
    bucket: Bucket,
    /// Playback speed after the last message (steps per second).
    speed: f64,
    batch_running: Arc<AtomicBool>,
    cancel_batch: Arc<AtomicBool>,
    /// A blame search is running (one at a time per session).
    blame_running: Arc<AtomicBool>,
    /// A calibration for the live suggestion is running (one at a time per session).
    calibrating: Arc<AtomicBool>,
}

impl Live {
    /// Queues a reply; counted as dropped when the client's queue is full.
    fn send(&self, m: &ServerMessage) {
        self.send_message(text(m));
    }

    fn send_message(&self, m: Message) {
        if self.ctl.try_send(m).is_err() {
            self.state.stats.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// `hello` and the opening messages of the first episode, built (and logged to Rerun) on
    /// the blocking pool like every other step of the game and the model.
    async fn open(&self) {
        let c = &self.state.config;
        let limits = Limits {
            max_message_bytes: c.max_message_bytes,
            max_messages_per_second: c.max_messages_per_second,
            max_batch_episodes: c.max_batch_episodes,
            max_speed: c.max_speed,
            max_branches: crate::session::MAX_BRANCHES,
        };
        let (session, state, prefix, running) = (
            self.session.clone(),
            self.state.clone(),
            self.prefix.clone(),
            self.calibrating.clone(),
        );
        let Ok((messages, calibration)) = tokio::task::spawn_blocking(move || {
            let s = session.lock().expect("session lock");
            let mut out = vec![s.hello(limits)];
            let opening = s.opening();
            if let Some(r) = &state.rerun {
                log_to_rerun(r, &prefix, &s, &opening);
            }
            out.extend(opening);
            (out, Self::calibration_for(&running, &s))
        })
        .await
        else {
            return;
        };
        messages.iter().for_each(|m| self.send(m));
        if let Some(job) = calibration {
            self.start_calibration(job);
        }
    }

    /// Measures a model's miss rates on a game on the blocking pool (for the live suggestion),
    /// then sends this session the live step's suggestion, if it still plays that model and
    /// game, and goes on with the calibration its game needs by then, if any: one at a time per
    /// session. Other sessions of the model pick the rates up at their next frame.
    fn start_calibration(&self, job: CalibrationJob) {
        self.calibrating.store(true, Ordering::SeqCst);
        let (session, device, tx, running) = (
            self.session.clone(),
            self.state.device.clone(),
            self.ctl.clone(),
            self.calibrating.clone(),
        );
        tokio::task::spawn_blocking(move || {
            let mut next = Some(job);
            while let Some(job) = next.take() {
                let (model, key) = (job.of().0.to_string(), job.of().1.clone());
                job.run(&device);
                let mut s = session.lock().expect("session lock");
                if let Some(m) = s.calibrated(&model, &key) {
                    let _ = tx.try_send(text(&m));
                }
                next = s.calibration_job();
                if next.is_none() {
                    // Under the lock, where the message handlers read it.
                    running.store(false, Ordering::SeqCst);
                }
            }
        });
    }

    /// The calibration the session's game needs, unless one is running (read under the lock).
    fn calibration_for(running: &AtomicBool, s: &Session) -> Option<CalibrationJob> {
        (!running.load(Ordering::SeqCst))
            .then(|| s.calibration_job())
            .flatten()
    }

    /// Handles one text message (and records the playback speed after it).
    async fn on_text(&mut self, text: &str) -> Flow {
        let config = &self.state.config;
        if !self.bucket.take() {
            let why = format!(
                "more than {} messages per second; slow down",
                config.max_messages_per_second
            );
            self.send(&error(ErrorCode::RateLimited, why));
            return Flow::Go;
        }
        let msg = match parse_client(text, config.max_message_bytes) {
            Ok(m) => m,
            Err(e) => {
                self.send(&e);
                return Flow::Go;
            }
        };
        if matches!(msg, Request::Batch { .. }) && self.batch_running.load(Ordering::SeqCst) {
            self.send(&error(
                ErrorCode::Busy,
                "a batch comparison is already running",
            ));
            return Flow::Go;
        }
        if matches!(msg, Request::Blame) && self.blame_running.load(Ordering::SeqCst) {
            self.send(&error(ErrorCode::Busy, "a blame search is already running"));
            return Flow::Go;
        }
        let (session, state, prefix, running) = (
            self.session.clone(),
            self.state.clone(),
            self.prefix.clone(),
            self.calibrating.clone(),
        );
        let Ok((reply, speed, calibration)) = tokio::task::spawn_blocking(move || {
            let mut s = session.lock().expect("session lock");
            let reply = s.handle(msg);
            if let Some(r) = &state.rerun {
                log_to_rerun(r, &prefix, &s, &reply.messages);
            }
            (reply, s.speed, Self::calibration_for(&running, &s))
        })
        .await
        else {
            return Flow::Stop;
        };
        self.speed = speed;
        // A reply's frames are newer than any frame still waiting in the slot (a tick's, from
        // before a fork, an unfork, a seek or a new episode): they replace them there, so that
        // no older frame reaches the client after the reply; the rest goes through the queue,
        // which the writer empties first.
        let (frames, others): (Vec<_>, Vec<_>) = reply
            .messages
            .iter()
            .partition(|m| matches!(m, ServerMessage::Frame(_)));
        others.into_iter().for_each(|m| self.send(m));
        if !frames.is_empty() {
            let _ = self
                .frames
                .send(Arc::new(frames.into_iter().map(encode).collect()));
        }
        if let Some(job) = reply.batch {
            self.start_batch(job);
        }
        if let Some(job) = reply.blame {
            self.start_blame(job);
        }
        if let Some(job) = calibration {
            self.start_calibration(job);
        }
        Flow::Go
    }

    /// Runs a blame search on the blocking pool and sends its result (or why it failed).
    fn start_blame(&self, job: BlameJob) {
        self.blame_running.store(true, Ordering::SeqCst);
        let (tx, device, running) = (
            self.ctl.clone(),
            self.state.device.clone(),
            self.blame_running.clone(),
        );
        tokio::task::spawn_blocking(move || {
            let result = job.run(&device);
            running.store(false, Ordering::SeqCst);
            let m = match result {
                Ok(v) => ServerMessage::BlameResult(v),
                Err(e) => error(ErrorCode::Unsupported, e),
            };
            let _ = tx.blocking_send(text(&m));
        });
    }

    /// Runs a batch comparison on the blocking pool, sending progress and the result.
    fn start_batch(&self, job: BatchJob) {
        self.batch_running.store(true, Ordering::SeqCst);
        let (tx, device) = (self.ctl.clone(), self.state.device.clone());
        let (cancel, running) = (self.cancel_batch.clone(), self.batch_running.clone());
        tokio::task::spawn_blocking(move || {
            let mut last = Instant::now();
            let mut progress = |done, total| {
                if last.elapsed() > Duration::from_millis(200) || done == total {
                    last = Instant::now();
                    let _ = tx.try_send(text(&ServerMessage::BatchProgress { done, total }));
                }
            };
            let result = job.run(&device, &mut progress, &|| cancel.load(Ordering::SeqCst));
            // Free before the result goes out, so that a request made on seeing it is not busy.
            running.store(false, Ordering::SeqCst);
            if let Some(r) = result {
                let _ = tx.blocking_send(text(&ServerMessage::BatchResult(r)));
            }
        });
    }

    /// One playback step: frames go to the newest-only slot, anything else to the queue.
    async fn on_tick(&self) -> Flow {
        let (session, state, prefix) = (
            self.session.clone(),
            self.state.clone(),
            self.prefix.clone(),
        );
        let Ok((frames, others)) = tokio::task::spawn_blocking(move || {
            let t0 = Instant::now();
            let mut s = session.lock().expect("session lock");
            let messages = s.tick();
            let (frames, others): (Vec<_>, Vec<_>) = messages
                .iter()
                .partition(|m| matches!(m, ServerMessage::Frame(_)));
            let frames: Vec<String> = frames.into_iter().map(encode).collect();
            let others: Vec<String> = others.into_iter().map(encode).collect();
            let stats = &state.stats;
            stats
                .tick_nanos
                .fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
            stats.ticks.fetch_add(1, Ordering::Relaxed);
            if let Some(r) = &state.rerun {
                log_to_rerun(r, &prefix, &s, &messages);
            }
            (frames, others)
        })
        .await
        else {
            return Flow::Stop;
        };
        others
            .into_iter()
            .for_each(|o| self.send_message(Message::Text(o.into())));
        if !frames.is_empty() {
            let _ = self.frames.send(Arc::new(frames));
        }
        Flow::Go
    }
}

async fn run_session(socket: WebSocket, state: Arc<AppState>, slot: OwnedSemaphorePermit) {
    // Held to the end of the session: the slot is free again once this function returns.
    let _slot = slot;
    let id = state.new_session_id();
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

    let (sink, mut stream) = socket.split();
    let (ctl, ctl_rx) = mpsc::channel::<Message>(256);
    let (frames, frames_rx) = watch::channel::<Arc<Vec<String>>>(Arc::new(Vec::new()));
    let close = CloseSlot::default();
    let write_timeout = state.config.write_timeout;
    let mut writer = spawn_writer(sink, ctl_rx, frames_rx, close.clone(), write_timeout);
    let mut speed = session.lock().expect("session lock").speed;
    let mut live = Live {
        bucket: Bucket::new(state.config.max_messages_per_second),
        speed,
        state: state.clone(),
        session: session.clone(),
        prefix: format!("sessions/{id}"),
        ctl,
        frames,
        batch_running: Arc::default(),
        cancel_batch: Arc::default(),
        blame_running: Arc::default(),
        calibrating: Arc::default(),
    };
    live.open().await;

    let mut playback = ticker(speed);
    let mut shutdown = state.shutdown.clone();
    let idle_timeout = state.config.idle_timeout;
    let mut last_heard = tokio::time::Instant::now();
    let ping_every = state.config.ping_interval;
    let mut pinger = interval_at(last_heard + ping_every, ping_every);
    pinger.set_missed_tick_behavior(MissedTickBehavior::Delay);
    let mut writer_done = false;
    let set_close = |frame: CloseFrame| *close.lock().expect("close lock") = Some(frame);
    loop {
        let playing = session.lock().expect("session lock").playing;
        tokio::select! {
            msg = stream.next() => {
                if matches!(msg, Some(Ok(_))) {
                    last_heard = tokio::time::Instant::now();
                }
                let text = match msg {
                    Some(Ok(Message::Text(t))) => t,
                    Some(Ok(Message::Binary(_))) => {
                        live.send(&error(ErrorCode::BadMessage, "binary messages are not part of the protocol; send JSON text"));
                        continue;
                    }
                    Some(Ok(Message::Ping(_) | Message::Pong(_))) => continue,
                    Some(Err(e)) => {
                        if let Some(f) = close_for_read_error(e) { set_close(f) }
                        break;
                    }
                    Some(Ok(Message::Close(_))) | None => break,
                };
                if let Flow::Stop = live.on_text(text.as_str()).await { break }
                if live.speed != speed {
                    speed = live.speed;
                    playback = ticker(speed);
                }
            }
            _ = playback.tick(), if playing => {
                if let Flow::Stop = live.on_tick().await { break }
            }
            _ = pinger.tick() => {
                // Dropped when the queue is full: such a client is not reading, and the idle or
                // write timeout ends it.
                let _ = live.ctl.try_send(Message::Ping(axum::body::Bytes::from_static(b"intervene")));
            }
            _ = tokio::time::sleep_until(last_heard + idle_timeout) => {
                let why = format!("nothing received for {} s (not even a pong)", idle_timeout.as_secs_f64());
                set_close(close_frame(close_code::NORMAL, why));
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
    live.cancel_batch.store(true, Ordering::SeqCst);
    state.sessions.lock().expect("sessions lock").remove(&id);
    drop(live);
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

#[cfg(test)]
mod tests {
    use super::Bucket;

    #[test]
    fn the_rate_limit_lets_a_burst_through_then_refuses_and_a_low_rate_still_lets_one_through() {
        let mut b = Bucket::new(30.0);
        assert_eq!(
            (0..100).filter(|_| b.take()).count(),
            60,
            "two seconds' worth"
        );
        let mut slow = Bucket::new(0.4);
        assert!(
            slow.take(),
            "a rate below 0.5/s still lets a first message through"
        );
        assert!(!slow.take());
    }
}
