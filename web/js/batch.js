// Batch comparison: progress and the two win rates with their 95% intervals and Fisher's p.

import { h, clear, fmt, setText } from './dom.js';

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
