// REST client of the panel: same origin, the token cookie set by /?token=T.
export class ApiError extends Error {
  constructor(status, body) {
    super(body?.error || `HTTP ${status}`);
    this.status = status;
    this.field = body?.field;
  }
}

async function call(method, path, body) {
  const init = { method, headers: {}, credentials: 'same-origin' };
  if (body !== undefined) {
    init.headers['content-type'] = 'application/json';
    init.body = JSON.stringify(body);
  }
  const r = await fetch(path, init);
  const text = await r.text();
  let json = null;
  try { json = text ? JSON.parse(text) : null; } catch { json = null; }
  if (!r.ok) throw new ApiError(r.status, json);
  return json;
}

export const api = {
  health: () => call('GET', '/api/health'),
  list: () => call('GET', '/api/experiments'),
  get: (id) => call('GET', `/api/experiments/${id}`),
  submit: (spec) => call('POST', '/api/experiments', spec),
  cancel: (id) => call('POST', `/api/experiments/${id}/cancel`),
  stop: () => call('POST', '/api/stop'),
  reset: () => call('POST', '/api/reset'),
  reproduce: () => call('POST', '/api/reproduce'),
  report: (id) => call('GET', `/api/reports/${id}`),
  csv: async (id) => {
    const r = await fetch(`/api/experiments/${id}/data.csv`, { credentials: 'same-origin' });
    if (!r.ok) throw new ApiError(r.status, null);
    return r.text();
  },
};
