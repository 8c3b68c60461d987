// The panel: instrument state, e-stop, experiment forms, queue with progress, live scope,
// results (plots, metrics, model, downloads). Talks only to the REST/WS contract.
import { api, ApiError } from './api.js';
import { Scope, connect } from './scope.js';
import { parseCsv, timeSeries, loop, bode } from './charts.js';
import { initReproduce } from './reproduce.js';

const $ = (s, r = document) => r.querySelector(s);
const $$ = (s, r = document) => [...r.querySelectorAll(s)];
const fmt = (v, d = 4) => (typeof v === 'number' ? (Math.abs(v) >= 1e4 || (Math.abs(v) < 1e-3 && v !== 0) ? v.toExponential(3) : v.toPrecision(d)) : v ?? '—');

let kind = 'step';
let selected = null;
let view = 'time';
const defaults = { step: { amplitude: 23, duration_s: 0.1 }, sine: { amplitude: 5, offset: 10 }, bode: { amplitude: 1, offset: 10 }, creep: { amplitude: 10, duration_s: 10 } };

// ---------- instrument state ----------
function showState(s, fault) {
  const el = $('#state');
  el.className = `state ${s}`;
  el.textContent = s === 'fault' ? `FAULT${fault ? ': ' + fault : ''}` : s.toUpperCase();
  $('#banner').classList.toggle('hidden', s !== 'fault');
  if (s === 'fault') $('#banner').textContent = `Instrument in fault (${fault || 'latched'}): output at the safe value. Press Reset to clear.`;
}

async function pollHealth() {
  try {
    const h = await api.health();
    $('#plant').textContent = h.plant;
    $('#rate').textContent = `${(h.rate_hz / 1000).toFixed(0)} kHz`;
    showState(h.state, h.fault);
  } catch { showState('fault', 'server unreachable'); }
}

$('#estop').onclick = async () => { try { await api.stop(); } catch (e) { alert(e.message); } pollHealth(); refresh(); };
$('#reset').onclick = async () => { try { await api.reset(); } catch (e) { alert(e.message); } pollHealth(); };

// ---------- forms ----------
function layout() {
  const f = $('#spec');
  const closed = f.loop.value === 'closed';
  $$('label, .row2, .row3', f).forEach((el) => {
    const kinds = [...el.classList].filter((c) => c.startsWith('k-'));
    const hide = (kinds.length && !kinds.includes(`k-${kind}`))
      || (el.classList.contains('closed-only') && !closed)
      || (el.classList.contains('nrimc-only') && !(closed && f.controller.value === 'nrimc'));
    el.classList.toggle('hidden', Boolean(hide));
  });
  $$('[data-unit="amp"]').forEach((u) => { u.textContent = closed ? 'µm' : 'V'; });
}

$$('#kinds button').forEach((b) => b.onclick = () => {
  kind = b.dataset.kind;
  $$('#kinds button').forEach((x) => x.classList.toggle('on', x === b));
  const f = $('#spec');
  for (const [k, v] of Object.entries(defaults[kind])) if (f[k]) f[k].value = v;
  clearErrors(); layout();
});
$('#spec').loop.onchange = layout;
$('#spec').controller.onchange = layout;

function clearErrors() {
  $$('#spec label').forEach((l) => l.classList.remove('invalid'));
  $$('#spec .err').forEach((e) => { e.textContent = ''; });
}

function showError(field, message) {
  const input = field && $(`#spec [name="${field}"]`);
  if (input) {
    const label = input.closest('label');
    label.classList.add('invalid');
    $('.err', label).textContent = message;
    input.focus();
  } else {
    $('#spec .err[data-field="spec"]').textContent = message;
  }
}

