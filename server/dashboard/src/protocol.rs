//! The dashboard's wire protocol, version 1: JSON text messages over one WebSocket per browser
//! session, each an object with a `type`. This module is the one definition of the protocol:
//! [`json_schema`] derives its JSON Schema from these types (committed as
//! `docs/protocol.schema.json`), and the shared fixtures in `tests/fixtures/protocol/` are checked
//! against both these types and `web/js/protocol.js`. `docs/protocol.md` shows every message.
//!
//! Client messages are parsed strictly (unknown types and unknown fields are errors); every error
//! is answered with an [`ServerMessage::Error`] and the session goes on.

use intervene_sim::config::MAX_SEVERITY;
use intervene_sim::{
    Concept, ConceptError, ConceptSchema, ConceptValue, GameConfig, OracleMode, TagEvent,
};
use intervene_stats::Proportion;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The version a client must speak.
pub const PROTOCOL_VERSION: u32 = 1;

/// What the browser sends.
#[derive(Clone, Debug, PartialEq, Deserialize, JsonSchema)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ClientMessage {
    /// Start a new episode (every field optional: the current choice is kept).
    NewEpisode {
        /// A model name from `hello.models`.
        model: Option<String>,
        /// `sim` or `real` (the `sim` rules at severity 0 or 1).
        profile: Option<String>,
        /// How far the game is from the simulation, a number in [0, 2]: 0 = `sim`, 1 = `real`
        /// (game.md section 11); wins over `profile`'s severity. Checked by the session, so that
        /// a value of the wrong kind is answered naming this field.
        severity: Option<serde_json::Value>,
        /// `sampled`, `left`, `right` or `random`.
        strategy: Option<String>,
        /// The episode's seed (random when absent).
        seed: Option<u64>,
    },
    /// Playback.
    Control {
        /// `play`, `pause` or `step` (one step, then paused).
        action: ControlAction,
        /// Steps per second while playing.
        speed: Option<f64>,
    },
    /// Force a concept of one defender (or all) at the next step and after.
    Override {
        /// Defender index; absent or null for all defenders.
        defender: Option<usize>,
        /// The concept to force.
        concept: Concept,
        /// The opponent, for Range, Orientation and Position (0-based).
        opponent: Option<usize>,
        /// Strategy: "left" | "right" | "random"; Range: true (in range) | false;
        /// Target: opponent index; Orientation: radians; Position: scaled distance in [-1, 1]
        /// (the choices and bounds of the model's schema). Parsed into a [`ConceptValue`] by
        /// [`override_value`] as the message arrives, so that a value of the wrong kind is
        /// answered naming the concept.
        value: serde_json::Value,
        /// `hold` (until cleared, the default) or `once` (the next step only).
        mode: Option<OverrideMode>,
    },
    /// Remove overrides; absent fields match everything.
    ClearOverride {
        /// Defender index, or all.
        defender: Option<usize>,
        /// Concept, or all.
        concept: Option<Concept>,
        /// Opponent, or all.
        opponent: Option<usize>,
    },
    /// Let the oracle watch these concept groups (empty: off): in `corrective` mode (the paper's
    /// protocol, the default) it sets a group to its true value where the model mispredicts it,
    /// in `overwrite` mode at every step.
    Oracle {
        /// The concepts.
        concepts: Vec<Concept>,
        /// `corrective` (default) or `overwrite`; checked by the session, naming this field.
        mode: Option<serde_json::Value>,
    },
    /// Fork the episode here into twins: `main` keeps the overrides, `twin` runs without any.
    Fork {},
    /// Drop the twin.
    Unfork {},
    /// Show a recorded step of the current episode (pauses playback).
    Seek {
        /// Step number.
        step: u32,
    },
    /// Start a branch of the shown branch at one of its recorded steps, with the overrides and
    /// oracle now in force: it resumes exactly there (the game, its streams, the LSTM state) and
    /// becomes the main pane, the branch it came from the compared one. At most
    /// `limits.max_branches` per episode, the episode itself included.
    Branch {
        /// The step (absent: the step on screen, recorded or live; with `corrections`, the first
        /// corrected step).
        step: Option<u32>,
        /// Corrections to play the branch under (a `blame_result`'s): each sets one defender's
        /// concept group to the truth where it is mispredicted, over its steps, instead of the
        /// oracle; absent: none.
        corrections: Option<Vec<CorrectionView>>,
    },
    /// "Why did it lose?": search the single concept corrections that would have won the
    /// episode (branch 0, ended, lost, played without any intervention); answered with
    /// `blame_result`.
    Blame {},
    /// Show `branch` in the main pane (its overrides become the ones in force) and `compare`
    /// beside it (absent or null: none).
    Switch {
        /// A branch id from `branches`.
        branch: u32,
        /// Another branch id, or none.
        compare: Option<u32>,
    },
    /// Delete a branch and every branch started from it (not the episode itself, branch 0).
    DeleteBranch {
        /// A branch id from `branches`.
        branch: u32,
    },
    /// What-if: the action distribution of `defender` with each option of one concept group
    /// forced now, on top of what is forced already (answered with [`ServerMessage::Preview`]).
    Preview {
        /// Defender index (0-based).
        defender: usize,
        /// The concept.
        concept: Concept,
        /// The opponent, for Range, Orientation and Position (0-based).
        opponent: Option<usize>,
    },
    /// Run `episodes` episodes (the same seeds twice) with and without the current intervention.
    Batch {
        /// Number of episodes.
        episodes: u64,
        /// Seed of the episode seeds (random when absent).
        seed: Option<u64>,
    },
}

