//! Streaming sessions to the Rerun viewer (`--rerun-save`, `--rerun-connect`, `--rerun-spawn`) and
//! exporting one episode as a `.rrd` recording.
//!
//! Entities, under `sessions/<id>` (live) or at the root (export), on the `step` timeline:
//! `arena/bounds` and `arena/fort` (static line strips), `arena/defenders` and `arena/attackers`
//! (points, tagged ones grey), `arena/headings` (arrows), `concepts/defender_<d>/<node>/{predicted,
//! applied,true}` (scalars, one per concept node), `actions/defender_<d>/<action>` (scalars, the
//! action distribution), and `events` (text log: episode starts, overrides, outcomes).

use intervene_sim::Named;
use crate::protocol::{EpisodeInfo, Frame, OverrideState};
use anyhow::{Context, Result};
use intervene_sim::ConceptSchema;
use rerun::{
    Arrows2D, LineStrips2D, Points2D, RecordingStream, RecordingStreamBuilder, Scalars, TextLog,
};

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
}

const APP_ID: &str = "intervene";
const GREEN: [u8; 4] = [46, 160, 67, 255];
const RED: [u8; 4] = [215, 58, 73, 255];
const GREY: [u8; 4] = [140, 140, 140, 255];

impl RerunLog {
    /// Opens the live stream.
    pub fn open(target: &RerunTarget) -> Result<Self> {
        let builder = RecordingStreamBuilder::new(APP_ID);
        let rec = match target {
            RerunTarget::Save(path) => builder
                .save(path)
                .with_context(|| format!("opening {} for Rerun", path.display()))?,
            RerunTarget::Connect(url) => builder
                .connect_grpc_opts(url.clone())
                .with_context(|| format!("connecting to the Rerun viewer at {url}"))?,
            RerunTarget::Spawn => builder
                .spawn()
                .context("spawning the Rerun viewer (is `rerun` on the PATH?)")?,
        };
        Ok(Self { rec })
    }

    /// Logs the start of an episode: the arena (static) and an event.
    pub fn episode(&self, prefix: &str, info: &EpisodeInfo) {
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
    pub fn frame(&self, prefix: &str, frame: &Frame, schema: &ConceptSchema, actions: &[String]) {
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
            for (i, label) in schema.node_labels.iter().enumerate() {
                let base = format!("{prefix}/concepts/defender_{}/{}", d.index + 1, slug(label));
                for (name, values) in [
                    ("predicted", &d.predicted),
                    ("applied", &d.applied),
                    ("true", &d.oracle),
                ] {
                    if let Some(v) = values.get(i) {
                        let _ = rec.log(format!("{base}/{name}"), &Scalars::single(*v as f64));
                    }
                }
            }
            for (k, p) in d.probs.iter().enumerate() {
                let _ = rec.log(
                    format!(
                        "{prefix}/actions/defender_{}/{}",
                        d.index + 1,
                        actions.get(k).map_or("?", |s| s.as_str())
                    ),
                    &Scalars::single(*p as f64),
                );
            }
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
    let log = RerunLog { rec };
    log.episode("episode", info);
    for f in frames {
        log.frame("episode", f, &info.schema, actions);
    }
    log.flush();
    drop(log);
    storage
        .drain_as_bytes()
        .context("encoding the Rerun recording")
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
