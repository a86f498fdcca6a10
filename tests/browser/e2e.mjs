// End-to-end test of the dashboard: a real headless Chromium against a running `intervene serve`.
//
//   INTERVENE_URL   the server's base URL (default http://127.0.0.1:8765)
//   INTERVENE_TOKEN the server's token, if it was started with one
//   SCREENSHOT      where to save a screenshot (default tests/browser/dashboard.png)
//   CHROMIUM        the browser (default /usr/bin/chromium)
//
// Plain node script: prints one line per check, "N passed, N failed" at the end, and exits non-zero
// with the reason on the first failure (no wait is longer than 15 s).

import path from 'node:path';
import fs from 'node:fs';
import { fileURLToPath } from 'node:url';
import { BASE, TOKEN, WAIT, check, launch, pageErrors, run, snapshot, waitFor } from './harness.mjs';

const here = path.dirname(fileURLToPath(import.meta.url));
const SCREENSHOT = path.resolve(process.env.SCREENSHOT || path.join(here, 'dashboard.png'));

const stepOf = (id) => page.evaluate((id) => Number(document.getElementById(id).dataset.step), id);

let page;

async function main() {
  ({ page } = await launch({ width: 1600, height: 1000 }));

  const url = `${BASE}/${TOKEN ? `?token=${encodeURIComponent(TOKEN)}` : ''}`;
  await check(`page loads from ${BASE}`, async () => {
    const res = await page.goto(url, { timeout: WAIT, waitUntil: 'domcontentloaded' });
    if (!res || !res.ok()) throw new Error(`GET / answered ${res ? res.status() : 'nothing'}`);
  });

  await check('status becomes connected', () =>
    waitFor(page, '#status to read "connected"', () => document.getElementById('status').textContent.trim() === 'connected', null, snapshot),
  );

  await check('the first episode draws its step-0 frame', () =>
    waitFor(page, 'a frame on #arena-main', () => Number(document.getElementById('arena-main').dataset.step) >= 0, null, snapshot),
  );

  // A model with a Strategy concept, and a fixed seed, for a known start.
  const model = await page.evaluate(() => {
    const models = window.intervene.state.hello.models;
    const m = models.find((x) => x.schema.concepts.includes('strategy') && x.trained) || models.find((x) => x.schema.concepts.includes('strategy'));
    return m ? m.name : null;
  });
  await check('a model with concepts is offered', async () => {
    if (!model) throw new Error('hello.models has no model with a Strategy concept');
    return model;
  });

  async function newEpisode() {
    const before = await page.evaluate(() => Number(document.body.dataset.episode || 0));
    await page.fill('#seed', String(7 + before));
    await page.click('#new-episode');
    await waitFor(
      page,
      'a new episode at step 0',
      (before) => Number(document.body.dataset.episode) > before && document.getElementById('arena-main').dataset.step === '0',
      before,
      snapshot,
    );
  }

  /** Starts a new episode if the current one has ended, so that stepping goes on. */
  async function ensureRunning() {
    const ended = await page.evaluate(() => !!document.getElementById('arena-main').dataset.outcome);
    if (ended) await newEpisode();
  }

  await check(`new episode with model ${model} and a fixed seed`, async () => {
    const before = await page.evaluate(() => Number(document.body.dataset.episode || 0));
    await page.fill('#seed', '7');
    const current = await page.inputValue('#model');
    if (current === model) await page.click('#new-episode');
    else await page.selectOption('#model', model); // a change of model starts an episode
    await waitFor(
      page,
      'the new episode',
      ({ before, model }) =>
        Number(document.body.dataset.episode) > before && window.intervene.state.episode.model === model && document.getElementById('arena-main').dataset.step === '0',
      { before, model },
      snapshot,
    );
    return `episode ${await page.evaluate(() => document.body.dataset.episode)}`;
  });

  await check('#step advances the arena by one step', async () => {
    const s0 = await stepOf('arena-main');
    await page.click('#step');
    await waitFor(page, `#arena-main data-step > ${s0}`, (s0) => Number(document.getElementById('arena-main').dataset.step) > s0, s0, snapshot);
    return `step ${s0} -> ${await stepOf('arena-main')}`;
  });

  await check('a suggested check appears once the model is calibrated, marks one roster cell, and Show opens its card', async () => {
    await waitFor(
      page,
      'a suggestion',
      () => document.getElementById('suggestion').dataset.status === 'ready' && !!document.querySelector('[data-testid="suggestion-pick"]'),
      null,
      snapshot,
    );
    const pick = await page.evaluate(() => window.intervene.state.latest.main.suggestion.pick);
    const marked = await page.evaluate(() => [...document.querySelectorAll('#roster td[data-suggested="true"]')].map((td) => td.dataset.testid));
    if (marked.length !== 1 || !marked[0].startsWith(`roster-${pick.defender}-`)) {
      throw new Error(`expected defender ${pick.defender}'s one suggested cell, got ${JSON.stringify(marked)}`);
    }
    await page.click('[data-testid="suggestion-show"]');
    await waitFor(page, `defender ${pick.defender}'s card`, (d) => document.body.dataset.selected === String(d), pick.defender, snapshot);
    return `D${pick.defender + 1} · ${pick.label} (score ${pick.score.toFixed(3)}), cell ${marked[0]}`;
  });

  await check('#play runs frames and pausing stops them', async () => {
    await ensureRunning();
    const s0 = await stepOf('arena-main');
    await page.click('#play');
    await waitFor(
      page,
      'two more steps while playing',
      (s0) => {
        const c = document.getElementById('arena-main');
        return Number(c.dataset.step) >= s0 + 2 || !!c.dataset.outcome;
      },
      s0,
      snapshot,
    );
    await page.click('#play');
    await waitFor(page, '#play to offer Play again', () => /Play/.test(document.getElementById('play').textContent), null, snapshot);
    await page.waitForTimeout(400);
    const s1 = await stepOf('arena-main');
    await page.waitForTimeout(600);
    const s2 = await stepOf('arena-main');
    if (s2 !== s1) throw new Error(`still stepping after pause (${s1} -> ${s2})`);
    return `step ${s0} -> ${s2}`;
  });

  await check('the "s" key steps', async () => {
    await ensureRunning();
    const s0 = await stepOf('arena-main');
    await page.locator('body').press('s');
    await waitFor(page, `#arena-main data-step > ${s0}`, (s0) => Number(document.getElementById('arena-main').dataset.step) > s0, s0, snapshot);
  });

  await check('the severity slider starts an episode at its value, and the profile select goes back to sim', async () => {
    const label = await page.getAttribute('#severity', 'aria-label');
    if (!label) throw new Error('#severity has no aria-label');
    const before = await page.evaluate(() => Number(document.body.dataset.episode || 0));
    await page.evaluate(() => {
      const s = document.getElementById('severity');
      s.value = '1.5';
      s.dispatchEvent(new Event('input', { bubbles: true }));
      s.dispatchEvent(new Event('change', { bubbles: true }));
    });
    await waitFor(
      page,
      'an episode at severity 1.5',
      (before) => {
        const e = window.intervene.state.episode;
        return Number(document.body.dataset.episode) > before && e.severity === 1.5 && e.profile === 'real@1.5';
      },
      before,
      snapshot,
    );
    const shown = await page.evaluate(() => document.getElementById('severity-value').textContent);
    if (shown !== '1.5') throw new Error(`the slider's label reads ${shown}`);
    const mid = await page.evaluate(() => Number(document.body.dataset.episode));
    await page.selectOption('#profile', 'sim');
    await waitFor(
      page,
      'an episode back on sim',
      (mid) => {
        const e = window.intervene.state.episode;
        return Number(document.body.dataset.episode) > mid && e.severity === 0 && e.profile === 'sim' && document.getElementById('severity').value === '0';
      },
      mid,
      snapshot,
    );
    return `${label}: 1.5, then sim`;
  });

  await ensureRunning();
  // Force the Strategy option the policy believes least, so that the override visibly changes it.
  const option = await page.evaluate(() => {
    const names = ['left', 'right', 'random'];
    const vals = names.map((n) => Number(document.querySelector(`[data-testid="applied-strategy-0-${n}"]`)?.dataset.value));
    if (vals.some((v) => Number.isNaN(v))) return null;
    return names[vals.indexOf(Math.min(...vals))];
  });
  await check('defender 0 has Strategy override buttons', async () => {
    if (!option) throw new Error('no [data-testid="applied-strategy-0-<name>"] markers with values');
    return `forcing ${option}`;
  });

  await check(`forcing Strategy = ${option} on defender 0 applies it on the next frame`, async () => {
    // A new episode (the severity check's) may still be waiting for its first frame: start from
    // a frame of the current episode, so that the next frame is the one the override enters.
    const { s0 } = await waitFor(
      page,
      'a frame of the current episode',
      () => {
        const step = Number(document.getElementById('arena-main').dataset.step);
        return step >= 0 ? { s0: step } : null;
      },
      null,
      snapshot,
    );
    await page.click(`[data-testid="override-strategy-0-${option}"]`);
    await waitFor(
      page,
      'the override to be listed by the server',
      (option) => document.querySelector(`[data-testid="override-strategy-0-${option}"]`).classList.contains('held'),
      option,
      snapshot,
    );
    await page.click('#step');
    const seen = await waitFor(
      page,
      `a frame after step ${s0}`,
      ({ s0, option }) => {
        const step = Number(document.getElementById('arena-main').dataset.step);
        if (!(step > s0)) return null;
        const m = document.querySelector(`[data-testid="applied-strategy-0-${option}"]`);
        return { step, forced: m.dataset.forced, value: Number(m.dataset.value) };
      },
      { s0, option },
      snapshot,
    );
    if (seen.step !== s0 + 1) throw new Error(`expected the frame of step ${s0 + 1}, the arena shows ${seen.step}`);
    if (seen.forced !== 'true') throw new Error(`applied marker of ${option} has data-forced=${seen.forced} at step ${seen.step}`);
    if (Math.abs(seen.value - 1) > 1e-6) throw new Error(`applied value of ${option} is ${seen.value}, expected 1`);
    const others = await page.evaluate(
      (option) =>
        ['left', 'right', 'random']
          .filter((n) => n !== option)
          .map((n) => Number(document.querySelector(`[data-testid="applied-strategy-0-${n}"]`).dataset.value)),
      option,
    );
    if (others.some((v) => Math.abs(v) > 1e-6)) throw new Error(`the other options are applied at ${others.join(', ')}, expected 0`);
    const badge = await page.evaluate((option) => {
      const b = document.querySelector(`[data-testid="override-strategy-0-${option}"] .badge`);
      return b && !b.classList.contains('hidden') ? b.textContent : null;
    }, option);
    if (badge !== 'forced') throw new Error(`the option shows no "forced" badge (got ${badge})`);
    return `step ${seen.step}: applied ${seen.value}, forced`;
  });

  await ensureRunning();
  await check('scrubbing back shows a replay, and play resumes live', async () => {
    const live = await stepOf('arena-main');
    await page.evaluate(() => {
      const s = document.getElementById('scrub');
      s.value = '0';
      s.dispatchEvent(new Event('input', { bubbles: true }));
      s.dispatchEvent(new Event('change', { bubbles: true }));
    });
    await waitFor(
      page,
      'the replay of step 0',
      () => {
        const c = document.getElementById('arena-main');
        return c.dataset.step === '0' && c.dataset.live === 'false' && !document.getElementById('replay-badge').classList.contains('hidden');
      },
      null,
      snapshot,
    );
    await page.click('#play');
    await waitFor(
      page,
      'a live frame again',
      () => document.getElementById('arena-main').dataset.live === 'true' && document.getElementById('replay-badge').classList.contains('hidden'),
      null,
      snapshot,
    );
    await page.click('#play');
    await waitFor(page, '#play to offer Play again', () => /Play/.test(document.getElementById('play').textContent), null, snapshot);
    return `live at ${live}, replayed 0, live again at ${await stepOf('arena-main')}`;
  });

  await ensureRunning();
  await check('fork shows the intervened and the predicted twin', async () => {
    await page.click('#fork');
    await waitFor(
      page,
      '#arena-twin to be visible with a frame',
      () => {
        const c = document.getElementById('arena-twin');
        return c.offsetParent !== null && c.getBoundingClientRect().width > 100 && Number(c.dataset.step) >= 0;
      },
      null,
      snapshot,
    );
    const t0 = await stepOf('arena-twin');
    await page.click('#step');
    await waitFor(
      page,
      'the twin to step too',
      (t0) => Number(document.getElementById('arena-twin').dataset.step) > t0 && Number(document.getElementById('arena-main').dataset.step) > t0,
      t0,
      snapshot,
    );
    const info = await page.evaluate(() => ({
      twin: document.getElementById('twin-info').textContent,
      label: document.getElementById('label-main').textContent,
      fork: document.getElementById('fork').textContent,
    }));
    if (!/forked at step/.test(info.twin)) throw new Error(`twin info reads "${info.twin}"`);
    if (!/Intervened/.test(info.label)) throw new Error(`main pane label reads "${info.label}"`);
    if (!/Unfork/.test(info.fork)) throw new Error(`fork button reads "${info.fork}"`);
    return info.twin.trim();
  });

  await check('a refused message shows a dismissable error toast and the page goes on', async () => {
    await page.evaluate(() => window.intervene.socket.ws.send('{"type":"explode"}'));
    await waitFor(page, 'a bad_message toast', () => !!document.querySelector('[data-testid=toast][data-code=bad_message]'), null, snapshot);
    await page.click('[data-testid=toast][data-code=bad_message] .toast-close');
    await waitFor(page, 'the toast to go', () => !document.querySelector('[data-testid=toast][data-code=bad_message]'), null, snapshot);
    const s0 = await stepOf('arena-main');
    const ended = await page.evaluate(() => !!document.getElementById('arena-main').dataset.outcome);
    if (!ended) {
      await page.click('#step');
      await waitFor(page, 'one more step', (s0) => Number(document.getElementById('arena-main').dataset.step) > s0, s0, snapshot);
    }
    const status = await page.evaluate(() => document.getElementById('status').textContent);
    if (status !== 'connected') throw new Error(`status reads ${status}`);
  });

  await check(`screenshot saved to ${SCREENSHOT}`, async () => {
    fs.mkdirSync(path.dirname(SCREENSHOT), { recursive: true });
    await page.screenshot({ path: SCREENSHOT, fullPage: true });
  });

  await check('no uncaught errors in the page', async () => {
    if (pageErrors.length) throw new Error(pageErrors.join(' | '));
  });
}

await run(main, SCREENSHOT.replace(/\.png$/, '') + '-failure.png');