/// A client message, fully typed: what [`parse_client`] yields and the session handles. It is
/// [`ClientMessage`] (the wire's shape, from which the JSON Schema is generated) with every field
/// that the wire carries as free JSON parsed and checked: an override's value into a
/// [`ConceptValue`] of its concept, a severity into a number in range, an oracle mode into an
/// [`OracleMode`], the defaults filled in.
#[derive(Clone, Debug, PartialEq)]
pub enum Request {
    /// [`ClientMessage::NewEpisode`].
    NewEpisode {
        /// A model name from `hello.models`.
        model: Option<String>,
        /// `sim` or `real`.
        profile: Option<String>,
        /// In [0, `MAX_SEVERITY`].
        severity: Option<f32>,
        /// `sampled`, `left`, `right` or `random`.
        strategy: Option<String>,
        /// The episode's seed.
        seed: Option<u64>,
    },
    /// [`ClientMessage::Control`].
    Control {
        /// Play, pause or step.
        action: ControlAction,
        /// Steps per second.
        speed: Option<f64>,
    },
    /// [`ClientMessage::Override`].
    Override {
        /// Defender index; `None` for all.
        defender: Option<usize>,
        /// The opponent, for per-opponent concepts.
        opponent: Option<usize>,
        /// The value, typed and carrying its concept (its bounds against the model's schema are
        /// checked when set).
        value: ConceptValue,
        /// Hold or once.
        mode: OverrideMode,
    },
    /// [`ClientMessage::ClearOverride`].
    ClearOverride {
        /// Defender index, or all.
        defender: Option<usize>,
        /// Concept, or all.
        concept: Option<Concept>,
        /// Opponent, or all.
        opponent: Option<usize>,
    },
    /// [`ClientMessage::Oracle`].
    Oracle {
        /// The concepts.
        concepts: Vec<Concept>,
        /// Corrective (the default) or overwrite.
        mode: OracleMode,
    },
    /// [`ClientMessage::Fork`].
    Fork,
    /// [`ClientMessage::Unfork`].
    Unfork,
    /// [`ClientMessage::Seek`].
    Seek {
        /// Step number.
        step: u32,
    },
    /// [`ClientMessage::Branch`].
    Branch {
        /// The step, or the one on screen (the first corrected one, with corrections).
        step: Option<u32>,
        /// Corrections to play it under, their steps checked to be in order.
        corrections: Vec<intervene_blame::Correction>,
    },
    /// [`ClientMessage::Blame`].
    Blame,
    /// [`ClientMessage::Switch`].
    Switch {
        /// The main pane's branch.
        branch: u32,
        /// The compared branch.
        compare: Option<u32>,
    },
    /// [`ClientMessage::DeleteBranch`].
    DeleteBranch {
        /// The branch.
        branch: u32,
    },
    /// [`ClientMessage::Preview`].
    Preview {
        /// Defender index.
        defender: usize,
        /// The concept.
        concept: Concept,
        /// The opponent.
        opponent: Option<usize>,
    },
    /// [`ClientMessage::Batch`].
    Batch {
        /// Number of episodes.
        episodes: u64,
        /// Seed of the episode seeds.
        seed: Option<u64>,
    },
}

