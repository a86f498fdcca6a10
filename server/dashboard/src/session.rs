//! One browser session's state and logic, free of networking so that it can be tested directly:
//! the episode and its tree of branches stepped by the real simulator and the real concept
//! policy, the operator's overrides and the oracle (the paper's corrective protocol by default),
//! the game's severity (0 = `sim`, 1 = `real`, up to 2; game.md section 11), playback, the
//! recorded steps with all that resuming exactly at each needs (rewind), and batch comparisons.
//! The server (`server.rs`) feeds it client messages and ticks, and sends what it returns.
//!
//! Branches: branch 0 is the episode; a branch starts at a recorded step of another with the
//! overrides then in force, from that step's [`Resume`] point (the game with its three streams,
//! the defenders' LSTM state before the policy acted, the action stream), so a branch with no
//! intervention replays its parent bit for bit. The main pane shows one branch (the active one,
//! under the operator's overrides), the twin pane another (under its own). Memory: per recorded
//! step a frame and a resume point (the resume point is 7.9 KB for 5v5; `intervene-blame`'s
//! snapshot test bounds the same state), at most [`MAX_BRANCHES`] branches of at most
//! `max_steps + 1` steps each.

use crate::calibration::{CalibrationJob, GameKey};
use crate::models::Model;
use crate::overrides::Overrides;
use crate::protocol::{
    error, AgentView, ArenaInfo, BatchResult, BranchInfo, BranchTree, ControlAction, DefenderView,
    EpisodeInfo, ErrorCode, Frame, Hello, Limits, ModelInfo, OutcomeView, OverrideMode,
    OverrideState, Pane, Preview, PreviewOption, Request, ServerMessage, SuggestedGroup,
    SuggestionStatus, SuggestionUpdate, SuggestionView, TwinView, PROTOCOL_VERSION,
};
use burn::tensor::Device;
use intervene_blame::Correction;
use intervene_policy::agent::{AgentSnapshot, AgentStep, Oracle, PolicyAgent, Sampling};
use intervene_policy::loss::ConceptErrors;
use intervene_sim::config::MAX_SEVERITY;
use intervene_sim::rng::{derive_seed, Rng};
use intervene_sim::Named;
use intervene_sim::{Action, Concept, ConceptValue, Env, GameConfig, OracleMode, StrategyChoice};
use intervene_stats::paired_arms;
use std::sync::Arc;

/// Most branches an episode holds, the episode itself (branch 0) included: with 5v5's 100 steps,
/// at most about 16 x 101 frames and resume points per session.
pub const MAX_BRANCHES: usize = 16;

/// Limits a session enforces on requests.
#[derive(Clone, Debug)]
pub struct SessionLimits {
    /// Largest batch comparison.
    pub max_batch_episodes: u64,
    /// Fastest playback, steps per second.
    pub max_speed: f64,
}

/// Where a track can resume exactly before the policy acts at one step.
#[derive(Clone)]
struct Resume {
    /// The game, with its attackers' and sensor-noise streams.
    env: Env,
    /// The defenders' LSTM state before the policy acted.
    agent: AgentSnapshot,
    /// The action stream before that step's draws.
    rng: Rng,
}

/// One pane's game: an env, the policy playing it, and its action-sampling stream.
#[derive(Clone)]
struct Track {
    env: Env,
    agent: PolicyAgent,
    rng: Rng,
    /// `rng` as it was before `step`'s actions were drawn (a fork redraws them from here).
    rng_before: Rng,
    /// The LSTM state before the policy acted on the current state.
    before: AgentSnapshot,
    /// Blame corrections it plays under (a branch opened from "Why did it lose?").
    corrections: Vec<Correction>,
    /// The policy's output on the current state (its actions run at the next step), with the
    /// nodes that operator overrides and the oracle forced in it.
    step: AgentStep,
}

/// The oracle a track plays under: its blame corrections where it has any (the corrective oracle
/// on their groups and steps only), else the operator's.
fn oracle_of(
    overrides: &Overrides,
    corrections: &[Correction],
    model: &Model,
    env: &Env,
) -> Option<Oracle> {
    if corrections.is_empty() {
        return overrides.oracle();
    }
    intervene_blame::scoped_oracle(
        model.policy.schema(),
        env.teams().defenders,
        &[(corrections, env.steps())],
    )
}

/// The policy's output on `env`'s current state under `overrides` (operator nodes, and the oracle
/// on the predictions) and a branch's corrections.
fn act(
    agent: &mut PolicyAgent,
    env: &Env,
    overrides: &Overrides,
    corrections: &[Correction],
    model: &Model,
    rng: &mut Rng,
) -> AgentStep {
    let operator = overrides.operator_nodes(model.policy.schema().len(), env.teams().defenders);
    let oracle = oracle_of(overrides, corrections, model, env);
    agent.act_with_oracle(env, Some(&operator), oracle.as_ref(), Sampling::Sample, rng)
}

impl Track {
    fn new(env: Env, model: &Model, device: &Device, overrides: &Overrides) -> Self {
        let nd = env.teams().defenders;
        let agent = PolicyAgent::new(&model.policy, nd, device);
        let rng = Rng::new(derive_seed(env.seed(), 7));
        Self::start(env, agent, rng, model, overrides, Vec::new())
    }

    /// The track resumed at a recorded step, the policy acting there under `overrides`.
    fn resume(
        at: &Resume,
        model: &Model,
        device: &Device,
        overrides: &Overrides,
        corrections: Vec<Correction>,
    ) -> Self {
        let mut agent = PolicyAgent::new(&model.policy, at.env.teams().defenders, device);
        agent.restore(&at.agent);
        Self::start(
            at.env.clone(),
            agent,
            at.rng.clone(),
            model,
            overrides,
            corrections,
        )
    }

    fn start(
        env: Env,
        mut agent: PolicyAgent,
        mut rng: Rng,
        model: &Model,
        o: &Overrides,
        corrections: Vec<Correction>,
    ) -> Self {
        let rng_before = rng.clone();
        let before = agent.snapshot();
        let step = act(&mut agent, &env, o, &corrections, model, &mut rng);
        Self {
            env,
            agent,
            rng,
            rng_before,
            before,
            corrections,
            step,
        }
    }

