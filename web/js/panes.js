// The arena panes: the main one and, while forked, the predicted twin beside it (#pane-twin),
// each an ArenaView with its outcome in the caption, and under the twin its own concepts
// (#twin-concepts, a ConceptMatrix of the twin's frame); the legend under the panes
// (#arena-legend, its Target line shown only for a schema with a group that designates opponents).
// A click on a defender in either arena selects it. Sets `<body data-forked>` and the `forked` class.
//
//   const panes = new Panes(store, { onSelect: (d) => ... });
//   panes.render();      // after frames: draws each pane's latest frame once
//   panes.setSelected(d); // rings defender d

import { ArenaView } from './arena.js';
import { $, setText } from './dom.js';
import { ConceptMatrix } from './roster.js';
import { designatingGroup } from './schema.js';
import * as P from './protocol.js';

/** An outcome in words, such as "defenders win (all tagged)". */
function outcomeText(o) {
  if (!o) return '';
  const words = { fort_reached: 'fort reached', all_tagged: 'all tagged', time_limit: 'time limit' }[o.outcome] || o.outcome;
  return `${o.defenders_win ? 'defenders win' : 'attackers win'} (${words})`;
}

export class Panes {
  /**
   * @param {import('./store.js').Store} store
   * @param {object} o
   * @param {(d: number) => void} o.onSelect a click on a defender in an arena
   */
  constructor(store, { onSelect }) {
    this.store = store;
    this.arenas = { main: new ArenaView($('arena-main')), twin: new ArenaView($('arena-twin')) };
    this.twinConcepts = new ConceptMatrix($('twin-concepts'), { prefix: 'twin' });
    this.legendTarget = $('legend-target');
    for (const view of Object.values(this.arenas)) {
      view.canvas.addEventListener('click', (ev) => {
        const d = view.defenderAt(ev.offsetX, ev.offsetY);
        if (d !== null) onSelect(d);
      });
      view.canvas.addEventListener('mousemove', (ev) => {
        view.canvas.style.cursor = view.defenderAt(ev.offsetX, ev.offsetY) === null ? '' : 'pointer';
      });
    }
    this.outcome = { main: $('outcome-main'), twin: $('outcome-twin') };
    this.paneTwin = $('pane-twin');
    this.labelMain = $('label-main');
    /** The frame each pane shows, so that an unchanged one is not drawn again. */
    this.drawn = { main: null, twin: null };
    store.on('episode', (e) => {
      this.drawn = { main: null, twin: null };
      this.arenas.main.setEpisode(e.arena, e.schema);
      this.arenas.twin.setEpisode(e.arena, e.schema);
      const teams = P.parseTeams(e.teams);
      const hello = store.state.hello;
      this.twinConcepts.build(e.schema, teams ? teams.defenders : 0, hello ? hello.actions : []);
      const target = designatingGroup(e.schema);
      this.legendTarget.classList.toggle('hidden', !target);
      if (target) setText($('legend-target-text'), `dashed line: applied ${target.title}`);
    });
    store.on('forked', (f) => this.onForked(f));
    window.addEventListener('resize', () => this.redraw());
  }

  onForked({ on, changed }) {
    const e = this.store.state.episode;
    if (changed) {
      this.drawn.twin = null;
      if (e) this.arenas.twin.setEpisode(e.arena, e.schema);
    }
    this.paneTwin.classList.toggle('hidden', !on);
    document.body.classList.toggle('forked', on);
    document.body.dataset.forked = String(on);
    setText(this.labelMain, on ? 'Intervened (main)' : 'Episode');
    this.labelMain.classList.toggle('main', on);
    // The panes share the width: redraw both at their new size.
    requestAnimationFrame(() => this.redraw());
  }

  redraw() {
    this.arenas.main.redraw();
    this.arenas.twin.redraw();
  }

  setSelected(d) {
    this.arenas.main.setSelected(d);
    this.arenas.twin.setSelected(d);
    this.twinConcepts.setSelected(d);
  }

  render() {
    const s = this.store.state;
    for (const pane of ['main', 'twin']) {
      const f = pane === 'main' || s.forked ? s.latest[pane] : null;
      if (!f || f === this.drawn[pane]) continue;
      this.arenas[pane].draw(f, s.history[pane]);
      this.drawn[pane] = f;
      setText(this.outcome[pane], outcomeText(f.outcome));
      this.outcome[pane].className = `outcome ${f.outcome ? (f.outcome.defenders_win ? 'win' : 'loss') : ''}`;
      if (pane === 'twin') this.twinConcepts.update(f, null);
    }
  }
}