impl Request {
    /// Types a wire message; the error is ready to send and names the field.
    pub fn from_wire(msg: ClientMessage) -> Result<Self, ServerMessage> {
        Ok(match msg {
            ClientMessage::NewEpisode {
                model,
                profile,
                severity,
                strategy,
                seed,
            } => Request::NewEpisode {
                model,
                profile,
                severity: severity.as_ref().map(severity_of).transpose()?,
                strategy,
                seed,
            },
            ClientMessage::Control { action, speed } => Request::Control { action, speed },
            ClientMessage::Override {
                defender,
                concept,
                opponent,
                value,
                mode,
            } => Request::Override {
                defender,
                opponent,
                value: override_value(concept, &value)?,
                mode: mode.unwrap_or_default(),
            },
            ClientMessage::ClearOverride {
                defender,
                concept,
                opponent,
            } => Request::ClearOverride {
                defender,
                concept,
                opponent,
            },
            ClientMessage::Oracle { concepts, mode } => Request::Oracle {
                concepts,
                mode: mode
                    .as_ref()
                    .map(oracle_mode_of)
                    .transpose()?
                    .unwrap_or_default(),
            },
            ClientMessage::Fork {} => Request::Fork,
            ClientMessage::Unfork {} => Request::Unfork,
            ClientMessage::Seek { step } => Request::Seek { step },
            ClientMessage::Branch { step, corrections } => Request::Branch {
                step,
                corrections: corrections
                    .unwrap_or_default()
                    .iter()
                    .map(CorrectionView::to_correction)
                    .collect::<Result<_, _>>()?,
            },
            ClientMessage::Blame {} => Request::Blame,
            ClientMessage::Switch { branch, compare } => Request::Switch { branch, compare },
            ClientMessage::DeleteBranch { branch } => Request::DeleteBranch { branch },
            ClientMessage::Preview {
                defender,
                concept,
                opponent,
            } => Request::Preview {
                defender,
                concept,
                opponent,
            },
            ClientMessage::Batch { episodes, seed } => Request::Batch { episodes, seed },
        })
    }
}

/// A new episode's `severity` field: a number in [0, `MAX_SEVERITY`].
fn severity_of(value: &serde_json::Value) -> Result<f32, ServerMessage> {
    let Some(x) = value.as_f64() else {
        return Err(error(
            ErrorCode::BadMessage,
            format!("severity must be a number from 0 to {MAX_SEVERITY} (got {value})"),
        ));
    };
    let game = GameConfig::sim().with_severity(x as f32);
    match game.validate() {
        Ok(()) => Ok(x as f32),
        Err(e) => Err(error(
            ErrorCode::OutOfRange,
            format!("severity must be a number from 0 to {MAX_SEVERITY} (got {value}): {e}"),
        )),
    }
}

/// An oracle message's `mode` field: `corrective` or `overwrite`.
fn oracle_mode_of(value: &serde_json::Value) -> Result<OracleMode, ServerMessage> {
    match value.as_str() {
        Some(s) => s
            .parse()
            .map_err(|e: String| error(ErrorCode::OutOfRange, format!("mode: {e}"))),
        None => Err(error(
            ErrorCode::BadMessage,
            format!("mode must be \"corrective\" or \"overwrite\" (got {value})"),
        )),
    }
}

/// Playback commands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ControlAction {
    /// Run at the chosen speed.
    Play,
    /// Stop.
    Pause,
    /// One step, then pause.
    Step,
}

/// How long an override lasts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum OverrideMode {
    /// Until cleared.
    #[default]
    Hold,
    /// For the next step only.
    Once,
}

/// Which of the two twins a frame belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Pane {
    /// The episode (with the operator's overrides).
    Main,
    /// The forked twin without overrides.
    Twin,
}

/// What the server sends.
#[derive(Clone, Debug, Serialize, JsonSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    /// First message of a session.
    Hello(Hello),
    /// A new episode began.
    Episode(EpisodeInfo),
    /// One step of one pane.
    Frame(Box<Frame>),
    /// The overrides and oracle groups now in force.
    Overrides(OverrideState),
    /// The episode was forked.
    Forked {
        /// Step at which the twins split.
        step: u32,
    },
    /// The twin was dropped.
    Unforked {},
    /// What "Why did it lose?" found.
    BlameResult(BlameView),
    /// The live step's suggestion, once the model's calibration on the game came in (the frame
    /// of that step said `calibrating`).
    Suggestion(SuggestionUpdate),
    /// The episode's branches, which one the main pane shows and which one is compared; sent
    /// whenever one starts, ends, is switched to or deleted.
    Branches(BranchTree),
    /// A batch comparison is running.
    BatchProgress {
        /// Episodes done (both arms).
        done: u64,
        /// Episodes in all.
        total: u64,
    },
    /// A batch comparison finished.
    BatchResult(BatchResult),
    /// The answer to a what-if preview.
    Preview(Preview),
    /// A request was refused; the session goes on.
    Error {
        /// Machine-readable kind.
        code: ErrorCode,
        /// What was wrong.
        message: String,
    },
}

