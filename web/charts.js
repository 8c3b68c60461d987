// Result plots: time series, hysteresis loop, Bode (log frequency axis).
const css = () => getComputedStyle(document.documentElement);
const col = (v) => css().getPropertyValue(v).trim();
const axis = () => ({ stroke: col('--muted'), grid: { stroke: '#222b35' }, ticks: { stroke: '#222b35' } });

export function parseCsv(text, maxPoints = 6000) {
  const lines = text.trim().split('\n');
  const n = lines.length - 1;
  const step = Math.max(1, Math.ceil(n / maxPoints));
  const out = { t: [], yr: [], y: [], u: [], n };
  for (let i = 1; i <= n; i += step) {
    const [t, yr, y, u] = lines[i].split(',');
    out.t.push(+t); out.yr.push(yr === '' ? null : +yr); out.y.push(+y); out.u.push(+u);
  }
  return out;
}

function size(el, h) { return { width: Math.max(300, el.clientWidth - 4), height: h }; }

export function timeSeries(el, d, closed) {
  const series = [{ label: 't (s)' }];
  const data = [d.t];
  if (closed) { series.push({ label: 'yr (µm)', stroke: col('--yr'), dash: [4, 3], scale: 'um' }); data.push(d.yr); }
  series.push({ label: 'y (µm)', stroke: col('--y'), width: 1.5, scale: 'um' }); data.push(d.y);
  series.push({ label: 'u (V)', stroke: col('--u'), scale: 'v' }); data.push(d.u);
  return new uPlot({ ...size(el, 340), scales: { x: { time: false } }, series,
    axes: [{ ...axis(), label: 't (s)' }, { ...axis(), scale: 'um', label: 'µm' }, { ...axis(), scale: 'v', side: 1, label: 'V', grid: { show: false } }],
  }, data, el);
}

export function loop(el, d, closed) {
  // y against the input: u in open loop, yr in closed loop (API.md hysteresis_pct).
  const x = closed ? d.yr : d.u;
  const idx = x.map((_, i) => i).filter((i) => x[i] != null).sort((a, b) => x[a] - x[b]);
  // uPlot needs ascending x: draw the loop as points (no path through the sort order).
  const xs = idx.map((i) => x[i]); const ys = idx.map((i) => d.y[i]);
  return new uPlot({ ...size(el, 380), mode: 1, scales: { x: { time: false } },
    series: [{ label: closed ? 'yr (µm)' : 'u (V)' }, { label: 'y (µm)', stroke: col('--y'), paths: () => null, points: { show: true, size: 2.5, fill: col('--y') } }],
    axes: [{ ...axis(), label: closed ? 'yr (µm)' : 'u (V)' }, { ...axis(), label: 'y (µm)' }],
  }, [xs, ys], el);
}

export function bode(el, fr) {
  const f = fr.map((p) => p.frequency_hz);
  const mk = (label, key, unit, stroke) => new uPlot({ ...size(el, 220),
    scales: { x: { time: false, distr: 3 } },
    series: [{ label: 'f (Hz)' }, { label: `${label} (${unit})`, stroke, width: 1.5, points: { show: true, size: 5 } }],
    axes: [{ ...axis(), label: 'frequency (Hz)' }, { ...axis(), label: unit }],
  }, [f, fr.map((p) => p[key])], el);
  mk('gain', 'gain_db', 'dB', col('--y'));
  mk('phase', 'phase_deg', 'deg', col('--u'));
}
