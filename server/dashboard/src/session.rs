//! One browser session's state and logic, free of networking so that it can be tested directly:
//! the episode (and its twin, when forked) stepped by the real simulator and the real concept
//! policy, the operator's overrides and the oracle (the paper's corrective protocol by default),
//! the game's severity (0 = `sim`, 1 = `real`, up to 2; game.md section 11), playback, the
//! recorded steps, and batch comparisons. The server (`server.rs`) feeds it client messages and
//! ticks, and sends what it returns.

use crate::models::Model;
use crate::overrides::Overrides;
use crate::protocol::{
    error, AgentView, ArenaInfo, BatchResult, ControlAction, DefenderView, EpisodeInfo, ErrorCode,
    Frame, Hello, Limits, ModelInfo, OutcomeView, OverrideMode, OverrideState, Pane, Preview,
    PreviewOption, Request, ServerMessage, TwinView, PROTOCOL_VERSION,
};
use burn::tensor::Device;
use intervene_policy::agent::{AgentStep, PolicyAgent, Sampling};
use intervene_policy::loss::ConceptErrors;
use intervene_sim::config::MAX_SEVERITY;
use intervene_sim::rng::{derive_seed, Rng};
use intervene_sim::Named;
use intervene_sim::{Action, Concept, ConceptValue, Env, GameConfig, OracleMode, StrategyChoice};
use intervene_stats::paired_arms;
use std::sync::Arc;

/// Limits a session enforces on requests.
#[derive(Clone, Debug)]
pub struct SessionLimits {
    /// Largest batch comparison.
    pub max_batch_episodes: u64,
    /// Fastest playback, steps per second.
    pub max_speed: f64,
}

/// One twin: an env, the policy playing it, and its action-sampling stream.
#[derive(Clone)]
struct Track {
    env: Env,
    agent: PolicyAgent,
    rng: Rng,
    /// `rng` as it was before `step`'s actions were drawn (a fork redraws them from here).
    rng_before: Rng,
    /// The policy's output on the current state (its actions run at the next step), with the
    /// nodes that operator overrides and the oracle forced in it.
    step: AgentStep,
}

/// The policy's output on `env`'s current state under `overrides` (operator nodes, and the oracle
/// on the predictions).
fn act(
    agent: &mut PolicyAgent,
    env: &Env,
    overrides: &Overrides,
    model: &Model,
    rng: &mut Rng,
) -> AgentStep {
    let operator = overrides.operator_nodes(model.policy.schema().len(), env.teams().defenders);
    let oracle = overrides.oracle();
    agent.act_with_oracle(env, Some(&operator), oracle.as_ref(), Sampling::Sample, rng)
}

impl Track {
    fn new(env: Env, model: &Model, device: &Device, overrides: &Overrides) -> Self {
        let nd = env.teams().defenders;
        let mut agent = PolicyAgent::new(&model.policy, nd, device);
        let mut rng = Rng::new(derive_seed(env.seed(), 7));
        let rng_before = rng.clone();
        let step = act(&mut agent, &env, overrides, model, &mut rng);
        Self {
            env,
            agent,
            rng,
            rng_before,
            step,
        }
    }

    /// The plain twin of this track: the same state, LSTM state and random streams, with the
    /// current step taken again without any intervention (from the same draws).
    fn plain_twin(&self) -> Self {
        let mut twin = self.clone();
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
        self.step = act(&mut self.agent, &self.env, overrides, model, &mut self.rng);
        true
    }
}

