// Wiring of the dashboard: the WebSocket session, the controls, and what each server message changes.

import * as P from './protocol.js';
import { ArenaView } from './arena.js';
import { DefenderCard } from './concepts.js';
import { h, clear, fmt, setText, Toasts } from './dom.js';
import { renderBatchProgress, renderBatchResult } from './batch.js';

const $ = (id) => document.getElementById(id);

const token = new URLSearchParams(location.search).get('token');
const withToken = (url) => (token ? `${url}${url.includes('?') ? '&' : '?'}token=${encodeURIComponent(token)}` : url);

const ui = {
  status: $('status'),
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
  fork: $('fork'),
  batchEpisodes: $('batch-episodes'),
  batchRun: $('batch-run'),
  exportJsonl: $('export-jsonl'),
  exportRrd: $('export-rrd'),
  episodeInfo: $('episode-info'),
  paneTwin: $('pane-twin'),
  labelMain: $('label-main'),
  outcomeMain: $('outcome-main'),
  outcomeTwin: $('outcome-twin'),
  twinInfo: $('twin-info'),
  scrub: $('scrub'),
  scrubLabel: $('scrub-label'),
  replayBadge: $('replay-badge'),
  errors: $('concept-errors'),
  batchProgress: $('batch-progress'),
  batchResult: $('batch-result'),
  allDefenders: $('all-defenders'),
  once: $('once'),
  clearAll: $('clear-all'),
  oracleBox: $('oracle-box'),
  overridesList: $('overrides-list'),
  legend: $('legend'),
  defenders: $('defenders'),
};

const toasts = new Toasts($('toasts'));
const arenas = { main: new ArenaView($('arena-main')), twin: new ArenaView($('arena-twin')) };

const state = {
  ws: null,
  connected: false,
  retry: 0,
  hello: null,
  episode: null,
  forked: false,
  history: { main: new Map(), twin: new Map() },
  latest: { main: null, twin: null },
  lastLive: { main: null, twin: null },
  drawn: { main: null, twin: null },
  maxStep: 0,
  playing: false,
  pauseSentAt: 0,
  speed: Number(ui.speed.value),
  overrides: { overrides: [], oracle: [], oracle_mode: 'corrective' },
  cards: [],
  bucket: { tokens: 60, last: performance.now() },
  scrubbing: false,
  seekTimer: null,
  lastSeekAt: 0,
};

// ---------------------------------------------------------------- connection

function wsUrl() {
  return withToken(`${location.protocol === 'https:' ? 'wss' : 'ws'}://${location.host}/ws`);
}

function setStatus(kind, text) {
  ui.status.className = `status ${kind}`;
  ui.status.textContent = text;
  document.body.dataset.status = kind;
}

function connect() {
  setStatus('connecting', 'connecting');
  let ws;
  try {
    ws = new WebSocket(wsUrl());
  } catch (e) {
    toasts.show('connection', e.message);
    scheduleReconnect();
    return;
  }
  state.ws = ws;
  ws.addEventListener('message', (ev) => {
    if (typeof ev.data !== 'string') return;
    let msg;
    try {
      msg = P.parseServer(ev.data);
    } catch (e) {
      console.warn('unreadable server message', e, ev.data.slice(0, 300));
      toasts.show('protocol', e.message);
      return;
    }
    try {
      handle(msg);
    } catch (e) {
      console.error(e);
      toasts.show('ui', `${msg.type}: ${e.message}`);
    }
  });
  ws.addEventListener('close', (ev) => {
    if (state.ws !== ws) return;
    state.connected = false;
    state.ws = null;
    setStatus('disconnected', ev.code === 1008 || ev.code === 4401 ? `refused (${ev.reason || ev.code})` : 'disconnected');
    scheduleReconnect();
  });
  ws.addEventListener('error', () => {
    // "close" follows and schedules the retry.
  });
}

function scheduleReconnect() {
  const delay = Math.min(10000, 500 * 2 ** state.retry++);
  setStatus('disconnected', `disconnected, retrying in ${Math.round(delay / 1000)} s`);
  setTimeout(connect, delay);
}