/// One correction: a defender's concept group set to the truth where it is mispredicted, over
/// steps `from_step..=to_step` (`intervene replay --correct DEFENDER:CONCEPT[.OPP]:FROM-TO`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CorrectionView {
    /// The defender (0-based).
    pub defender: usize,
    /// The group's concept.
    pub concept: Concept,
    /// The opponent of a per-opponent group (Range, Orientation, Position; 0-based).
    pub opponent: Option<usize>,
    /// First corrected step.
    pub from_step: u32,
    /// Last corrected step (inclusive).
    pub to_step: u32,
}

impl CorrectionView {
    fn to_correction(&self) -> Result<intervene_blame::Correction, ServerMessage> {
        if self.to_step < self.from_step {
            return Err(error(
                ErrorCode::OutOfRange,
                format!(
                    "corrections: to_step {} is before from_step {}",
                    self.to_step, self.from_step
                ),
            ));
        }
        Ok(intervene_blame::Correction {
            defender: self.defender,
            concept: self.concept,
            opponent: self.opponent,
            from_step: self.from_step,
            to_step: self.to_step,
        })
    }
}

impl From<&intervene_blame::Correction> for CorrectionView {
    fn from(c: &intervene_blame::Correction) -> Self {
        Self {
            defender: c.defender,
            concept: c.concept,
            opponent: c.opponent,
            from_step: c.from_step,
            to_step: c.to_step,
        }
    }
}

/// A set of corrections and how the episode replayed under them ended.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct BlameTry {
    /// The corrections (one, or two for a pair).
    pub corrections: Vec<CorrectionView>,
    /// The same as `intervene replay` arguments: `--correct` values, space-separated.
    pub correct: String,
    /// How the replay ended.
    pub outcome: OutcomeView,
    /// Its length in steps.
    pub length: u32,
    /// The first step whose state differs from the original's.
    pub departs_at: Option<u32>,
}

/// What "Why did it lose?" found for an episode.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct BlameView {
    /// Episode number within the session.
    pub episode: u64,
    /// The episode's seed (`intervene replay --episode-seed`).
    pub seed: u64,
    /// Its length in steps.
    pub length: u32,
    /// Every single correction that wins it, earliest first, then shortest.
    pub rescues: Vec<BlameTry>,
    /// Where none does: the correction that keeps the fort safe longest.
    pub longest: Option<BlameTry>,
    /// Where none does: the first pair that wins, or else the longest-lasting pair.
    pub best_pair: Option<BlameTry>,
    /// Replays searched.
    pub candidates: usize,
}

/// An episode's tree of branches.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct BranchTree {
    /// Episode number within the session.
    pub episode: u64,
    /// The branch in the main pane.
    pub active: u32,
    /// The branch in the twin pane, if any.
    pub compare: Option<u32>,
    /// Most branches an episode may hold, itself (branch 0) included.
    pub cap: usize,
    /// Every branch, in the order they were started.
    pub branches: Vec<BranchInfo>,
}

/// One branch of an episode.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct BranchInfo {
    /// Its id (0: the episode itself).
    pub id: u32,
    /// The branch it was started from (none for branch 0).
    pub parent: Option<u32>,
    /// The step it starts at: before it, its steps are its parent's.
    pub start: u32,
    /// What it was started with: `none`, or the overrides and oracle then in force.
    pub intervention: String,
    /// Its last step so far.
    pub step: u32,
    /// How it ended, once it has.
    pub outcome: Option<OutcomeView>,
    /// Started by `fork` as the plain twin: `unfork` deletes it (another compared branch only
    /// stops being compared).
    pub fork: bool,
}

/// Kinds of errors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// Not JSON, or not an object with a known `type` and the right fields.
    BadMessage,
    /// An index or value outside its range.
    OutOfRange,
    /// The message exceeds the size limit.
    TooLarge,
    /// Too many messages per second.
    RateLimited,
    /// The request does not apply (a concept the model lacks, a fork while forked...).
    Unsupported,
    /// A batch is already running.
    Busy,
}

