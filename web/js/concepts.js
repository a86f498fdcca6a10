// The defender cards (#defenders): one per defender, with the action distribution, and for every
// concept group of the episode's schema the predicted, oracle and applied values, with controls
// to force them: a row per choice of a discrete group, a slider over a continuous group's bounds.
// The action distribution shows, besides the policy's (with the intervention), the distribution
// without it on the same state (`probs_plain`, when something was forced), the twin's (when
// forked) and the what-if preview of the option under the pointer (preview.js).
// Above the cards, the roster (roster.js) shows every defender at a glance; it, or a click on a
// defender in the arena, selects the one whose card is shown.
// Titles, labels, values, id keys and bounds all come from the schema (web/js/schema.js); nothing
// here knows a concept by name.
//
//   const panel = new DefenderPanel({ store, send });
//   panel.render();  // after frames
//   panel.select(d); // show defender d's card

import * as P from './protocol.js';
import { $, h, clear, fmt, setText } from './dom.js';
import { choiceIndex, groupsOf } from './schema.js';
import { ConceptMatrix } from './roster.js';
import { PreviewController } from './preview.js';

function pct(v) {
  return `${Math.max(0, Math.min(1, v)) * 100}%`;
}

/** Total variation distance between two distributions. */
export function totalVariation(p, q) {
  let sum = 0;
  for (let i = 0; i < Math.max(p.length, q.length); i++) sum += Math.abs((p[i] ?? 0) - (q[i] ?? 0));
  return sum / 2;
}

/** A bar that grows from the centre of its track towards -1 (left) or +1 (right). */
function setCentred(el, frac) {
  const f = Math.max(-1, Math.min(1, frac));
  if (f >= 0) {
    el.style.left = '50%';
    el.style.width = `${f * 50}%`;
  } else {
    el.style.left = `${50 + f * 50}%`;
    el.style.width = `${-f * 50}%`;
  }
}

/** The card of one defender. */
export class DefenderCard {
  /**
   * @param {number} d defender index
   * @param {object} schema the episode's concept schema
   * @param {string[]} actions action names (hello.actions)
   * @param {object} cb callbacks: override(d, concept, opponent, value), clear(d, concept, opponent),
   *   clearDefender(d), hover(d, group, pick) and leave() (the what-if preview)
   */
  constructor(d, schema, actions, cb) {
    this.d = d;
    this.schema = schema;
    this.actions = actions;
    this.cb = cb;
    this.rows = []; // discrete node rows: { group, k, el, bars, applied, badge }
    this.sliders = []; // continuous: { group, el, input, bars, applied, badge, valueEl }
    this.clearButtons = new Map(); // "concept:opponent" -> button
    this.held = [];
    this.oracle = [];
    this.el = this.build();
  }

