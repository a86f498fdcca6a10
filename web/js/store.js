// The client's state, and how each server message changes it. Panels read `store.state` and
// subscribe to the events the store emits after each change; the store never touches the DOM.
//
//   store.on('episode', (e) => ...);  // also: hello, frame, overrides, forked, branches,
//   store.handle(msg);                //       blame_result, batch_progress, batch_result, preview,
//                                     //       error (each after the state changed)
//
// A `suggestion` message completes a live main frame that said `calibrating` (it emits `frame`).
//
// Events: `hello`, `episode`, `overrides`, `batch_progress`, `batch_result`, `preview` and `error` carry their
// message; `frame` means the latest frames changed (a frame arrived, or the live one is back);
// `forked` carries `{ on, changed }` whenever the twin is shown or dropped (an episode drops it).

import * as P from './protocol.js';

/** For this long after a pause is sent (ms), a frame's `playing: true` is one already on its way. */
const PAUSE_GRACE_MS = 600;

export class Store {
  constructor() {
    this.state = {
      /** The server's hello message. */
      hello: null,
      /** The current episode message. */
      episode: null,
      /** Whether the episode is forked into twins. */
      forked: false,
      /** Live frames of the current episode, per pane, by step (for the scrub bar and the trails). */
      history: { main: new Map(), twin: new Map() },
      /** The frame on screen, per pane (a recorded one after a seek). */
      latest: { main: null, twin: null },
      /** The newest live frame, per pane. */
      lastLive: { main: null, twin: null },
      /** The last live step of the main pane. */
      maxStep: 0,
      /** Whether playback is running, as far as the page knows. */
      playing: false,
      /** When the page last sent a pause (performance.now()), 0 after a play. */
      pauseSentAt: 0,
      /** The server's overrides message. */
      overrides: { overrides: [], oracle: [], oracle_mode: 'corrective' },
      /** The episode's branches (the server's `branches` message). */
      branches: null,
      /** The branch each pane's recorded frames belong to. */
      paneBranch: { main: 0, twin: null },
      /** The last "Why did it lose?" answer. */
      blame: null,
      /** A `suggestion` message whose live frame has not come yet. */
      pendingSuggestion: null,
    };
    this.listeners = new Map();
  }

  /** Calls `fn(arg)` after every change of this kind. */
  on(event, fn) {
    if (!this.listeners.has(event)) this.listeners.set(event, []);
    this.listeners.get(event).push(fn);
  }

  emit(event, arg) {
    for (const fn of this.listeners.get(event) || []) fn(arg);
  }

  /** Takes one checked server message. */
  handle(msg) {
    const s = this.state;
    switch (msg.type) {
      case P.SERVER.HELLO:
        s.hello = msg;
        return this.emit('hello', msg);
      case P.SERVER.EPISODE:
        return this.onEpisode(msg);
      case P.SERVER.FRAME:
        return this.onFrame(msg);
      case P.SERVER.OVERRIDES:
        s.overrides = msg;
        return this.emit('overrides', msg);
      case P.SERVER.FORKED:
        return this.setForked(true);
      case P.SERVER.UNFORKED:
        return this.setForked(false);
      case P.SERVER.BRANCHES:
        return this.onBranches(msg);
      case P.SERVER.BLAME_RESULT:
        s.blame = msg;
        return this.emit('blame_result', msg);
      case P.SERVER.SUGGESTION:
        return this.onSuggestion(msg);
      case P.SERVER.BATCH_PROGRESS:
      case P.SERVER.BATCH_RESULT:
      case P.SERVER.PREVIEW:
      case P.SERVER.ERROR:
        return this.emit(msg.type, msg);
      default:
        return undefined;
    }
  }

  /** The hello's entry for a model. */
  modelInfo(name) {
    return this.state.hello ? this.state.hello.models.find((x) => x.name === name) : undefined;
  }

  onEpisode(e) {
    const s = this.state;
    s.episode = e;
    s.history = { main: new Map(), twin: new Map() };
    s.latest = { main: null, twin: null };
    s.lastLive = { main: null, twin: null };
    s.maxStep = 0;
    s.blame = null;
    s.pendingSuggestion = null;
    s.paneBranch = { main: 0, twin: null };
    this.setForked(false);
    this.emit('episode', e);
  }