/** Sends a client message built by protocol.js; returns whether it went out. */
function send(build) {
  let text;
  try {
    const msg = typeof build === 'function' ? build() : build;
    text = P.encodeClient(msg, state.hello ? state.hello.limits.max_message_bytes : Infinity);
  } catch (e) {
    toasts.show('client', e.message);
    return false;
  }
  if (!state.ws || state.ws.readyState !== WebSocket.OPEN || !state.connected) {
    toasts.show('offline', 'not connected to the server');
    return false;
  }
  // Stay under the server's rate limit (a burst of twice the rate), with a margin.
  const rate = state.hello ? state.hello.limits.max_messages_per_second * 0.9 : 20;
  const now = performance.now();
  const b = state.bucket;
  b.tokens = Math.min(rate * 2, b.tokens + ((now - b.last) / 1000) * rate);
  b.last = now;
  if (b.tokens < 1) {
    toasts.show('rate_limited', 'too many requests: slow down a little', { timeout: 3000 });
    return false;
  }
  b.tokens -= 1;
  state.ws.send(text);
  return true;
}

// ---------------------------------------------------------------- messages

function handle(msg) {
  switch (msg.type) {
    case P.SERVER.HELLO:
      return onHello(msg);
    case P.SERVER.EPISODE:
      return onEpisode(msg);
    case P.SERVER.FRAME:
      return onFrame(msg);
    case P.SERVER.OVERRIDES:
      return onOverrides(msg);
    case P.SERVER.FORKED:
      setForked(true);
      return scheduleRender();
    case P.SERVER.UNFORKED:
      setForked(false);
      return scheduleRender();
    case P.SERVER.BATCH_PROGRESS:
      renderBatchProgress(ui.batchProgress, msg);
      setText(ui.batchRun, msg.done < msg.total ? 'Running…' : 'Run batch');
      return;
    case P.SERVER.BATCH_RESULT:
      ui.batchProgress.classList.add('hidden');
      setText(ui.batchRun, 'Run batch');
      renderBatchResult(ui.batchResult, msg);
      return;
    case P.SERVER.ERROR:
      if (msg.code === 'busy') setText(ui.batchRun, 'Run batch');
      toasts.show(msg.code, msg.message);
      return;
    default:
      return;
  }
}

function fillSelect(select, items, label = (x) => x, value = (x) => x) {
  const keep = select.value;
  clear(select);
  for (const it of items) select.append(h('option', { value: value(it) }, label(it)));
  if ([...select.options].some((o) => o.value === keep)) select.value = keep;
}

function onHello(m) {
  state.hello = m;
  state.connected = true;
  state.retry = 0;
  state.bucket = { tokens: m.limits.max_messages_per_second * 1.8, last: performance.now() };
  setStatus('connected', 'connected');
  setText(ui.serverInfo, `${m.server} · session ${m.session}`);
  fillSelect(ui.model, m.models, (x) => `${x.name}${x.trained ? '' : ' (untrained)'}`, (x) => x.name);
  fillSelect(ui.profile, m.profiles);
  ui.severity.max = String(Number.isFinite(m.max_severity) ? m.max_severity : P.MAX_SEVERITY);
  fillSelect(ui.strategy, m.strategies);
  const maxSpeed = Math.max(1, Math.floor(m.limits.max_speed));
  ui.speed.max = String(maxSpeed);
  if (Number(ui.speed.value) > maxSpeed) ui.speed.value = String(maxSpeed);
  state.speed = Number(ui.speed.value);
  setText(ui.speedValue, String(state.speed));
  ui.batchEpisodes.max = String(m.limits.max_batch_episodes);
  if (Number(ui.batchEpisodes.value) > m.limits.max_batch_episodes) ui.batchEpisodes.value = String(m.limits.max_batch_episodes);
  const base = `/api/sessions/${encodeURIComponent(m.session)}/export`;
  ui.exportJsonl.href = withToken(`${base}.jsonl`);
  ui.exportRrd.href = withToken(`${base}.rrd`);
  ui.exportJsonl.setAttribute('download', `intervene-${m.session}.jsonl`);
  ui.exportRrd.setAttribute('download', `intervene-${m.session}.rrd`);
  document.body.dataset.session = m.session;
}

