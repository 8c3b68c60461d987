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

// Run a spec from the page (the panel's cookie) and wait until it has ended.
async function runInPage(spec) {
  return page.evaluate(async (spec) => {
    const r = await fetch('/api/experiments', { method: 'POST', headers: { 'content-type': 'application/json' }, body: JSON.stringify(spec) });
    const { id } = await r.json();
    for (;;) {
      const d = await (await fetch(`/api/experiments/${id}`)).json();
      if (!['queued', 'running'].includes(d.state)) return d;
      await new Promise((z) => setTimeout(z, 100));
    }
  }, spec);
}

// A live-scope glitch after a long Bode burst: the scope used to join the points on either
// side of missing frames with a straight line (it ignored `seq` and `lost`), to clear its
// history when a frame overlapped it ("the clock went backwards"), and to show 0.4 s instead
// of its 2 s window (a point cap). The panel's own WebSocket stream, as the browser received
// it during a burst that makes it lose frames, is replayed into the panel's Scope.
test('the live scope breaks its line at gaps, keeps its 2 s window and the history it was given', async () => {
  const raw = [];
  const onWs = (ws) => { if (ws.url().includes('/api/telemetry')) ws.on('framereceived', (f) => raw.push(f.payload)); };
  page.on('websocket', onWs);
  await page.reload();
  await page.waitForFunction(() => document.querySelector('#link').textContent === 'live');
  // About 35 s of loop time in a few seconds of wall time: more frames than the page reads.
  const bode = await runInPage({ kind: 'bode', loop: 'open', amplitude: 1, offset: 10, points: 40 });
  assert.equal(bode.state, 'done');
  // Until the burst has drained (no new frame for 1 s; status messages go on), then 3 s of
  // contiguous loop time (150 frames: fewer than a client's 256-frame buffer).
  const frameCount = () => raw.filter((p) => p.includes('"type":"frame"')).length;
  for (let i = 0, n = -1; i < 60 && n !== frameCount(); i++) { n = frameCount(); await page.waitForTimeout(1000); }
  const step = await runInPage({ kind: 'step', loop: 'closed', amplitude: 20, duration_s: 3 });
  assert.equal(step.state, 'done');
  await page.waitForTimeout(1000);
  page.off('websocket', onWs);
  await page.locator('#scope').screenshot({ path: join(artifacts, 'scope-after-burst.png') });

  const r = await page.evaluate(async (raw) => {
    const { Scope } = await import('/scope.js');
    const el = document.createElement('div');
    el.style.width = '800px';
    document.body.appendChild(el);
    const sc = new Scope(el);
    const msgs = raw.map((p) => JSON.parse(p));
    // Drop 5 frames of the Bode's stream too, so that it surely has a gap.
    const frames = msgs.filter((m) => m.type === 'frame');
    const drop = new Set(frames.slice(frames.length >> 2, (frames.length >> 2) + 5).map((m) => m.seq));
    let gaps = 0, prev = null, widest = 0, err = null;
    for (const m of msgs) {
      if (m.type === 'frame' && drop.has(m.seq)) continue;
      if (m.type === 'frame') { if (prev !== null && m.seq !== prev + 1) gaps++; prev = m.seq; }
      if (m.type === 'frame') widest = Math.max(widest, m.bucket_samples / m.rate_hz);
      if (m.type === 'snapshot') widest = Math.max(widest, m.history_bucket_samples / m.rate_hz);
      sc.message(m);
      const [t, , y] = sc.data();
      for (let i = 1; i < t.length && !err; i++) {
        if (!(t[i] > t[i - 1])) err = `x not increasing at ${i}: ${t[i - 1]} then ${t[i]} (seq ${m.seq})`;
        // Contiguous buckets are at most one bucket apart; a longer segment is drawn across missing data.
        else if (y[i] !== null && y[i - 1] !== null && t[i] - t[i - 1] > widest + 1e-9) err = `a line across ${(t[i] - t[i - 1]).toFixed(4)} s of missing data at t = ${t[i - 1]} (seq ${m.seq})`;
      }
      if (err) break;
    }
    const [t] = sc.data();
    el.remove();
    return { err, gaps, span: t[t.length - 1] - t[0], msgs: msgs.length };
  }, raw);
  assert.equal(r.err, null);
  assert.ok(r.gaps >= 1, `the stream had ${r.gaps} gaps`);
  assert.ok(Math.abs(r.span - 2) < 0.01, `the scope shows ${r.span} s, not its 2 s window`);

  // A client that joins a decimator already in use gets a first frame that began before its
  // snapshot's history ended: the overlap is dropped, the history kept. Frames of 2500
  // samples (8 frames/s), fresh: a 1100-tick step brings 1 or 2 blocks of 1000 samples
  // into it, so the second client joins 1000 or 2000 samples into a frame.
  const r2 = await page.evaluate(async () => {
    const open = () => new Promise((resolve) => {
      const msgs = [];
      const ws = new WebSocket(`ws://${location.host}/api/telemetry?rate_hz=8&points=50`, ['piezo-lab.v1']);
      ws.onmessage = (e) => { msgs.push(JSON.parse(e.data)); if (msgs.length === 1) resolve({ ws, msgs }); };
    });
    const run = async (spec) => {
      const { id } = await (await fetch('/api/experiments', { method: 'POST', headers: { 'content-type': 'application/json' }, body: JSON.stringify(spec) })).json();
      for (;;) {
        const d = await (await fetch(`/api/experiments/${id}`)).json();
        if (!['queued', 'running'].includes(d.state)) return d;
        await new Promise((z) => setTimeout(z, 50));
      }
    };
    const a = await open();
    await run({ kind: 'step', loop: 'closed', amplitude: 20, duration_s: 0.05 });
    await new Promise((z) => setTimeout(z, 300));
    const b = await open();
    await run({ kind: 'step', loop: 'closed', amplitude: 10, duration_s: 0.2 });
    for (let i = 0; i < 50 && !b.msgs.some((m) => m.type === 'frame'); i++) await new Promise((z) => setTimeout(z, 100));
    a.ws.close(); b.ws.close();
    const snap = b.msgs[0];
    const frame = b.msgs.find((m) => m.type === 'frame');
    const { Scope } = await import('/scope.js');
    const el = document.createElement('div');
    document.body.appendChild(el);
    const sc = new Scope(el);
    sc.message(snap);
    const history = sc.data()[0].length;
    sc.message(frame);
    const t = sc.data()[0];
    el.remove();
    return {
      type: snap.type, history, increasing: t.every((x, i) => i === 0 || x > t[i - 1]),
      first: t[0], span: t[t.length - 1] - t[0],
      frameStart: frame.t_s[0], historyEnd: snap.history.t_s[snap.history.t_s.length - 1],
    };
  });
  assert.equal(r2.type, 'snapshot');
  assert.ok(r2.frameStart < r2.historyEnd, `the case under test: the frame began at ${r2.frameStart} s, the history ended at ${r2.historyEnd} s`);
  assert.ok(r2.history > 100, `a history of ${r2.history} points`);
  // Kept: the scope still starts with the history (the window moved on by the new samples).
  assert.ok(r2.first < r2.frameStart, `the scope starts at ${r2.first} s, the frame at ${r2.frameStart} s`);
  assert.ok(r2.span > 1.9, `the scope spans ${r2.span} s after the first frame`);
  assert.ok(r2.increasing);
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
