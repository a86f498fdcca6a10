// The list of what is in force (#overrides-list): one chip per operator override (with × to clear
// it; `[data-testid="override-item-<d>-<concept>[-<opponent>]"]`) and one for the oracle, named and
// valued from the episode's schema; and the "Clear all" button.
//
//   new OverridesPanel({ store, send });

import * as P from './protocol.js';
import { $, h, clear } from './dom.js';
import { choiceIndex, conceptTitle, groupFor } from './schema.js';

/** What an override forces, in words: the group's label, and its choice's label or the number. */
export function describeOverride(schema, o) {
  const g = groupFor(schema, o.concept, o.opponent);
  const what = g ? g.label : o.opponent === null || o.opponent === undefined ? o.concept : `${o.concept}, opponent ${o.opponent + 1}`;
  let value;
  if (g && g.kind === 'discrete' && choiceIndex(g, o.value) >= 0) value = g.choices[choiceIndex(g, o.value)].label;
  else if (typeof o.value === 'number') value = o.value.toFixed(2);
  else value = typeof o.value === 'string' ? o.value : JSON.stringify(o.value);
  return { what, value };
}

/** An override as its chip reads, such as "D1 · Range: opponent 2 = in range (once)" (counting from 1). */
export function overrideText(schema, o) {
  const { what, value } = describeOverride(schema, o);
  return `D${o.defender + 1} · ${what} = ${value}${o.mode === 'once' ? ' (once)' : ''}`;
}

/** The oracle as its chip reads, such as "Oracle corrects: Target", or '' when it is off. */
export function oracleText(schema, m) {
  if (!m.oracle.length) return '';
  const verb = m.oracle_mode === 'overwrite' ? 'Oracle overwrites' : 'Oracle corrects';
  return `${verb}: ${m.oracle.map((c) => conceptTitle(schema, c)).join(', ')}`;
}

export class OverridesPanel {
  /**
   * @param {object} o
   * @param {import('./store.js').Store} o.store
   * @param {(build: object | (() => object)) => boolean} o.send
   */
  constructor({ store, send }) {
    this.store = store;
    this.send = send;
    this.list = $('overrides-list');
    this.clearAll = $('clear-all');
    this.clearAll.addEventListener('click', () => {
      send(() => P.clearOverride({}));
      if (store.state.overrides.oracle.length) send(() => P.oracle([]));
    });
    store.on('episode', () => this.render());
    store.on('overrides', () => this.render());
  }

  render() {
    const s = this.store.state;
    const m = s.overrides;
    const schema = s.episode ? s.episode.schema : null;
    const list = this.list;
    clear(list);
    if (!m.overrides.length) list.append(h('li', { class: 'muted' }, 'No overrides: the policy runs on its own concepts.'));
    for (const o of m.overrides) {
      const { what, value } = describeOverride(schema, o);
      const perOpponent = o.opponent !== null && o.opponent !== undefined;
      list.append(
        h(
          'li',
          { class: 'override-chip', dataset: { testid: `override-item-${o.defender}-${o.concept}${perOpponent ? `-${o.opponent}` : ''}` } },
          h('span', {}, `D${o.defender + 1} · ${what} = `, h('strong', {}, value), o.mode === 'once' ? ' (once)' : ''),
          h(
            'button',
            {
              class: 'small ghost',
              title: 'Clear this override',
              onclick: () => this.send(() => P.clearOverride({ defender: o.defender, concept: o.concept, opponent: o.opponent ?? undefined })),
            },
            '×',
          ),
        ),
      );
    }
    if (m.oracle.length) list.append(h('li', { class: 'oracle-chip' }, oracleText(schema, m)));
    this.clearAll.disabled = !m.overrides.length && !m.oracle.length;
  }
}
