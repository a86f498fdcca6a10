// What the browser tests share: the environment they read, checks that print one line each, waits
// that name what they awaited and what they saw, the browser's launch, and the runner that ends
// with "N passed, N failed" and a screenshot of a failure.
//
//   INTERVENE_URL   the server's base URL (default http://127.0.0.1:8765)
//   INTERVENE_TOKEN the server's token, if it was started with one
//   CHROMIUM        the browser (default /usr/bin/chromium)
//
//   import { check, waitFor, launch, run } from './harness.mjs';
//   await run(async () => { const { page } = await launch(); await check('...', async () => ...); }, 'shot.png');

import { chromium } from 'playwright-core';
import fs from 'node:fs';

export const BASE = (process.env.INTERVENE_URL || 'http://127.0.0.1:8765').replace(/\/+$/, '');
export const TOKEN = process.env.INTERVENE_TOKEN || '';
export const CHROMIUM = process.env.CHROMIUM || '/usr/bin/chromium';
/** The longest wait of any check (ms). */
export const WAIT = 15000;

let passed = 0;
let failed = 0;
/** Uncaught errors and console errors of the pages launched. */
export const pageErrors = [];
export const consoleErrors = [];
/** The page of the last launch, for the failure's screenshot. */
let lastPage = null;
let browser = null;

export class CheckFailed extends Error {}

export function log(s) {
  process.stdout.write(`${s}\n`);
}

/** Runs one check: prints "ok N - name (note)" or "not ok N - name", and throws on failure. */
export async function check(name, fn) {
  try {
    const note = await fn();
    passed++;
    log(`ok ${passed} - ${name}${typeof note === 'string' && note ? ` (${note})` : ''}`);
  } catch (e) {
    failed++;
    log(`not ok ${passed + failed} - ${name}`);
    throw new CheckFailed(`${name}: ${e.message.split('\n')[0]}`);
  }
}

/** Waits until fn(arg) in the page is truthy; the error names what was awaited and what was seen. */
export async function waitFor(page, what, fn, arg, describe) {
  try {
    const handle = await page.waitForFunction(fn, arg, { timeout: WAIT, polling: 50 });
    return await handle.jsonValue();
  } catch (e) {
    let seen = '';
    if (describe) {
      try {
        seen = `; seen: ${JSON.stringify(await page.evaluate(describe, arg))}`;
      } catch {
        /* the page may be gone */
      }
    }
    throw new Error(`timed out after ${WAIT / 1000} s waiting for ${what}${seen}`);
  }
}

/** What a failed wait reports of the page. */
export const snapshot = () => ({
  status: document.getElementById('status')?.textContent,
  mainStep: document.getElementById('arena-main')?.dataset.step,
  twinStep: document.getElementById('arena-twin')?.dataset.step,
  outcome: document.getElementById('arena-main')?.dataset.outcome,
  episode: document.body.dataset.episode,
  toasts: [...document.querySelectorAll('[data-testid=toast]')].map((t) => t.textContent),
});

/** The page's URL for a path and query, with the token when there is one. */
export function pageUrl(query = '') {
  const q = new URLSearchParams(query);
  if (TOKEN) q.set('token', TOKEN);
  const text = q.toString();
  return `${BASE}/${text ? `?${text}` : ''}`;
}

/** Starts headless Chromium (once) and opens a page of this size. */
export async function launch(viewport = { width: 1600, height: 1000 }) {
  if (!fs.existsSync(CHROMIUM)) throw new CheckFailed(`no browser at ${CHROMIUM} (apt-get install -y chromium)`);
  if (!browser) {
    browser = await chromium.launch({
      executablePath: CHROMIUM,
      args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking', '--disable-component-update', '--disable-sync'],
    });
  }
  const page = await browser.newPage({ viewport });
  page.on('pageerror', (e) => pageErrors.push(e.message));
  page.on('console', (m) => {
    if (m.type() === 'error') consoleErrors.push(m.text());
  });
  lastPage = page;
  return { browser, page };
}

/** Runs the checks of `main`, prints the tally and exits (non-zero after a failure, with its screenshot). */
export async function run(main, failShot) {
  let code = 0;
  try {
    await main();
  } catch (e) {
    code = 1;
    log(`FAILED: ${e instanceof CheckFailed ? e.message : e.stack || e}`);
    if (pageErrors.length) log(`page errors: ${pageErrors.join(' | ')}`);
    if (consoleErrors.length) log(`console errors: ${consoleErrors.slice(0, 10).join(' | ')}`);
    if (lastPage && failShot) {
      try {
        await lastPage.screenshot({ path: failShot, fullPage: true });
        log(`screenshot of the failure: ${failShot}`);
      } catch {
        /* ignore */
      }
    }
  } finally {
    if (browser) await browser.close().catch(() => {});
  }
  log(`${passed} passed, ${failed} failed`);
  process.exit(code);
}
