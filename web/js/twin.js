// Forking: the Fork / Unfork button (Close twin while a branch that is not a fork's twin is
// compared), and the line under the panes (#twin-info) that tells, while
// forked, the step of the fork, the first step at which the twins differ, and each defender's
// action total-variation distance between them.
//
//   const twin = new TwinPanel({ store, send });
//   twin.toggleFork(); // also bound to the keyboard
//   twin.render();     // after frames

import * as P from './protocol.js';
import { $, h, clear, fmt } from './dom.js';

export class TwinPanel {
  /**
   * @param {object} o
   * @param {import('./store.js').Store} o.store
   * @param {(build: object | (() => object)) => boolean} o.send
   */
  constructor({ store, send }) {
    this.store = store;
    this.send = send;
    this.button = $('fork');
    this.info = $('twin-info');
    this.button.addEventListener('click', () => this.toggleFork());
    store.on('forked', () => this.label());
    store.on('branches', () => this.label());
  }

  /** Fork; while a fork's twin is shown, Unfork; while another branch is compared, Close twin. */
  label() {
    const s = this.store.state;
    const on = s.forked;
    const t = s.branches;
    const twin = on && t ? t.branches.find((b) => b.id === t.compare) : null;
    const fork = !twin || twin.fork !== false;
    this.button.textContent = !on ? 'Fork' : fork ? 'Unfork' : 'Close twin';
    this.button.title = !on ? 'Fork into twins from this step (f)' : fork ? 'Drop the twin (f)' : 'Stop comparing: the branch stays in the list (f)';
    this.button.classList.toggle('active', on);
    this.info.classList.toggle('hidden', !on);
  }

  toggleFork() {
    this.send(() => (this.store.state.forked ? P.unfork() : P.fork()));
  }

  render() {
    const s = this.store.state;
    const m = s.latest.main;
    if (!m || !s.forked) return;
    const t = s.latest.twin;
    const tw = (m.twin || (t && t.twin)) ?? null;
    clear(this.info);
    if (!tw) {
      this.info.append(h('span', {}, 'Forked: waiting for the twins’ first step…'));
      return;
    }
    const diverged = tw.diverged_at === null || tw.diverged_at === undefined ? 'not yet' : `at step ${tw.diverged_at}`;
    this.info.append(
      h('span', {}, 'forked at step ', h('strong', { dataset: { testid: 'forked-at' } }, String(tw.forked_at))),
      h('span', {}, ' · diverged ', h('strong', { dataset: { testid: 'diverged-at' } }, diverged)),
      h('span', {}, ' · action TV: ', tw.action_tv.map((v, d) => `D${d + 1} ${fmt(v, 2)}`).join(', ')),
    );
  }
}
