// Batch comparison: the "Compare N episodes" control and its "Run batch" button, the progress
// bar, and the result (the two win rates with their 95% intervals, McNemar's p on the paired
// episodes, and Fisher's p).
// A result is tied to what it compared: the episode and model it was asked in (the result's
// `episode` and `model`) and the intervention then in force, shown as the override chips show it
// (counting defenders and opponents from 1). When any of them changes (a new episode, another
// model, another intervention, a new session), the result is marked stale and says why; it is
// fresh again if they change back.
//
//   new BatchPanel({ store, send, notify });

import * as P from './protocol.js';
import { $, h, clear, fmt, setText } from './dom.js';
import { oracleText, overrideText } from './overrides.js';

/**
 * The overrides a batch compares: the held ones (a one-step override is gone before a batch's
 * first episode, and the server leaves it out too).
 */
export function heldOverrides(m) {
  return m.overrides.filter((o) => o.mode !== 'once');
}

/** The intervention of an overrides message as a batch compares it, as a string, equal for equal interventions. */
export function interventionKey(m) {
  const overrides = heldOverrides(m)
    .map((o) => JSON.stringify([o.defender, o.concept, o.opponent ?? null, o.value, o.mode]))
    .sort();
  const oracle = [...m.oracle].sort();
  return JSON.stringify({ overrides, oracle, mode: oracle.length ? m.oracle_mode : null });
}

/**
 * Why a result tied to `tie` ({ session, episode, model, key }) no longer describes the session
 * `now` (the same fields): a list of reasons, empty when it still does.
 */
export function staleReasons(tie, now) {
  const why = [];
  if (tie.session !== now.session) return ['it was run in an earlier session'];
  if (tie.episode !== undefined && tie.episode !== now.episode) why.push(`it was run in episode ${tie.episode}, this is episode ${now.episode}`);
  if (tie.model !== undefined && tie.model !== now.model) why.push(`it was run with model ${tie.model}, this is ${now.model}`);
  if (tie.key !== undefined && tie.key !== now.key) why.push('the intervention has changed since');
  return why;
}

export function renderBatchProgress(el, { done, total }) {
  el.classList.remove('hidden');
  const frac = total > 0 ? done / total : 0;
  el.querySelector('.fill').style.width = `${Math.min(1, frac) * 100}%`;
  setText(el.querySelector('.num'), `${done} / ${total} episodes`);
}

function intervalBar(p, cls) {
  return h(
    'div',
    { class: `ci ${cls}`, title: `${fmt(p.rate, 3)} [${fmt(p.low, 3)}, ${fmt(p.high, 3)}]` },
    h('div', { class: 'ci-range', style: { left: `${p.low * 100}%`, width: `${Math.max(0.5, (p.high - p.low) * 100)}%` } }),
    h('div', { class: 'ci-rate', style: { left: `${p.rate * 100}%` } }),
  );
}

function row(name, p, cls, testid) {
  return h(
    'tr',
    { dataset: { testid } },
    h('th', {}, name),
    h('td', { class: 'num' }, fmt(p.rate, 3)),
    h('td', { class: 'num' }, `[${fmt(p.low, 3)}, ${fmt(p.high, 3)}]`),
    h('td', { class: 'num' }, `${p.successes}/${p.trials}`),
    h('td', { class: 'ci-cell' }, intervalBar(p, cls)),
  );
}

/**
 * The intervention a result compared: as chips, from the overrides message in force when it was
 * asked (`asked`, with its schema), or else the server's words.
 */
function interventionChips(r, asked) {
  if (!asked) return [h('strong', { title: r.intervention }, r.intervention || 'none')];
  const chips = heldOverrides(asked.overrides).map((o) => h('span', { class: 'override-chip small-chip' }, overrideText(asked.schema, o)));
  const oracle = oracleText(asked.schema, asked.overrides);
  if (oracle) chips.push(h('span', { class: 'oracle-chip small-chip' }, oracle));
  if (!chips.length) chips.push(h('strong', {}, 'none'));
  return chips;
}