  build() {
    const d = this.d;
    this.actionEl = h('span', { class: 'chosen', dataset: { testid: `action-${d}` } }, '–');
    this.valueEl = h('span', { class: 'value', title: 'Value estimate' }, 'V –');
    this.rewardEl = h('span', { class: 'reward', title: 'Reward of the last step' }, 'r –');
    this.tvEl = h('span', { class: 'tv hidden', title: 'Total variation distance between the twins’ action distributions' }, '');
    this.plainTvEl = h(
      'span',
      { class: 'plain-tv hidden', title: 'Total variation distance between the action distribution with the intervention and without it, on the same state', dataset: { testid: `plain-tv-${d}` } },
      '',
    );
    const clearAll = h(
      'button',
      { class: 'small ghost', title: `Clear every override of defender ${d + 1}`, dataset: { testid: `clear-defender-${d}` }, onclick: () => this.cb.clearDefender(d) },
      'clear',
    );
    const header = h(
      'header',
      { class: 'card-head' },
      h('span', { class: 'dot' }),
      h('strong', {}, `Defender ${d + 1}`),
      this.actionEl,
      this.valueEl,
      this.rewardEl,
      this.tvEl,
      this.plainTvEl,
      h('span', { class: 'spacer' }),
      clearAll,
    );
    this.clearDefenderBtn = clearAll;

    // Action distribution: with the intervention (the bar), without it on the same state (the
    // line under the bar and the second number), the twin's (dashed) and the what-if (hatched).
    this.actionRows = this.actions.map((name, i) => {
      const fill = h('div', { class: 'fill' });
      const plain = h('div', { class: 'plain-fill hidden', dataset: { testid: `plain-${d}-${name}`, value: '' } });
      const ghost = h('div', { class: 'ghost-fill hidden' });
      const preview = h('div', { class: 'preview-fill hidden', dataset: { testid: `preview-${d}-${name}`, value: '' } });
      const pctEl = h('span', { class: 'num' }, '–');
      const plainPct = h('span', { class: 'num plain-pct', title: 'without the intervention, same state' }, '');
      const row = h(
        'div',
        { class: 'act-row', dataset: { testid: `prob-${d}-${name}` } },
        h('span', { class: 'act-name' }, name.replace('_', ' ')),
        h('div', { class: 'bar act-bar' }, fill, plain, ghost, preview),
        pctEl,
        plainPct,
      );
      return { row, fill, plain, ghost, preview, pctEl, plainPct, i };
    });
    // The caption keeps its line when empty, so that showing a preview moves nothing under the pointer.
    this.hint = this.schema && this.schema.concepts.length ? 'hover an option: what the policy would do' : '';
    this.previewCaption = h('div', { class: 'preview-caption hidden', dataset: { testid: `preview-caption-${d}` }, 'aria-live': 'polite' }, this.hint);
    const actionsBox = h('div', { class: 'actions-box' }, this.actionRows.map((r) => r.row), this.previewCaption);

    const body = [header, actionsBox];
    if (this.schema && this.schema.concepts.length > 0) {
      body.push(this.buildConcepts());
    } else {
      body.push(h('p', { class: 'muted small-text' }, 'Base model: no concept layer.'));
    }
    return h('section', { class: 'card', id: `defender-${d}`, dataset: { testid: `defender-card-${d}` } }, ...body);
  }

  buildConcepts() {
    const d = this.d;
    const schema = this.schema;
    const box = h('div', { class: 'concepts' });
    for (const concept of schema.concepts) {
      const groups = groupsOf(schema, concept);
      const title = groups[0] ? groups[0].title : concept;
      const conceptClear = h(
        'button',
        { class: 'small ghost clear-concept', title: `Clear the ${title} overrides of defender ${d + 1}`, dataset: { testid: `clear-${concept}-${d}` }, onclick: () => this.cb.clear(d, concept, undefined) },
        '× clear',
      );
      this.clearButtons.set(`${concept}:`, conceptClear);
      const block = h(
        'div',
        { class: 'concept', dataset: { concept } },
        h('div', { class: 'concept-head' }, h('span', {}, title), h('span', { class: 'spacer' }), conceptClear),
      );
      for (const g of groups) block.append(g.kind === 'discrete' ? this.buildDiscrete(g, groups.length > 1) : this.buildContinuous(g));
      box.append(block);
    }
    return box;
  }

  buildDiscrete(g, showLabel) {
    const d = this.d;
    const wrap = h('div', { class: 'group' });
    if (showLabel && g.part) wrap.append(h('div', { class: 'group-label' }, g.part));
    for (let k = 0; k < g.len; k++) {
      const full = this.schema.node_labels[g.offset + k];
      const choice = g.choices[k];
      const id = g.opponent === null || g.opponent === undefined ? `${g.concept}-${d}-${choice.key}` : `${g.concept}-${d}-${g.opponent}-${choice.key}`;
      const bars = {
        predicted: h('div', { class: 'fill' }),
        oracle: h('div', { class: 'fill' }),
        applied: h('div', { class: 'fill' }),
      };
      const applied = h('span', { class: 'num applied', dataset: { testid: `applied-${id}`, forced: 'false', value: '' } }, '–');
      const badge = h('span', { class: 'badge hidden' }, 'forced');
      const el = h(
        'button',
        {
          class: 'node-row',
          title: `${full}: click to force (hover: what the policy would do)`,
          'aria-pressed': 'false',
          'aria-label': `Defender ${d + 1}, ${g.label}: ${choice.label}`,
          dataset: { testid: `override-${id}`, concept: g.concept, node: String(g.offset + k) },
          onclick: () => this.clickDiscrete(g, k),
          onpointerenter: () => this.cb.hover(d, g, { k }),
          onpointerleave: () => this.cb.leave(),
          onfocus: () => this.cb.hover(d, g, { k }),
          onblur: () => this.cb.leave(),
        },
        h('span', { class: 'node-label' }, choice.label),
        h(
          'span',
          { class: 'bars' },
          h('span', { class: 'bar b-pred', title: 'predicted' }, bars.predicted),
          h('span', { class: 'bar b-oracle', title: 'oracle (true)' }, bars.oracle),
          h('span', { class: 'bar b-applied', title: 'applied' }, bars.applied),
        ),
        applied,
        badge,
      );
      this.rows.push({ group: g, k, el, bars, applied, badge });
      wrap.append(el);
    }
    return wrap;
  }

