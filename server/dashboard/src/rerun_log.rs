//! Streaming sessions to the Rerun viewer (`--rerun-save`, `--rerun-connect`, `--rerun-spawn`) and
//! exporting one episode as a `.rrd` recording.
//!
//! Entities, under `sessions/<id>` (live) or at the root (export), on the `step` timeline:
//! `arena/bounds` and `arena/fort` (static line strips), `arena/defenders` and `arena/attackers`
//! (points, tagged ones grey), `arena/headings` (arrows), `concepts/defender_<d>/<group>` (one
//! multi-series `Scalars` per defender and concept group, such as `range_opponent_2`: each node's
//! predicted, applied and true value, named by `SeriesLines` logged once per episode, e.g.
//! "opponent 2 in range: predicted"), `actions/defender_<d>` (one `Scalars` of the action
//! distribution, a series per action), and `events` (text log: episode starts, overrides,
//! outcomes). Few entities with many series keep a recording small: the SDK batches each
//! entity's rows into chunks.
//!
//! A saved recording can be capped ([`RerunLog::with_cap`], `--rerun-save-max-mb`): once the file
//! reaches the cap, nothing more is logged to it, the server says so once, and the file stays a
//! valid recording.

use crate::protocol::{EpisodeInfo, Frame, OverrideState};
use anyhow::{Context, Result};
use intervene_sim::ConceptSchema;
use intervene_sim::Named;
use rerun::log::ChunkBatcherConfig;
use rerun::{
    Arrows2D, LineStrips2D, Points2D, RecordingStream, RecordingStreamBuilder, Scalars,
    SeriesLines, TextLog,
};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

/// Where a live stream goes.
#[derive(Clone, Debug)]
pub enum RerunTarget {
    /// Write an `.rrd` file.
    Save(std::path::PathBuf),
    /// Stream to a running viewer at this gRPC URL (such as `rerun+http://127.0.0.1:9876/proxy`).
    Connect(String),
    /// Spawn a viewer and stream to it.
    Spawn,
}

/// A recording that sessions log into.
#[derive(Clone)]
pub struct RerunLog {
    rec: RecordingStream,
    /// The saved file and its size cap in bytes, when capped.
    cap: Option<(PathBuf, u64)>,
    /// Set once the cap is reached: nothing is logged from then on.
    capped: Arc<AtomicBool>,
    /// Frames logged, to look at the file's size every few.
    frames: Arc<AtomicU64>,
    /// The file's size at the last look.
    checked_size: Arc<AtomicU64>,
    /// The most the file grew between two looks: about what the batcher holds back at most.
    largest_growth: Arc<AtomicU64>,
}

/// How often (in frames) a capped recording's file size is looked at.
const CAP_CHECK_EVERY: u64 = 16;

const APP_ID: &str = "intervene";
const GREEN: [u8; 4] = [46, 160, 67, 255];
const RED: [u8; 4] = [215, 58, 73, 255];
const GREY: [u8; 4] = [140, 140, 140, 255];

impl RerunLog {
    /// Opens the live stream.
    pub fn open(target: &RerunTarget) -> Result<Self> {
        let builder = RecordingStreamBuilder::new(APP_ID);
        let rec = match target {
            // Nobody watches a file as it grows: chunks of a second's rows each keep it small
            // (a capped file is also flushed at each look at its size once near the cap).
            RerunTarget::Save(path) => builder
                .batcher_config(ChunkBatcherConfig {
                    flush_tick: std::time::Duration::from_secs(1),
                    ..ChunkBatcherConfig::DEFAULT
                })
                .save(path)
                .with_context(|| format!("opening {} for Rerun", path.display()))?,
            RerunTarget::Connect(url) => builder
                .connect_grpc_opts(url.clone())
                .with_context(|| format!("connecting to the Rerun viewer at {url}"))?,
            RerunTarget::Spawn => builder
                .spawn()
                .context("spawning the Rerun viewer (is `rerun` on the PATH?)")?,
        };
        Ok(Self::new(rec))
    }

    fn new(rec: RecordingStream) -> Self {
        // The `episode` and `step` timelines say when; a wall-clock column per row is weight.
        rec.set_log_time_enabled(false);
        Self {
            rec,
            cap: None,
            capped: Arc::default(),
            frames: Arc::default(),
            checked_size: Arc::default(),
            largest_growth: Arc::default(),
        }
    }

    /// Caps a saved recording at `max_bytes` (other targets are not capped).
    pub fn with_cap(mut self, target: &RerunTarget, max_bytes: u64) -> Self {
        if let RerunTarget::Save(path) = target {
            self.cap = Some((path.clone(), max_bytes));
        }
        self
    }

