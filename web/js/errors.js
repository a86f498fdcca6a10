// The "Concept error this step" table (#concept-errors): one row per concept of the episode's
// schema (`tr[data-concept]`, titled from the schema), with the main pane's error and, while
// forked, the twin's.
//
//   const errors = new ErrorsPanel(store);
//   errors.render(); // after frames

import { $, h, clear, fmt } from './dom.js';
import { conceptTitle } from './schema.js';

export class ErrorsPanel {
  /** @param {import('./store.js').Store} store */
  constructor(store) {
    this.store = store;
    this.table = $('concept-errors');
    store.on('episode', () => this.render());
    store.on('forked', ({ on }) => {
      for (const el of this.table.querySelectorAll('.twin-col')) el.classList.toggle('hidden', !on);
    });
  }

  render() {
    const s = this.store.state;
    const body = this.table.tBodies[0];
    clear(body);
    const m = s.latest.main;
    const t = s.forked ? s.latest.twin : null;
    const schema = s.episode ? s.episode.schema : null;
    if (!schema || !schema.concepts.length) {
      body.append(h('tr', {}, h('td', { colspan: 3, class: 'muted' }, schema ? 'no concepts (base model)' : '–')));
      return;
    }
    for (const c of schema.concepts) {
      const mv = m && m.concept_errors ? m.concept_errors[c] : undefined;
      const tv = t && t.concept_errors ? t.concept_errors[c] : undefined;
      body.append(
        h(
          'tr',
          { dataset: { concept: c } },
          h('td', {}, conceptTitle(schema, c)),
          h('td', { class: `num ${mv > 0 ? 'bad' : ''}` }, fmt(mv, 3)),
          h('td', { class: `num twin-col ${s.forked ? '' : 'hidden'} ${tv > 0 ? 'bad' : ''}` }, fmt(tv, 3)),
        ),
      );
    }
  }
}
