// End-to-end test of the dashboard's researcher's view: a real headless Chromium (1440 × 900)
// against a running `intervene serve`, after e2e.mjs (see run.sh). It checks the episode in the
// URL, the arena's legend, labels, badges and text summary, the roster and selection, aria-pressed
// and slider labels, the un-intervened distribution, the what-if preview (debounce and rate), the
// twin's concepts, the batch result's tie to its episode, model and intervention, stepping an
// ended episode, and toasts that cover neither arena nor panels.
//
//   INTERVENE_URL, INTERVENE_TOKEN, CHROMIUM  as for e2e.mjs (harness.mjs)
//   README_SCREENSHOT  if set, where to save the README's picture (a forked, intervened episode)
//
// Every client message the page sends and every server message it gets is recorded from the
// WebSocket itself (`framesent`, `framereceived`), so that counts are the wire's, not the page's.

import path from 'node:path';
import fs from 'node:fs';
import { fileURLToPath } from 'node:url';
import { check, launch, pageErrors, pageUrl, run, snapshot, waitFor } from './harness.mjs';

const here = path.dirname(fileURLToPath(import.meta.url));
const README_SCREENSHOT = process.env.README_SCREENSHOT ? path.resolve(process.env.README_SCREENSHOT) : '';

let page;
/** Client messages sent and server messages received, with the time (ms). */
const sent = [];
const received = [];

const sentOf = (type, since = 0) => sent.slice(since).filter((x) => x.msg.type === type);
const receivedOf = (type, since = 0) => received.slice(since).filter((x) => x.msg.type === type);

const stepOf = () => page.evaluate(() => Number(document.getElementById('arena-main').dataset.step));
const isEnded = () => page.evaluate(() => !!document.getElementById('arena-main').dataset.outcome);

/** Waits for the next main frame after step s0 (a step, a play...). */
async function nextStep(s0) {
  await waitFor(page, `#arena-main data-step > ${s0}`, (s0) => Number(document.getElementById('arena-main').dataset.step) > s0, s0, snapshot);
}

async function step() {
  const s0 = await stepOf();
  await page.click('#step');
  await nextStep(s0);
}

/** A new episode with this seed, from the page's controls; waits for its step-0 frame. */
async function newEpisode(seed) {
  const before = await page.evaluate(() => Number(document.body.dataset.episode || 0));
  await page.fill('#seed', String(seed));
  await page.click('#new-episode');
  await waitFor(
    page,
    'a new episode at step 0',
    (before) => Number(document.body.dataset.episode) > before && document.getElementById('arena-main').dataset.step === '0',
    before,
    snapshot,
  );
}

let seedCount = 100;
/** Starts a new episode if the current one has ended. */
async function ensureRunning() {
  if (await isEnded()) await newEpisode(seedCount++);
}

const rectsOverlap = (a, b) => a.x < b.x + b.width && b.x < a.x + a.width && a.y < b.y + b.height && b.y < a.y + a.height;