    /// Where this step can be resumed from.
    fn resume_point(&self) -> Resume {
        Resume {
            env: self.env.clone(),
            agent: self.before.clone(),
            rng: self.rng_before.clone(),
        }
    }

    /// The current step again under `overrides`, from its halfway point and its own draws: what
    /// the policy would have done here had they been in force (a change made while paused).
    fn redo(&mut self, overrides: &Overrides, model: &Model) {
        let operator =
            overrides.operator_nodes(model.policy.schema().len(), self.env.teams().defenders);
        let oracle = oracle_of(overrides, &self.corrections, model, &self.env);
        let mut rng = self.rng_before.clone();
        self.step = self.agent.redo_last(
            &self.step,
            Some(&operator),
            oracle.as_ref(),
            Sampling::Sample,
            &mut rng,
        );
        self.rng = rng;
    }

    /// The plain twin of this track: the same state, LSTM state and random streams, with the
    /// current step taken again without any intervention (from the same draws).
    fn plain_twin(&self) -> Self {
        let mut twin = self.clone();
        twin.corrections.clear();
        let mut rng = self.rng_before.clone();
        twin.step = twin
            .agent
            .without_intervention(&self.step, Sampling::Sample, &mut rng);
        twin.rng = rng;
        twin
    }

    /// Executes the chosen actions, then lets the policy look at the new state under `overrides`.
    /// Returns false if the episode had already ended.
    fn advance(&mut self, overrides: &Overrides, model: &Model) -> bool {
        if self.env.outcome().is_some() {
            return false;
        }
        self.env.step(&self.step.actions);
        self.rng_before = self.rng.clone();
        self.before = self.agent.snapshot();
        self.step = act(
            &mut self.agent,
            &self.env,
            overrides,
            &self.corrections,
            model,
            &mut self.rng,
        );
        true
    }
}

/// One branch of the episode: its game from its start step on, and what it recorded.
struct Branch {
    id: u32,
    parent: Option<u32>,
    /// Its first step; before it, its steps are its parent's.
    start: u32,
    /// What it was started with, in words.
    intervention: String,
    /// Started by `fork` (the plain twin): `unfork` deletes it.
    fork_twin: bool,
    track: Track,
    /// Its overrides while another branch is active (the active one's are the session's).
    overrides: Overrides,
    /// Per step from `start`: the frame shown, the resume point and the state hash.
    frames: Vec<Frame>,
    resumes: Vec<Resume>,
    hashes: Vec<u64>,
}

impl Branch {
    fn new(id: u32, parent: Option<u32>, track: Track, overrides: Overrides) -> Self {
        Self {
            id,
            parent,
            start: track.env.steps(),
            intervention: overrides.describe(),
            fork_twin: false,
            track,
            overrides,
            frames: Vec::new(),
            resumes: Vec::new(),
            hashes: Vec::new(),
        }
    }

    /// Its last step so far.
    fn step(&self) -> u32 {
        self.track.env.steps()
    }

    /// Records its current step (replacing the record of that step, if any).
    fn record(&mut self, frame: Frame) {
        let k = (self.step() - self.start) as usize;
        self.frames.truncate(k);
        self.resumes.truncate(k);
        self.hashes.truncate(k);
        self.frames.push(frame);
        self.resumes.push(self.track.resume_point());
        self.hashes.push(self.track.env.state_hash());
    }
}

/// A batch comparison to run off the session (it may take seconds).
#[derive(Clone)]
pub struct BatchJob {
    model: Model,
    /// The session's episode number when it was asked for.
    episode: u64,
    game: GameConfig,
    choice: StrategyChoice,
    overrides: Overrides,
    episodes: u64,
    seed: u64,
}

/// A blame search to run off the session (it may take seconds on 5v5).
#[derive(Clone)]
pub struct BlameJob {
    model: Model,
    /// The session's episode number when it was asked for.
    episode: u64,
    seed: u64,
    /// The episode's game at its first step.
    game: Env,
    /// Its recorded state hashes, which the replay must reproduce.
    hashes: Vec<u64>,
}

impl BlameJob {
    /// Replays the episode from its seed, checks that it is the one recorded, and searches the
    /// corrections that would have won it (`intervene_blame::blame`, as `intervene blame` does).
    pub fn run(&self, device: &Device) -> Result<crate::protocol::BlameView, String> {
        let policy = &self.model.policy;
        let rec = intervene_blame::play(policy, &self.game, self.seed, &[], device);
        if rec.hashes != self.hashes {
            return Err(format!(
                "episode {}: replaying seed {} did not give the recorded episode",
                self.episode, self.seed
            ));
        }
        let found = intervene_blame::blame(policy, &rec, device);
        let view = |t: &intervene_blame::search::Tried| crate::protocol::BlameTry {
            corrections: t.corrections.iter().map(Into::into).collect(),
            correct: t
                .corrections
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(" "),
            outcome: OutcomeView {
                outcome: t.result.outcome.name().into(),
                defenders_win: t.result.won(),
            },
            length: t.result.length,
            departs_at: t.result.departs_at,
        };
        Ok(crate::protocol::BlameView {
            episode: self.episode,
            seed: self.seed,
            length: rec.len(),
            rescues: found.rescues.iter().map(view).collect(),
            longest: found.longest.as_ref().map(view),
            best_pair: found.best_pair.as_ref().map(view),
            candidates: found.candidates,
        })
    }
}

/// What handling a message produced.
#[derive(Default)]
pub struct Reply {
    /// Messages to send, in order.
    pub messages: Vec<ServerMessage>,
    /// A batch comparison to start.
    pub batch: Option<BatchJob>,
    /// A blame search to start.
    pub blame: Option<BlameJob>,
}

impl Reply {
    fn one(m: ServerMessage) -> Self {
        Self {
            messages: vec![m],
            ..Self::default()
        }
    }
}

/// A session.
pub struct Session {
    /// The session id (also its export URL).
    pub id: String,
    models: Arc<Vec<Model>>,
    device: Device,
    limits: SessionLimits,
    model: usize,
    /// How far the game is from the simulation: 0 = `sim`, 1 = `real`, up to [`MAX_SEVERITY`].
    severity: f32,
    choice: StrategyChoice,
    episode: u64,
    /// The episode's branches, branch 0 first, in the order they were started.
    branches: Vec<Branch>,
    /// The main pane's branch (an index into `branches`).
    active: usize,
    /// The twin pane's branch.
    compare: Option<usize>,
    next_branch: u32,
    /// The recorded step on screen after a `seek` (none: the live one).
    shown: Option<u32>,
    /// The operator's overrides and oracle, in force on the active branch.
    overrides: Overrides,
    /// Whether playback is running.
    pub playing: bool,
    /// Playback speed, steps per second.
    pub speed: f64,
    seeds: Rng,
}