function modelInfo(name) {
  return state.hello && state.hello.models.find((x) => x.name === name);
}

function onEpisode(e) {
  state.episode = e;
  state.history = { main: new Map(), twin: new Map() };
  state.latest = { main: null, twin: null };
  state.lastLive = { main: null, twin: null };
  state.drawn = { main: null, twin: null };
  state.maxStep = 0;
  setForked(false);
  arenas.main.setEpisode(e.arena, e.schema);
  arenas.twin.setEpisode(e.arena, e.schema);
  ui.model.value = e.model;
  showSeverity(e.severity ?? P.PROFILE_SEVERITY[e.profile] ?? 0);
  if ([...ui.strategy.options].some((o) => o.value === e.strategy_choice)) ui.strategy.value = e.strategy_choice;
  ui.seed.placeholder = `random (last ${e.seed_exact})`;
  const info = modelInfo(e.model);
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
  buildCards(e);
  buildOracleBox(e.schema);
  ui.legend.classList.toggle('hidden', !e.schema.concepts.length);
  onOverrides(state.overrides);
  ui.scrub.max = '0';
  ui.scrub.value = '0';
  setText(ui.scrubLabel, 'step 0 / 0');
  renderErrors();
}

function buildCards(e, count) {
  const teams = P.parseTeams(e.teams);
  const n = count ?? (teams ? teams.defenders : 0);
  clear(ui.defenders);
  const cb = {
    override: (d, concept, opponent, value) =>
      send(() =>
        P.override({
          defender: ui.allDefenders.checked ? null : d,
          concept,
          opponent: opponent ?? undefined,
          value,
          mode: ui.once.checked ? 'once' : 'hold',
        }),
      ),
    clear: (d, concept, opponent) =>
      send(() => P.clearOverride({ defender: ui.allDefenders.checked ? undefined : d, concept, opponent: opponent ?? undefined })),
    clearDefender: (d) => send(() => P.clearOverride({ defender: d })),
  };
  state.cards = [];
  for (let d = 0; d < n; d++) {
    const card = new DefenderCard(d, e.schema, state.hello ? state.hello.actions : [], cb);
    state.cards.push(card);
    ui.defenders.append(card.el);
  }
}

function buildOracleBox(schema) {
  clear(ui.oracleBox);
  if (!schema.concepts.length) {
    ui.oracleBox.append(h('span', { class: 'muted' }, 'Base model: no concepts to force.'));
    return;
  }
  ui.oracleBox.append(
    h('span', { class: 'muted', title: 'The oracle sets these concepts to their true values: where the model mispredicts them (corrective, the paper\u2019s protocol) or at every step (overwrite)' }, 'Oracle:'),
  );
  const sendOracle = () => {
    const concepts = [...ui.oracleBox.querySelectorAll('input[type=checkbox]')].filter((x) => x.checked).map((x) => x.dataset.concept);
    send(() => P.oracle(concepts, oracleModeSelect.value));
  };
  for (const c of schema.concepts) {
    const box = h('input', {
      type: 'checkbox',
      id: `oracle-${c}`,
      dataset: { testid: `oracle-${c}`, concept: c },
      onchange: sendOracle,
    });
    ui.oracleBox.append(h('label', { title: `The oracle sets ${c} to its true value` }, box, ` ${c}`));
  }
  const oracleModeSelect = h(
    'select',
    {
      id: 'oracle-mode',
      dataset: { testid: 'oracle-mode' },
      'aria-label': 'Oracle mode',
      title: 'corrective: replace a concept only where the model mispredicts it (the paper); overwrite: replace it at every step',
      onchange: () => {
        sendOracle();
        oracleModeSelect.blur(); // give the keyboard shortcuts back
      },
    },
    ...P.ORACLE_MODES.map((m) => h('option', { value: m }, m)),
  );
  oracleModeSelect.value = state.overrides.oracle_mode || 'corrective';
  ui.oracleBox.append(oracleModeSelect);
}

