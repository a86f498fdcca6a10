// The arena in words, for screen readers: one sentence per pane and frame, such as
// "step 12 of 100: defenders 2 alive, attackers 1 alive; defender 1 targets A2; defender 2 targets
// A1", shown in a visually hidden `aria-live="polite"` region (#arena-summary) that describes the
// canvases. While playing it is rewritten at most once a second, so that a reader is not flooded;
// paused or stepping, at every frame.
//
//   describeFrame(frame, schema, arena); // the sentence (no DOM)
//   const summary = new ArenaSummary(store); summary.render(); // after frames

import { $, setText } from './dom.js';
import { argmax, designatingGroup, groupNodes } from './schema.js';
import { outcomeBanner } from './arena.js';

/** Least time between two rewrites of the live region while playing (ms). */
const PLAYING_EVERY_MS = 1000;

/** One frame in words (agents are named as on the canvas: D1, A2, counting from 1). */
export function describeFrame(frame, schema, arena) {
  const alive = (team) => frame.agents.filter((a) => a.team === team && a.alive).length;
  const of = arena && arena.max_steps ? ` of ${arena.max_steps}` : '';
  const parts = [`step ${frame.step}${of}${frame.live ? '' : ' (replay)'}: defenders ${alive('defender')} alive, attackers ${alive('attacker')} alive`];
  const target = designatingGroup(schema);
  if (target) {
    for (const d of frame.defenders) {
      const me = frame.agents.find((a) => a.team === 'defender' && a.index === d.index);
      if (!me || !me.alive) continue;
      const choice = target.choices[argmax(groupNodes(d.applied, target))];
      if (!choice) continue;
      const forced = d.overridden.slice(target.offset, target.offset + target.len).some(Boolean);
      parts.push(`defender ${d.index + 1} targets A${choice.opponent + 1}${forced ? ' (forced)' : ''}`);
    }
  }
  const forcedBy = frame.defenders.filter((d) => d.overridden.some(Boolean)).map((d) => `D${d.index + 1}`);
  if (forcedBy.length) parts.push(`concepts forced for ${forcedBy.join(', ')}`);
  if (frame.outcome) parts.push(outcomeBanner(frame));
  return parts.join('; ');
}

export class ArenaSummary {
  /** @param {import('./store.js').Store} store */
  constructor(store) {
    this.store = store;
    this.el = $('arena-summary');
    this.shown = { main: null, twin: null };
    this.writtenAt = 0;
    this.timer = null;
  }

  render() {
    const s = this.store.state;
    const m = s.latest.main;
    const t = s.forked ? s.latest.twin : null;
    if (!m || !s.episode || (m === this.shown.main && t === this.shown.twin)) return;
    const now = performance.now();
    if (s.playing && now - this.writtenAt < PLAYING_EVERY_MS) {
      // Written later, so that the last frame of a run is always told.
      if (!this.timer) this.timer = setTimeout(() => ((this.timer = null), this.render()), PLAYING_EVERY_MS - (now - this.writtenAt));
      return;
    }
    this.shown = { main: m, twin: t };
    this.writtenAt = now;
    const { schema, arena } = s.episode;
    const main = describeFrame(m, schema, arena);
    setText(this.el, t ? `Intervened: ${main}. Twin without intervention: ${describeFrame(t, schema, arena)}.` : `${main}.`);
  }
}