/// The twin of a forked episode and how it compares.
#[derive(Clone)]
struct Twin {
    track: Track,
    forked_at: u32,
    diverged_at: Option<u32>,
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

/// What handling a message produced.
#[derive(Default)]
pub struct Reply {
    /// Messages to send, in order.
    pub messages: Vec<ServerMessage>,
    /// A batch comparison to start.
    pub batch: Option<BatchJob>,
}

impl Reply {
    fn one(m: ServerMessage) -> Self {
        Self {
            messages: vec![m],
            batch: None,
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
    main: Track,
    twin: Option<Twin>,
    overrides: Overrides,
    /// Whether playback is running.
    pub playing: bool,
    /// Playback speed, steps per second.
    pub speed: f64,
    history: Vec<Frame>,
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
        let mut s = Self {
            id,
            models,
            device,
            limits,
            model: 0,
            severity: 0.0,
            choice: StrategyChoice::Sampled,
            episode: 0,
            main,
            twin: None,
            overrides: Overrides::default(),
            playing: false,
            speed: 5.0,
            history: Vec::new(),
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
    /// and the current frame.
    pub fn opening(&self) -> Vec<ServerMessage> {
        vec![
            self.episode_info(),
            self.override_state(),
            ServerMessage::Frame(Box::new(self.frame(Pane::Main, true))),
        ]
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
        self.twin = None;
        self.main = Track::new(env, &self.models[self.model], &self.device, &self.overrides);
        self.history.clear();
        let f = self.frame(Pane::Main, true);
        self.history.push(f);
    }

    /// The current model's concept layout.
    pub fn schema(&self) -> &intervene_sim::ConceptSchema {
        self.model().policy.schema()
    }

    /// The `episode` message of the current episode.
    pub fn episode_info(&self) -> ServerMessage {
        let c = self.main.env.config();
        ServerMessage::Episode(EpisodeInfo {
            episode: self.episode,
            model: self.model().name.clone(),
            teams: self.model().teams.to_string(),
            profile: c.profile.clone(),
            severity: c.reality.severity,
            strategy_choice: self.choice.to_string(),
            strategy: self.main.env.strategy().name().into(),
            seed: self.main.env.seed(),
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
        self.main.env.outcome().is_some()
            && self
                .twin
                .as_ref()
                .is_none_or(|t| t.track.env.outcome().is_some())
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
        let Some(probs) = self.main.agent.preview(defender, &nodes) else {
            return error(ErrorCode::Unsupported, "no step to preview yet");
        };
        ServerMessage::Preview(Preview {
            episode: self.episode,
            step: self.main.env.steps(),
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
                Reply::one(self.override_state())
            }
            Request::Oracle { concepts, mode } => self.set_oracle(concepts, mode),
            Request::Fork => self.fork(),
            Request::Unfork => self.unfork(),
            Request::Seek { step } => self.seek(step),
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
            batch: None,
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
                    batch: None,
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
            Ok(()) => Reply::one(self.override_state()),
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
        Reply::one(self.override_state())
    }

    /// `fork`: twins from the present step.
    fn fork(&mut self) -> Reply {
        if self.twin.is_some() {
            return Reply::one(error(
                ErrorCode::Unsupported,
                "already forked: unfork first",
            ));
        }
        if self.main.env.outcome().is_some() {
            return Reply::one(error(
                ErrorCode::Unsupported,
                "the episode has ended: start a new one to fork",
            ));
        }
        let step = self.main.env.steps();
        self.twin = Some(Twin {
            track: self.main.plain_twin(),
            forked_at: step,
            diverged_at: None,
        });
        Reply {
            messages: vec![
                ServerMessage::Forked { step },
                ServerMessage::Frame(Box::new(self.frame(Pane::Main, true))),
                ServerMessage::Frame(Box::new(self.frame(Pane::Twin, true))),
            ],
            batch: None,
        }
    }

    /// `unfork`: drop the twin.
    fn unfork(&mut self) -> Reply {
        if self.twin.take().is_none() {
            return Reply::one(error(ErrorCode::Unsupported, "not forked"));
        }
        // The main pane's frame after it (it no longer carries `twin`), which also
        // replaces any frame of the twin still on its way.
        Reply {
            messages: vec![
                ServerMessage::Unforked {},
                ServerMessage::Frame(Box::new(self.frame(Pane::Main, true))),
            ],
            batch: None,
        }
    }

    /// `seek`: show a recorded step.
    fn seek(&mut self, step: u32) -> Reply {
        match self.history.get(step as usize) {
            Some(f) => {
                self.playing = false;
                let mut f = f.clone();
                f.live = false;
                f.playing = false;
                Reply::one(ServerMessage::Frame(Box::new(f)))
            }
            None => Reply::one(error(
                ErrorCode::OutOfRange,
                format!("step {step} not recorded (0 to {})", self.history.len() - 1),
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
            game: self.main.env.config().clone(),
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
        }
    }

    /// Advances every running pane by one step and returns their frames (and the new override
    /// state, when a one-step override expired). Stops playback when every pane has ended.
    pub fn tick(&mut self) -> Vec<ServerMessage> {
        let mut out = Vec::new();
        let model = self.models[self.model].clone();
        let main_moved = self.main.advance(&self.overrides, &model);
        let no_overrides = Overrides::default();
        let twin_moved = match self.twin.as_mut() {
            Some(t) => {
                let moved = t.track.advance(&no_overrides, &model);
                if t.diverged_at.is_none() && t.track.env.state_hash() != self.main.env.state_hash()
                {
                    t.diverged_at = Some(self.main.env.steps().max(t.track.env.steps()));
                }
                moved
            }
            None => false,
        };
        // Playback stops with the last step, so that its frames already say so.
        if self.finished() {
            self.playing = false;
        }
        if main_moved {
            let f = self.frame(Pane::Main, true);
            self.history.push(f.clone());
            out.push(ServerMessage::Frame(Box::new(f)));
        }
        if twin_moved {
            out.push(ServerMessage::Frame(Box::new(self.frame(Pane::Twin, true))));
        }
        if (main_moved || twin_moved) && self.overrides.expire_once() {
            out.push(self.override_state());
        }
        out
    }

    /// The frame of a pane's current step.
    fn frame(&self, pane: Pane, live: bool) -> Frame {
        let track = match pane {
            Pane::Main => &self.main,
            Pane::Twin => &self.twin.as_ref().expect("a twin").track,
        };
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
        let twin = self.twin.as_ref().map(|t| {
            let (a, b) = (&self.main.step.probs, &t.track.step.probs);
            TwinView {
                forked_at: t.forked_at,
                diverged_at: t.diverged_at,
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
        }
    }

    /// The recorded frames of the current episode (main pane).
    pub fn history(&self) -> &[Frame] {
        &self.history
    }

    /// The current episode's seed.
    pub fn seed(&self) -> u64 {
        self.main.env.seed()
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