impl Session {
    /// A session on the first model, its first episode started and paused.
    pub fn new(
        id: String,
        models: Arc<Vec<Model>>,
        device: Device,
        limits: SessionLimits,
        seed: u64,
    ) -> Self {
        assert!(!models.is_empty(), "at least one model");
        let mut seeds = Rng::new(seed);
        let first_seed = seeds.next_u64() % 1_000_000;
        let env = Env::new(GameConfig::sim(), models[0].teams, StrategyChoice::Sampled)
            .expect("built-in profile");
        let main = Track::new(env, &models[0], &device, &Overrides::default());
        let root = Branch::new(0, None, main, Overrides::default());
        let mut s = Self {
            id,
            models,
            device,
            limits,
            model: 0,
            severity: 0.0,
            choice: StrategyChoice::Sampled,
            episode: 0,
            branches: vec![root],
            active: 0,
            compare: None,
            next_branch: 1,
            shown: None,
            overrides: Overrides::default(),
            playing: false,
            speed: 5.0,
            seeds,
        };
        s.begin(first_seed);
        s
    }

    /// The `hello` message.
    pub fn hello(&self, limits: Limits) -> ServerMessage {
        ServerMessage::Hello(Hello {
            protocol: PROTOCOL_VERSION,
            server: format!("intervene {}", env!("CARGO_PKG_VERSION")),
            session: self.id.clone(),
            models: self
                .models
                .iter()
                .map(|m| ModelInfo {
                    name: m.name.clone(),
                    variant: m.policy.config.variant.clone(),
                    teams: m.teams.to_string(),
                    schema: m.policy.schema().clone(),
                    trained: m.trained,
                })
                .collect(),
            profiles: intervene_sim::config::PROFILES
                .iter()
                .map(|s| s.to_string())
                .collect(),
            max_severity: MAX_SEVERITY,
            strategies: StrategyChoice::all().map(|s| s.to_string()).collect(),
            actions: Action::ALL.iter().map(|a| a.name().to_string()).collect(),
            limits,
        })
    }

    /// The messages that describe the current episode from its start: `episode`, `overrides`,
    /// `branches` and the current frame.
    pub fn opening(&self) -> Vec<ServerMessage> {
        vec![
            self.episode_info(),
            self.override_state(),
            self.branch_tree(),
            ServerMessage::Frame(Box::new(self.frame(Pane::Main, true))),
        ]
    }

    /// The main pane's track.
    fn main(&self) -> &Track {
        &self.branches[self.active].track
    }

    fn model(&self) -> &Model {
        &self.models[self.model]
    }

    /// The game of the session's episodes: the `sim` rules at the session's severity.
    pub fn game(&self) -> GameConfig {
        GameConfig::sim().with_severity(self.severity)
    }

    /// Resets to a new episode with the current choices.
    fn begin(&mut self, seed: u64) {
        let mut env =
            Env::new(self.game(), self.model().teams, self.choice).expect("a validated severity");
        env.reset(seed);
        self.episode += 1;
        let main = Track::new(env, &self.models[self.model], &self.device, &self.overrides);
        self.branches = vec![Branch::new(0, None, main, self.overrides.held())];
        self.branches[0].intervention = self.overrides.describe();
        self.active = 0;
        self.compare = None;
        self.next_branch = 1;
        self.shown = None;
        let f = self.frame(Pane::Main, true);
        self.branches[0].record(f);
    }

    /// The current model's concept layout.
    pub fn schema(&self) -> &intervene_sim::ConceptSchema {
        self.model().policy.schema()
    }

    /// The `episode` message of the current episode.
    pub fn episode_info(&self) -> ServerMessage {
        let c = self.main().env.config();
        ServerMessage::Episode(EpisodeInfo {
            episode: self.episode,
            model: self.model().name.clone(),
            teams: self.model().teams.to_string(),
            profile: c.profile.clone(),
            severity: c.reality.severity,
            strategy_choice: self.choice.to_string(),
            strategy: self.main().env.strategy().name().into(),
            seed: self.main().env.seed(),
            schema: self.model().policy.schema().clone(),
            arena: ArenaInfo {
                x_bounds: c.world.x_bounds,
                y_bounds: c.world.y_bounds,
                fort_center: c.world.fort_center,
                fort_radius: c.world.fort_radius,
                agent_radius: c.world.agent_radius,
                tag_range: c.tagging.range,
                tag_half_angle: c.tagging.half_angle,
                max_steps: c.world.max_steps,
            },
        })
    }

    fn override_state(&self) -> ServerMessage {
        ServerMessage::Overrides(OverrideState {
            overrides: self.overrides.items().cloned().collect(),
            oracle: self.overrides.oracle.clone(),
            oracle_mode: self.overrides.oracle_mode,
        })
    }

    /// Whether every pane's episode has ended.
    pub fn finished(&self) -> bool {
        self.main().env.outcome().is_some()
            && self
                .compare
                .is_none_or(|c| self.branches[c].track.env.outcome().is_some())
    }

    /// What-if options of one concept group: a discrete group's choices, or this many values
    /// evenly spaced over a continuous group's bounds.
    pub const PREVIEW_STEPS: usize = 9;

