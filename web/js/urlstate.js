// The episode in the page's URL: after every episode the query string names its model, profile,
// severity, attacker strategy (the choice, such as `sampled`) and seed (`history.replaceState`,
// other parameters such as `token=` kept), so that the link reproduces the view; a page opened
// with them asks for that episode as soon as the server's hello arrives (and again after a
// reconnect, which starts a new session).
//
//   queryFor(location.search, episode);          // the new query string (no DOM)
//   requestFrom(location.search, hello);         // { request, problems } or null (no DOM)
//   const sync = new UrlSync({ store, send, notify });

import * as P from './protocol.js';

/** The query parameters this module owns, in the order they are written. */
export const URL_KEYS = Object.freeze(['model', 'profile', 'severity', 'strategy', 'seed']);

/** A severity as written in the URL: at most two decimals (the wire's f32 has noise below). */
const severityText = (v) => String(Number(Number(v).toFixed(2)));

/** The query string (with `?`, or '') for an episode message, keeping the other parameters of `search`. */
export function queryFor(search, e) {
  const q = new URLSearchParams(search);
  for (const k of URL_KEYS) q.delete(k);
  q.set('model', e.model);
  q.set('profile', e.profile);
  q.set('severity', severityText(e.severity ?? P.PROFILE_SEVERITY[e.profile] ?? 0));
  q.set('strategy', e.strategy_choice);
  q.set('seed', e.seed_exact ?? String(e.seed));
  const text = q.toString();
  return text ? `?${text}` : '';
}

/**
 * The new_episode fields a query string asks for, checked against the hello (the models and
 * strategies it offers, its `max_severity`), or null when it names none of URL_KEYS. `problems`
 * lists what was left out, in words. The severity wins over the profile, as on the wire.
 */
export function requestFrom(search, hello) {
  const q = new URLSearchParams(search);
  if (!URL_KEYS.some((k) => q.has(k))) return null;
  const request = {};
  const problems = [];
  const model = q.get('model');
  if (model !== null) {
    if (hello.models.some((m) => m.name === model)) request.model = model;
    else problems.push(`no model ${model}`);
  }
  const severity = q.get('severity');
  const max = Number.isFinite(hello.max_severity) ? hello.max_severity : P.MAX_SEVERITY;
  if (severity !== null) {
    const v = Number(severity);
    if (severity.trim() !== '' && Number.isFinite(v) && v >= 0 && v <= max) request.severity = v;
    else problems.push(`severity ${severity} is not a number from 0 to ${max}`);
  }
  const profile = q.get('profile');
  if (profile !== null && request.severity === undefined) {
    if (hello.profiles.includes(profile)) request.profile = profile;
    else if (severity === null) problems.push(`no profile ${profile}`);
  }
  const strategy = q.get('strategy');
  if (strategy !== null) {
    if (hello.strategies.includes(strategy)) request.strategy = strategy;
    else problems.push(`no attacker strategy ${strategy}`);
  }
  const seed = q.get('seed');
  if (seed !== null) {
    if (/^\d{1,20}$/.test(seed) && BigInt(seed) <= 18446744073709551615n) request.seed = Number.isSafeInteger(Number(seed)) ? Number(seed) : seed;
    else problems.push(`seed ${seed} is not a whole number from 0 to 2^64 - 1`);
  }
  return { request, problems };
}

/** Whether an episode message is the one a request asked for (as far as the request says). */
export function answers(e, request) {
  if (request.model !== undefined && e.model !== request.model) return false;
  if (request.seed !== undefined && String(e.seed_exact ?? e.seed) !== String(request.seed)) return false;
  if (request.strategy !== undefined && e.strategy_choice !== request.strategy) return false;
  return true;
}

/** How long to wait for the asked episode before the URL follows whatever episode is on (ms). */
const ASKED_WAIT_MS = 5000;

export class UrlSync {
  /**
   * @param {object} o
   * @param {import('./store.js').Store} o.store
   * @param {(build: object | (() => object)) => boolean} o.send
   * @param {(code: string, message: string, opts?: object) => void} o.notify
   */
  constructor({ store, send, notify }) {
    /** The episode asked for from the URL, until it arrives: { request, until }. */
    this.asked = null;
    store.on('hello', (hello) => {
      const r = requestFrom(location.search, hello);
      if (!r) return;
      if (r.problems.length) notify('url', `the link's ${r.problems.join('; ')}: left out`);
      if (send(() => P.newEpisode(r.request))) this.asked = { request: r.request, until: performance.now() + ASKED_WAIT_MS };
    });
    store.on('episode', (e) => {
      // The server's own first episode comes before the asked one: the URL waits for that.
      if (this.asked && !answers(e, this.asked.request) && performance.now() < this.asked.until) return;
      this.asked = null;
      const query = queryFor(location.search, e);
      if (query !== location.search) history.replaceState(history.state, '', `${location.pathname}${query}${location.hash}`);
    });
    store.on('error', () => {
      // A refused request for the link's episode: follow what is on.
      this.asked = null;
    });
  }
}
