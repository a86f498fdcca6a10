// Every defender at a glance: a compact table with a column per defender and a row per concept
// group of the schema, each cell the group's predicted value and, where it differs, the value
// applied to the policy (`predicted → applied`), marked when forced (F: an operator override, O:
// the oracle) and when the prediction is wrong (against the oracle's truth, for a discrete group
// about a living or no opponent), and the cell of the group the suggestion rule would have the
// operator check (`frame.suggestion.pick`: a dotted outline and `?`). The main pane's table (#roster, in the side panel) selects the
// defender whose full card is shown (a click on its column); the twin pane's (#twin-concepts)
// shows the twin's own concepts.
//
//   const m = new ConceptMatrix($('roster'), { prefix: 'roster', onSelect: (d) => ... });
//   m.build(schema, nDefenders, actions);
//   m.update(frame, overrides); // frame of the pane; overrides: the overrides message (main only)
//   m.setSelected(d);

import { h, clear, fmt } from './dom.js';
import { argmax, groupNodes } from './schema.js';

/** The cell suffix of a group: `<concept>` or `<concept>-<opponent>`. */
export function groupKey(g) {
  return g.opponent === null || g.opponent === undefined ? g.concept : `${g.concept}-${g.opponent}`;
}

/** A group's value in a frame's nodes: the choice with the largest node, or the number. */
export function groupValue(g, nodes) {
  const xs = groupNodes(nodes, g);
  if (g.kind === 'discrete') {
    const k = argmax(xs);
    return { k, text: k >= 0 ? g.choices[k].label : '–' };
  }
  return { k: -1, text: fmt(xs[0], 2), x: xs[0] };
}

export class ConceptMatrix {
  /**
   * @param {HTMLElement} root where the table goes
   * @param {object} o
   * @param {string} o.prefix test id prefix of the cells (`<prefix>-<d>-<concept>[-<opponent>]`)
   * @param {(d: number) => void} [o.onSelect] a click on a defender's column; none: nothing selects
   */
  constructor(root, { prefix, onSelect }) {
    this.root = root;
    this.prefix = prefix;
    this.onSelect = onSelect;
    this.schema = null;
    this.cells = []; // per group: per defender { td, pred, arrow, applied, mark }
    this.heads = []; // per defender { th, button, action }
    this.selected = null;
  }

  build(schema, n, actions) {
    this.schema = schema;
    this.actions = actions;
    clear(this.root);
    this.cells = [];
    this.heads = [];
    if (!schema || !schema.groups.length || n === 0) {
      this.root.append(h('p', { class: 'muted small-text' }, schema && !schema.groups.length ? 'Base model: no concept layer.' : '–'));
      return;
    }
    const headRow = h('tr', {}, h('th', { class: 'm-corner' }, ''));
    for (let d = 0; d < n; d++) {
      const action = h('span', { class: 'm-action', dataset: { testid: `${this.prefix}-action-${d}` } }, '–');
      const button = this.onSelect
        ? h(
            'button',
            {
              class: 'm-select',
              'aria-pressed': 'false',
              title: `Show the card of defender ${d + 1}`,
              dataset: { testid: `${this.prefix}-select-${d}` },
              onclick: () => this.onSelect(d),
            },
            `D${d + 1}`,
          )
        : h('span', { class: 'm-select' }, `D${d + 1}`);
      const th = h('th', { class: 'm-head', scope: 'col' }, button, action);
      headRow.append(th);
      this.heads.push({ th, button, action });
    }
    const body = h('tbody');
    for (const g of schema.groups) {
      const tr = h('tr', { dataset: { concept: g.concept } }, h('th', { class: 'm-group', scope: 'row', title: g.label }, g.label));
      const row = [];
      for (let d = 0; d < n; d++) {
        const pred = h('span', { class: 'm-pred' }, '–');
        const arrow = h('span', { class: 'm-arrow hidden' }, ' → ');
        const applied = h('span', { class: 'm-applied hidden' }, '');
        const mark = h('span', { class: 'm-mark hidden' }, '');
        const td = h(
          'td',
          {
            class: 'm-cell',
            dataset: { testid: `${this.prefix}-${d}-${groupKey(g)}`, forced: 'false', wrong: 'false' },
            onclick: this.onSelect ? () => this.onSelect(d) : undefined,
          },
          pred,
          arrow,
          applied,
          mark,
        );
        tr.append(td);
        row.push({ td, pred, arrow, applied, mark });
      }
      body.append(tr);
      this.cells.push(row);
    }
    this.root.append(h('table', { class: 'matrix' }, h('thead', {}, headRow), body));
    this.setSelected(this.selected);
  }