    /// The what-if preview of `defender` for every option of the group of `concept` about
    /// `opponent`, from the main pane's current state.
    fn preview(
        &self,
        defender: usize,
        concept: intervene_sim::Concept,
        opponent: Option<usize>,
    ) -> ServerMessage {
        let nd = self.model().teams.defenders;
        if defender >= nd {
            return error(
                ErrorCode::OutOfRange,
                format!("defender {defender} does not exist (0 to {})", nd - 1),
            );
        }
        let schema = self.model().policy.schema();
        let group = match schema.group(concept, opponent) {
            Ok(g) => g,
            Err(e) => return crate::protocol::concept_error(e),
        };
        let options: Vec<(ConceptValue, String)> = match group.bounds {
            None => group
                .choices
                .iter()
                .map(|c| (c.value, c.label.clone()))
                .collect(),
            Some([lo, hi]) => (0..Self::PREVIEW_STEPS)
                .filter_map(|i| {
                    let x = lo + (hi - lo) * i as f32 / (Self::PREVIEW_STEPS - 1) as f32;
                    let v = ConceptValue::from_json(concept, &serde_json::json!(x)).ok()?;
                    Some((v, format!("{x:.2}")))
                })
                .collect(),
        };
        let nodes: Vec<Vec<(usize, f32)>> = options
            .iter()
            .map(|(v, _)| schema.encode(*v, opponent).expect("the group's own values"))
            .collect();
        let Some(probs) = self.main().agent.preview(defender, &nodes) else {
            return error(ErrorCode::Unsupported, "no step to preview yet");
        };
        ServerMessage::Preview(Preview {
            episode: self.episode,
            step: self.main().env.steps(),
            defender,
            concept,
            opponent,
            options: options
                .into_iter()
                .zip(probs)
                .map(|((value, label), probs)| PreviewOption {
                    value,
                    label,
                    probs,
                })
                .collect(),
        })
    }

    /// Handles one client message (typed at the boundary: [`crate::protocol::parse_client`]).
    pub fn handle(&mut self, msg: Request) -> Reply {
        match msg {
            Request::NewEpisode {
                model,
                profile,
                severity,
                strategy,
                seed,
            } => self.new_episode(model, profile, severity, strategy, seed),
            Request::Control { action, speed } => self.control(action, speed),
            Request::Override {
                defender,
                opponent,
                value,
                mode,
            } => self.set_override(defender, opponent, value, mode),
            Request::Preview {
                defender,
                concept,
                opponent,
            } => Reply::one(self.preview(defender, concept, opponent)),
            Request::ClearOverride {
                defender,
                concept,
                opponent,
            } => {
                self.overrides.clear(defender, concept, opponent);
                self.changed()
            }
            Request::Oracle { concepts, mode } => self.set_oracle(concepts, mode),
            Request::Fork => self.fork(),
            Request::Unfork => self.unfork(),
            Request::Seek { step } => self.seek(step),
            Request::Branch { step, corrections } => self.branch(step, corrections),
            Request::Blame => self.blame(),
            Request::Switch { branch, compare } => self.switch(branch, compare),
            Request::DeleteBranch { branch } => self.delete_branch(branch),
            Request::Batch { episodes, seed } => self.batch(episodes, seed),
        }
    }

    /// `new_episode`: everything is checked before anything changes.
    fn new_episode(
        &mut self,
        model: Option<String>,
        profile: Option<String>,
        severity: Option<f32>,
        strategy: Option<String>,
        seed: Option<u64>,
    ) -> Reply {
        // Everything is checked before anything changes: a refused request leaves the
        // session as it was.
        if let Some(p) = profile
            .as_deref()
            .filter(|p| GameConfig::profile(p).is_err())
        {
            return Reply::one(error(
                ErrorCode::OutOfRange,
                format!("unknown profile `{p}` (sim or real)"),
            ));
        }
        // A severity wins over the profile's (sim is 0, real 1).
        let severity = match (severity, profile.as_deref()) {
            (Some(s), _) => Some(s),
            (None, Some(p)) => GameConfig::profile(p).ok().map(|g| g.reality.severity),
            (None, None) => None,
        };
        let choice = match strategy.map(|s| s.parse::<StrategyChoice>()) {
            Some(Err(e)) => return Reply::one(error(ErrorCode::OutOfRange, e)),
            Some(Ok(c)) => Some(c),
            None => None,
        };
        if let Some(name) = model {
            match self.models.iter().position(|m| m.name == name) {
                Some(i) => {
                    if i != self.model {
                        self.overrides = Overrides::default();
                    }
                    self.model = i;
                }
                None => {
                    return Reply::one(error(
                        ErrorCode::OutOfRange,
                        format!("unknown model `{name}`"),
                    ))
                }
            }
        }
        if let Some(s) = severity {
            self.severity = s;
        }
        if let Some(c) = choice {
            self.choice = c;
        }
        let seed = seed.unwrap_or_else(|| self.seeds.next_u64() % 1_000_000);
        self.playing = false;
        self.begin(seed);
        Reply {
            messages: self.opening(),
            ..Reply::default()
        }
    }

    /// `control`: play, pause or step, at a speed.
    fn control(&mut self, action: ControlAction, speed: Option<f64>) -> Reply {
        if let Some(s) = speed {
            if !(s.is_finite() && s > 0.0 && s <= self.limits.max_speed) {
                return Reply::one(error(
                    ErrorCode::OutOfRange,
                    format!(
                        "speed must lie in (0, {}] steps per second",
                        self.limits.max_speed
                    ),
                ));
            }
            self.speed = s;
        }
        match action {
            ControlAction::Play => {
                if self.finished() {
                    return Reply::one(error(
                        ErrorCode::Unsupported,
                        "the episode has ended: start a new one to play",
                    ));
                }
                self.playing = true;
                Reply::default()
            }
            ControlAction::Pause => {
                self.playing = false;
                Reply::default()
            }
            ControlAction::Step if self.finished() => {
                self.playing = false;
                Reply::one(error(
                    ErrorCode::Unsupported,
                    "the episode has ended; start a new one",
                ))
            }
            ControlAction::Step => {
                self.playing = false;
                Reply {
                    messages: self.tick(),
                    ..Reply::default()
                }
            }
        }
    }

    /// `override`: force a concept value of one defender or all.
    fn set_override(
        &mut self,
        defender: Option<usize>,
        opponent: Option<usize>,
        value: ConceptValue,
        mode: OverrideMode,
    ) -> Reply {
        let nd = self.model().teams.defenders;
        let defenders: Vec<usize> = match defender {
            Some(d) if d >= nd => {
                return Reply::one(error(
                    ErrorCode::OutOfRange,
                    format!("defender {d} does not exist (0 to {})", nd - 1),
                ))
            }
            Some(d) => vec![d],
            None => (0..nd).collect(),
        };
        let schema = self.model().policy.schema().clone();
        match self
            .overrides
            .set(&schema, &defenders, value, opponent, mode)
        {
            Ok(()) => self.changed(),
            Err(e) => Reply::one(crate::protocol::concept_error(e)),
        }
    }