/** Shows a severity on the slider and its label. */
function showSeverity(s) {
  ui.severity.value = String(s);
  setText(ui.severityValue, fmt(Number(ui.severity.value), 1));
  const profile = Object.keys(P.PROFILE_SEVERITY).find((p) => P.PROFILE_SEVERITY[p] === Number(ui.severity.value));
  if (profile && [...ui.profile.options].some((o) => o.value === profile)) ui.profile.value = profile;
  else ui.profile.selectedIndex = -1; // between the profiles
}

function onFrame(f) {
  if (!state.episode || f.episode !== state.episode.episode) return; // a frame of an earlier episode
  const pane = f.pane;
  if (pane === 'twin' && !state.forked) setForked(true);
  if (f.live) {
    const hist = state.history[pane];
    // A live frame at or before recorded ones starts the record again from there.
    for (const k of hist.keys()) if (k > f.step) hist.delete(k);
    hist.set(f.step, f);
    if (pane === 'main') state.maxStep = f.step;
  }
  state.latest[pane] = f;
  if (f.live) state.lastLive[pane] = f;
  // The frame's `playing` is the server's state when it built the frame: the last frame of an
  // episode still says true, and a frame already on its way when we paused does too.
  let playing = f.playing && !allEnded();
  if (playing && performance.now() - state.pauseSentAt < 600) playing = false;
  state.playing = playing;
  scheduleRender();
}

/** Whether every pane's episode has ended (nothing left to play). */
function allEnded() {
  const ended = (f) => !!(f && f.outcome);
  return ended(state.lastLive.main) && (!state.forked || ended(state.lastLive.twin));
}

function onOverrides(m) {
  state.overrides = m;
  clear(ui.overridesList);
  if (!m.overrides.length) ui.overridesList.append(h('li', { class: 'muted' }, 'No overrides: the policy runs on its own concepts.'));
  for (const o of m.overrides) {
    const what = o.opponent === null || o.opponent === undefined ? o.concept : `${o.concept} of A${o.opponent + 1}`;
    let value = o.value;
    if (o.concept === 'target' && typeof value === 'number') value = `A${value + 1}`;
    if (o.concept === 'range') value = value ? 'in range' : 'out of range';
    if (typeof value === 'number') value = value.toFixed(2);
    ui.overridesList.append(
      h(
        'li',
        { class: 'override-chip', dataset: { testid: `override-item-${o.defender}-${o.concept}${o.opponent === null || o.opponent === undefined ? '' : `-${o.opponent}`}` } },
        h('span', {}, `D${o.defender + 1} · ${what} = `, h('strong', {}, String(value)), o.mode === 'once' ? ' (once)' : ''),
        h(
          'button',
          {
            class: 'small ghost',
            title: 'Clear this override',
            onclick: () => send(() => P.clearOverride({ defender: o.defender, concept: o.concept, opponent: o.opponent ?? undefined })),
          },
          '×',
        ),
      ),
    );
  }
  for (const box of ui.oracleBox.querySelectorAll('input[type=checkbox]')) box.checked = m.oracle.includes(box.dataset.concept);
  const modeSelect = ui.oracleBox.querySelector('select');
  if (modeSelect && m.oracle_mode) modeSelect.value = m.oracle_mode;
  const verb = m.oracle_mode === 'overwrite' ? 'Oracle overwrites' : 'Oracle corrects';
  if (m.oracle.length) ui.overridesList.append(h('li', { class: 'oracle-chip' }, `${verb}: ${m.oracle.join(', ')}`));
  state.cards.forEach((card, d) =>
    card.setOverrides(
      m.overrides.filter((o) => o.defender === d),
      m.oracle,
    ),
  );
  ui.clearAll.disabled = !m.overrides.length && !m.oracle.length;
}