  setSelected(d) {
    this.selected = d;
    this.heads.forEach((x, i) => {
      x.th.classList.toggle('selected', i === d);
      if (x.button.tagName === 'BUTTON') x.button.setAttribute('aria-pressed', String(i === d));
    });
    for (const row of this.cells) row.forEach((c, i) => c.td.classList.toggle('selected', i === d));
  }

  /** Shows a frame (of this table's pane); `overrides` tells forced by an override from by the oracle. */
  update(frame, overrides) {
    const schema = this.schema;
    if (!schema || !this.cells.length) return;
    const held = overrides ? overrides.overrides : [];
    this.heads.forEach((x, d) => {
      const v = frame.defenders.find((e) => e.index === d);
      const me = frame.agents.find((a) => a.team === 'defender' && a.index === d);
      x.action.textContent = v && v.action ? v.action.replace('_', ' ') : '–';
      x.th.classList.toggle('tagged', !!me && !me.alive);
    });
    const pick = frame.suggestion ? frame.suggestion.pick : null;
    schema.groups.forEach((g, gi) => {
      const opp = g.opponent === null || g.opponent === undefined ? null : frame.agents.find((a) => a.team === 'attacker' && a.index === g.opponent);
      this.cells[gi].forEach((c, d) => {
        const v = frame.defenders.find((e) => e.index === d);
        if (!v) return;
        const p = groupValue(g, v.predicted);
        const a = groupValue(g, v.applied);
        const differs = g.kind === 'discrete' ? p.k !== a.k : p.text !== a.text;
        c.pred.textContent = p.text;
        c.arrow.classList.toggle('hidden', !differs);
        c.applied.classList.toggle('hidden', !differs);
        c.applied.textContent = differs ? a.text : '';
        const forced = groupNodes(v.overridden, g).some(Boolean);
        const byOverride = forced && held.some((o) => o.defender === d && o.concept === g.concept && (o.opponent ?? null) === (g.opponent ?? null));
        c.mark.classList.toggle('hidden', !forced);
        c.mark.textContent = byOverride ? 'F' : 'O';
        c.mark.className = `m-mark ${forced ? (byOverride ? 'by-override' : 'by-oracle') : 'hidden'}`;
        const wrong = g.kind === 'discrete' && (!opp || opp.alive) && p.k !== argmax(groupNodes(v.oracle, g));
        c.td.classList.toggle('forced', forced);
        c.td.classList.toggle('wrong', wrong);
        const suggested = !!pick && pick.defender === d && pick.group === gi;
        c.td.classList.toggle('suggested', suggested);
        c.td.dataset.forced = String(forced);
        c.td.dataset.wrong = String(wrong);
        c.td.dataset.suggested = String(suggested);
        c.td.dataset.predicted = p.text;
        c.td.dataset.applied = a.text;
        const truth = g.kind === 'discrete' ? groupValue(g, v.oracle).text : fmt(groupNodes(v.oracle, g)[0], 2);
        c.td.title =
          `Defender ${d + 1}, ${g.label}: predicted ${p.text}, applied ${a.text}` +
          `${forced ? (byOverride ? ' (forced by an override)' : ' (forced by the oracle)') : ''}; true ${truth}` +
          `${suggested ? '; suggested check' : ''}`;
      });
    });
  }
}

