// End-to-end test of rewind, branch and blame in a real headless Chromium against a running
// `intervene serve`: lose an episode on `real` (hard 2v2, seed 10, found by
// server/dashboard/tests/ws.rs), ask "Why did it lose?", open the decisive correction's branch
// from its timeline marker, and see it win beside the original; then branch by hand at a scrubbed
// step and delete that branch.
//
//   INTERVENE_URL, INTERVENE_TOKEN, CHROMIUM  as for e2e.mjs (harness.mjs)

import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { check, launch, pageErrors, pageUrl, run, snapshot, waitFor } from './harness.mjs';

const here = path.dirname(fileURLToPath(import.meta.url));
const SEED = '10';

let page;

async function playToEnd() {
  await page.evaluate(() => {
    const s = document.getElementById('speed');
    s.value = s.max;
    s.dispatchEvent(new Event('input', { bubbles: true }));
    s.dispatchEvent(new Event('change', { bubbles: true }));
  });
  await page.click('#play');
  await waitFor(page, 'the end of the episode', () => !!document.getElementById('arena-main').dataset.outcome, null, snapshot);
}

async function main() {
  ({ page } = await launch({ width: 1440, height: 900 }));
  await page.goto(pageUrl({ model: 'hard-2v2', profile: 'real', strategy: 'sampled', seed: SEED }), { waitUntil: 'domcontentloaded' });
  await waitFor(
    page,
    'the linked episode at step 0',
    (seed) => {
      const e = window.intervene && window.intervene.state.episode;
      return !!(e && e.seed_exact === seed && e.model === 'hard-2v2' && document.getElementById('arena-main').dataset.step === '0');
    },
    SEED,
    snapshot,
  );

  await check('the episode is lost on real, and "Why did it lose?" becomes available', async () => {
    const disabledBefore = await page.evaluate(() => document.getElementById('why-lost').disabled);
    if (!disabledBefore) throw new Error('"Why did it lose?" is offered before the episode ended');
    await playToEnd();
    const outcome = await page.evaluate(() => document.getElementById('arena-main').dataset.outcome);
    if (outcome !== 'fort_reached') throw new Error(`the episode ended ${outcome}, not lost`);
    await waitFor(page, 'the button enabled', () => !document.getElementById('why-lost').disabled, null, snapshot);
    return outcome;
  });

  let marker;
  await check('asking why puts the decisive corrections on the timeline and in a list', async () => {
    await page.click('#why-lost');
    await waitFor(page, 'the blame result', () => document.querySelectorAll('[data-testid=blame-marker]').length > 0, null, snapshot);
    marker = await page.evaluate(() => {
      const m = document.querySelector('[data-testid=blame-marker]');
      return { step: Number(m.dataset.step), title: m.title, rescues: document.querySelectorAll('[data-testid=rescue]').length };
    });
    if (marker.rescues < 1) throw new Error('no rescue listed');
    return `${marker.rescues} rescues; first marker at step ${marker.step}: ${marker.title}`;
  });

  await check('clicking the marker opens its branch beside the original, and it wins', async () => {
    await page.click('[data-testid=blame-marker]');
    await waitFor(
      page,
      'the correction branch on screen, compared with the episode',
      () => {
        const t = window.intervene.state.branches;
        return !!(t && t.active !== 0 && t.compare === 0 && !document.getElementById('pane-twin').classList.contains('hidden'));
      },
      null,
      snapshot,
    );
    const label = await page.evaluate(() => document.getElementById('label-main').textContent);
    const markers = await page.evaluate(() => document.querySelectorAll('[data-testid=blame-marker]').length);
    if (markers) throw new Error('the episode\'s markers are shown on the branch\'s timeline');
    if (!label.includes('correct defender ')) throw new Error(`the main pane's label is ${label}`);
    const fork = await page.evaluate(() => document.getElementById('fork').textContent);
    if (fork !== 'Close twin') throw new Error(`comparing a blame branch, the fork button reads ${fork}`);
    await playToEnd();
    const r = await page.evaluate(() => ({
      main: document.getElementById('arena-main').dataset.outcome,
      twin: document.getElementById('arena-twin').dataset.outcome,
      won: document.querySelector('[data-testid=branch][data-branch]:not([data-branch="0"])').dataset.won,
    }));
    if (!['time_limit', 'all_tagged'].includes(r.main) || r.won !== 'true') throw new Error(`the branch ended ${JSON.stringify(r)}`);
    if (r.twin !== 'fort_reached') throw new Error(`the original beside it shows ${r.twin}`);
    return `branch ${r.main}, original ${r.twin} (${label})`;
  });

  await check('a branch at a scrubbed step starts there, and can be deleted', async () => {
    await page.evaluate(() => {
      const s = document.getElementById('scrub');
      s.value = '5';
      s.dispatchEvent(new Event('input', { bubbles: true }));
      s.dispatchEvent(new Event('change', { bubbles: true }));
    });
    await waitFor(page, 'step 5 on screen', () => document.getElementById('arena-main').dataset.step === '5', null, snapshot);
    const before = await page.evaluate(() => window.intervene.state.branches.branches.length);
    await page.click('#branch-here');
    const made = await waitFor(
      page,
      'a new branch from step 5',
      (before) => {
        const t = window.intervene.state.branches;
        const b = t.branches.find((x) => x.id === t.active);
        return t.branches.length === before + 1 && b && b.start === 5 ? b.id : null;
      },
      before,
      snapshot,
    );
    await page.click(`[data-testid=branch][data-branch="${made}"] button:last-child`);
    await waitFor(page, 'the branch deleted', (id) => !window.intervene.state.branches.branches.some((b) => b.id === id), made, snapshot);
    return `branch ${made} made and deleted`;
  });

  await check('no uncaught errors in the page', async () => {
    if (pageErrors.length) throw new Error(pageErrors.join(' | '));
  });
}

await run(main, path.join(here, 'dashboard-blame-failure.png'));