  buildContinuous(g) {
    const d = this.d;
    // Slider ends on whole hundredths (-3.14 … 3.14 for radians), so that its values stay round.
    const [lo, hi] = g.bounds.map((x, i) => (i === 0 ? Math.ceil(x * 100) : Math.floor(x * 100)) / 100);
    const unit = g.unit ? ` ${g.unit}` : '';
    const id = `${g.concept}-${d}-${g.opponent}`;
    const bars = {
      predicted: h('div', { class: 'cfill' }),
      oracle: h('div', { class: 'cfill' }),
      applied: h('div', { class: 'cfill' }),
    };
    const applied = h('span', { class: 'num applied', dataset: { testid: `applied-${id}`, forced: 'false', value: '' } }, '–');
    const badge = h('span', { class: 'badge hidden' }, 'forced');
    const valueEl = h('span', { class: 'num slider-value' }, '');
    const input = h('input', {
      type: 'range',
      class: 'cslider',
      min: String(lo),
      max: String(hi),
      step: '0.01',
      value: '0',
      title: `Force ${g.label} (${lo.toFixed(2)} … ${hi.toFixed(2)}${unit}; hover: what the policy would do)`,
      'aria-label': `Force ${g.label} of defender ${d + 1}${g.unit ? ` (${g.unit})` : ''}`,
      dataset: { testid: `override-${id}` },
    });
    const entry = { group: g, input, bars, applied, badge, valueEl, dragging: false, el: null };
    // The value under the pointer: the thumb's travel is the track less the thumb (about 16 px).
    const valueAt = (ev) => {
      const rect = input.getBoundingClientRect();
      const f = Math.max(0, Math.min(1, (ev.clientX - rect.left - 8) / Math.max(1, rect.width - 16)));
      return lo + f * (hi - lo);
    };
    input.addEventListener('pointerdown', () => (entry.dragging = true));
    input.addEventListener('pointerup', () => (entry.dragging = false));
    input.addEventListener('pointermove', (ev) => {
      if (!entry.dragging) this.cb.hover(d, g, { value: valueAt(ev) });
    });
    input.addEventListener('pointerleave', () => this.cb.leave());
    input.addEventListener('focus', () => this.cb.hover(d, g, { value: Number(input.value) }));
    input.addEventListener('blur', () => this.cb.leave());
    input.addEventListener('input', () => {
      setText(valueEl, Number(input.value).toFixed(2));
      this.cb.hover(d, g, { value: Number(input.value) });
    });
    input.addEventListener('change', () => {
      entry.dragging = false;
      this.cb.override(d, g.concept, g.opponent, Number(input.value));
    });
    const clearBtn = h(
      'button',
      { class: 'small ghost', title: `Clear this override`, dataset: { testid: `clear-${id}` }, onclick: () => this.cb.clear(d, g.concept, g.opponent) },
      '×',
    );
    this.clearButtons.set(`${g.concept}:${g.opponent}`, clearBtn);
    const el = h(
      'div',
      { class: 'crow', dataset: { concept: g.concept, node: String(g.offset) }, title: this.schema.node_labels[g.offset] },
      h('span', { class: 'node-label' }, g.part ?? g.title),
      h(
        'span',
        { class: 'cbars' },
        h('span', { class: 'ctrack c-pred', title: 'predicted' }, bars.predicted),
        h('span', { class: 'ctrack c-oracle', title: 'oracle (true)' }, bars.oracle),
        h('span', { class: 'ctrack c-applied', title: 'applied' }, bars.applied),
      ),
      applied,
      badge,
      h('span', { class: 'slider-line' }, input, valueEl, clearBtn),
    );
    entry.el = el;
    this.sliders.push(entry);
    return el;
  }