    /// `oracle`: let the oracle watch these concept groups.
    fn set_oracle(&mut self, concepts: Vec<Concept>, mode: OracleMode) -> Reply {
        let have = &self.model().policy.config.concepts;
        if let Some(c) = concepts.iter().find(|c| !have.contains(c)) {
            return Reply::one(error(
                ErrorCode::Unsupported,
                format!("this model has no {c} concept"),
            ));
        }
        let mut concepts = concepts;
        concepts.sort();
        concepts.dedup();
        self.overrides.oracle = concepts;
        self.overrides.oracle_mode = mode;
        self.changed()
    }

    /// After the overrides or the oracle changed: the new state, and while paused on the live
    /// step, that step again under them (its distribution and the actions the next step runs),
    /// from its halfway point as `preview` does. A `once` override is spent on it.
    fn changed(&mut self) -> Reply {
        let live = self.shown.is_none() && self.main().env.outcome().is_none();
        if self.playing || !live {
            return Reply::one(self.override_state());
        }
        let model = self.models[self.model].clone();
        let overrides = self.overrides.clone();
        self.branches[self.active].track.redo(&overrides, &model);
        self.overrides.expire_once();
        let f = self.frame(Pane::Main, true);
        self.branches[self.active].record(f.clone());
        let mut messages = vec![self.override_state(), ServerMessage::Frame(Box::new(f))];
        if self.compare.is_some() {
            messages.push(ServerMessage::Frame(Box::new(self.frame(Pane::Twin, true))));
        }
        Reply {
            messages,
            ..Reply::default()
        }
    }

    /// `fork`: twins from the present step: a branch of the active one that runs without any
    /// intervention from the same draws, compared beside it.
    fn fork(&mut self) -> Reply {
        if self.compare.is_some_and(|c| self.branches[c].fork_twin) {
            return Reply::one(error(
                ErrorCode::Unsupported,
                "already forked: unfork first",
            ));
        }
        if self.main().env.outcome().is_some() {
            return Reply::one(error(
                ErrorCode::Unsupported,
                "the episode has ended: start a new one to fork",
            ));
        }
        if let Some(refused) = self.over_cap() {
            return Reply::one(refused);
        }
        let step = self.main().env.steps();
        let id = self.take_branch_id();
        let mut twin = Branch::new(
            id,
            Some(self.branches[self.active].id),
            self.main().plain_twin(),
            Overrides::default(),
        );
        twin.fork_twin = true;
        self.branches.push(twin);
        self.compare = Some(self.branches.len() - 1);
        self.shown = None;
        let f = self.frame(Pane::Twin, true);
        let last = self.branches.len() - 1;
        self.branches[last].record(f.clone());
        Reply {
            messages: vec![
                ServerMessage::Forked { step },
                self.branch_tree(),
                ServerMessage::Frame(Box::new(self.frame(Pane::Main, true))),
                ServerMessage::Frame(Box::new(f)),
            ],
            ..Reply::default()
        }
    }

    /// `unfork`: drop the twin (a fork's twin is deleted; another compared branch is kept).
    fn unfork(&mut self) -> Reply {
        let Some(c) = self.compare.take() else {
            return Reply::one(error(ErrorCode::Unsupported, "not forked"));
        };
        if self.branches[c].fork_twin {
            self.remove_subtree(c);
        }
        // The main pane's frame after it (it no longer carries `twin`), which also
        // replaces any frame of the twin still on its way.
        Reply {
            messages: vec![
                self.branch_tree(),
                ServerMessage::Unforked {},
                ServerMessage::Frame(Box::new(self.frame(Pane::Main, true))),
            ],
            ..Reply::default()
        }
    }

    /// The index of the branch with id `id`.
    fn branch_index(&self, id: u32) -> Option<usize> {
        self.branches.iter().position(|b| b.id == id)
    }

    fn take_branch_id(&mut self) -> u32 {
        let id = self.next_branch;
        self.next_branch += 1;
        id
    }

    /// The refusal of one more branch, when the episode holds the most it may.
    fn over_cap(&self) -> Option<ServerMessage> {
        (self.branches.len() >= MAX_BRANCHES).then(|| {
            error(
                ErrorCode::Unsupported,
                format!(
                    "an episode holds at most {MAX_BRANCHES} branches (the episode itself \
                     included): delete one first"
                ),
            )
        })
    }

    /// The branch (index) whose record holds step `step` of branch `at`'s lineage, if recorded.
    fn owner_of(&self, at: usize, step: u32) -> Option<usize> {
        let mut i = at;
        loop {
            let b = &self.branches[i];
            if step >= b.start {
                return ((step - b.start) < b.frames.len() as u32).then_some(i);
            }
            i = self.branch_index(b.parent?)?;
        }
    }

    /// The branches (indices) from branch 0 to `at`.
    fn lineage(&self, at: usize) -> Vec<usize> {
        let mut out = vec![at];
        let mut i = at;
        while let Some(p) = self.branches[i].parent.and_then(|p| self.branch_index(p)) {
            out.push(p);
            i = p;
        }
        out.reverse();
        out
    }

    /// The step from which two branches may differ: where the first of them to leave their
    /// common ancestor starts.
    fn split_step(&self, a: usize, b: usize) -> u32 {
        let (la, lb) = (self.lineage(a), self.lineage(b));
        let common = la.iter().zip(&lb).take_while(|(x, y)| x == y).count();
        let start = |l: &[usize]| l.get(common).map(|&i| self.branches[i].start);
        match (start(&la), start(&lb)) {
            (Some(x), Some(y)) => x.min(y),
            (Some(x), None) | (None, Some(x)) => x,
            (None, None) => self.branches[a].step(),
        }
    }

    /// The first step from the split at which the two branches' states differ, among the
    /// steps both have recorded.
    fn diverged_at(&self, a: usize, b: usize) -> Option<u32> {
        let from = self.split_step(a, b);
        let to = self.branches[a].step().min(self.branches[b].step());
        let hash = |at: usize, t: u32| {
            if t == self.branches[at].step() {
                return Some(self.branches[at].track.env.state_hash());
            }
            let o = self.owner_of(at, t)?;
            let br = &self.branches[o];
            br.hashes.get((t - br.start) as usize).copied()
        };
        (from..=to).find(|&t| hash(a, t) != hash(b, t))
    }

