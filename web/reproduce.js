// The "Reproduce the paper" card: starts the paper suite, shows its progress, then the
// table of stated / predicted / measured values with disagreements flagged, and a link to
// the full report.
import { api, ApiError } from './api.js';

const fmt = (v) => (v === null || v === undefined) ? '—'
  : (typeof v === 'number' ? (Math.abs(v) >= 1e4 || (v !== 0 && Math.abs(v) < 1e-3) ? v.toExponential(3) : +v.toPrecision(4)) : String(v));
const flag = (b) => b === null || b === undefined ? '<td class="muted">—</td>'
  : (b ? '<td class="ok">agrees</td>' : '<td class="bad">differs</td>');
const esc = (s) => String(s ?? '').replace(/[&<>"]/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;' }[c]));

function table(el, summary) {
  const rows = summary?.rows || [];
  el.innerHTML = `<table data-testid="reproduce-rows"><thead><tr><th>quantity</th><th>unit</th><th>stated</th><th>predicted</th><th>measured</th><th>measured vs stated</th><th>predicted vs stated</th></tr></thead><tbody>${
    rows.map((r) => `<tr title="${esc(r.note)}"><td>${esc(r.quantity)}</td><td>${esc(r.unit)}</td><td>${fmt(r.stated)}</td><td>${fmt(r.predicted)}</td><td>${fmt(r.measured)}</td>${flag(r.agrees)}${flag(r.predicted_agrees)}</tr>`).join('')
  }</tbody></table>`;
}

function status(el, r) {
  const pct = Math.round((r.progress || 0) * 100);
  const link = r.state === 'done' ? ` <a href="/api/reports/${r.id}/report.html" target="_blank" rel="noopener">Open the full report</a>` : '';
  const err = r.error ? ` <span class="bad">${esc(r.error)}</span>` : '';
  el.innerHTML = `<div class="progress"><div style="width:${pct}%"></div></div><p class="muted">${esc(r.state)} · ${pct} % · ${esc(r.stage)}${link}${err}</p>`;
}

export function initReproduce() {
  const button = document.getElementById('reproduce');
  const st = document.getElementById('reproduce-status');
  const tb = document.getElementById('reproduce-table');
  if (!button) return;
  button.addEventListener('click', async () => {
    button.disabled = true;
    try {
      const { id } = await api.reproduce();
      const poll = async () => {
        const r = await api.report(id);
        status(st, r);
        if (r.state === 'running') { setTimeout(poll, 1000); return; }
        button.disabled = false;
        if (r.state === 'done') table(tb, r.summary);
      };
      await poll();
    } catch (e) {
      button.disabled = false;
      st.innerHTML = `<p class="bad">${esc(e instanceof ApiError ? e.message : String(e))}</p>`;
    }
  });
}