  /** A click on a discrete node: force it, or, when that very value is already held, release it. */
  clickDiscrete(g, k) {
    const value = g.choices[k].value;
    const held = this.heldFor(g);
    const opponent = g.opponent ?? undefined;
    if (held && choiceIndex(g, held.value) === k) this.cb.clear(this.d, g.concept, opponent);
    else this.cb.override(this.d, g.concept, opponent, value);
  }

  heldFor(g) {
    return this.held.find((o) => o.concept === g.concept && (g.opponent === null || g.opponent === undefined || o.opponent === g.opponent));
  }

  /** The overrides in force for this defender, and the oracle's concepts. */
  setOverrides(items, oracle) {
    this.held = items;
    this.oracle = oracle;
    for (const r of this.rows) {
      const held = this.heldFor(r.group);
      const on = !!held && choiceIndex(r.group, held.value) === r.k;
      r.el.classList.toggle('held', on);
      r.el.classList.toggle('once', on && held.mode === 'once');
      r.el.setAttribute('aria-pressed', String(on));
    }
    for (const s of this.sliders) {
      const held = this.heldFor(s.group);
      s.el.classList.toggle('held', !!held);
      if (held && typeof held.value === 'number' && !s.dragging && document.activeElement !== s.input) {
        s.input.value = String(held.value);
        setText(s.valueEl, held.value.toFixed(2));
      }
    }
    for (const [key, btn] of this.clearButtons) {
      const [concept, opp] = key.split(':');
      const any = items.some((o) => o.concept === concept && (opp === '' || String(o.opponent) === opp));
      btn.classList.toggle('hidden', !any);
    }
    this.clearDefenderBtn.classList.toggle('hidden', items.length === 0);
  }

  /**
   * Shows one frame's view of this defender.
   * @param {object} v frame.defenders[d] of the main pane
   * @param {object|null} twin the same defender in the twin pane's latest frame
   * @param {number|null} tv total variation to the twin
   * @param {number|undefined} reward the defender's reward for the last step
   * @param {boolean} alive whether the defender is still in play
   */
  update(v, twin, tv, reward, alive) {
    setText(this.actionEl, v.action ? v.action.replace('_', ' ') : '–');
    setText(this.valueEl, `V ${fmt(v.value, 2)}`);
    setText(this.rewardEl, `r ${fmt(reward, 3)}`);
    this.el.classList.toggle('tagged', alive === false);
    if (tv === null || tv === undefined) this.tvEl.classList.add('hidden');
    else {
      this.tvEl.classList.remove('hidden');
      setText(this.tvEl, `TV ${fmt(tv, 2)}`);
    }
    const plain = Array.isArray(v.probs_plain) ? v.probs_plain : null;
    this.plainTvEl.classList.toggle('hidden', !plain);
    if (plain) setText(this.plainTvEl, `Δ ${fmt(totalVariation(v.probs, plain), 2)}`);
    for (const r of this.actionRows) {
      const p = v.probs[r.i] ?? 0;
      r.fill.style.width = pct(p);
      setText(r.pctEl, `${(p * 100).toFixed(0)}%`);
      r.row.classList.toggle('chosen', this.actions[r.i] === v.action);
      if (twin) {
        r.ghost.classList.remove('hidden');
        r.ghost.style.width = pct(twin.probs[r.i] ?? 0);
      } else r.ghost.classList.add('hidden');
      r.plain.classList.toggle('hidden', !plain);
      if (plain) {
        const q = plain[r.i] ?? 0;
        r.plain.style.width = pct(q);
        r.plain.dataset.value = String(q);
        setText(r.plainPct, `${(q * 100).toFixed(0)}%`);
      } else {
        r.plain.dataset.value = '';
        setText(r.plainPct, '');
      }
    }
    for (const r of this.rows) {
      const n = r.group.offset + r.k;
      const a = v.applied[n];
      r.bars.predicted.style.width = pct(v.predicted[n] ?? 0);
      r.bars.oracle.style.width = pct(v.oracle[n] ?? 0);
      r.bars.applied.style.width = pct(a ?? 0);
      setText(r.applied, fmt(a, 2));
      r.applied.dataset.value = String(a);
      const forced = !!v.overridden[n];
      r.applied.dataset.forced = String(forced);
      r.el.classList.toggle('forced', forced);
      // Badge on the forced option (the one set to 1), so the group reads at a glance.
      const showBadge = forced && a >= 0.5;
      r.badge.classList.toggle('hidden', !showBadge);
      setText(r.badge, this.oracle.includes(r.group.concept) && !this.heldFor(r.group) ? 'oracle' : 'forced');
    }
    for (const s of this.sliders) {
      const n = s.group.offset;
      const [lo, hi] = s.group.bounds;
      const scale = Math.max(Math.abs(lo), Math.abs(hi));
      const a = v.applied[n];
      setCentred(s.bars.predicted, (v.predicted[n] ?? 0) / scale);
      setCentred(s.bars.oracle, (v.oracle[n] ?? 0) / scale);
      setCentred(s.bars.applied, (a ?? 0) / scale);
      setText(s.applied, fmt(a, 2));
      s.applied.dataset.value = String(a);
      const forced = !!v.overridden[n];
      s.applied.dataset.forced = String(forced);
      s.el.classList.toggle('forced', forced);
      s.badge.classList.toggle('hidden', !forced);
      setText(s.badge, this.oracle.includes(s.group.concept) && !this.heldFor(s.group) ? 'oracle' : 'forced');
      // The slider follows the applied value unless the operator holds it or is moving it.
      if (!this.heldFor(s.group) && !s.dragging && document.activeElement !== s.input && typeof a === 'number') {
        s.input.value = String(a);
        setText(s.valueEl, a.toFixed(2));
      }
    }
  }

