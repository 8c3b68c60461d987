// The live scope: telemetry frames (docs/TELEMETRY.md) into a uPlot of yr, y (µm) and u (V).
// Each bucket contributes its min and its max, so peaks survive decimation.
const WINDOW_S = 2.0;
const MAX_POINTS = 8000;

export class Scope {
  constructor(el) {
    this.el = el;
    this.paused = false;
    this.auto = true;
    this.t = []; this.yr = []; this.y = []; this.u = [];
    const css = getComputedStyle(document.documentElement);
    const c = (v) => css.getPropertyValue(v).trim();
    const axis = { stroke: c('--muted'), grid: { stroke: '#222b35' }, ticks: { stroke: '#222b35' } };
    this.plot = new uPlot({
      width: el.clientWidth || 800, height: 320,
      cursor: { drag: { x: true, y: false } },
      scales: { x: { time: false }, um: { auto: true }, v: { auto: true } },
      legend: { show: true },
      series: [
        { label: 't (s)', value: (u, v) => v == null ? '—' : v.toFixed(4) },
        { label: 'yr (µm)', stroke: c('--yr'), width: 1, dash: [4, 3], scale: 'um' },
        { label: 'y (µm)', stroke: c('--y'), width: 1.5, scale: 'um' },
        { label: 'u (V)', stroke: c('--u'), width: 1, scale: 'v' },
      ],
      axes: [
        { ...axis, label: 't (s)' },
        { ...axis, scale: 'um', label: 'µm' },
        { ...axis, scale: 'v', side: 1, label: 'V', grid: { show: false } },
      ],
    }, [[], [], [], []], el);
    new ResizeObserver(() => this.plot.setSize({ width: el.clientWidth, height: 320 })).observe(el);
  }

  clear() { this.t = []; this.yr = []; this.y = []; this.u = []; }

  // Add buckets: {t_s, yr_um{min,max}, y_um{min,max}, u_v{min,max}}, bucket width dt (s).
  add(b, dt) {
    if (!b || !b.t_s || b.t_s.length === 0) return;
    const last = this.t.length ? this.t[this.t.length - 1] : -Infinity;
    if (b.t_s[0] < last - 1e-9) this.clear();  // a new experiment restarts the clock
    for (let i = 0; i < b.t_s.length; i++) {
      const t = b.t_s[i];
      this.t.push(t, t + dt / 2);
      this.yr.push(b.yr_um.min[i], b.yr_um.max[i]);
      this.y.push(b.y_um.min[i], b.y_um.max[i]);
      this.u.push(b.u_v.min[i], b.u_v.max[i]);
    }
    const tEnd = this.t[this.t.length - 1];
    let cut = 0;
    while (cut < this.t.length && (this.t[cut] < tEnd - WINDOW_S || this.t.length - cut > MAX_POINTS)) cut++;
    if (cut) { for (const a of [this.t, this.yr, this.y, this.u]) a.splice(0, cut); }
  }

  draw() {
    if (this.paused) return;
    this.plot.setData([this.t, this.yr, this.y, this.u], this.auto);
  }
}

// Connect to /api/telemetry; calls onFrame(msg) for every message; reconnects.
export function connect({ onMessage, onLink }) {
  const proto = location.protocol === 'https:' ? 'wss' : 'ws';
  let ws;
  const open = () => {
    ws = new WebSocket(`${proto}://${location.host}/api/telemetry?rate_hz=50&points=200`, ['piezo-lab.v1']);
    ws.onopen = () => onLink('live');
    ws.onmessage = (e) => { try { onMessage(JSON.parse(e.data)); } catch (err) { console.error(err); } };
    ws.onclose = () => { onLink('offline'); setTimeout(open, 1000); };
  };
  open();
}