/** Shows a batch result; `asked` is what was in force when it was asked ({ overrides, schema }), if known. */
export function renderBatchResult(el, r, asked) {
  clear(el);
  const p = r.mcnemar_p;
  const fisher = r.fisher_p;
  const pText = (x) => `p = ${x < 0.001 ? x.toExponential(2) : fmt(x, 3)}`;
  const verdict = p < 0.05 ? 'the difference is significant at 0.05' : 'no significant difference at 0.05';
  const where = [r.episode !== undefined ? `episode ${r.episode}` : null, r.model ?? null].filter(Boolean).join(' · ');
  el.append(
    h('p', { class: 'batch-stale hidden', dataset: { testid: 'batch-stale' }, role: 'status' }, ''),
    h(
      'p',
      { class: 'small-text batch-what', dataset: { testid: 'batch-intervention' }, title: r.intervention },
      h('span', { class: 'muted' }, `${where ? `${where} · ` : ''}Intervention: `),
      ...interventionChips(r, asked),
    ),
    h(
      'table',
      { class: 'batch-table' },
      h('thead', {}, h('tr', {}, h('th', {}, 'defender win rate'), h('th', {}, 'rate'), h('th', {}, '95% interval'), h('th', {}, 'wins'), h('th', {}, '0 … 1'))),
      h('tbody', {}, row('intervened', r.intervened, 'main', 'batch-intervened'), row('predicted', r.predicted, 'twin', 'batch-predicted')),
    ),
    h(
      'p',
      { class: 'small-text' },
      h('span', { title: 'Both arms play the same episode seeds, so the test compares them episode by episode' }, 'McNemar exact test on the paired episodes (two-sided): '),
      h('strong', { dataset: { testid: 'batch-mcnemar-p' } }, pText(p)),
      `, ${verdict}; Fisher exact test: `,
      h('span', { dataset: { testid: 'batch-fisher-p' } }, pText(fisher)),
      '. ',
      h('span', { class: 'muted' }, `${r.episodes} episodes per arm, seed ${r.seed_exact ?? r.seed}.`),
    ),
  );
}

export class BatchPanel {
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
    this.episodes = $('batch-episodes');
    this.run = $('batch-run');
    this.progress = $('batch-progress');
    this.result = $('batch-result');
    /** What was in force when the batch was asked: { session, episode, model, key, overrides, schema }. */
    this.asked = null;
    /** What the result on screen is tied to (the same fields), or null. */
    this.tie = null;
    /** Whether a batch asked from here is running (its result not yet in). */
    this.running = false;
    this.run.addEventListener('click', () => this.start());
    store.on('episode', () => this.markStale());
    store.on('overrides', () => this.markStale());
    store.on('hello', (m) => {
      this.setRunning(false);
      this.markStale();
      const max = m.limits.max_batch_episodes;
      this.episodes.max = String(max);
      if (Number(this.episodes.value) > max) this.episodes.value = String(max);
    });
    store.on('batch_progress', (m) => {
      renderBatchProgress(this.progress, m);
      setText(this.run, m.done < m.total ? 'Running…' : 'Run batch');
    });
    store.on('batch_result', (m) => {
      this.progress.classList.add('hidden');
      this.setRunning(false);
      const a = this.asked;
      const episode = m.episode ?? (a ? a.episode : undefined);
      // The snapshot describes this result if it was taken in the result's episode.
      const asked = a && a.session === this.session() && a.episode === episode ? a : null;
      this.tie = { session: this.session(), episode, model: m.model ?? (asked ? asked.model : undefined), key: asked ? asked.key : undefined };
      renderBatchResult(this.result, m, asked);
      this.markStale();
    });
    store.on('error', (m) => {
      // The server was already running a batch (asked before a reconnect, say): this request
      // was refused, and the one running keeps what it was asked with.
      if (m.code === 'busy' && this.running) {
        this.setRunning(false);
        this.progress.classList.add('hidden');
      }
    });
  }

  /** Marks a batch as running (the button is off until its result arrives) or not. */
  setRunning(on) {
    this.running = on;
    this.run.disabled = on;
    setText(this.run, on ? 'Running…' : 'Run batch');
  }

  session() {
    const hello = this.store.state.hello;
    return hello ? hello.session : null;
  }

  /** What the session is now, in the fields a result is tied to. */
  now() {
    const s = this.store.state;
    return { session: this.session(), episode: s.episode ? s.episode.episode : undefined, model: s.episode ? s.episode.model : undefined, key: interventionKey(s.overrides) };
  }

  /** Marks the result on screen stale (with the reasons) or fresh. */
  markStale() {
    if (!this.tie) return;
    const why = staleReasons(this.tie, this.now());
    const note = this.result.querySelector('[data-testid=batch-stale]');
    this.result.classList.toggle('stale', why.length > 0);
    this.result.dataset.stale = String(why.length > 0);
    if (!note) return;
    note.classList.toggle('hidden', !why.length);
    setText(note, why.length ? `Stale: ${why.join('; ')}. Run the batch again to compare what is on screen.` : '');
  }

  start() {
    if (this.running) {
      // A second request would be refused as busy; its snapshot would mislabel the first's result.
      this.notify('client', 'a batch is already running: wait for its result');
      return;
    }
    const n = Number(this.episodes.value);
    const hello = this.store.state.hello;
    const max = hello ? hello.limits.max_batch_episodes : Infinity;
    if (!Number.isSafeInteger(n) || n < 1 || n > max) {
      this.notify('client', `episodes must be a whole number from 1 to ${max}`);
      return;
    }
    if (this.send(() => P.batch(n))) {
      const s = this.store.state;
      this.asked = {
        ...this.now(),
        overrides: structuredClone(s.overrides),
        schema: s.episode ? s.episode.schema : null,
      };
      this.setRunning(true);
      renderBatchProgress(this.progress, { done: 0, total: 2 * n });
    }
  }
}
