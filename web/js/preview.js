// What-if previews: while the pointer rests on (or the keyboard focuses) a concept option of a
// defender card (a choice button, or a point of a slider), asks the server what the policy would
// do if that option were forced now (`preview`), and hands the answer's distribution for the
// option to the card, which draws it as ghost bars in the action distribution.
//
// A hover starts a request only after resting DEBOUNCE_MS; one answer covers every option of the
// group, so moving along a group's options asks nothing more until the step or the overrides
// change. At most one request is in flight, requests are at least `minGapMs()` apart (a quarter
// of the server's `max_messages_per_second` at most), and they go out only while the socket's
// rate budget keeps a reserve for the operator's own clicks, so previews never draw a
// `rate_limited` refusal.
//
//   const preview = new PreviewController({ store, send, onShow: (d, view) => ... });
//   preview.hover(d, group, { k });      // a discrete group's choice k
//   preview.hover(d, group, { value });  // a continuous group's value
//   preview.leave();

import * as P from './protocol.js';
import { sameValue } from './schema.js';

/** How long a hover must rest before it asks (ms). */
export const DEBOUNCE_MS = 100;
/** How long an unanswered request blocks the next one (ms). */
const IN_FLIGHT_MS = 1500;
/** Sends of the rate budget a preview leaves to the operator. */
const RESERVE = 6;

/** The option of a preview answer that a pick ({k} or {value}) of `group` stands for. */
export function pickOption(group, options, pick) {
  if (!options.length) return null;
  if (group.kind === 'discrete') {
    const want = group.choices[pick.k];
    return (want && options.find((o) => sameValue(o.value, want.value))) ?? options[pick.k] ?? null;
  }
  let best = options[0];
  for (const o of options) if (Math.abs(o.value - pick.value) < Math.abs(best.value - pick.value)) best = o;
  return best;
}

/** The key of a defender's group: which preview answers belong to it. */
const keyOf = (d, concept, opponent) => `${d}:${concept}:${opponent ?? ''}`;

export class PreviewController {
  /**
   * @param {object} o
   * @param {import('./store.js').Store} o.store
   * @param {(build: object | (() => object), opts?: object) => boolean} o.send
   * @param {(d: number, view: object | null) => void} o.onShow view: { label, probs, step, current }, or null to hide
   */
  constructor({ store, send, onShow }) {
    this.store = store;
    this.send = send;
    this.onShow = onShow;
    /** What the pointer rests on: { d, group, pick, key }, or null. */
    this.want = null;
    /** The newest answer (for the group of `want`, or the last one hovered): { key, msg, version }. */
    this.answer = null;
    this.timer = null;
    this.inFlight = null; // { key, at, version }
    this.lastSentAt = -Infinity;
    /** Counts the overrides messages: an answer asked under an older count is out of date. */
    this.version = 0;
    /** The key the server refused (a concept the model lacks): not asked again until it changes. */
    this.refused = null;
    /** Requests sent, for the browser test. */
    this.sent = 0;
    store.on('preview', (m) => this.onAnswer(m));
    store.on('frame', () => this.refresh());
    store.on('overrides', () => {
      this.version++;
      this.refresh();
    });
    store.on('episode', () => {
      this.hide();
      this.want = null;
      this.answer = null;
      this.inFlight = null;
    });
    store.on('error', (m) => {
      // Errors name no request. One that refuses what a preview asks (a concept the model lacks,
      // an opponent out of range) while a preview is out is taken as its refusal; any other
      // (rate_limited, busy, a refused override answered before it) only frees the slot, and
      // the preview's own answer, if it still comes, is shown as usual.
      if (!this.inFlight) return;
      if (m.code === 'unsupported' || m.code === 'out_of_range') this.refused = this.inFlight.key;
      this.inFlight = null;
    });
  }

  /** Least time between two requests (ms): a quarter of the server's rate at most. */
  minGapMs() {
    const hello = this.store.state.hello;
    const rate = hello ? hello.limits.max_messages_per_second : 30;
    return Math.max(DEBOUNCE_MS, 4000 / Math.max(1, rate));
  }

  hover(d, group, pick) {
    const key = keyOf(d, group.concept, group.opponent);
    if (this.want && this.want.d !== d) this.hide();
    this.want = { d, group, pick, key };
    if (this.answer && this.answer.key === key) {
      // The answer covers every option of the group: show this one, ask again only if it is old.
      this.show();
      if (!this.current() && !this.timer) this.schedule(DEBOUNCE_MS);
      return;
    }
    if (this.refused !== key) this.refused = null;
    this.answer = null;
    this.hide();
    this.schedule(DEBOUNCE_MS);
  }

  leave() {
    if (this.timer) clearTimeout(this.timer);
    this.timer = null;
    this.hide();
    this.want = null;
  }

  hide() {
    if (this.want) this.onShow(this.want.d, null);
  }

  schedule(ms) {
    if (this.timer) clearTimeout(this.timer);
    this.timer = setTimeout(() => this.request(), ms);
  }

  /** Whether `answer` is for the frame on screen and the overrides in force. */
  current() {
    const s = this.store.state;
    const a = this.answer;
    const live = s.lastLive.main;
    return !!(a && live && s.episode && a.msg.episode === s.episode.episode && a.msg.step === live.step && a.version === this.version);
  }

  /** A new frame or new overrides: ask again for what the pointer rests on. */
  refresh() {
    if (this.want && !this.current() && !this.timer) this.schedule(0);
  }

  request() {
    this.timer = null;
    const w = this.want;
    const s = this.store.state;
    if (!w || !s.lastLive.main || this.current() || this.refused === w.key) return;
    const now = performance.now();
    if (this.inFlight && now - this.inFlight.at < IN_FLIGHT_MS) return; // the answer asks again
    const wait = this.lastSentAt + this.minGapMs() - now;
    if (wait > 0) {
      this.schedule(wait);
      return;
    }
    const q = { defender: w.d, concept: w.group.concept, opponent: w.group.opponent ?? undefined };
    this.lastSentAt = now;
    if (this.send(() => P.preview(q), { quiet: true, reserve: RESERVE })) {
      this.sent++;
      this.inFlight = { key: w.key, at: now, version: this.version };
    } else this.schedule(this.minGapMs());
  }

  onAnswer(m) {
    const asked = this.inFlight;
    this.inFlight = null;
    // An answer shows the group can be previewed after all (an error taken for its refusal was
    // another request's).
    if (this.refused === keyOf(m.defender, m.concept, m.opponent)) this.refused = null;
    const w = this.want;
    const s = this.store.state;
    if (w && s.episode && m.episode === s.episode.episode && keyOf(m.defender, m.concept, m.opponent) === w.key) {
      this.answer = { key: w.key, msg: m, version: asked && asked.key === w.key ? asked.version : -1 };
      this.show();
    }
    if (w && !this.current()) this.schedule(0);
  }

  show() {
    const w = this.want;
    const a = this.answer;
    if (!w || !a) return;
    const option = pickOption(w.group, a.msg.options, w.pick);
    if (!option) return;
    this.onShow(w.d, {
      label: `${w.group.label} = ${option.label}`,
      option,
      probs: option.probs,
      step: a.msg.step,
      current: this.current(),
    });
  }
}