/// The session's opening message.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct Hello {
    /// [`PROTOCOL_VERSION`].
    pub protocol: u32,
    /// Server name and version.
    pub server: String,
    /// This session's id.
    pub session: String,
    /// Models that can be played.
    pub models: Vec<ModelInfo>,
    /// Game profiles.
    pub profiles: Vec<String>,
    /// Largest severity a `new_episode` may ask for (the smallest is 0).
    pub max_severity: f32,
    /// Attacker strategy choices.
    pub strategies: Vec<String>,
    /// Action names, in index order.
    pub actions: Vec<String>,
    /// Limits the server enforces.
    pub limits: Limits,
}

/// One playable model.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct ModelInfo {
    /// Name to ask for.
    pub name: String,
    /// `hard`, `soft`, `base` or `custom`.
    pub variant: String,
    /// Team sizes it plays.
    pub teams: String,
    /// Its concept layout.
    pub schema: ConceptSchema,
    /// Whether the weights are trained (false: freshly initialised, as a stand-in).
    pub trained: bool,
}

/// Limits on what a session may ask.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct Limits {
    /// Largest accepted message, bytes.
    pub max_message_bytes: usize,
    /// Messages per second allowed (burst of twice this).
    pub max_messages_per_second: f64,
    /// Largest batch comparison, episodes.
    pub max_batch_episodes: u64,
    /// Fastest playback, steps per second.
    pub max_speed: f64,
    /// Most branches an episode may hold, the episode itself included.
    pub max_branches: usize,
}

/// A new episode.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct EpisodeInfo {
    /// Episode number within the session.
    pub episode: u64,
    /// Model name.
    pub model: String,
    /// Team sizes.
    pub teams: String,
    /// Game profile: `sim` (severity 0), `real` (severity 1) or `real@S`.
    pub profile: String,
    /// How far the game is from the simulation: 0 = `sim`, 1 = `real`, up to `max_severity`.
    pub severity: f32,
    /// How the strategy was chosen.
    pub strategy_choice: String,
    /// The attackers' strategy this episode.
    pub strategy: String,
    /// The episode's seed.
    pub seed: u64,
    /// The model's concept layout.
    pub schema: ConceptSchema,
    /// Geometry to draw.
    pub arena: ArenaInfo,
}

/// Arena geometry.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct ArenaInfo {
    /// `[x_min, x_max]`.
    pub x_bounds: [f32; 2],
    /// `[y_min, y_max]`.
    pub y_bounds: [f32; 2],
    /// Fort centre.
    pub fort_center: [f32; 2],
    /// Fort radius.
    pub fort_radius: f32,
    /// Agent radius.
    pub agent_radius: f32,
    /// Tag reach.
    pub tag_range: f32,
    /// Tag half angle, radians.
    pub tag_half_angle: f32,
    /// Episode step limit.
    pub max_steps: u32,
}

/// One step of one pane: the state, and what the policy makes of it (its action is executed by
/// the next step).
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct Frame {
    /// Which twin.
    pub pane: Pane,
    /// The branch it is a step of (0: the episode itself).
    pub branch: u32,
    /// Episode number within the session.
    pub episode: u64,
    /// Step number (0 is the spawn).
    pub step: u32,
    /// False for a recorded step shown by `seek`.
    pub live: bool,
    /// Whether playback is running.
    pub playing: bool,
    /// Every agent, defenders first.
    pub agents: Vec<AgentView>,
    /// Per defender: the policy's view of this state.
    pub defenders: Vec<DefenderView>,
    /// Mean error of the applied concepts against the oracle this step, per concept
    /// (1 - accuracy, or squared error).
    pub concept_errors: BTreeMap<Concept, f64>,
    /// Each defender's reward for the step that led here.
    pub rewards: Vec<f32>,
    /// Set on the episode's last step.
    pub outcome: Option<OutcomeView>,
    /// Comparison with the other twin, when forked.
    pub twin: Option<TwinView>,
    /// The concept group the suggestion rule would have the operator check now (main pane, a
    /// model with concepts; none on the twin pane and for `base`).
    pub suggestion: Option<SuggestionView>,
}

/// One agent.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct AgentView {
    /// `defender` or `attacker`.
    pub team: &'static str,
    /// Index within its team.
    pub index: usize,
    /// Centre.
    pub pos: [f32; 2],
    /// Heading, radians.
    pub heading: f32,
    /// Velocity.
    pub vel: [f32; 2],
    /// In play.
    pub alive: bool,
    /// Tagged and driving off (`real`).
    pub obstacle: bool,
    /// The action executed in the step that led here.
    pub action: String,
    /// What its tag did in that step.
    pub tag: TagEvent,
}