function setForked(on) {
  const was = state.forked;
  state.forked = on;
  if (on !== was) {
    state.history.twin = new Map();
    state.latest.twin = null;
    state.lastLive.twin = null;
    state.drawn.twin = null;
    if (state.episode) arenas.twin.setEpisode(state.episode.arena, state.episode.schema);
  }
  ui.paneTwin.classList.toggle('hidden', !on);
  document.body.classList.toggle('forked', on);
  document.body.dataset.forked = String(on);
  setText(ui.labelMain, on ? 'Intervened (main)' : 'Episode');
  ui.labelMain.classList.toggle('main', on);
  ui.fork.textContent = on ? 'Unfork' : 'Fork';
  ui.fork.classList.toggle('active', on);
  ui.twinInfo.classList.toggle('hidden', !on);
  for (const el of ui.errors.querySelectorAll('.twin-col')) el.classList.toggle('hidden', !on);
  // The panes share the width: redraw both at their new size.
  requestAnimationFrame(() => {
    arenas.main.redraw();
    arenas.twin.redraw();
  });
}

// ---------------------------------------------------------------- rendering

let renderPending = false;
function scheduleRender() {
  if (renderPending) return;
  renderPending = true;
  const run = () => {
    if (!renderPending) return;
    renderPending = false;
    render();
  };
  requestAnimationFrame(run);
  setTimeout(run, 100); // hidden tabs get no animation frames
}

function outcomeText(o) {
  if (!o) return '';
  const words = { fort_reached: 'fort reached', all_tagged: 'all tagged', time_limit: 'time limit' }[o.outcome] || o.outcome;
  return `${o.defenders_win ? 'defenders win' : 'attackers win'} (${words})`;
}

function render() {
  const m = state.latest.main;
  const t = state.forked ? state.latest.twin : null;
  if (m && m !== state.drawn.main) {
    arenas.main.draw(m, state.history.main);
    state.drawn.main = m;
    setText(ui.outcomeMain, outcomeText(m.outcome));
    ui.outcomeMain.className = `outcome ${m.outcome ? (m.outcome.defenders_win ? 'win' : 'loss') : ''}`;
    ui.replayBadge.classList.toggle('hidden', m.live);
    document.body.classList.toggle('replay', !m.live);
    ui.scrub.max = String(state.maxStep);
    if (!state.scrubbing) ui.scrub.value = String(m.step);
    setText(ui.scrubLabel, `step ${m.step} / ${state.maxStep}${m.live ? '' : ' (replay)'}`);
  }
  ui.play.textContent = state.playing ? '❚❚ Pause' : '▶ Play';
  ui.play.classList.toggle('active', state.playing);
  if (t && t !== state.drawn.twin) {
    arenas.twin.draw(t, state.history.twin);
    state.drawn.twin = t;
    setText(ui.outcomeTwin, outcomeText(t.outcome));
    ui.outcomeTwin.className = `outcome ${t.outcome ? (t.outcome.defenders_win ? 'win' : 'loss') : ''}`;
  }
  if (m) {
    const twinView = (m.twin || (t && t.twin)) ?? null;
    state.cards.forEach((card, d) => {
      const v = m.defenders.find((x) => x.index === d) ?? m.defenders[d];
      if (!v) return;
      const tv = t ? (t.defenders.find((x) => x.index === d) ?? null) : null;
      const me = m.agents.find((a) => a.team === 'defender' && a.index === d);
      card.update(v, tv, twinView && state.forked ? twinView.action_tv[d] : null, m.rewards ? m.rewards[d] : undefined, me ? me.alive : true);
    });
    renderTwinInfo(twinView);
  }
  renderErrors();
}

