// The oracle box (#oracle-box): one checkbox per concept of the selected model's schema (titled
// from its groups; `#oracle-<concept>`) and the mode select (#oracle-mode). Every change sends the
// whole choice; the server's overrides message sets the boxes back to what is in force.
//
//   new OraclePanel({ store, send });

import * as P from './protocol.js';
import { $, h, clear } from './dom.js';
import { conceptTitle } from './schema.js';

export class OraclePanel {
  /**
   * @param {object} o
   * @param {import('./store.js').Store} o.store
   * @param {(build: object | (() => object)) => boolean} o.send
   */
  constructor({ store, send }) {
    this.store = store;
    this.send = send;
    this.box = $('oracle-box');
    this.modeSelect = null;
    store.on('episode', (e) => {
      this.build(e.schema);
      this.setOverrides(store.state.overrides);
    });
    store.on('overrides', (m) => this.setOverrides(m));
  }

  /** The concepts whose boxes are ticked. */
  checked() {
    return [...this.box.querySelectorAll('input[type=checkbox]')].filter((x) => x.checked).map((x) => x.dataset.concept);
  }

  sendChoice() {
    this.send(() => P.oracle(this.checked(), this.modeSelect.value));
  }

  build(schema) {
    const box = this.box;
    clear(box);
    this.modeSelect = null;
    if (!schema.concepts.length) {
      box.append(h('span', { class: 'muted' }, 'Base model: no concepts to force.'));
      return;
    }
    box.append(
      h(
        'span',
        {
          class: 'muted',
          title: 'The oracle sets these concepts to their true values: where the model mispredicts them (corrective, the paper\u2019s protocol) or at every step (overwrite)',
        },
        'Oracle:',
      ),
    );
    for (const c of schema.concepts) {
      const title = conceptTitle(schema, c);
      const input = h('input', { type: 'checkbox', id: `oracle-${c}`, dataset: { testid: `oracle-${c}`, concept: c }, onchange: () => this.sendChoice() });
      box.append(h('label', { title: `The oracle sets ${title} to its true value` }, input, ` ${title}`));
    }
    const select = h(
      'select',
      {
        id: 'oracle-mode',
        dataset: { testid: 'oracle-mode' },
        'aria-label': 'Oracle mode',
        title: 'corrective: replace a concept only where the model mispredicts it (the paper); overwrite: replace it at every step',
        onchange: () => {
          this.sendChoice();
          select.blur(); // give the keyboard shortcuts back
        },
      },
      ...P.ORACLE_MODES.map((m) => h('option', { value: m }, m)),
    );
    select.value = this.store.state.overrides.oracle_mode || 'corrective';
    this.modeSelect = select;
    box.append(select);
  }

  /** Ticks the boxes of the concepts the oracle watches, and shows its mode. */
  setOverrides(m) {
    for (const input of this.box.querySelectorAll('input[type=checkbox]')) input.checked = m.oracle.includes(input.dataset.concept);
    if (this.modeSelect && m.oracle_mode) this.modeSelect.value = m.oracle_mode;
  }
}