/// One defender's policy output on this state.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct DefenderView {
    /// Defender index.
    pub index: usize,
    /// Action probabilities, in `hello.actions` order.
    pub probs: Vec<f32>,
    /// The action chosen (executed by the next step).
    pub action: String,
    /// Value estimate (normalised units).
    pub value: f32,
    /// Predicted concept nodes (the schema's layout).
    pub predicted: Vec<f32>,
    /// Concept nodes as applied to the heads.
    pub applied: Vec<f32>,
    /// The oracle's true concept nodes.
    pub oracle: Vec<f32>,
    /// Which nodes an override or the oracle forced.
    pub overridden: Vec<bool>,
    /// Where any node of this defender was forced: the action probabilities the same state gives
    /// without any intervention; `null` otherwise.
    pub probs_plain: Option<Vec<f32>>,
}

/// A what-if preview: one defender's action distribution with each option of a concept group
/// forced at the current step.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct Preview {
    /// Episode number within the session.
    pub episode: u64,
    /// The step the distributions are for (the main pane's current frame).
    pub step: u32,
    /// Defender index.
    pub defender: usize,
    /// The concept.
    pub concept: Concept,
    /// The opponent, for per-opponent concepts.
    pub opponent: Option<usize>,
    /// One per choice of a discrete group (in choice order), or evenly spaced values over a
    /// continuous group's bounds.
    pub options: Vec<PreviewOption>,
}

/// One option of a [`Preview`].
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct PreviewOption {
    /// The value forced.
    pub value: ConceptValue,
    /// Its label (the choice's, or the value written out).
    pub label: String,
    /// Action probabilities with it forced, in `hello.actions` order.
    pub probs: Vec<f32>,
}

/// How an episode ended.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct OutcomeView {
    /// `fort_reached`, `all_tagged` or `time_limit`.
    pub outcome: String,
    /// Whether the defenders won.
    pub defenders_win: bool,
}

/// How the twins compare at this step.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct TwinView {
    /// The compared branch.
    pub branch: u32,
    /// Step at which the two branches split (where the later-started one begins).
    pub forked_at: u32,
    /// First step at which the twins' states differ, once they do.
    pub diverged_at: Option<u32>,
    /// Per defender: total variation distance between the twins' action distributions.
    pub action_tv: Vec<f32>,
}

/// The suggestion rule at this step (`intervene_policy::suggest`): of every defender's concept
/// groups not already forced and about an agent still in play, the one whose uncertainty times
/// the largest distance by which forcing it could move the defender's action distribution is
/// largest. What the model itself knows: never the step's truth, nor the future.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct SuggestionView {
    /// `ready`, or `calibrating` while the model's continuous concepts' miss rates on this game
    /// (their uncertainty: the models have no error head) are measured; no pick until then.
    pub status: SuggestionStatus,
    /// The pick; none where nothing is left to check (every group forced, no group that would
    /// move the actions, or the episode over).
    pub pick: Option<SuggestedGroup>,
}

/// A suggestion for a step whose frame was sent before it could be made.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct SuggestionUpdate {
    /// Episode number within the session.
    pub episode: u64,
    /// The main pane's branch.
    pub branch: u32,
    /// The step (of the main pane's live frame) it belongs to.
    pub step: u32,
    /// What that frame's `suggestion` is now.
    pub suggestion: SuggestionView,
}

/// Whether a suggestion can be made yet.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SuggestionStatus {
    /// The pick is the rule's.
    Ready,
    /// The model's miss rates on this game are being measured.
    Calibrating,
}

/// The group the rule picks.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct SuggestedGroup {
    /// Defender index.
    pub defender: usize,
    /// Index into the model's `schema.groups`.
    pub group: usize,
    /// Its concept.
    pub concept: Concept,
    /// The opponent a per-opponent group is about; none for Strategy and Target.
    pub opponent: Option<usize>,
    /// The group's label, such as "Orientation: opponent 2".
    pub label: String,
    /// The probability that it is wrong: a discrete group's 1 - its largest probability, a
    /// continuous group's concept's miss rate on calibration episodes of this game.
    pub uncertainty: f64,
    /// The largest total variation distance by which forcing one of its options moves the
    /// defender's action distribution at this step.
    pub shift: f64,
    /// `uncertainty * shift`, what the rule ranks by.
    pub score: f64,
}

/// The overrides in force.
#[derive(Clone, Debug, Default, Serialize, JsonSchema)]
pub struct OverrideState {
    /// Operator overrides.
    pub overrides: Vec<OverrideItem>,
    /// Concepts the oracle watches.
    pub oracle: Vec<Concept>,
    /// How it intervenes on them: `corrective` or `overwrite`.
    pub oracle_mode: OracleMode,
}

