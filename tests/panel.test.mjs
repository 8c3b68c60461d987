// The panel in Debian's Chromium: open the token URL, run a step from the form, watch the
// progress and the live scope, see the result plot and metrics, download the CSV, a
// validation message at the field. Screenshots go to tests/artifacts/.
import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { spawn } from 'node:child_process';
import { mkdtempSync, mkdirSync, readFileSync, existsSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join, dirname } from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

const here = dirname(fileURLToPath(import.meta.url));
const bin = process.env.PIEZO_LAB_BIN || join(here, '..', 'target', 'debug', 'piezo-lab');
const artifacts = join(here, 'artifacts');
mkdirSync(artifacts, { recursive: true });
const TOKEN = 'browser-test-token-42';
let server, url, browser, page;

function startServer() {
  return new Promise((resolve, reject) => {
    const dir = mkdtempSync(join(tmpdir(), 'piezo-panel-'));
    server = spawn(bin, ['serve', '--bind', '127.0.0.1:0', '--data-dir', dir, '--token', TOKEN], { stdio: ['ignore', 'pipe', 'inherit'] });
    let out = '';
    const timer = setTimeout(() => reject(new Error(`no URL printed: ${out}`)), 20000);
    server.stdout.on('data', (d) => {
      out += d;
      const m = out.match(/open the panel at (http:\/\/\S+)/);
      if (m) { clearTimeout(timer); resolve(m[1]); }
    });
    server.on('exit', (c) => reject(new Error(`server exited ${c}`)));
  });
}

before(async () => {
  assert.ok(existsSync(bin), `build the binary first: ${bin}`);
  url = await startServer();
  // A fresh profile each run (launchPersistentContext is how playwright takes --user-data-dir).
  browser = await chromium.launchPersistentContext(mkdtempSync(join(tmpdir(), 'piezo-chromium-')), {
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    headless: true,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-background-networking',
      '--disable-component-update', '--no-first-run', '--disable-sync'],
    viewport: { width: 1440, height: 1000 },
    acceptDownloads: true,
  });
  page = await browser.newPage();
  page.on('pageerror', (e) => { throw e; });
});

after(async () => {
  await browser?.close();
  server?.kill('SIGKILL');
});

test('the panel opens with the token URL and shows the instrument state', async () => {
  await page.goto(url);
  assert.equal(new URL(page.url()).search, '', 'the token is dropped from the address bar');
  await page.waitForSelector('#state.idle');
  await page.waitForFunction(() => document.querySelector('#link').textContent === 'live');
  assert.match(await page.textContent('#plant'), /sim:paper/);
  await page.screenshot({ path: join(artifacts, 'panel-idle.png'), fullPage: true });
});

test('a validation message is shown at the field', async () => {
  await page.fill('#spec [name=amplitude]', '1e6');
  await page.click('#run');
  const err = page.locator('label.invalid:has([name=amplitude]) .err');
  await err.waitFor();
  assert.match(await err.textContent(), /amplitude/);
  await page.screenshot({ path: join(artifacts, 'panel-validation.png'), fullPage: true });
  await page.fill('#spec [name=amplitude]', '23');
});

test('a step runs from the form: progress, live scope, result plot, metrics, CSV', async () => {
  await page.click('#kinds [data-kind=step]');
  await page.fill('#spec [name=amplitude]', '23');
  await page.fill('#spec [name=duration_s]', '2');
  await page.click('#run');
  // The queue shows the job with its progress bar while it runs (or it is already done).
  await page.waitForFunction(() => document.querySelector('[data-testid=progress]') || document.querySelector('#history .pill.done'));
  await page.screenshot({ path: join(artifacts, 'panel-running.png'), fullPage: true });
  await page.waitForSelector('#history .pill.done', { timeout: 60000 });
  // The live scope received the experiment's frames.
  await page.waitForFunction(() => Number((document.querySelector('#seq').textContent.match(/\d+/) || [0])[0]) > 10);
  await page.waitForSelector('#view .uplot');
  await page.screenshot({ path: join(artifacts, 'panel-result.png'), fullPage: true });
  await page.click('#views [data-view=metrics]');
  const metrics = page.locator('[data-testid=metrics]');
  await metrics.waitFor();
  assert.match(await metrics.textContent(), /settling_time_s/);
  await page.screenshot({ path: join(artifacts, 'panel-metrics.png'), fullPage: true });
  await page.click('#views [data-view=model]');
  await page.locator('[data-testid=model]').waitFor();
  assert.match(await page.textContent('[data-testid=model]'), /κ chosen/);
  await page.screenshot({ path: join(artifacts, 'panel-model.png'), fullPage: true });
  const [download] = await Promise.all([page.waitForEvent('download'), page.click('[data-testid=csv]')]);
  const file = join(artifacts, 'download.csv');
  await download.saveAs(file);
  const csv = readFileSync(file, 'utf8');
  assert.equal(csv.split('\n')[0], 't_s,yr_um,y_um,u_v');
  assert.ok(csv.split('\n').length > 40000);
});

test('a Bode sweep and a sine show their views; e-stop puts the instrument in fault', async () => {
  await page.click('#kinds [data-kind=bode]');
  await page.fill('#spec [name=points]', '12');
  await page.click('#run');
  await page.waitForFunction(() => document.querySelector('#history tbody tr .pill.done') && document.querySelector('#history tbody tr td').textContent === 'bode', null, { timeout: 120000 });
  await page.click('#views [data-view=bode]');
  await page.waitForSelector('#view .uplot');
  await page.screenshot({ path: join(artifacts, 'panel-bode.png'), fullPage: true });
  await page.click('#kinds [data-kind=sine]');
  await page.click('#run');
  await page.waitForFunction(() => document.querySelector('#history tbody tr td').textContent === 'sine' && document.querySelector('#history tbody tr .pill.done'), null, { timeout: 120000 });
  await page.click('#views [data-view=loop]');
  await page.waitForSelector('#view .uplot');
  await page.screenshot({ path: join(artifacts, 'panel-loop.png'), fullPage: true });
  await page.click('#estop');
  await page.waitForSelector('#state.fault');
  await page.screenshot({ path: join(artifacts, 'panel-fault.png'), fullPage: true });
  await page.click('#reset');
  await page.waitForSelector('#state.idle');
});

test('the paper suite runs from the panel: progress, then the table with disagreements flagged', async () => {
  await page.click('#reproduce');
  await page.waitForSelector('#reproduce-status .progress');
  await page.screenshot({ path: join(artifacts, 'panel-reproduce-running.png'), fullPage: true });
  const rows = page.locator('[data-testid=reproduce-rows] tbody tr');
  await rows.first().waitFor({ timeout: 600000 });
  assert.ok(await rows.count() >= 14, 'every row of the paper table');
  // The paper's 113 Hz against W's 31.8 Hz is flagged, not hidden.
  const bw = page.locator('[data-testid=reproduce-rows] tbody tr', { hasText: 'bandwidth' });
  assert.match(await bw.first().textContent(), /113/);
  assert.ok(await page.locator('[data-testid=reproduce-rows] td.bad').count() > 0);
  assert.ok(await page.locator('#reproduce-status a[href$="report.html"]').count() === 1);
  await page.screenshot({ path: join(artifacts, 'panel-reproduce.png'), fullPage: true });
});