    /// The `branches` message.
    fn branch_tree(&self) -> ServerMessage {
        ServerMessage::Branches(BranchTree {
            episode: self.episode,
            active: self.branches[self.active].id,
            compare: self.compare.map(|c| self.branches[c].id),
            cap: MAX_BRANCHES,
            branches: self
                .branches
                .iter()
                .map(|b| BranchInfo {
                    id: b.id,
                    parent: b.parent,
                    start: b.start,
                    intervention: b.intervention.clone(),
                    step: b.step(),
                    outcome: b.track.env.outcome().map(|o| OutcomeView {
                        outcome: o.name().into(),
                        defenders_win: o.defenders_win(),
                    }),
                    fork: b.fork_twin,
                })
                .collect(),
        })
    }

    /// `branch`: a new branch of the active one at a recorded step, under the overrides and
    /// oracle now in force; it becomes the main pane and the one it came from the twin.
    fn branch(&mut self, step: Option<u32>, corrections: Vec<Correction>) -> Reply {
        if !corrections.is_empty() {
            let model = self.model();
            let nd = model.teams.defenders;
            if model.policy.schema().is_empty() {
                return Reply::one(error(
                    ErrorCode::Unsupported,
                    "corrections: this model has no concepts to correct",
                ));
            }
            if let Some(e) = corrections
                .iter()
                .find_map(|c| c.check(model.policy.schema(), nd).err())
            {
                return Reply::one(error(ErrorCode::OutOfRange, format!("corrections: {e}")));
            }
        }
        let first = corrections.iter().map(|c| c.from_step).min();
        let step = step
            .or(first)
            .or(self.shown)
            .unwrap_or_else(|| self.main().env.steps());
        let Some(owner) = self.owner_of(self.active, step) else {
            return Reply::one(error(
                ErrorCode::OutOfRange,
                format!(
                    "step: step {step} not recorded in branch {} (0 to {})",
                    self.branches[self.active].id,
                    self.main().env.steps()
                ),
            ));
        };
        if let Some(refused) = self.over_cap() {
            return Reply::one(refused);
        }
        let b = &self.branches[owner];
        let at = b.resumes[(step - b.start) as usize].clone();
        let model = self.models[self.model].clone();
        let track = Track::resume(
            &at,
            &model,
            &self.device,
            &self.overrides,
            corrections.clone(),
        );
        let id = self.take_branch_id();
        let parent = self.branches[self.active].id;
        self.branches[self.active].overrides = self.overrides.held();
        let mut b = Branch::new(id, Some(parent), track, self.overrides.held());
        if !corrections.is_empty() {
            let words: Vec<String> = corrections.iter().map(Correction::describe).collect();
            b.intervention = match b.intervention.as_str() {
                "none" => format!("correct {}", words.join(" + ")),
                other => format!("correct {}; {other}", words.join(" + ")),
            };
        }
        self.branches.push(b);
        self.compare = Some(self.active);
        self.active = self.branches.len() - 1;
        self.shown = None;
        self.playing = false;
        let f = self.frame(Pane::Main, true);
        self.branches[self.active].record(f.clone());
        Reply {
            messages: vec![
                self.branch_tree(),
                ServerMessage::Frame(Box::new(f)),
                ServerMessage::Frame(Box::new(self.frame(Pane::Twin, true))),
            ],
            ..Reply::default()
        }
    }

    /// `switch`: which branch the main pane shows, and which one the twin pane compares.
    fn switch(&mut self, branch: u32, compare: Option<u32>) -> Reply {
        let unknown = |field: &str, id: u32| {
            Reply::one(error(
                ErrorCode::OutOfRange,
                format!("{field}: no branch {id} in this episode"),
            ))
        };
        let Some(a) = self.branch_index(branch) else {
            return unknown("branch", branch);
        };
        let c = match compare {
            Some(id) => match self.branch_index(id) {
                Some(c) if c == a => {
                    return Reply::one(error(
                        ErrorCode::OutOfRange,
                        "compare: a branch cannot be compared with itself",
                    ))
                }
                Some(c) => Some(c),
                None => return unknown("compare", id),
            },
            None => None,
        };
        self.branches[self.active].overrides = self.overrides.held();
        self.overrides = self.branches[a].overrides.clone();
        self.active = a;
        self.compare = c;
        self.shown = None;
        self.playing = false;
        let mut messages = vec![
            self.override_state(),
            self.branch_tree(),
            ServerMessage::Frame(Box::new(self.frame(Pane::Main, true))),
        ];
        if self.compare.is_some() {
            messages.push(ServerMessage::Frame(Box::new(self.frame(Pane::Twin, true))));
        }
        Reply {
            messages,
            ..Reply::default()
        }
    }

    /// Removes the branch at `i` and every branch started from it, keeping `active` and
    /// `compare` pointing at the same branches (or none, for a compared one removed).
    fn remove_subtree(&mut self, i: usize) {
        let mut doomed = vec![self.branches[i].id];
        let mut grew = true;
        while grew {
            grew = false;
            for b in &self.branches {
                if b.parent.is_some_and(|p| doomed.contains(&p)) && !doomed.contains(&b.id) {
                    doomed.push(b.id);
                    grew = true;
                }
            }
        }
        let active = self.branches[self.active].id;
        let compare = self.compare.map(|c| self.branches[c].id);
        self.branches.retain(|b| !doomed.contains(&b.id));
        self.active = self.branch_index(active).unwrap_or(0);
        self.compare = compare.and_then(|id| self.branch_index(id));
    }

    /// `delete_branch`: a branch and the branches started from it; deleting the one on screen
    /// shows branch 0.
    fn delete_branch(&mut self, branch: u32) -> Reply {
        let Some(i) = self.branch_index(branch) else {
            return Reply::one(error(
                ErrorCode::OutOfRange,
                format!("branch: no branch {branch} in this episode"),
            ));
        };
        if i == 0 {
            return Reply::one(error(
                ErrorCode::Unsupported,
                "branch: branch 0 is the episode itself; start a new episode instead",
            ));
        }
        let active = self.branches[self.active].id;
        self.remove_subtree(i);
        let mut messages = Vec::new();
        if self.branch_index(active).is_none() {
            self.overrides = self.branches[0].overrides.clone();
            self.playing = false;
            self.shown = None;
            messages.push(self.override_state());
        }
        if self.compare == Some(self.active) {
            self.compare = None;
        }
        messages.push(self.branch_tree());
        messages.push(ServerMessage::Frame(Box::new(self.frame(Pane::Main, true))));
        if self.compare.is_some() {
            messages.push(ServerMessage::Frame(Box::new(self.frame(Pane::Twin, true))));
        }
        Reply {
            messages,
            ..Reply::default()
        }
    }