/// One operator override.
#[derive(Clone, Debug, PartialEq, Serialize, JsonSchema)]
pub struct OverrideItem {
    /// Defender index.
    pub defender: usize,
    /// Concept.
    pub concept: Concept,
    /// Opponent, for per-opponent concepts.
    pub opponent: Option<usize>,
    /// The forced value (on the wire, the bare JSON value the override sent).
    pub value: ConceptValue,
    /// Hold or once.
    pub mode: OverrideMode,
}

/// A batch comparison's outcome.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct BatchResult {
    /// The session's episode number when the batch was asked for.
    pub episode: u64,
    /// The model compared.
    pub model: String,
    /// Episodes per arm.
    pub episodes: u64,
    /// Seed of the episode seeds (the same for both arms).
    pub seed: u64,
    /// The intervention compared, in words.
    pub intervention: String,
    /// Defender win rate with the intervention.
    pub intervened: Proportion,
    /// Defender win rate without it.
    pub predicted: Proportion,
    /// Fisher's exact test of the two win rates, two-sided (as if the arms were independent).
    pub fisher_p: f64,
    /// McNemar's exact test, two-sided, on the paired episodes (both arms play the same episode
    /// seeds): the test to read, since it uses the pairing.
    pub mcnemar_p: f64,
}

/// Parses an override's value for `concept`; the error is ready to send.
pub fn override_value(
    concept: Concept,
    value: &serde_json::Value,
) -> Result<ConceptValue, ServerMessage> {
    ConceptValue::from_json(concept, value).map_err(concept_error)
}

/// A concept the model lacks is `unsupported`; any other misfit (a missing or extra opponent, a
/// value of the wrong kind or out of bounds) is `out_of_range`.
pub fn concept_error(e: ConceptError) -> ServerMessage {
    let code = match e {
        ConceptError::NotInModel { .. } => ErrorCode::Unsupported,
        _ => ErrorCode::OutOfRange,
    };
    error(code, e.to_string())
}

/// Parses one client message into a typed [`Request`]; the error is ready to send.
pub fn parse_client(text: &str, max_bytes: usize) -> Result<Request, ServerMessage> {
    if text.len() > max_bytes {
        return Err(error(
            ErrorCode::TooLarge,
            format!(
                "message of {} bytes exceeds the limit of {max_bytes}",
                text.len()
            ),
        ));
    }
    // serde reads an internally tagged enum from an array too (`["fork"]`); the protocol's
    // messages are objects only.
    if !text.trim_start().starts_with('{') {
        return Err(error(
            ErrorCode::BadMessage,
            "a message is a JSON object with a \"type\" field",
        ));
    }
    let wire: ClientMessage =
        serde_json::from_str(text).map_err(|e| error(ErrorCode::BadMessage, e.to_string()))?;
    Request::from_wire(wire)
}

/// The protocol's JSON Schema (draft 2020-12), derived from the types above: its `$defs` hold
/// `ClientMessage` and `ServerMessage` and everything they refer to, and its root is an object
/// with a `client` and a `server` property, one of each.
pub fn json_schema() -> serde_json::Value {
    /// Both directions, so that one document defines every message.
    #[derive(JsonSchema)]
    #[schemars(title = "Intervene dashboard protocol")]
    #[allow(dead_code)]
    struct Protocol {
        /// What the browser sends.
        client: ClientMessage,
        /// What the server sends.
        server: ServerMessage,
    }
    schemars::schema_for!(Protocol).to_value()
}

