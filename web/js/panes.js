// The arena panes: the main one and, while forked, the predicted twin beside it (#pane-twin),
// each an ArenaView with its outcome in the caption. Sets `<body data-forked>` and the `forked` class.
//
//   const panes = new Panes(store);
//   panes.render(); // after frames: draws each pane's latest frame once

import { ArenaView } from './arena.js';
import { $, setText } from './dom.js';

/** An outcome in words, such as "defenders win (all tagged)". */
function outcomeText(o) {
  if (!o) return '';
  const words = { fort_reached: 'fort reached', all_tagged: 'all tagged', time_limit: 'time limit' }[o.outcome] || o.outcome;
  return `${o.defenders_win ? 'defenders win' : 'attackers win'} (${words})`;
}

export class Panes {
  /** @param {import('./store.js').Store} store */
  constructor(store) {
    this.store = store;
    this.arenas = { main: new ArenaView($('arena-main')), twin: new ArenaView($('arena-twin')) };
    this.outcome = { main: $('outcome-main'), twin: $('outcome-twin') };
    this.paneTwin = $('pane-twin');
    this.labelMain = $('label-main');
    /** The frame each pane shows, so that an unchanged one is not drawn again. */
    this.drawn = { main: null, twin: null };
    store.on('episode', (e) => {
      this.drawn = { main: null, twin: null };
      this.arenas.main.setEpisode(e.arena, e.schema);
      this.arenas.twin.setEpisode(e.arena, e.schema);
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

  render() {
    const s = this.store.state;
    for (const pane of ['main', 'twin']) {
      const f = pane === 'main' || s.forked ? s.latest[pane] : null;
      if (!f || f === this.drawn[pane]) continue;
      this.arenas[pane].draw(f, s.history[pane]);
      this.drawn[pane] = f;
      setText(this.outcome[pane], outcomeText(f.outcome));
      this.outcome[pane].className = `outcome ${f.outcome ? (f.outcome.defenders_win ? 'win' : 'loss') : ''}`;
    }
  }
}