async function main() {
  ({ page } = await launch({ width: 1440, height: 900 }));
  page.on('websocket', (ws) => {
    ws.on('framesent', (f) => {
      try {
        sent.push({ at: Date.now(), msg: JSON.parse(f.payload) });
      } catch {
        /* not JSON: a test's own malformed message */
      }
    });
    ws.on('framereceived', (f) => {
      try {
        received.push({ at: Date.now(), msg: JSON.parse(f.payload) });
      } catch {
        /* ignore */
      }
    });
  });

  // ---- the episode in the URL ----

  await page.goto(pageUrl(), { waitUntil: 'domcontentloaded' });
  const model = await waitFor(
    page,
    'the hello',
    () => {
      const hello = window.intervene && window.intervene.state.hello;
      if (!hello) return null;
      const fits = (m) => m.teams === '2v2' && ['strategy', 'target', 'range', 'orientation'].every((c) => m.schema.concepts.includes(c));
      const m = hello.models.find((x) => x.name === 'hard-2v2') || hello.models.find((x) => fits(x) && x.trained) || hello.models.find(fits);
      return m ? m.name : '';
    },
    null,
    snapshot,
  );
  if (!model) throw new Error('no 2v2 model with Strategy, Target, Range and Orientation concepts');

  await check(`a link with model, severity, strategy and seed starts that episode (${model})`, async () => {
    await page.goto(pageUrl({ model, severity: '1', strategy: 'left', seed: '4242' }), { waitUntil: 'domcontentloaded' });
    const e = await waitFor(
      page,
      'the linked episode',
      (model) => {
        const e = window.intervene && window.intervene.state.episode;
        return e && e.model === model && e.seed_exact === '4242' && e.strategy_choice === 'left' && Math.abs(e.severity - 1) < 1e-6 ? { episode: e.episode } : null;
      },
      model,
      snapshot,
    );
    await waitFor(page, 'its step-0 frame', () => document.getElementById('arena-main').dataset.step === '0', null, snapshot);
    const q = new URLSearchParams(new URL(page.url()).search);
    const want = { model, severity: '1', strategy: 'left', seed: '4242' };
    for (const [k, v] of Object.entries(want)) if (q.get(k) !== v) throw new Error(`the URL's ${k} is ${q.get(k)}, expected ${v} (${page.url()})`);
    if (!q.get('profile')) throw new Error(`the URL has no profile (${page.url()})`);
    if (process.env.INTERVENE_TOKEN && q.get('token') !== process.env.INTERVENE_TOKEN) throw new Error('the URL lost its token');
    const shown = await page.evaluate(() => ({ model: document.getElementById('model').value, strategy: document.getElementById('strategy').value }));
    if (shown.model !== model || shown.strategy !== 'left') throw new Error(`the controls show ${JSON.stringify(shown)}`);
    return `episode ${e.episode}: ${new URL(page.url()).search}`;
  });

  await check('changing the episode from the controls rewrites the URL in place', async () => {
    const length = await page.evaluate(() => history.length);
    const before = await page.evaluate(() => Number(document.body.dataset.episode));
    await page.fill('#seed', '4343');
    await page.selectOption('#profile', 'sim');
    await waitFor(
      page,
      'an episode on sim with seed 4343',
      (before) => {
        const q = new URLSearchParams(location.search);
        return Number(document.body.dataset.episode) > before && q.get('seed') === '4343' && q.get('severity') === '0' && q.get('profile') === 'sim';
      },
      before,
      snapshot,
    );
    const after = await page.evaluate(() => history.length);
    if (after !== length) throw new Error(`history grew from ${length} to ${after} (pushState, not replaceState)`);
    return new URL(page.url()).search;
  });

  // ---- the arena ----

  await check('the arena legend names what is drawn, beside the arena', async () => {
    const r = await page.evaluate(() => {
      const el = document.getElementById('arena-legend');
      const visible = [...el.querySelectorAll('[data-item]')].filter((x) => x.offsetParent !== null).map((x) => x.dataset.item);
      const a = el.getBoundingClientRect();
      const c = document.getElementById('arena-main').getBoundingClientRect();
      return { visible, legend: { x: a.x, y: a.y, width: a.width, height: a.height }, canvas: { x: c.x, y: c.y, width: c.width, height: c.height }, text: el.textContent };
    });
    for (const item of ['fort', 'defender', 'attacker', 'tagged', 'cone', 'target', 'hit', 'miss', 'trail']) {
      if (!r.visible.includes(item)) throw new Error(`no visible legend item ${item} (visible: ${r.visible.join(', ')})`);
    }
    if (rectsOverlap(r.legend, r.canvas)) throw new Error('the legend covers the arena');
    return r.visible.join(', ');
  });

  await check('labels stay inside the field and off the agents; badges sit above the field', async () => {
    let frames = 0;
    let crowded = 0;
    for (let i = 0; i < 8; i++) {
      await ensureRunning();
      await step();
      const l = await page.evaluate(() => window.intervene.panes.arenas.main.layout);
      const f = l.field;
      frames++;
      for (const b of l.badges) if (b.y + b.h > f.y) throw new Error(`the ${b.what} badge reaches into the field (${JSON.stringify(b)}, field top ${f.y})`);
      if (l.labels.length !== l.agents.length) throw new Error(`${l.labels.length} labels for ${l.agents.length} agents`);
      for (const b of l.labels) {
        if (b.x < f.x || b.y < f.y || b.x + b.w > f.x + f.w || b.y + b.h > f.y + f.h) throw new Error(`label ${b.label} is cut by the field's edge (${JSON.stringify(b)})`);
        if (b.crowded) {
          crowded++;
          continue;
        }
        for (const a of l.agents) {
          const nx = Math.max(b.x, Math.min(a.x, b.x + b.w));
          const ny = Math.max(b.y, Math.min(a.y, b.y + b.h));
          if (Math.hypot(nx - a.x, ny - a.y) < a.r) throw new Error(`label ${b.label} covers ${a.team} ${a.index + 1}`);
        }
      }
    }
    return `${frames} frames, ${crowded} labels in a crowd`;
  });

  await check('a live text summary describes the arena at every step', async () => {
    await ensureRunning();
    const attrs = await page.evaluate(() => ({
      live: document.getElementById('arena-summary').getAttribute('aria-live'),
      describedBy: document.getElementById('arena-main').getAttribute('aria-describedby'),
      role: document.getElementById('arena-main').getAttribute('role'),
    }));
    if (attrs.live !== 'polite' || attrs.describedBy !== 'arena-summary' || attrs.role !== 'img') throw new Error(`attributes ${JSON.stringify(attrs)}`);
    await step();
    const seen = await waitFor(
      page,
      'the summary of this step',
      () => {
        const f = window.intervene.state.latest.main;
        const max = window.intervene.state.episode.arena.max_steps;
        const alive = (t) => f.agents.filter((a) => a.team === t && a.alive).length;
        const want = `step ${f.step} of ${max}: defenders ${alive('defender')} alive, attackers ${alive('attacker')} alive`;
        const text = document.getElementById('arena-summary').textContent;
        return text.startsWith(want) ? text : null;
      },
      null,
      () => document.getElementById('arena-summary').textContent,
    );
    if (!/defender \d targets A\d/.test(seen) && !/defenders 0 alive/.test(seen)) throw new Error(`no target in "${seen}"`);
    return seen;
  });

  // ---- every defender at a glance ----

  await check('the roster has a column per defender and a row per concept group, and selects the card', async () => {
    const shape = await page.evaluate(() => ({
      selects: document.querySelectorAll('[data-testid^=roster-select-]').length,
      rows: document.querySelectorAll('#roster tbody tr').length,
      groups: window.intervene.state.episode.schema.groups.length,
      cells: document.querySelectorAll('#roster td.m-cell').length,
    }));
    if (shape.selects !== 2 || shape.rows !== shape.groups || shape.cells !== 2 * shape.groups) throw new Error(`roster ${JSON.stringify(shape)}`);
    const visibleCards = () => page.evaluate(() => [...document.querySelectorAll('[data-testid^=defender-card-]')].filter((c) => c.offsetParent !== null).map((c) => c.id));
    if ((await visibleCards()).join() !== 'defender-0') throw new Error(`visible cards at start: ${await visibleCards()}`);
    await page.click('[data-testid=roster-select-1]');
    if ((await visibleCards()).join() !== 'defender-1') throw new Error(`visible cards after selecting D2: ${await visibleCards()}`);
    const pressed = await page.getAttribute('[data-testid=roster-select-1]', 'aria-pressed');
    if (pressed !== 'true') throw new Error(`roster D2 aria-pressed=${pressed}`);
    // A click on defender 1 in the arena selects it back.
    const at = await page.evaluate(() => {
      const c = document.getElementById('arena-main').getBoundingClientRect();
      const a = window.intervene.panes.arenas.main.layout.agents.find((x) => x.team === 'defender' && x.index === 0);
      return { x: c.x + a.x, y: c.y + a.y };
    });
    await page.mouse.click(at.x, at.y);
    if ((await visibleCards()).join() !== 'defender-0') throw new Error(`visible cards after clicking D1 in the arena: ${await visibleCards()}`);
    return `${shape.groups} groups × 2 defenders`;
  });

  let option = null;
  await check('choice buttons say aria-pressed, sliders have labels', async () => {
    await ensureRunning();
    const r = await page.evaluate(() => {
      const buttons = [...document.querySelectorAll('#defender-0 .node-row')];
      const sliders = [...document.querySelectorAll('#defender-0 input.cslider')];
      return {
        pressed: buttons.map((b) => b.getAttribute('aria-pressed')),
        unlabelled: sliders.filter((s) => !(s.getAttribute('aria-label') || '').trim()).map((s) => s.dataset.testid),
        sliders: sliders.length,
      };
    });
    if (!r.pressed.length || r.pressed.some((p) => p !== 'true' && p !== 'false')) throw new Error(`aria-pressed values ${r.pressed}`);
    if (r.unlabelled.length || !r.sliders) throw new Error(`sliders without aria-label: ${r.unlabelled} (of ${r.sliders})`);
    option = await page.evaluate(() => {
      const names = ['left', 'right', 'random'];
      const vals = names.map((n) => Number(document.querySelector(`[data-testid="applied-strategy-0-${n}"]`).dataset.value));
      return names[vals.indexOf(Math.min(...vals))];
    });
    await page.click(`[data-testid="override-strategy-0-${option}"]`);
    await waitFor(
      page,
      'the held option to be pressed',
      (option) => document.querySelector(`[data-testid="override-strategy-0-${option}"]`).getAttribute('aria-pressed') === 'true',
      option,
      snapshot,
    );
    const others = await page.evaluate(
      (option) => ['left', 'right', 'random'].filter((n) => n !== option).map((n) => document.querySelector(`[data-testid="override-strategy-0-${n}"]`).getAttribute('aria-pressed')),
      option,
    );
    if (others.some((p) => p !== 'false')) throw new Error(`the other options say aria-pressed ${others}`);
    return `${r.pressed.length} buttons, ${r.sliders} labelled sliders; holding Strategy = ${option}`;
  });

  await check('a forced step shows the distribution without the intervention beside the one with it', async () => {
    await ensureRunning();
    await step();
    const r = await page.evaluate(() => {
      const f = window.intervene.state.latest.main;
      const actions = window.intervene.state.hello.actions;
      const d0 = f.defenders[0];
      const d1 = f.defenders[1];
      const bars = actions.map((a) => document.querySelector(`[data-testid="plain-${0}-${a}"]`));
      return {
        forced: d0.overridden.some(Boolean),
        plain: d0.probs_plain,
        probs: d0.probs,
        shown: bars.map((b) => (b.classList.contains('hidden') ? null : Number(b.dataset.value))),
        tv: document.querySelector('[data-testid=plain-tv-0]').textContent,
        tvHidden: document.querySelector('[data-testid=plain-tv-0]').classList.contains('hidden'),
        other: { forced: d1.overridden.some(Boolean), plain: d1.probs_plain, hidden: actions.every((a) => document.querySelector(`[data-testid="plain-1-${a}"]`).classList.contains('hidden')) },
        cell: document.querySelector('[data-testid=roster-0-strategy]').dataset.forced,
        mark: document.querySelector('[data-testid=roster-0-strategy] .m-mark').textContent,
        actions: actions.length,
      };
    });
    if (!r.forced) throw new Error('defender 1 was not forced this step');
    if (!Array.isArray(r.plain) || r.plain.length !== r.actions) throw new Error(`probs_plain is ${JSON.stringify(r.plain)}`);
    if (r.shown.some((v, i) => v === null || Math.abs(v - r.plain[i]) > 1e-6)) throw new Error(`the plain bars show ${r.shown}, probs_plain is ${r.plain}`);
    const tv = r.probs.reduce((s, p, i) => s + Math.abs(p - r.plain[i]), 0) / 2;
    if (r.tvHidden || r.tv !== `Δ ${tv.toFixed(2)}`) throw new Error(`the Δ badge reads "${r.tv}" (hidden: ${r.tvHidden}), expected Δ ${tv.toFixed(2)}`);
    if (!r.other.forced && (r.other.plain !== null || !r.other.hidden)) throw new Error(`defender 2, not forced: probs_plain ${JSON.stringify(r.other.plain)}, bars hidden: ${r.other.hidden}`);
    if (r.cell !== 'true' || r.mark !== 'F') throw new Error(`the roster's Strategy cell of D1: forced=${r.cell}, mark ${r.mark}`);
    return `Δ ${tv.toFixed(2)}`;
  });

  // ---- the what-if preview ----

  const away = async () => page.mouse.move(5, 5);
  const previewShown = (d) =>
    page.evaluate((d) => {
      const actions = window.intervene.state.hello.actions;
      const fills = actions.map((a) => document.querySelector(`[data-testid="preview-${d}-${a}"]`));
      if (fills.some((f) => f.classList.contains('hidden'))) return null;
      return { values: fills.map((f) => Number(f.dataset.value)), caption: document.querySelector(`[data-testid=preview-caption-${d}]`).textContent };
    }, d);

  await check('a hover shorter than the debounce asks for no preview', async () => {
    await away();
    await page.waitForTimeout(300);
    const n0 = sent.length;
    // In the page, so that the rests are 30 ms whatever the load on the test machine.
    await page.evaluate(async () => {
      const wait = (ms) => new Promise((r) => setTimeout(r, ms));
      for (const key of ['left', 'right', 'random', 'left', 'right']) {
        const el = document.querySelector(`[data-testid="override-strategy-0-${key}"]`);
        el.dispatchEvent(new PointerEvent('pointerenter'));
        await wait(30);
        el.dispatchEvent(new PointerEvent('pointerleave'));
        await wait(30);
      }
    });
    await page.waitForTimeout(400);
    const n = sentOf('preview', n0).length;
    if (n !== 0) throw new Error(`${n} previews sent for hovers of 30 ms`);
  });

  await check('resting on a choice shows the policy’s distribution with it forced, as ghost bars', async () => {
    await ensureRunning();
    const s0 = sent.length;
    const r0 = received.length;
    await page.hover('[data-testid="override-range-0-1-true"]');
    const shown = await waitFor(
      page,
      'the preview bars',
      () => {
        const actions = window.intervene.state.hello.actions;
        const fills = actions.map((a) => document.querySelector(`[data-testid="preview-0-${a}"]`));
        return fills.every((f) => !f.classList.contains('hidden')) ? fills.map((f) => Number(f.dataset.value)) : null;
      },
      null,
      snapshot,
    );
    const asks = sentOf('preview', s0);
    if (asks.length !== 1) {
      const answers = receivedOf('preview', r0).map((x) => ({ at: x.at, step: x.msg.step, episode: x.msg.episode }));
      throw new Error(`${asks.length} previews sent for one hover: ${JSON.stringify(asks.map((x) => ({ at: x.at, ...x.msg })))}, answers ${JSON.stringify(answers)}, received ${JSON.stringify(received.slice(r0).map((x) => x.msg.type + ':' + x.at))}`);
    }
    const q = asks[0].msg;
    if (q.defender !== 0 || q.concept !== 'range' || q.opponent !== 1) throw new Error(`the preview asked ${JSON.stringify(q)}`);
    const answer = receivedOf('preview', r0).pop();
    if (!answer) throw new Error('no preview answer received');
    const opt = answer.msg.options.find((o) => o.value === true);
    if (!opt || answer.msg.options.length !== 2) throw new Error(`the answer's options: ${JSON.stringify(answer.msg.options.map((o) => o.label))}`);
    if (shown.some((v, i) => Math.abs(v - opt.probs[i]) > 1e-6)) throw new Error(`ghost bars ${shown}, the answer's "in range" ${opt.probs}`);
    const sum = shown.reduce((a, b) => a + b, 0);
    if (Math.abs(sum - 1) > 1e-3) throw new Error(`the previewed distribution sums to ${sum}`);
    const caption = (await previewShown(0)).caption;
    if (!caption.includes(opt.label)) throw new Error(`the caption reads "${caption}"`);
    // The other option of the group comes from the same answer: nothing more is asked.
    await page.hover('[data-testid="override-range-0-1-false"]');
    const other = answer.msg.options.find((o) => o.value === false);
    await waitFor(page, 'the "out of range" preview', (want) => {
      const actions = window.intervene.state.hello.actions;
      return actions.every((a, i) => Math.abs(Number(document.querySelector(`[data-testid="preview-0-${a}"]`).dataset.value) - want[i]) < 1e-6);
    }, other.probs, snapshot);
    if (sentOf('preview', s0).length !== 1) throw new Error('moving to another option of the group asked again');
    await away();
    await waitFor(page, 'the preview to go', () => document.querySelector('[data-testid=preview-caption-0]').classList.contains('hidden'), null, snapshot);
    return caption;
  });

  await check('resting on a slider previews the nearest of nine values over its bounds', async () => {
    const r0 = received.length;
    const slider = page.locator('[data-testid="override-orientation-0-0"]');
    await slider.scrollIntoViewIfNeeded();
    const box = await slider.boundingBox();
    await page.mouse.move(box.x + 4, box.y + box.height / 2);
    await page.mouse.move(box.x + 6, box.y + box.height / 2);
    const caption = await waitFor(
      page,
      'the slider preview',
      () => {
        const c = document.querySelector('[data-testid=preview-caption-0]');
        return c.classList.contains('hidden') ? null : c.textContent;
      },
      null,
      snapshot,
    );
    const answer = receivedOf('preview', r0).pop();
    if (!answer || answer.msg.options.length !== 9) throw new Error(`the answer has ${answer ? answer.msg.options.length : 'no'} options`);
    const lowest = answer.msg.options.reduce((a, b) => (b.value < a.value ? b : a));
    if (!caption.includes(`= ${lowest.label}`)) throw new Error(`the caption "${caption}" is not the lowest value ${lowest.label}`);
    await away();
    return caption.split(':')[0];
  });

  await check('sweeping over options stays under the server’s rate limit', async () => {
    const rate = await page.evaluate(() => window.intervene.state.hello.limits.max_messages_per_second);
    const s0 = sent.length;
    const r0 = received.length;
    const targets = [];
    for (const sel of ['[data-testid="override-strategy-0-left"]', '[data-testid="override-strategy-0-right"]', '[data-testid="override-range-0-0-true"]', '[data-testid="override-target-0-1"]', '[data-testid="override-orientation-0-1"]', '[data-testid="override-position-0-0"]']) {
      const b = await page.locator(sel).boundingBox();
      if (b && b.y > 0 && b.y + b.height < 900) targets.push({ x: b.x + b.width / 2, y: b.y + b.height / 2 });
    }
    if (targets.length < 3) throw new Error(`only ${targets.length} of the options are on screen`);
    const t0 = Date.now();
    let k = 0;
    // Rest on each target a little longer than the debounce, so that every rest may ask.
    while (Date.now() - t0 < 3000) {
      const t = targets[k++ % targets.length];
      await page.mouse.move(t.x, t.y);
      await page.waitForTimeout(110);
    }
    await away();
    const secs = (Date.now() - t0) / 1000;
    await page.waitForTimeout(500);
    const previews = sentOf('preview', s0).length;
    const limited = received.slice(r0).filter((x) => x.msg.type === 'error' && x.msg.code === 'rate_limited');
    if (limited.length) throw new Error(`the server answered rate_limited: ${limited[0].msg.message}`);
    if (previews > (secs * rate) / 4 + 2) throw new Error(`${previews} previews in ${secs.toFixed(1)} s, more than a quarter of ${rate}/s`);
    if (previews < 3) throw new Error(`only ${previews} previews for ${k} rests`);
    const toasts = await page.evaluate(() => document.querySelectorAll('[data-testid=toast][data-code=rate_limited]').length);
    if (toasts) throw new Error('a rate_limited toast');
    return `${previews} previews for ${k} rests in ${secs.toFixed(1)} s (rate ${rate}/s)`;
  });

  // ---- the twin ----

  await check('the twin pane shows the twin’s own concepts', async () => {
    await ensureRunning();
    if (!(await page.evaluate(() => window.intervene.state.forked))) await page.click('#fork');
    await waitFor(page, 'the twin pane with a frame', () => Number(document.getElementById('arena-twin').dataset.step) >= 0 && !!window.intervene.state.latest.twin, null, snapshot);
    await ensureRunning();
    await step();
    const r = await waitFor(
      page,
      'the twin concepts of the twin frame',
      () => {
        const s = window.intervene.state;
        const t = s.latest.twin;
        if (!t) return null;
        const groups = s.episode.schema.groups;
        const bad = [];
        let n = 0;
        for (const g of groups) {
          for (const v of t.defenders) {
            const key = g.opponent === null || g.opponent === undefined ? g.concept : `${g.concept}-${g.opponent}`;
            const td = document.querySelector(`[data-testid="twin-${v.index}-${key}"]`);
            if (!td) return null;
            const nodes = v.predicted.slice(g.offset, g.offset + g.len);
            const want = g.kind === 'discrete' ? g.choices[nodes.indexOf(Math.max(...nodes))].label : nodes[0].toFixed(2);
            if (td.dataset.predicted !== want) bad.push(`${key} D${v.index + 1}: ${td.dataset.predicted} != ${want}`);
            n++;
          }
        }
        const visible = document.getElementById('twin-concepts').offsetParent !== null;
        return bad.length || !visible ? null : { n };
      },
      null,
      snapshot,
    );
    return `${r.n} cells`;
  });

  // ---- the batch result, tied to its episode, model and intervention ----

  await check('a batch result names its episode, model and intervention as the chips do', async () => {
    const r0 = received.length;
    await page.fill('#batch-episodes', '4');
    await page.click('#batch-run');
    const result = await waitFor(page, 'the batch result', () => !!document.querySelector('[data-testid=batch-fisher-p]'), null, snapshot).then(() => receivedOf('batch_result', r0).pop());
    if (!result) throw new Error('no batch_result received');
    const m = result.msg;
    const e = await page.evaluate(() => ({ episode: window.intervene.state.episode.episode, model: window.intervene.state.episode.model }));
    if (m.episode !== e.episode || m.model !== e.model) throw new Error(`the result names episode ${m.episode} and model ${m.model}; the page is on ${JSON.stringify(e)}`);
    if (!/^defender 1: strategy = /.test(m.intervention)) throw new Error(`the server's intervention reads "${m.intervention}"`);
    const r = await page.evaluate(() => ({
      what: document.querySelector('[data-testid=batch-intervention]').textContent,
      chip: document.querySelector('[data-testid^=override-item-0-strategy] span').textContent,
      stale: document.getElementById('batch-result').dataset.stale,
    }));
    if (!r.what.includes(`episode ${e.episode}`) || !r.what.includes(e.model)) throw new Error(`the result reads "${r.what}"`);
    if (!r.what.includes(r.chip.trim())) throw new Error(`the result reads "${r.what}", the chip "${r.chip}"`);
    if (r.stale !== 'false') throw new Error(`a fresh result says data-stale=${r.stale}`);
    return r.what;
  });

  await check('changing the intervention marks the result stale, changing it back makes it fresh', async () => {
    await page.click(`[data-testid="override-strategy-0-${option}"]`); // releases the held option
    const why = await waitFor(
      page,
      'the result to be stale',
      () => document.getElementById('batch-result').dataset.stale === 'true' && document.querySelector('[data-testid=batch-stale]').textContent,
      null,
      snapshot,
    );
    if (!/intervention/.test(why)) throw new Error(`the stale note reads "${why}"`);
    await page.click(`[data-testid="override-strategy-0-${option}"]`);
    await waitFor(page, 'the result to be fresh again', () => document.getElementById('batch-result').dataset.stale === 'false', null, snapshot);
    return why;
  });

  await check('a new episode marks the result stale', async () => {
    await newEpisode(seedCount++);
    const why = await waitFor(page, 'the result to be stale', () => document.getElementById('batch-result').dataset.stale === 'true' && document.querySelector('[data-testid=batch-stale]').textContent, null, snapshot);
    if (!/episode/.test(why)) throw new Error(`the stale note reads "${why}"`);
    return why;
  });

  // ---- an ended episode ----

  await check('an ended episode marks Step, and stepping it says so', async () => {
    if (await page.evaluate(() => window.intervene.state.forked)) {
      await page.click('#fork');
      await waitFor(page, 'the twin to go', () => document.body.dataset.forked === 'false', null, snapshot);
    }
    await page.evaluate(() => {
      const s = document.getElementById('speed');
      s.value = s.max;
      s.dispatchEvent(new Event('input', { bubbles: true }));
      s.dispatchEvent(new Event('change', { bubbles: true }));
    });
    await page.click('#play');
    await waitFor(page, 'the end of the episode', () => !!document.getElementById('arena-main').dataset.outcome && /Play/.test(document.getElementById('play').textContent), null, snapshot);
    const marked = await page.evaluate(() => {
      const b = document.getElementById('step');
      return { aria: b.getAttribute('aria-disabled'), ended: b.classList.contains('ended'), title: b.title };
    });
    if (marked.aria !== 'true' || !marked.ended) throw new Error(`#step after the end: ${JSON.stringify(marked)}`);
    const s0 = sent.length;
    await page.click('#step', { force: true }); // aria-disabled: Playwright would wait for it to be enabled
    await waitFor(page, 'an "ended" toast', () => !!document.querySelector('[data-testid=toast][data-code=ended]'), null, snapshot);
    await page.locator('body').press('s');
    await page.waitForTimeout(200);
    const steps = sent.slice(s0).filter((x) => x.msg.type === 'control' && x.msg.action === 'step').length;
    if (steps) throw new Error(`${steps} step requests sent for an ended episode`);
    return marked.title;
  });

  await check('the server answers a step of an ended episode with unsupported, shown in a toast', async () => {
    await page.evaluate(() => window.intervene.socket.ws.send('{"type":"control","action":"step"}'));
    const text = await waitFor(page, 'an unsupported toast', () => document.querySelector('[data-testid=toast][data-code=unsupported]')?.textContent, null, snapshot);
    if (!/ended/.test(text)) throw new Error(`the toast reads "${text}"`);
    return text.replace(/×$/, '');
  });

  await check('the outcome banner sits above the field, clear of the agents', async () => {
    const l = await page.evaluate(() => window.intervene.panes.arenas.main.layout);
    if (!l.banner) throw new Error('no banner drawn');
    if (l.banner.y + l.banner.h > l.field.y) throw new Error(`the banner (${JSON.stringify(l.banner)}) reaches into the field (top ${l.field.y})`);
    return l.banner.text;
  });

  await check('toasts cover neither the arena nor any panel', async () => {
    const r = await page.evaluate(() => {
      const box = (el) => {
        const b = el.getBoundingClientRect();
        return { x: b.x, y: b.y, width: b.width, height: b.height };
      };
      const toasts = [...document.querySelectorAll('[data-testid=toast]')].map(box);
      const others = [...document.querySelectorAll('canvas, .panel, .card, .pane')].filter((el) => el.offsetParent !== null).map((el) => ({ what: el.id || el.className, ...box(el) }));
      return { toasts, others };
    });
    if (!r.toasts.length) throw new Error('no toast on screen');
    for (const t of r.toasts) for (const o of r.others) if (rectsOverlap(t, o)) throw new Error(`a toast covers ${o.what}`);
    return `${r.toasts.length} toasts, ${r.others.length} regions`;
  });

  if (README_SCREENSHOT) {
    await check(`README screenshot saved to ${README_SCREENSHOT}`, async () => {
      await page.evaluate(() => {
        document.querySelectorAll('[data-testid=toast] .toast-close').forEach((b) => b.click());
        const s = document.getElementById('speed');
        s.value = '8';
        s.dispatchEvent(new Event('input', { bubbles: true }));
        s.dispatchEvent(new Event('change', { bubbles: true }));
      });
      await page.click('#clear-all');
      await waitFor(page, 'no overrides', () => window.intervene.state.overrides.overrides.length === 0, null, snapshot);
      // An episode that is still on after the steps below, with defender 1's Target forced to the
      // attacker it does not pursue, forked, so that the twins part.
      let seed = 21;
      for (;;) {
        await newEpisode(seed);
        for (let i = 0; i < 3; i++) await step();
        const other = await page.evaluate(() => {
          const v = document.querySelector('[data-testid="applied-target-0-0"]');
          return v && Number(v.dataset.value) >= 0.5 ? '1' : '0';
        });
        await page.click(`[data-testid="override-target-0-${other}"]`);
        await waitFor(page, 'the Target override', () => window.intervene.state.overrides.overrides.length === 1, null, snapshot);
        await page.click('#fork');
        await waitFor(page, 'the twin', () => Number(document.getElementById('arena-twin').dataset.step) >= 0, null, snapshot);
        for (let i = 0; i < 12 && !(await isEnded()); i++) await step();
        if (!(await isEnded()) || seed > 40) break;
        await page.click('#clear-all');
        seed++;
      }
      await page.fill('#batch-episodes', '40');
      await page.click('#batch-run');
      await waitFor(page, 'the batch result', () => document.getElementById('batch-result').dataset.stale === 'false' && !!document.querySelector('[data-testid=batch-fisher-p]'), null, snapshot);
      await page.evaluate(() => document.querySelector('.side').scrollTo(0, 0));
      await page.hover('[data-testid="override-range-0-0-true"]');
      await waitFor(page, 'the preview', () => !document.querySelector('[data-testid=preview-caption-0]').classList.contains('hidden'), null, snapshot);
      fs.mkdirSync(path.dirname(README_SCREENSHOT), { recursive: true });
      await page.screenshot({ path: README_SCREENSHOT, fullPage: true });
      return `seed ${seed}`;
    });
  }

  await check('no uncaught errors in the page', async () => {
    if (pageErrors.length) throw new Error(pageErrors.join(' | '));
  });
}

await run(main, path.join(here, 'dashboard-researcher-failure.png'));