/// An error message.
pub fn error(code: ErrorCode, message: impl Into<String>) -> ServerMessage {
    ServerMessage::Error {
        code,
        message: message.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_client_message() {
        let ok = [
            r#"{"type":"new_episode","model":"hard-2v2","profile":"real","strategy":"left","seed":3}"#,
            r#"{"type":"new_episode"}"#,
            r#"{"type":"new_episode","severity":1.5}"#,
            r#"{"type":"new_episode","profile":"sim","severity":0.5}"#,
            r#"{"type":"control","action":"play","speed":10}"#,
            r#"{"type":"override","defender":0,"concept":"strategy","value":"left"}"#,
            r#"{"type":"override","defender":null,"concept":"range","opponent":1,"value":true,"mode":"once"}"#,
            r#"{"type":"clear_override"}"#,
            r#"{"type":"oracle","concepts":["range","target"]}"#,
            r#"{"type":"oracle","concepts":["range"],"mode":"overwrite"}"#,
            r#"{"type":"fork"}"#,
            r#"{"type":"unfork"}"#,
            r#"{"type":"seek","step":4}"#,
            r#"{"type":"batch","episodes":20}"#,
        ];
        for m in ok {
            parse_client(m, 4096).unwrap_or_else(|e| panic!("{m}: {e:?}"));
        }
    }

    #[test]
    fn refuses_malformed_messages_with_a_reason() {
        for (m, code) in [
            ("not json", ErrorCode::BadMessage),
            (r#"{"kind":"fork"}"#, ErrorCode::BadMessage),
            (r#"{"type":"explode"}"#, ErrorCode::BadMessage),
            (r#"{"type":"seek","step":-1}"#, ErrorCode::BadMessage),
            (
                r#"{"type":"seek","step":1,"extra":2}"#,
                ErrorCode::BadMessage,
            ),
            (
                r#"{"type":"override","concept":"mood","value":1}"#,
                ErrorCode::BadMessage,
            ),
            (
                r#"{"type":"control","action":"rewind"}"#,
                ErrorCode::BadMessage,
            ),
        ] {
            match parse_client(m, 4096) {
                Err(ServerMessage::Error { code: c, message }) => {
                    assert_eq!(c, code, "{m}");
                    assert!(!message.is_empty());
                }
                other => panic!("{m}: {other:?}"),
            }
        }
        let big = format!(r#"{{"type":"fork","pad":"{}"}}"#, "x".repeat(5000));
        assert!(matches!(
            parse_client(&big, 4096),
            Err(ServerMessage::Error {
                code: ErrorCode::TooLarge,
                ..
            })
        ));
    }

    #[test]
    fn free_json_fields_are_typed_at_the_boundary() {
        let parse = |m: &str| parse_client(m, 4096);
        match parse(r#"{"type":"override","concept":"strategy","value":"left"}"#) {
            Ok(Request::Override {
                defender: None,
                value: ConceptValue::Strategy(intervene_sim::Strategy::Left),
                mode: OverrideMode::Hold,
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
        match parse(r#"{"type":"override","concept":"range","opponent":1,"value":true}"#) {
            Ok(Request::Override {
                value: ConceptValue::Range(true),
                opponent: Some(1),
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
        // A value of the wrong kind, or out of its bounds, never reaches the session.
        for (m, concept) in [
            (
                r#"{"type":"override","concept":"strategy","value":3}"#,
                "strategy",
            ),
            (
                r#"{"type":"override","concept":"position","opponent":0,"value":3}"#,
                "position",
            ),
        ] {
            match parse(m) {
                Err(ServerMessage::Error { code, message }) => {
                    assert_eq!(code, ErrorCode::OutOfRange, "{m}");
                    assert!(message.contains(concept), "{message}");
                }
                other => panic!("{m}: {other:?}"),
            }
        }
        assert_eq!(
            parse(r#"{"type":"new_episode","severity":1.5}"#).unwrap(),
            Request::NewEpisode {
                model: None,
                profile: None,
                severity: Some(1.5),
                strategy: None,
                seed: None
            }
        );
        for (m, code) in [
            (
                r#"{"type":"new_episode","severity":9}"#,
                ErrorCode::OutOfRange,
            ),
            (
                r#"{"type":"new_episode","severity":"high"}"#,
                ErrorCode::BadMessage,
            ),
            (
                r#"{"type":"oracle","concepts":[],"mode":"sometimes"}"#,
                ErrorCode::OutOfRange,
            ),
            (
                r#"{"type":"oracle","concepts":[],"mode":1}"#,
                ErrorCode::BadMessage,
            ),
        ] {
            match parse(m) {
                Err(ServerMessage::Error { code: c, .. }) => assert_eq!(c, code, "{m}"),
                other => panic!("{m}: {other:?}"),
            }
        }
        assert_eq!(
            parse(r#"{"type":"oracle","concepts":["range"]}"#).unwrap(),
            Request::Oracle {
                concepts: vec![Concept::Range],
                mode: OracleMode::Corrective
            }
        );
    }

    #[test]
    fn server_messages_carry_their_type() {
        let m = serde_json::to_value(error(ErrorCode::OutOfRange, "defender 9")).unwrap();
        assert_eq!(m["type"], "error");
        assert_eq!(m["code"], "out_of_range");
        let f = serde_json::to_value(ServerMessage::Forked { step: 3 }).unwrap();
        assert_eq!(f, serde_json::json!({"type": "forked", "step": 3}));
    }
}