    /// Whether the cap was reached (and logging stopped).
    pub fn capped(&self) -> bool {
        self.capped.load(Ordering::Relaxed)
    }

    /// Whether to log; looks at the file's size every [`CAP_CHECK_EVERY`] frames and stops for
    /// good where the next [`CAP_CHECK_EVERY`] frames, at the mean size of a frame so far, would
    /// pass the cap.
    fn open_for_more(&self) -> bool {
        if self.capped() {
            return false;
        }
        let Some((path, max)) = &self.cap else {
            return true;
        };
        let looked = self.frames.fetch_add(1, Ordering::Relaxed);
        if looked % CAP_CHECK_EVERY != 0 {
            return true;
        }
        // The batcher holds up to a second of rows that are not in the file yet (at 30 steps a
        // second, about 380 kB of 5v5 frames), and writes them in one go: the file's largest
        // growth between two looks bounds what is held back. Far from the cap, room for that twice
        // (held back, and the next window) and a sixteenth of the cap (the closing note) is
        // enough; nearer, flush, so that the size is all that was logged, and keep room for one
        // more window at the mean size of a frame so far. Flushing only near the cap keeps a
        // recording's chunks a second long (each flush cuts them; 16-frame chunks make a 5v5 step
        // about 50% larger).
        let size = std::fs::metadata(path).map_or(0, |m| m.len());
        let grown = size.saturating_sub(self.checked_size.swap(size, Ordering::Relaxed));
        let largest = self
            .largest_growth
            .fetch_max(grown, Ordering::Relaxed)
            .max(grown);
        if size + 2 * largest + max / 16 < *max {
            return true;
        }
        let _ = self.rec.flush_blocking();
        let size = std::fs::metadata(path).map_or(0, |m| m.len());
        self.checked_size.store(size, Ordering::Relaxed);
        let window = size / looked.max(1) * CAP_CHECK_EVERY;
        if size + window.max(max / 16) < *max {
            return true;
        }
        if !self.capped.swap(true, Ordering::Relaxed) {
            let note = format!(
                "the Rerun recording {} reached its cap of {} MB: nothing more is logged to it (raise --rerun-save-max-mb)",
                path.display(),
                max / (1 << 20)
            );
            tracing::warn!("{note}");
            let _ = self.rec.log("events", &TextLog::new(note));
            let _ = self.rec.flush_blocking();
        }
        false
    }