  /** The tree of branches: the twin pane shows the compared branch, if any. */
  onBranches(tree) {
    const s = this.state;
    if (!s.episode || tree.episode !== s.episode.episode) return;
    s.branches = tree;
    const compare = tree.compare ?? null;
    if (compare !== null && s.forked && s.paneBranch.twin !== compare) {
      // Another branch compared: the twin's record starts afresh.
      s.history.twin = new Map();
      s.latest.twin = null;
      s.lastLive.twin = null;
    }
    s.paneBranch.twin = compare;
    this.setForked(compare !== null);
    this.emit('branches', tree);
  }

  onFrame(f) {
    const s = this.state;
    if (!s.episode || f.episode !== s.episode.episode) return; // a frame of an earlier episode
    const pane = f.pane;
    // A twin's frame outside a fork (one that left before an unfork) is out of date.
    if (pane === 'twin' && !s.forked) return;
    // A main frame of another branch (after a branch or a switch): its record starts afresh.
    if (pane === 'main' && f.branch !== s.paneBranch.main) {
      s.paneBranch.main = f.branch;
      s.history.main = new Map();
    }
    if (f.live) {
      const hist = s.history[pane];
      // A live frame at or before recorded ones starts the record again from there.
      for (const k of hist.keys()) if (k > f.step) hist.delete(k);
      hist.set(f.step, f);
      if (pane === 'main') s.maxStep = f.step;
    }
    if (pane === 'main' && f.live) this.mergeSuggestion(f);
    s.latest[pane] = f;
    if (f.live) s.lastLive[pane] = f;
    // The frame's `playing` is the server's state when it built the frame: the last frame of an
    // episode still says true, and a frame already on its way when we paused does too.
    let playing = f.playing && !this.allEnded();
    if (playing && performance.now() - s.pauseSentAt < PAUSE_GRACE_MS) playing = false;
    s.playing = playing;
    this.emit('frame', f);
  }

  /**
   * The suggestion of a live step whose frame said `calibrating` (the model's calibration came in
   * after it): merged into that frame, now or when it arrives (the two travel apart).
   */
  onSuggestion(m) {
    const s = this.state;
    if (!s.episode || m.episode !== s.episode.episode) return;
    s.pendingSuggestion = m;
    const f = s.lastLive.main;
    if (f && this.mergeSuggestion(f)) this.emit('frame', s.latest.main);
  }

  /** Puts the pending suggestion into live main frame `f` if it is its step; true if it did. */
  mergeSuggestion(f) {
    const s = this.state;
    const m = s.pendingSuggestion;
    if (!m) return false;
    if (f.branch !== m.branch || f.step > m.step) s.pendingSuggestion = null; // a later step came
    if (f.branch !== m.branch || f.step !== m.step) return false;
    s.pendingSuggestion = null;
    if (f.suggestion && f.suggestion.status === 'ready') return false;
    f.suggestion = m.suggestion;
    return true;
  }

  /** Shows or drops the twin; a change starts the twin's record afresh. */
  setForked(on) {
    const s = this.state;
    const changed = on !== s.forked;
    s.forked = on;
    if (changed) {
      s.history.twin = new Map();
      s.latest.twin = null;
      s.lastLive.twin = null;
    }
    this.emit('forked', { on, changed });
  }

  /** Whether every pane's episode has ended (nothing left to play). */
  allEnded() {
    const s = this.state;
    const ended = (f) => !!(f && f.outcome);
    return ended(s.lastLive.main) && (!s.forked || ended(s.lastLive.twin));
  }

  /** Records that the page asked for play (true) or pause (false). */
  setPlaying(on) {
    this.state.playing = on;
    this.state.pauseSentAt = on ? 0 : performance.now();
  }

  /** Puts the newest live frame of the main pane back on screen (after a replay). */
  showLive() {
    this.state.latest.main = this.state.lastLive.main;
    this.emit('frame', this.state.latest.main);
  }
}