    /// `blame`: "Why did it lose?" on the episode (branch 0), run off the session.
    fn blame(&mut self) -> Reply {
        let refuse = |m: &str| Reply::one(error(ErrorCode::Unsupported, m.to_string()));
        let model = self.model();
        if model.policy.schema().is_empty() {
            return refuse(&format!(
                "the model is `{}`, which has no concepts to correct",
                model.policy.config.variant
            ));
        }
        let root = &self.branches[0];
        match root.track.env.outcome() {
            None => return refuse("the episode has not ended: play it to its end first"),
            Some(o) if o.defenders_win() => return refuse("the episode was won: nothing to blame"),
            Some(_) => {}
        }
        if root
            .frames
            .iter()
            .any(|f| f.defenders.iter().any(|d| d.overridden.iter().any(|&o| o)))
        {
            return refuse(
                "the episode was played with interventions; blame replays it without any: \
                 start it again without them",
            );
        }
        let job = BlameJob {
            model: model.clone(),
            episode: self.episode,
            seed: root.track.env.seed(),
            game: root.resumes[0].env.clone(),
            hashes: root.hashes.clone(),
        };
        Reply {
            messages: Vec::new(),
            batch: None,
            blame: Some(job),
        }
    }

    /// `seek`: show a recorded step of the main pane's branch (its parent's, before it starts).
    fn seek(&mut self, step: u32) -> Reply {
        match self.owner_of(self.active, step) {
            Some(o) => {
                self.playing = false;
                self.shown = Some(step).filter(|&t| t != self.main().env.steps());
                let b = &self.branches[o];
                let mut f = b.frames[(step - b.start) as usize].clone();
                f.live = false;
                f.playing = false;
                f.pane = Pane::Main;
                Reply::one(ServerMessage::Frame(Box::new(f)))
            }
            None => Reply::one(error(
                ErrorCode::OutOfRange,
                format!(
                    "step {step} not recorded (0 to {})",
                    self.main().env.steps()
                ),
            )),
        }
    }

    /// `batch`: N episodes with and without the intervention, off the session's task.
    fn batch(&mut self, episodes: u64, seed: Option<u64>) -> Reply {
        if episodes == 0 || episodes > self.limits.max_batch_episodes {
            return Reply::one(error(
                ErrorCode::OutOfRange,
                format!(
                    "episodes must lie in 1..={}",
                    self.limits.max_batch_episodes
                ),
            ));
        }
        let seed = seed.unwrap_or_else(|| self.seeds.next_u64() % 1_000_000);
        let job = BatchJob {
            model: self.model().clone(),
            episode: self.episode,
            game: self.main().env.config().clone(),
            choice: self.choice,
            overrides: self.overrides.held(),
            episodes,
            seed,
        };
        Reply {
            messages: vec![ServerMessage::BatchProgress {
                done: 0,
                total: 2 * episodes,
            }],
            batch: Some(job),
            blame: None,
        }
    }

    /// Advances every running pane by one step and returns their frames (and the new override
    /// state, when a one-step override expired, and the branches, when one ended). Stops
    /// playback when every pane has ended.
    pub fn tick(&mut self) -> Vec<ServerMessage> {
        let mut out = Vec::new();
        let model = self.models[self.model].clone();
        self.shown = None;
        let main_moved = self.branches[self.active]
            .track
            .advance(&self.overrides, &model);
        let twin_moved = match self.compare {
            Some(c) => {
                let b = &mut self.branches[c];
                let o = b.overrides.clone();
                b.track.advance(&o, &model)
            }
            None => false,
        };
        // Playback stops with the last step, so that its frames already say so.
        if self.finished() {
            self.playing = false;
        }
        if main_moved {
            let f = self.frame(Pane::Main, true);
            self.branches[self.active].record(f.clone());
            out.push(ServerMessage::Frame(Box::new(f)));
        }
        if let Some(c) = self.compare.filter(|_| twin_moved) {
            let f = self.frame(Pane::Twin, true);
            self.branches[c].record(f.clone());
            out.push(ServerMessage::Frame(Box::new(f)));
        }
        if (main_moved || twin_moved) && self.overrides.expire_once() {
            out.push(self.override_state());
        }
        let ended = |i: usize, moved: bool| moved && self.branches[i].track.env.outcome().is_some();
        if ended(self.active, main_moved) || self.compare.is_some_and(|c| ended(c, twin_moved)) {
            out.push(self.branch_tree());
        }
        out
    }