    /// Logs the start of an episode: the arena and the series' names (static) and an event.
    pub fn episode(&self, prefix: &str, info: &EpisodeInfo, actions: &[String]) {
        if !self.open_for_more() {
            return;
        }
        let a = &info.arena;
        let [x0, x1] = a.x_bounds;
        let [y0, y1] = a.y_bounds;
        let _ = self.rec.log_static(
            format!("{prefix}/arena/bounds"),
            &LineStrips2D::new([[[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]])
                .with_colors([[90, 90, 90, 255]]),
        );
        let ring: Vec<[f32; 2]> = (0..=48)
            .map(|k| {
                let t = k as f32 / 48.0 * std::f32::consts::TAU;
                [
                    a.fort_center[0] + a.fort_radius * t.cos(),
                    a.fort_center[1] + a.fort_radius * t.sin(),
                ]
            })
            .collect();
        let _ = self.rec.log_static(
            format!("{prefix}/arena/fort"),
            &LineStrips2D::new([ring]).with_colors([[30, 120, 220, 255]]),
        );
        let schema = &info.schema;
        let defenders = info
            .teams
            .parse::<intervene_sim::Teams>()
            .map_or(0, |t| t.defenders);
        for d in 0..defenders {
            for g in &schema.groups {
                let names = ["predicted", "applied", "true"].iter().flat_map(|kind| {
                    schema.node_labels[g.offset..g.offset + g.len]
                        .iter()
                        .map(move |l| format!("{l}: {kind}"))
                });
                let _ = self.rec.log_static(
                    group_entity(prefix, d, &g.label),
                    &SeriesLines::new().with_names(names),
                );
            }
            let _ = self.rec.log_static(
                format!("{prefix}/actions/defender_{}", d + 1),
                &SeriesLines::new().with_names(actions.iter().map(String::as_str)),
            );
        }
        self.rec.set_time_sequence("episode", info.episode as i64);
        self.rec.set_time_sequence("step", 0);
        let _ = self.rec.log(
            format!("{prefix}/events"),
            &TextLog::new(format!(
                "episode {} started: model {}, {} on {} (severity {}), attackers {} (seed {})",
                info.episode,
                info.model,
                info.teams,
                info.profile,
                info.severity,
                info.strategy,
                info.seed
            )),
        );
    }

    /// Logs one frame of the main pane.
    pub fn frame(&self, prefix: &str, frame: &Frame, schema: &ConceptSchema) {
        if !self.open_for_more() {
            return;
        }
        let rec = &self.rec;
        rec.set_time_sequence("episode", frame.episode as i64);
        rec.set_time_sequence("step", frame.step as i64);
        for team in ["defender", "attacker"] {
            let agents: Vec<_> = frame.agents.iter().filter(|a| a.team == team).collect();
            let colour = if team == "defender" { GREEN } else { RED };
            let _ = rec.log(
                format!("{prefix}/arena/{team}s"),
                &Points2D::new(agents.iter().map(|a| a.pos))
                    .with_radii(agents.iter().map(|_| 0.05f32))
                    .with_colors(agents.iter().map(|a| if a.alive { colour } else { GREY }))
                    .with_labels(
                        agents
                            .iter()
                            .map(|a| format!("{}{}", &team[..1].to_uppercase(), a.index + 1)),
                    ),
            );
        }
        let _ = rec.log(
            format!("{prefix}/arena/headings"),
            &Arrows2D::from_vectors(
                frame
                    .agents
                    .iter()
                    .map(|a| [0.1 * a.heading.cos(), 0.1 * a.heading.sin()]),
            )
            .with_origins(frame.agents.iter().map(|a| a.pos)),
        );
        for d in &frame.defenders {
            for g in &schema.groups {
                let span = g.offset..g.offset + g.len;
                let values = [&d.predicted, &d.applied, &d.oracle]
                    .into_iter()
                    .flat_map(|v| v.get(span.clone()).unwrap_or_default())
                    .map(|&x| x as f64);
                let _ = rec.log(
                    group_entity(prefix, d.index, &g.label),
                    &Scalars::new(values),
                );
            }
            let _ = rec.log(
                format!("{prefix}/actions/defender_{}", d.index + 1),
                &Scalars::new(d.probs.iter().map(|&p| p as f64)),
            );
        }
        if let Some(o) = &frame.outcome {
            let _ = rec.log(
                format!("{prefix}/events"),
                &TextLog::new(format!(
                    "episode {} ended at step {}: {} ({})",
                    frame.episode,
                    frame.step,
                    o.outcome,
                    if o.defenders_win {
                        "defenders win"
                    } else {
                        "attackers win"
                    }
                )),
            );
        }
    }

    /// Logs an override change as an event.
    pub fn overrides(&self, prefix: &str, state: &OverrideState) {
        if self.capped() {
            return;
        }
        let items: Vec<String> = state
            .overrides
            .iter()
            .map(|o| {
                format!(
                    "defender {} {}{} = {} ({:?})",
                    o.defender + 1,
                    o.concept,
                    o.opponent
                        .map_or(String::new(), |j| format!(" of opponent {}", j + 1)),
                    o.value,
                    o.mode
                )
            })
            .collect();
        let oracle: Vec<&str> = state.oracle.iter().map(|c| c.name()).collect();
        let _ = self.rec.log(
            format!("{prefix}/events"),
            &TextLog::new(format!(
                "overrides: [{}]; oracle ({}): [{}]",
                items.join("; "),
                state.oracle_mode,
                oracle.join(", ")
            )),
        );
    }

    /// Writes everything buffered so far.
    pub fn flush(&self) {
        let _ = self.rec.flush_blocking();
    }

    /// Flushes and closes the sink (a file gets its clean end), after which logging is buffered.
    pub fn close(&self) {
        self.flush();
        self.rec.disconnect();
    }
}

/// One episode's recorded frames as the bytes of an `.rrd` file.
pub fn episode_rrd(info: &EpisodeInfo, frames: &[Frame], actions: &[String]) -> Result<Vec<u8>> {
    let (rec, storage) = RecordingStreamBuilder::new(APP_ID)
        .memory()
        .context("opening an in-memory Rerun recording")?;
    let log = RerunLog::new(rec);
    log.episode("episode", info, actions);
    for f in frames {
        log.frame("episode", f, &info.schema);
    }
    log.flush();
    drop(log);
    storage
        .drain_as_bytes()
        .context("encoding the Rerun recording")
}

/// The entity of defender `d`'s (0-based) concept group labelled `label`.
fn group_entity(prefix: &str, d: usize, label: &str) -> String {
    format!("{prefix}/concepts/defender_{}/{}", d + 1, slug(label))
}

/// A label as an entity-path part: lower case, words joined by `_`.
fn slug(label: &str) -> String {
    let mut s = String::with_capacity(label.len());
    for ch in label.chars() {
        if ch.is_ascii_alphanumeric() {
            s.push(ch.to_ascii_lowercase());
        } else if !s.ends_with('_') {
            s.push('_');
        }
    }
    s.trim_matches('_').to_string()
}
