// The header's controls: the episode (model, profile, severity, attacker strategy, seed, "New
// episode"), playback (play/pause, step, speed), the export links, and the line that describes
// the current episode. What they offer comes from the hello (models, profiles, strategies, limits).
//
//   const controls = new Controls({ store, send, notify });
//   controls.newEpisode(); controls.togglePlay(); controls.step(); // also bound to the keyboard
//   controls.render();                                            // after frames: play and step buttons
//
// Once the episode has ended (every pane), Play and Step are marked (`aria-disabled`, dimmed,
// their title says why) and a click, or the key, says so in a toast instead of asking the server;
// the server would answer with an `unsupported` error, which a toast shows too.

import * as P from './protocol.js';
import { $, h, clear, fmt, setText, fillSelect, offers } from './dom.js';
import { withToken } from './socket.js';

export class Controls {
  /**
   * @param {object} o
   * @param {import('./store.js').Store} o.store
   * @param {(build: object | (() => object)) => boolean} o.send
   * @param {(code: string, message: string, opts?: object) => void} o.notify
   */
  constructor({ store, send, notify }) {
    this.store = store;
    this.send = send;
    this.notify = notify;
    this.ui = {
      serverInfo: $('server-info'),
      model: $('model'),
      profile: $('profile'),
      severity: $('severity'),
      severityValue: $('severity-value'),
      strategy: $('strategy'),
      seed: $('seed'),
      newEpisode: $('new-episode'),
      play: $('play'),
      step: $('step'),
      speed: $('speed'),
      speedValue: $('speed-value'),
      exportJsonl: $('export-jsonl'),
      exportRrd: $('export-rrd'),
      episodeInfo: $('episode-info'),
    };
    /** Playback speed, steps per second. */
    this.speed = Number(this.ui.speed.value);
    this.listen();
    store.on('hello', (m) => this.onHello(m));
    store.on('episode', (e) => this.onEpisode(e));
  }

  listen() {
    const ui = this.ui;
    ui.newEpisode.addEventListener('click', () => this.newEpisode());
    ui.profile.addEventListener('change', () => {
      const s = P.PROFILE_SEVERITY[ui.profile.value];
      if (s !== undefined) this.showSeverity(s);
    });
    for (const sel of [ui.model, ui.profile, ui.strategy]) {
      sel.addEventListener('change', () => {
        this.newEpisode();
        sel.blur(); // give the keyboard shortcuts back
      });
    }
    ui.severity.addEventListener('input', () => setText(ui.severityValue, fmt(Number(ui.severity.value), 1)));
    ui.severity.addEventListener('change', () => this.newEpisode());
    ui.seed.addEventListener('keydown', (e) => {
      if (e.key === 'Enter') {
        this.newEpisode();
        ui.seed.blur();
      } else if (e.key === 'Escape') ui.seed.blur();
    });
    ui.play.addEventListener('click', () => this.togglePlay());
    ui.step.addEventListener('click', () => this.step());
    ui.speed.addEventListener('input', () => setText(ui.speedValue, ui.speed.value));
    ui.speed.addEventListener('change', () => {
      this.speed = Number(ui.speed.value);
      if (this.store.state.playing) this.send(() => P.control('play', this.speed));
    });
    for (const a of [ui.exportJsonl, ui.exportRrd]) {
      a.addEventListener('click', (e) => {
        if (!this.store.state.hello) e.preventDefault();
      });
    }
  }

  onHello(m) {
    const ui = this.ui;
    setText(ui.serverInfo, `${m.server} · session ${m.session}`);
    fillSelect(ui.model, m.models, (x) => `${x.name}${x.trained ? '' : ' (untrained)'}`, (x) => x.name);
    fillSelect(ui.profile, m.profiles);
    ui.severity.max = String(Number.isFinite(m.max_severity) ? m.max_severity : P.MAX_SEVERITY);
    fillSelect(ui.strategy, m.strategies);
    const maxSpeed = Math.max(1, Math.floor(m.limits.max_speed));
    ui.speed.max = String(maxSpeed);
    if (Number(ui.speed.value) > maxSpeed) ui.speed.value = String(maxSpeed);
    this.speed = Number(ui.speed.value);
    setText(ui.speedValue, String(this.speed));
    const base = `/api/sessions/${encodeURIComponent(m.session)}/export`;
    ui.exportJsonl.href = withToken(`${base}.jsonl`);
    ui.exportRrd.href = withToken(`${base}.rrd`);
    ui.exportJsonl.setAttribute('download', `intervene-${m.session}.jsonl`);
    ui.exportRrd.setAttribute('download', `intervene-${m.session}.rrd`);
    document.body.dataset.session = m.session;
  }