function readSpec() {
  const f = $('#spec');
  const spec = { kind, loop: f.loop.value };
  const closed = spec.loop === 'closed';
  const num = (name) => {
    const el = f[name];
    if (!el || el.closest('.hidden') || el.value.trim() === '') return;
    const v = Number(el.value);
    spec[name] = Number.isFinite(v) ? v : el.value;   // the server names a bad value
  };
  if (f.plant.value) spec.plant = f.plant.value;
  if (closed) { spec.controller = f.controller.value; if (spec.controller === 'nrimc') spec.creep_compensation = f.creep_compensation.value; }
  ['amplitude', 'offset', 'duration_s', 'tr_s', 'frequency_hz', 'cycles', 'f_start_hz', 'f_stop_hz', 'points'].forEach(num);
  return spec;
}

$('#spec').onsubmit = async (e) => {
  e.preventDefault();
  clearErrors();
  const btn = $('#run');
  btn.disabled = true;
  try {
    const r = await api.submit(readSpec());
    selected = r.id;
    await refresh();
  } catch (err) {
    if (err instanceof ApiError && err.status === 401) return login();
    showError(err.field, err.message);
  } finally { btn.disabled = false; }
};

// ---------- queue and results ----------
// The server's estimate (time_left_s: realtime, the plant time still to run; fast pace,
// extrapolated from the elapsed time; null until it can tell).
function timeLeft(job) {
  const t = job.time_left_s;
  if (typeof t === 'number') return `${t.toFixed(1)} s left`;
  return job.spec.pace === 'realtime' ? `≈ ${fmt(job.plant_time_s, 3)} s` : 'fast pace';
}

function renderQueue(list) {
  const active = list.filter((r) => r.state === 'running' || r.state === 'queued').reverse();
  const q = $('#queue');
  if (!active.length) { q.innerHTML = '<p class="muted">Nothing running.</p>'; return; }
  q.innerHTML = '';
  for (const j of active) {
    const div = document.createElement('div');
    div.className = 'job';
    const running = j.state === 'running';
    const pct = Math.round((j.progress || 0) * 100);
    div.innerHTML = `<div class="top"><span><b>${j.spec.kind}</b> · ${j.spec.loop} · ${j.state}</span><span>${running ? `${pct}% · ${timeLeft(j)}` : `${fmt(j.plant_time_s, 3)} s plant time`}</span><button class="cancel" title="Cancel">✕</button></div>
      <div class="progress ${running && pct === 0 ? 'indet' : ''}" role="progressbar" data-testid="progress" aria-valuenow="${pct}"><div style="width:${running ? pct : 0}%"></div></div>`;
    $('.cancel', div).onclick = async () => { try { await api.cancel(j.id); } catch (e) { alert(e.message); } refresh(); };
    q.appendChild(div);
  }
}

function renderHistory(list) {
  const tb = $('#history tbody');
  tb.innerHTML = '';
  for (const r of list) {
    const tr = document.createElement('tr');
    tr.dataset.id = r.id;
    if (r.id === selected) tr.className = 'sel';
    const when = new Date(r.started_at);
    tr.innerHTML = `<td>${r.spec.kind}</td><td>${r.spec.loop}${r.spec.controller ? ' · ' + r.spec.controller : ''}</td><td><span class="pill ${r.state}">${r.state}</span></td><td>${when.toLocaleTimeString()}</td>`;
    tr.onclick = () => { selected = r.id; shown = null; refresh(); };
    tb.appendChild(tr);
  }
}

let shown = null;       // "id:state:view" of what the result pane shows
let lastList = [];

async function refresh() {
  let list;
  try { list = await api.list(); } catch (e) { if (e.status === 401) login(); return; }
  lastList = list;
  renderQueue(list);
  if (!selected && list.length) selected = list[0].id;
  renderHistory(list);
  const sel = list.find((r) => r.id === selected);
  if (sel) await showResult(sel);
}

function downloads(r) {
  const d = $('#downloads');
  if (r.state !== 'done') { d.innerHTML = ''; return; }
  const b = `/api/experiments/${r.id}`;
  d.innerHTML = `<a href="${b}/data.csv" download="${r.id}.csv" data-testid="csv">CSV</a><a href="${b}/figure.svg" download>SVG</a><a href="${b}/figure.png" download>PNG</a><a href="${b}" download="${r.id}.json">JSON</a>`;
}

