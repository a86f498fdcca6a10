// The scrub bar under the panes: seeks to any recorded step of the episode (at most one seek per
// 100 ms while dragging, and always the last position), and shows the step on screen and the
// "replay" badge (with `<body class="replay">`) while a recorded step is shown.
//
//   const timeline = new Timeline({ store, send });
//   timeline.render(); // after frames

import * as P from './protocol.js';
import { $, setText } from './dom.js';

/** Least time between two seeks while dragging (ms). */
const SEEK_EVERY_MS = 100;

export class Timeline {
  /**
   * @param {object} o
   * @param {import('./store.js').Store} o.store
   * @param {(build: object | (() => object)) => boolean} o.send
   */
  constructor({ store, send }) {
    this.store = store;
    this.send = send;
    this.scrub = $('scrub');
    this.label = $('scrub-label');
    this.badge = $('replay-badge');
    /** Whether the operator holds the scrub bar's thumb. */
    this.scrubbing = false;
    this.seekTimer = null;
    this.lastSeekAt = 0;
    /** The main pane's frame last shown. */
    this.shown = null;
    this.listen();
    store.on('episode', () => {
      this.shown = null;
      this.scrub.max = '0';
      this.scrub.value = '0';
      setText(this.label, 'step 0 / 0');
    });
  }

  listen() {
    const { scrub } = this;
    scrub.addEventListener('pointerdown', () => (this.scrubbing = true));
    scrub.addEventListener('input', () => {
      setText(this.label, `step ${scrub.value} / ${this.store.state.maxStep}`);
      const wait = SEEK_EVERY_MS - (performance.now() - this.lastSeekAt);
      if (this.seekTimer) clearTimeout(this.seekTimer);
      this.seekTimer = setTimeout(() => this.seekNow(), Math.max(0, wait));
    });
    scrub.addEventListener('change', () => {
      this.scrubbing = false;
    });
  }

  seekNow() {
    this.seekTimer = null;
    this.lastSeekAt = performance.now();
    this.send(() => P.seek(Number(this.scrub.value)));
  }

  render() {
    const s = this.store.state;
    const m = s.latest.main;
    if (!m || m === this.shown) return;
    this.shown = m;
    this.badge.classList.toggle('hidden', m.live);
    document.body.classList.toggle('replay', !m.live);
    this.scrub.max = String(s.maxStep);
    if (!this.scrubbing) this.scrub.value = String(m.step);
    setText(this.label, `step ${m.step} / ${s.maxStep}${m.live ? '' : ' (replay)'}`);
  }
}