function renderTwinInfo(tw) {
  if (!state.forked) return;
  clear(ui.twinInfo);
  if (!tw) {
    ui.twinInfo.append(h('span', {}, 'Forked: waiting for the twins’ first step…'));
    return;
  }
  ui.twinInfo.append(
    h('span', {}, 'forked at step ', h('strong', { dataset: { testid: 'forked-at' } }, String(tw.forked_at))),
    h(
      'span',
      {},
      ' · diverged ',
      h('strong', { dataset: { testid: 'diverged-at' } }, tw.diverged_at === null || tw.diverged_at === undefined ? 'not yet' : `at step ${tw.diverged_at}`),
    ),
    h('span', {}, ' · action TV: ', tw.action_tv.map((v, d) => `D${d + 1} ${fmt(v, 2)}`).join(', ')),
  );
}

function renderErrors() {
  const body = ui.errors.tBodies[0];
  clear(body);
  const m = state.latest.main;
  const t = state.forked ? state.latest.twin : null;
  const concepts = state.episode ? state.episode.schema.concepts : [];
  if (!concepts.length) {
    body.append(h('tr', {}, h('td', { colspan: 3, class: 'muted' }, state.episode ? 'no concepts (base model)' : '–')));
    return;
  }
  for (const c of P.CONCEPTS) {
    if (!concepts.includes(c)) continue;
    const mv = m && m.concept_errors ? m.concept_errors[c] : undefined;
    const tv = t && t.concept_errors ? t.concept_errors[c] : undefined;
    body.append(
      h(
        'tr',
        { dataset: { concept: c } },
        h('td', {}, c),
        h('td', { class: `num ${mv > 0 ? 'bad' : ''}` }, fmt(mv, 3)),
        h('td', { class: `num twin-col ${state.forked ? '' : 'hidden'} ${tv > 0 ? 'bad' : ''}` }, fmt(tv, 3)),
      ),
    );
  }
}

// ---------------------------------------------------------------- controls

function newEpisode() {
  const raw = ui.seed.value.trim();
  let seed;
  if (raw !== '') {
    if (!/^\d+$/.test(raw)) {
      toasts.show('client', 'the seed must be a whole number ≥ 0');
      return;
    }
    seed = Number.isSafeInteger(Number(raw)) ? Number(raw) : raw;
  }
  // The slider holds the severity (the profile select moves it to 0 or 1), and it wins over a profile.
  const severity = Number(ui.severity.value);
  send(() => P.newEpisode({ model: ui.model.value || undefined, severity, strategy: ui.strategy.value || undefined, seed }));
}

function togglePlay() {
  if (!state.playing && allEnded()) {
    // Nothing left to play: back to the live end of the episode if a replay is on screen.
    if (state.latest.main && !state.latest.main.live) {
      state.latest.main = state.lastLive.main;
      scheduleRender();
    }
    toasts.show('ended', 'This episode has ended: start a new one (N), or scrub back to replay it.', { timeout: 4000 });
    return;
  }
  if (state.playing) {
    if (send(() => P.control('pause'))) {
      state.playing = false;
      state.pauseSentAt = performance.now();
    }
  } else if (send(() => P.control('play', state.speed))) {
    state.playing = true;
    state.pauseSentAt = 0;
  }
  ui.play.textContent = state.playing ? '❚❚ Pause' : '▶ Play';
  ui.play.classList.toggle('active', state.playing);
}

function step() {
  send(() => P.control('step'));
}

function toggleFork() {
  send(() => (state.forked ? P.unfork() : P.fork()));
}

function runBatch() {
  const n = Number(ui.batchEpisodes.value);
  const max = state.hello ? state.hello.limits.max_batch_episodes : Infinity;
  if (!Number.isSafeInteger(n) || n < 1 || n > max) {
    toasts.show('client', `episodes must be a whole number from 1 to ${max}`);
    return;
  }
  if (send(() => P.batch(n))) {
    setText(ui.batchRun, 'Running…');
    renderBatchProgress(ui.batchProgress, { done: 0, total: 2 * n });
  }
}

function seekNow() {
  state.seekTimer = null;
  state.lastSeekAt = performance.now();
  send(() => P.seek(Number(ui.scrub.value)));
}