const csvCache = new Map();

async function showResult(summary) {
  const key = `${summary.id}:${summary.state}:${view}`;
  if (key === shown) return;
  shown = key;
  const el = $('#view');
  downloads(summary);
  if (summary.state === 'failed' || summary.state === 'cancelled') {
    el.innerHTML = `<div class="error-box"><b>${summary.state}</b>: ${summary.error || ''}</div>`; return;
  }
  if (summary.state !== 'done') { el.innerHTML = `<p class="muted">${summary.state}…</p>`; return; }
  const r = await api.get(summary.id);
  const closed = r.spec.loop === 'closed';
  el.innerHTML = '';
  if (view === 'metrics') return metricsTable(el, r);
  if (view === 'model') return modelView(el, r);
  if (view === 'bode') {
    if (!r.frequency_response) { el.innerHTML = '<p class="muted">No frequency response: run a Bode sweep.</p>'; return; }
    return bode(el, r.frequency_response);
  }
  if (!csvCache.has(r.id)) csvCache.set(r.id, parseCsv(await api.csv(r.id)));
  const d = csvCache.get(r.id);
  if (view === 'loop') loop(el, d, closed); else timeSeries(el, d, closed);
  const cap = document.createElement('p');
  cap.className = 'hint';
  cap.textContent = `${d.n} samples at ${r.models?.sample_rate_hz ?? 20000} Hz${d.n > d.t.length ? `, ${d.t.length} shown` : ''}; wall time ${fmt(r.wall_time_s, 3)} s.`;
  el.appendChild(cap);
}

$$('#views button').forEach((b) => b.onclick = () => {
  view = b.dataset.view;
  $$('#views button').forEach((x) => x.classList.toggle('on', x === b));
  shown = null;
  const sel = lastList.find((r) => r.id === selected);
  if (sel) showResult(sel);
});

const UNITS = { _pct: '%', _s: 's', _hz: 'Hz', _db: 'dB', _um: 'µm', _deg: 'deg' };
function unitOf(name) { for (const [k, u] of Object.entries(UNITS)) if (name.endsWith(k)) return u; return name === 'y_final' ? 'µm' : ''; }

function metricsTable(el, r) {
  const rows = Object.entries(r.metrics || {}).map(([k, v]) => `<tr><td>${k}</td><td>${fmt(v)} ${unitOf(k)}</td></tr>`).join('');
  const spec = Object.entries(r.spec).map(([k, v]) => `<tr><td>${k}</td><td>${v}</td></tr>`).join('');
  el.innerHTML = `<div class="model"><section><h3>Metrics</h3><table class="metrics" data-testid="metrics">${rows || '<tr><td>none</td></tr>'}</table></section>
    <section><h3>Spec</h3><table class="metrics">${spec}</table></section>
    <section><h3>Run</h3><table class="metrics"><tr><td>samples</td><td>${r.samples}</td></tr><tr><td>plant time</td><td>${fmt(r.plant_time_s)} s</td></tr><tr><td>wall time</td><td>${fmt(r.wall_time_s)} s</td></tr><tr><td>started</td><td>${r.started_at}</td></tr><tr><td>version</td><td>${r.version}</td></tr></table></section></div>`;
}

function cplx(p) { const [re, im] = p; return im === 0 ? fmt(re) : `${fmt(re)} ${im < 0 ? '−' : '+'} ${fmt(Math.abs(im))}j`; }