  /**
   * Shows a what-if preview in the action distribution (view: { label, probs, step, current }), or
   * hides it (null).
   */
  showPreview(view) {
    this.previewCaption.classList.toggle('hidden', !view);
    this.el.dataset.preview = view ? view.label : '';
    for (const r of this.actionRows) {
      r.preview.classList.toggle('hidden', !view);
      const q = view ? (view.probs[r.i] ?? 0) : null;
      r.preview.dataset.value = view ? String(q) : '';
      if (view) {
        r.preview.style.width = pct(q);
        r.preview.title = `what if ${view.label}: ${(q * 100).toFixed(0)}%`;
      }
    }
    clear(this.previewCaption);
    if (view) {
      this.previewCaption.append(h('i', { class: 'sw preview' }), 'what if ', h('strong', {}, view.label), view.current ? '' : h('span', { class: 'muted' }, ` (step ${view.step})`));
      this.previewCaption.title = this.actions.map((a, i) => `${a.replace('_', ' ')} ${((view.probs[i] ?? 0) * 100).toFixed(0)}%`).join(', ');
    } else {
      this.previewCaption.append(this.hint);
      this.previewCaption.title = '';
    }
  }
}

/** The cards of the episode's defenders, the roster above them, and the legend of their bars (#legend). */
export class DefenderPanel {
  /**
   * @param {object} o
   * @param {import('./store.js').Store} o.store
   * @param {(build: object | (() => object), opts?: object) => boolean} o.send
   * @param {(d: number) => void} [o.onSelect] told when the selected defender changes
   */
  constructor({ store, send, onSelect }) {
    this.store = store;
    this.send = send;
    this.onSelect = onSelect;
    this.root = $('defenders');
    this.legend = $('legend');
    /** "all defenders" and "once": how a click on a card forces. */
    this.allDefenders = $('all-defenders');
    this.once = $('once');
    this.cards = [];
    /** The defender whose card is shown. */
    this.selected = 0;
    this.roster = new ConceptMatrix($('roster'), { prefix: 'roster', onSelect: (d) => this.select(d) });
    this.suggestionEl = $('suggestion');
    this.preview = new PreviewController({
      store,
      send,
      onShow: (d, view) => {
        if (this.cards[d]) this.cards[d].showPreview(view);
      },
    });
    store.on('episode', (e) => {
      this.build(e);
      this.setOverrides(store.state.overrides);
    });
    store.on('overrides', (m) => {
      this.setOverrides(m);
      const f = store.state.latest.main;
      if (f) this.roster.update(f, m);
    });
  }

