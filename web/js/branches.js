// Branches and blame: the episode's tree of branches (a list beside the timeline: each branch's
// start step, intervention and outcome, with Show and Delete), "Branch here" at the step on
// screen, and "Why did it lose?" on an ended, lost episode, whose decisive corrections appear as
// markers on the timeline and as a list; clicking one opens its branch beside the original.
//
//   new BranchesPanel({ store, send });

import * as P from './protocol.js';
import { $, h, clear } from './dom.js';

/** A correction in words, counting defenders and opponents from 1 as the UI's labels do. */
function describe(c) {
  const opp = c.opponent === null || c.opponent === undefined ? '' : ` of opponent ${c.opponent + 1}`;
  const steps = c.from_step === c.to_step ? `step ${c.from_step}` : `steps ${c.from_step}–${c.to_step}`;
  return `defender ${c.defender + 1}: ${c.concept}${opp}, ${steps}`;
}

export class BranchesPanel {
  /**
   * @param {object} o
   * @param {import('./store.js').Store} o.store
   * @param {(build: object | (() => object)) => boolean} o.send
   */
  constructor({ store, send }) {
    this.store = store;
    this.send = send;
    this.list = $('branch-list');
    this.result = $('blame-result');
    this.markers = $('scrub-markers');
    this.why = $('why-lost');
    this.here = $('branch-here');
    this.mainLabel = $('label-main');
    this.twinLabel = $('label-twin');
    this.twinLabelText = this.twinLabel.textContent;
    this.searching = false;
    this.here.addEventListener('click', () => this.send(() => P.branch()));
    this.why.addEventListener('click', () => {
      this.searching = true;
      this.renderResult();
      this.send(() => P.blame());
    });
    store.on('branches', () => this.render());
    store.on('episode', () => {
      this.searching = false;
      this.render();
    });
    store.on('blame_result', () => {
      this.searching = false;
      this.render();
    });
    store.on('error', () => {
      if (this.searching) {
        this.searching = false;
        this.renderResult();
      }
    });
  }

  /** Opens the branch of a try's corrections, beside the original. */
  open(t) {
    this.send(() => P.branch(undefined, t.corrections));
  }

  render() {
    this.renderList();
    this.renderResult();
    this.renderMarkers();
  }

  renderList() {
    const s = this.store.state;
    const tree = s.branches;
    clear(this.list);
    if (!tree) return;
    const byId = new Map(tree.branches.map((b) => [b.id, b]));
    const label = (b) => (b.id === 0 ? 'Episode' : `Branch ${b.id} (from step ${b.start}): ${b.intervention}`);
    const cmp = tree.compare === null || tree.compare === undefined ? null : byId.get(tree.compare);
    // The episode alone, or forked into its plain twin, keeps the panes' own labels (panes.js);
    // any other pair is named by its branches.
    const forkTwin = cmp && cmp.parent === tree.active && cmp.intervention === 'none';
    if (forkTwin || (tree.active === 0 && !cmp)) {
      this.twinLabel.textContent = this.twinLabelText;
    } else {
      this.mainLabel.textContent = label(byId.get(tree.active) || { id: 0 });
      if (cmp) this.twinLabel.textContent = label(cmp);
    }
    for (const b of tree.branches) {
      const end = b.outcome ? (b.outcome.defenders_win ? `won (${b.outcome.outcome})` : `lost (${b.outcome.outcome})`) : `step ${b.step}`;
      const item = h(
        'li',
        {
          class: `branch ${b.id === tree.active ? 'active' : ''} ${b.id === tree.compare ? 'compared' : ''}`,
          dataset: { testid: 'branch', branch: String(b.id), outcome: b.outcome ? b.outcome.outcome : '', won: b.outcome ? String(b.outcome.defenders_win) : '' },
        },
        h('span', { class: 'branch-name' }, b.id === 0 ? 'episode' : `#${b.id} ← #${b.parent} at ${b.start}`),
        h('span', { class: 'branch-what muted' }, b.intervention),
        h('span', { class: `branch-end ${b.outcome ? (b.outcome.defenders_win ? 'good' : 'bad') : ''}` }, end),
      );
      if (b.id !== tree.active) {
        const show = h('button', { class: 'small', title: 'Show this branch, beside the one it came from' }, 'Show');
        show.addEventListener('click', () => this.send(() => P.switchBranch(b.id, b.parent ?? (tree.active !== b.id ? tree.active : null))));
        item.append(show);
      }
      if (b.id !== 0) {
        const del = h('button', { class: 'small', title: 'Delete this branch and the branches started from it' }, 'Delete');
        del.addEventListener('click', () => this.send(() => P.deleteBranch(b.id)));
        item.append(del);
      }
      this.list.append(item);
    }
    const root = byId.get(0);
    const lost = !!(root && root.outcome && !root.outcome.defenders_win);
    this.why.disabled = !lost || this.searching;
    this.here.disabled = tree.branches.length >= tree.cap;
  }

  /** The decisive corrections of the blamed episode, if it is the one on screen. */
  blame() {
    const s = this.store.state;
    return s.blame && s.episode && s.blame.episode === s.episode.episode ? s.blame : null;
  }

  renderResult() {
    clear(this.result);
    if (this.searching) {
      this.result.append(h('p', { class: 'muted' }, 'Searching the corrections that would have won…'));
      return;
    }
    const b = this.blame();
    if (!b) return;
    const button = (t, testid) => {
      const el = h('button', { class: 'small rescue', dataset: { testid }, title: `intervene replay --episode-seed ${b.seed_exact} --correct ${t.correct}` },
        t.corrections.map(describe).join(' + '),
        ` → ${t.outcome.defenders_win ? 'won' : 'lost'} at step ${t.length}${t.departs_at === null || t.departs_at === undefined ? '' : `, departs at ${t.departs_at}`}`);
      el.addEventListener('click', () => this.open(t));
      return el;
    };
    if (b.rescues.length) {
      this.result.append(h('p', {}, `${b.rescues.length} single correction${b.rescues.length === 1 ? '' : 's'} would have won (of ${b.candidates} replays), earliest first:`));
      const ul = h('ul', { class: 'rescues' });
      for (const t of b.rescues.slice(0, 12)) ul.append(h('li', {}, button(t, 'rescue')));
      this.result.append(ul);
    } else {
      this.result.append(h('p', {}, `No single correction wins this episode (${b.candidates} replays).`));
      if (b.best_pair) this.result.append(h('p', {}, b.best_pair.outcome.defenders_win ? 'A pair does: ' : 'The longest-lasting pair: ', button(b.best_pair, 'pair')));
      if (b.longest) this.result.append(h('p', {}, 'The longest-lasting single: ', button(b.longest, 'longest')));
    }
  }

  renderMarkers() {
    clear(this.markers);
    const b = this.blame();
    const tree = this.store.state.branches;
    // The markers are steps of the episode itself: shown on its timeline only.
    if (!b || !b.rescues.length || !tree || tree.active !== 0) return;
    const max = Math.max(1, b.length);
    // One marker per start step, for its earliest (then shortest) rescue.
    const seen = new Set();
    for (const t of b.rescues) {
      const at = t.corrections[0].from_step;
      if (seen.has(at)) continue;
      seen.add(at);
      const m = h('button', {
        class: 'scrub-marker',
        dataset: { testid: 'blame-marker', step: String(at) },
        title: `${describe(t.corrections[0])}: would have won`,
        style: { left: `${(100 * at) / max}%` },
      }, '◆');
      m.addEventListener('click', () => this.open(t));
      this.markers.append(m);
    }
  }
}