function tfSection(title, tf) {
  if (!tf) return '';
  return `<section><h3>${title}</h3><table class="metrics">
    <tr><td>poles</td><td>${(tf.poles || []).map(cplx).join('<br>') || '—'}</td></tr>
    <tr><td>zeros</td><td>${(tf.zeros || []).map(cplx).join('<br>') || '—'}</td></tr>
    <tr><td>DC gain</td><td>${fmt(tf.dc_gain)}</td></tr>
    <tr><td>minimum phase</td><td class="${tf.minimum_phase ? 'yes' : 'no'}">${tf.minimum_phase ? 'yes' : 'no'}</td></tr></table></section>`;
}

function modelView(el, r) {
  const m = r.models || {};
  const c = m.controller_models || {};
  const pi = c.pi || {};
  const piRows = (pi.thresholds_v || []).map((t, i) => `<tr><td>r${i} = ${fmt(t, 3)} V</td><td>${fmt(pi.weights_um_per_v[i])} µm/V</td></tr>`).join('');
  const g = c.gabarit;
  el.innerHTML = `<div class="model" data-testid="model">
    ${tfSection('D̂ (linear dynamics)', c.dhat)}
    <section><h3>Invertibility and κ</h3><table class="metrics">
      <tr><td>D̂ invertible</td><td class="${c.dhat_invertible ? 'yes' : 'no'}">${c.dhat_invertible === undefined ? '—' : c.dhat_invertible ? 'yes' : 'no'}</td></tr>
      <tr><td>κ chosen</td><td>${c.kappa ?? '—'}</td></tr>
      <tr><td>controller</td><td>${m.controller ?? '—'}</td></tr>
      <tr><td>creep compensation</td><td>${c.creep_compensation ?? '—'}</td></tr>
      <tr><td>D̂ normalisation</td><td>${fmt(c.dhat_normalisation_factor)}</td></tr></table></section>
    <section><h3>W (gabarit) and tr</h3><table class="metrics">
      <tr><td>tr</td><td>${g ? fmt(g.tr_s) + ' s' : '—'}</td></tr><tr><td>τ</td><td>${g ? fmt(g.tau_s) + ' s' : '—'}</td></tr>
      <tr><td>bandwidth</td><td>${g ? fmt(g.bandwidth_hz) + ' Hz' : '—'}</td></tr>
      <tr><td>W poles</td><td>${g?.tf ? g.tf.poles.map(cplx).join(', ') : '—'}</td></tr></table></section>
    <section><h3>PI hysteresis: thresholds and weights</h3><table class="metrics">${piRows || '<tr><td>—</td></tr>'}</table></section>
    ${tfSection('Ĉr (creep model)', c.crhat)}
    <section><h3>Limits</h3><table class="metrics">${Object.entries(m.limits || {}).map(([k, v]) => `<tr><td>${k}</td><td>${fmt(v)}</td></tr>`).join('')}</table></section>
  </div>`;
}

// ---------- telemetry ----------
let scope;
let lostTotal = 0;
function onMessage(m) {
  scope.message(m);
  if (m.type === 'frame') {
    $('#seq').textContent = `seq ${m.seq}`;
  } else if (m.type === 'lost') {
    lostTotal += m.frames;
    $('#lost').textContent = lostTotal;
  }
  const s = m.status;
  if (s) showState(s.state, s.fault);
}

$('#pause').onclick = () => { scope.pause(!scope.paused); $('#pause').textContent = scope.paused ? 'Resume' : 'Pause'; $('#pause').classList.toggle('on', scope.paused); };
$('#autoscale').onclick = () => { scope.auto = true; scope.plot.setData(scope.plot.data, true); };

// ---------- login ----------
function login() { $('#login').classList.remove('hidden'); }
$('#tokenform').onsubmit = (e) => { e.preventDefault(); location.href = `/?token=${encodeURIComponent(e.target.token.value.trim())}`; };

// ---------- start ----------
layout();
scope = new Scope($('#scope'));
connect({ onMessage, onLink: (s) => { $('#link').textContent = s; } });
(function frame() { scope.draw(); requestAnimationFrame(frame); })();
pollHealth();
refresh();
initReproduce();
setInterval(pollHealth, 1000);
setInterval(refresh, 700);