  onEpisode(e) {
    const ui = this.ui;
    ui.model.value = e.model;
    this.showSeverity(e.severity ?? P.PROFILE_SEVERITY[e.profile] ?? 0);
    if (offers(ui.strategy, e.strategy_choice)) ui.strategy.value = e.strategy_choice;
    ui.seed.placeholder = `random (last ${e.seed_exact})`;
    const info = this.store.modelInfo(e.model);
    const variant = info ? `${info.variant}${info.trained ? '' : ', untrained'}` : '';
    clear(ui.episodeInfo);
    ui.episodeInfo.append(
      h('strong', {}, `Episode ${e.episode}`),
      ` · model ${e.model}${variant ? ` (${variant})` : ''} · ${e.teams} · profile ${e.profile}`,
      h('span', { dataset: { testid: 'episode-severity' } }, ` (severity ${fmt(e.severity ?? 0, 1)})`),
      ' · attackers go ',
      h('strong', {}, e.strategy),
      e.strategy_choice !== e.strategy ? ` (${e.strategy_choice})` : '',
      ` · seed ${e.seed_exact}`,
    );
    document.body.dataset.episode = String(e.episode);
  }

  /** Shows a severity on the slider and its label, and the profile it stands for (if any). */
  showSeverity(s) {
    const ui = this.ui;
    ui.severity.value = String(s);
    setText(ui.severityValue, fmt(Number(ui.severity.value), 1));
    const profile = Object.keys(P.PROFILE_SEVERITY).find((p) => P.PROFILE_SEVERITY[p] === Number(ui.severity.value));
    if (profile && offers(ui.profile, profile)) ui.profile.value = profile;
    else ui.profile.selectedIndex = -1; // between the profiles
  }

  /** Asks for a new episode with the chosen model, severity, strategy and seed. */
  newEpisode() {
    const ui = this.ui;
    const raw = ui.seed.value.trim();
    let seed;
    if (raw !== '') {
      if (!/^\d+$/.test(raw)) {
        this.notify('client', 'the seed must be a whole number ≥ 0');
        return;
      }
      seed = Number.isSafeInteger(Number(raw)) ? Number(raw) : raw;
    }
    // The slider holds the severity (the profile select moves it to 0 or 1), and it wins over a profile.
    const severity = Number(ui.severity.value);
    this.send(() => P.newEpisode({ model: ui.model.value || undefined, severity, strategy: ui.strategy.value || undefined, seed }));
  }

  /** Says that the episode has ended, and shows its live end if a replay is on screen. */
  ended() {
    const s = this.store.state;
    if (s.latest.main && !s.latest.main.live) this.store.showLive();
    this.notify('ended', 'This episode has ended: start a new one (N), or scrub back to replay it.', { timeout: 4000 });
  }

  togglePlay() {
    const { store } = this;
    const s = store.state;
    if (!s.playing && store.allEnded()) {
      this.ended(); // nothing left to play
      return;
    }
    if (s.playing) {
      if (this.send(() => P.control('pause'))) store.setPlaying(false);
    } else if (this.send(() => P.control('play', this.speed))) store.setPlaying(true);
    this.render();
  }

  step() {
    if (this.store.allEnded()) this.ended();
    else this.send(() => P.control('step'));
  }

  /** The play button follows the playback state; play and step are marked once the episode has ended. */
  render() {
    const { play, step } = this.ui;
    const playing = this.store.state.playing;
    play.textContent = playing ? '❚❚ Pause' : '▶ Play';
    play.classList.toggle('active', playing);
    const ended = !playing && this.store.allEnded();
    for (const [button, title] of [
      [play, 'Play / pause (Space)'],
      [step, 'One step (S or →)'],
    ]) {
      button.classList.toggle('ended', ended);
      button.setAttribute('aria-disabled', String(ended));
      button.title = ended ? 'The episode has ended: start a new one (N)' : title;
    }
  }
}