  build(e) {
    const teams = P.parseTeams(e.teams);
    const n = teams ? teams.defenders : 0;
    const hello = this.store.state.hello;
    const send = this.send;
    const cb = {
      override: (d, concept, opponent, value) =>
        send(() =>
          P.override({
            defender: this.allDefenders.checked ? null : d,
            concept,
            opponent: opponent ?? undefined,
            value,
            mode: this.once.checked ? 'once' : 'hold',
          }),
        ),
      clear: (d, concept, opponent) =>
        send(() => P.clearOverride({ defender: this.allDefenders.checked ? undefined : d, concept, opponent: opponent ?? undefined })),
      clearDefender: (d) => send(() => P.clearOverride({ defender: d })),
      hover: (d, group, pick) => this.preview.hover(d, group, pick),
      leave: () => this.preview.leave(),
    };
    clear(this.root);
    this.cards = [];
    for (let d = 0; d < n; d++) {
      const card = new DefenderCard(d, e.schema, hello ? hello.actions : [], cb);
      this.cards.push(card);
      this.root.append(card.el);
    }
    this.roster.build(e.schema, n, hello ? hello.actions : []);
    this.legend.classList.toggle('hidden', !e.schema.concepts.length);
    this.select(this.selected < n ? this.selected : 0);
  }

  /** Shows defender d's card (the others are hidden) and marks it in the roster. */
  select(d) {
    if (!this.cards[d]) return;
    this.selected = d;
    this.cards.forEach((card, i) => card.el.classList.toggle('hidden', i !== d));
    this.roster.setSelected(d);
    document.body.dataset.selected = String(d);
    if (this.onSelect) this.onSelect(d);
  }

  setOverrides(m) {
    this.cards.forEach((card, d) =>
      card.setOverrides(
        m.overrides.filter((o) => o.defender === d),
        m.oracle,
      ),
    );
  }

  render() {
    const s = this.store.state;
    const m = s.latest.main;
    if (!m) return;
    const t = s.forked ? s.latest.twin : null;
    const twinView = (m.twin || (t && t.twin)) ?? null;
    this.cards.forEach((card, d) => {
      const v = m.defenders.find((x) => x.index === d) ?? m.defenders[d];
      if (!v) return;
      const tv = t ? (t.defenders.find((x) => x.index === d) ?? null) : null;
      const me = m.agents.find((a) => a.team === 'defender' && a.index === d);
      card.update(v, tv, twinView && s.forked ? twinView.action_tv[d] : null, m.rewards ? m.rewards[d] : undefined, me ? me.alive : true);
    });
    this.roster.update(m, s.overrides);
    this.showSuggestion(m.suggestion ?? null);
  }

  /** The suggestion rule's line above the roster (hidden for a model without concepts). */
  showSuggestion(sg) {
    const el = this.suggestionEl;
    el.classList.toggle('hidden', !sg);
    el.dataset.status = sg ? sg.status : '';
    const pick = sg && sg.status === 'ready' ? sg.pick : null;
    const key = !sg ? '' : pick ? `${pick.defender}:${pick.group}:${fmt(pick.uncertainty, 2)}:${fmt(pick.shift, 2)}` : sg.status;
    if (el.dataset.key === key) return;
    el.dataset.key = key;
    clear(el);
    if (!sg) return;
    if (sg.status === 'calibrating') {
      el.append(h('span', { class: 'why' }, 'Suggested check: measuring this model’s miss rates on this game…'));
      return;
    }
    if (!pick) {
      el.append(h('span', { class: 'why' }, 'Suggested check: none (nothing left unforced that would move the actions).'));
      return;
    }
    const d = pick.defender;
    el.append(
      'Suggested check: ',
      h('strong', { dataset: { testid: 'suggestion-pick' } }, `D${d + 1} · ${pick.label}`),
      h('span', { class: 'why' }, ` (P(wrong) ${fmt(pick.uncertainty, 2)} × could move its actions by ${fmt(pick.shift, 2)})`),
      h('button', { class: 'small ghost', dataset: { testid: 'suggestion-show' }, title: `Show defender ${d + 1}'s card`, onclick: () => this.select(d) }, 'Show'),
    );
  }
}