    /// The frame of a pane's current step.
    fn frame(&self, pane: Pane, live: bool) -> Frame {
        let i = match pane {
            Pane::Main => self.active,
            Pane::Twin => self.compare.expect("a compared branch"),
        };
        let track = &self.branches[i].track;
        let env = &track.env;
        let nd = env.teams().defenders;
        let schema = self.model().policy.schema();
        let j = schema.len();
        let s = &track.step;
        let agents = env
            .bodies()
            .iter()
            .enumerate()
            .map(|(i, b)| AgentView {
                team: if i < nd { "defender" } else { "attacker" },
                index: if i < nd { i } else { i - nd },
                pos: b.pos,
                heading: b.heading,
                vel: b.vel,
                alive: b.alive,
                obstacle: b.obstacle,
                action: env.executed_actions()[i].name().into(),
                tag: env.tag_events()[i],
            })
            .collect();
        let slice = |v: &[f32], d: usize| {
            if j == 0 {
                Vec::new()
            } else {
                v[d * j..(d + 1) * j].to_vec()
            }
        };
        let defenders = (0..nd)
            .map(|d| DefenderView {
                index: d,
                probs: s.probs[d * Action::COUNT..(d + 1) * Action::COUNT].to_vec(),
                action: s.actions[d].name().into(),
                value: s.values[d],
                predicted: slice(&s.predicted, d),
                applied: slice(&s.applied, d),
                oracle: slice(&s.oracle, d),
                overridden: slice(&s.forced, d).iter().map(|&m| m != 0.0).collect(),
                probs_plain: slice(&s.forced, d)
                    .iter()
                    .any(|&m| m != 0.0)
                    .then(|| s.probs_plain[d * Action::COUNT..(d + 1) * Action::COUNT].to_vec()),
            })
            .collect();
        let mut errors = ConceptErrors::default();
        errors.add(schema, &s.applied, &s.oracle, &s.valid);
        let twin = self.compare.map(|c| {
            let (a, b) = (&self.main().step.probs, &self.branches[c].track.step.probs);
            TwinView {
                branch: self.branches[c].id,
                forked_at: self.split_step(self.active, c),
                diverged_at: self.diverged_at(self.active, c),
                action_tv: (0..nd)
                    .map(|d| {
                        0.5 * (0..Action::COUNT)
                            .map(|k| (a[d * Action::COUNT + k] - b[d * Action::COUNT + k]).abs())
                            .sum::<f32>()
                    })
                    .collect(),
            }
        });
        Frame {
            pane,
            branch: self.branches[i].id,
            episode: self.episode,
            step: env.steps(),
            live,
            playing: self.playing,
            agents,
            defenders,
            concept_errors: errors.means(),
            rewards: env.rewards().iter().map(|r| r.total()).collect(),
            outcome: env.outcome().map(|o| OutcomeView {
                outcome: o.name().into(),
                defenders_win: o.defenders_win(),
            }),
            twin,
            suggestion: (pane == Pane::Main && j > 0).then(|| self.suggestion(track)),
        }
    }

    /// The suggestion rule's pick on a main-pane track's current step, once the model is
    /// calibrated on the session's game.
    fn suggestion(&self, track: &Track) -> SuggestionView {
        let Some(miss) = self.model().calibrations.get(&self.game_key()) else {
            return SuggestionView {
                status: SuggestionStatus::Calibrating,
                pick: None,
            };
        };
        let schema = self.model().policy.schema();
        let s = &track.step;
        let pick = track
            .agent
            .last_group_shifts()
            .filter(|_| track.env.outcome().is_none())
            .and_then(|shifts| {
                intervene_policy::suggest::suggest(
                    schema,
                    &s.predicted,
                    &s.forced,
                    &s.valid,
                    &shifts,
                    &miss,
                )
            })
            .map(|p| {
                let g = &schema.groups[p.group];
                SuggestedGroup {
                    defender: p.row,
                    group: p.group,
                    concept: g.concept,
                    opponent: g.opponent,
                    label: g.label.clone(),
                    uncertainty: p.uncertainty,
                    shift: p.shift,
                    score: p.score(),
                }
            });
        SuggestionView {
            status: SuggestionStatus::Ready,
            pick,
        }
    }

    /// Which game the session plays, as calibrations are keyed.
    fn game_key(&self) -> GameKey {
        GameKey::new(self.severity, self.choice)
    }

    /// The calibration the live suggestion still needs for the current model and game, claimed
    /// for this session to run off its lock; none when it is measured, being measured, or the
    /// model has no concepts.
    pub fn calibration_job(&self) -> Option<CalibrationJob> {
        CalibrationJob::claim(self.model(), self.game_key())
    }

    /// After `model`'s calibration on `key`'s game came in: the live step's suggestion (also put
    /// in its recorded frame), if the session still plays that model and game.
    pub fn calibrated(&mut self, model: &str, key: &GameKey) -> Option<ServerMessage> {
        if self.model().name != model || self.game_key() != *key {
            return None;
        }
        let suggestion = self.suggestion(self.main());
        let b = &mut self.branches[self.active];
        let step = b.step();
        if let Some(f) = b.frames.last_mut().filter(|f| f.step == step) {
            f.suggestion = Some(suggestion.clone());
        }
        Some(ServerMessage::Suggestion(SuggestionUpdate {
            episode: self.episode,
            branch: b.id,
            step,
            suggestion,
        }))
    }

    /// The recorded frames of the main pane's branch, from step 0 (its parent's before it
    /// starts).
    pub fn history(&self) -> Vec<Frame> {
        (0..=self.main().env.steps())
            .filter_map(|t| {
                let o = self.owner_of(self.active, t)?;
                let b = &self.branches[o];
                b.frames.get((t - b.start) as usize).cloned()
            })
            .collect()
    }

    /// The current episode's seed.
    pub fn seed(&self) -> u64 {
        self.main().env.seed()
    }
}

impl BatchJob {
    /// Runs the comparison: the same episode seeds with and without the intervention. `progress`
    /// is called with (done, total) after each episode; `cancelled` stops early.
    pub fn run(
        &self,
        device: &Device,
        progress: &mut dyn FnMut(u64, u64),
        cancelled: &dyn Fn() -> bool,
    ) -> Option<BatchResult> {
        let teams = self.model.teams;
        let mut env = Env::new(self.game.clone(), teams, self.choice).ok()?;
        let mut agent = PolicyAgent::new(&self.model.policy, teams.defenders, device);
        let schema = self.model.policy.schema();
        // The intervened arm: the held operator overrides and the oracle, as the live episode
        // applies them; the plain arm: nothing.
        let operator = self.overrides.operator_nodes(schema.len(), teams.defenders);
        let oracle = self.overrides.oracle();
        let arms = [(Some(&operator), oracle.as_ref()), (None, None)];
        let mut won = [Vec::new(), Vec::new()];
        let total = 2 * self.episodes;
        let mut done = 0;
        for (arm, (operator, oracle)) in arms.into_iter().enumerate() {
            for k in 0..self.episodes {
                if cancelled() {
                    return None;
                }
                let outcome = agent.play_episode_with_oracle(
                    &mut env,
                    derive_seed(self.seed, k),
                    Sampling::Sample,
                    oracle,
                    |_| operator.cloned(),
                    |_, _| {},
                );
                won[arm].push(outcome.defenders_win());
                done += 1;
                progress(done, total);
            }
        }
        let arms = paired_arms(&won[0], &won[1]);
        Some(BatchResult {
            episode: self.episode,
            model: self.model.name.clone(),
            episodes: self.episodes,
            seed: self.seed,
            intervention: self.overrides.describe(),
            intervened: arms.first,
            predicted: arms.second,
            fisher_p: arms.fisher_p,
            mcnemar_p: arms.mcnemar_p,
        })
    }
}
