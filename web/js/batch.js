// Batch comparison: the "Compare N episodes" control and its "Run batch" button, the progress
// bar, and the result (the two win rates with their 95% intervals and Fisher's p).
//
//   new BatchPanel({ store, send, notify });

import * as P from './protocol.js';
import { $, h, clear, fmt, setText } from './dom.js';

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

export function renderBatchResult(el, r) {
  clear(el);
  const p = r.fisher_p;
  const verdict = p < 0.05 ? 'the difference is significant at 0.05' : 'no significant difference at 0.05';
  el.append(
    h('p', { class: 'small-text' }, h('span', { class: 'muted' }, 'Intervention: '), h('strong', {}, r.intervention || 'none')),
    h(
      'table',
      { class: 'batch-table' },
      h('thead', {}, h('tr', {}, h('th', {}, 'defender win rate'), h('th', {}, 'rate'), h('th', {}, '95% interval'), h('th', {}, 'wins'), h('th', {}, '0 … 1'))),
      h('tbody', {}, row('intervened', r.intervened, 'main', 'batch-intervened'), row('predicted', r.predicted, 'twin', 'batch-predicted')),
    ),
    h(
      'p',
      { class: 'small-text' },
      'Fisher exact test (two-sided): ',
      h('strong', { dataset: { testid: 'batch-fisher-p' } }, `p = ${p < 0.001 ? p.toExponential(2) : fmt(p, 3)}`),
      `, ${verdict}. `,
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
    this.run.addEventListener('click', () => this.start());
    store.on('hello', (m) => {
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
      setText(this.run, 'Run batch');
      renderBatchResult(this.result, m);
    });
    store.on('error', (m) => {
      if (m.code === 'busy') setText(this.run, 'Run batch');
    });
  }

  start() {
    const n = Number(this.episodes.value);
    const hello = this.store.state.hello;
    const max = hello ? hello.limits.max_batch_episodes : Infinity;
    if (!Number.isSafeInteger(n) || n < 1 || n > max) {
      this.notify('client', `episodes must be a whole number from 1 to ${max}`);
      return;
    }
    if (this.send(() => P.batch(n))) {
      setText(this.run, 'Running…');
      renderBatchProgress(this.progress, { done: 0, total: 2 * n });
    }
  }
}