ui.newEpisode.addEventListener('click', newEpisode);
ui.profile.addEventListener('change', () => {
  const s = P.PROFILE_SEVERITY[ui.profile.value];
  if (s !== undefined) showSeverity(s);
});
for (const sel of [ui.model, ui.profile, ui.strategy]) {
  sel.addEventListener('change', () => {
    newEpisode();
    sel.blur(); // give the keyboard shortcuts back
  });
}
ui.severity.addEventListener('input', () => setText(ui.severityValue, fmt(Number(ui.severity.value), 1)));
ui.severity.addEventListener('change', () => newEpisode());
ui.seed.addEventListener('keydown', (e) => {
  if (e.key === 'Enter') {
    newEpisode();
    ui.seed.blur();
  } else if (e.key === 'Escape') ui.seed.blur();
});
ui.play.addEventListener('click', togglePlay);
ui.step.addEventListener('click', step);
ui.fork.addEventListener('click', toggleFork);
ui.batchRun.addEventListener('click', runBatch);
ui.speed.addEventListener('input', () => setText(ui.speedValue, ui.speed.value));
ui.speed.addEventListener('change', () => {
  state.speed = Number(ui.speed.value);
  if (state.playing) send(() => P.control('play', state.speed));
});
ui.scrub.addEventListener('pointerdown', () => (state.scrubbing = true));
ui.scrub.addEventListener('input', () => {
  setText(ui.scrubLabel, `step ${ui.scrub.value} / ${state.maxStep}`);
  // At most one seek every 100 ms while dragging, and always the last position.
  const wait = 100 - (performance.now() - state.lastSeekAt);
  if (state.seekTimer) clearTimeout(state.seekTimer);
  state.seekTimer = setTimeout(seekNow, Math.max(0, wait));
});
ui.scrub.addEventListener('change', () => {
  state.scrubbing = false;
});
ui.clearAll.addEventListener('click', () => {
  send(() => P.clearOverride({}));
  if (state.overrides.oracle.length) send(() => P.oracle([]));
});
for (const a of [ui.exportJsonl, ui.exportRrd]) {
  a.addEventListener('click', (e) => {
    if (!state.hello) e.preventDefault();
  });
}

// Keyboard shortcuts (not while typing in a field).
let lastRepeat = 0;
document.addEventListener('keydown', (e) => {
  if (e.ctrlKey || e.metaKey || e.altKey) return;
  const t = e.target;
  if (t && (t.tagName === 'SELECT' || t.tagName === 'TEXTAREA' || t.isContentEditable)) return;
  if (t && t.tagName === 'INPUT') {
    // Typing fields keep every key; sliders keep the arrows, checkboxes the space bar.
    if (t.type === 'range' && /^(Arrow|Home|End|Page)/.test(e.key)) return;
    if (t.type === 'checkbox' && e.key === ' ') return;
    if (t.type !== 'range' && t.type !== 'checkbox') return;
  }
  if (e.repeat) {
    const now = performance.now();
    if (now - lastRepeat < 150) {
      e.preventDefault();
      return;
    }
    lastRepeat = now;
  }
  switch (e.key) {
    case ' ':
      e.preventDefault();
      togglePlay();
      break;
    case 's':
    case 'S':
    case 'ArrowRight':
      e.preventDefault();
      step();
      break;
    case 'n':
    case 'N':
      e.preventDefault();
      newEpisode();
      break;
    case 'f':
    case 'F':
      e.preventDefault();
      toggleFork();
      break;
    default:
      break;
  }
});
// A focused button would also "click" on Space: the shortcut has handled it.
document.addEventListener('keyup', (e) => {
  if (e.key === ' ' && e.target && e.target.tagName === 'BUTTON') e.preventDefault();
});

window.addEventListener('resize', () => {
  arenas.main.redraw();
  arenas.twin.redraw();
});

// For debugging from the console.
window.intervene = { state, send, P };

renderErrors();
connect();
