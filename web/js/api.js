// api.js — the small client of the rigidity v1 API shared by the pages: the API key
// (sessionStorage only, sent as a Bearer header, never in a URL), requests, readable
// problem+json errors, and following a job (fetch-streamed SSE, polling as a fallback).

const KEY = 'rigidity.key';

/** An error answer: `problem` is the problem+json object (or one made up for it). */
export class ApiError extends Error {
  constructor(status, problem) {
    super(problem.detail || problem.title || `HTTP ${status}`);
    this.status = status;
    this.problem = problem;
  }
}

function authHeaders(extra = {}) {
  const headers = new Headers(extra);
  const key = sessionStorage.getItem(KEY);
  if (key) headers.set('Authorization', `Bearer ${key}`);
  return headers;
}

// The key form works as soon as the page is parsed (module scripts run after that).
document.getElementById('key-form')?.addEventListener('submit', (e) => {
  e.preventDefault();
  const key = document.getElementById('key-input').value.trim();
  if (!key) return;
  sessionStorage.setItem(KEY, key);
  location.reload();
});

let prompted = false;

/** Shows the key prompt instead of the page's data (markup in each page: #auth). */
function askForKey() {
  if (prompted) return; // several requests may answer 401 at once
  prompted = true;
  const refused = sessionStorage.getItem(KEY) !== null;
  sessionStorage.removeItem(KEY);
  document.querySelector('main').hidden = true;
  document.getElementById('auth').hidden = false;
  document.getElementById('auth-message').textContent = refused
    ? 'The API key was refused. Enter another key to continue.'
    : 'An API key is needed to see this page.';
  document.getElementById('key-input').focus();
}

async function errorOf(res) {
  const text = await res.text().catch(() => '');
  let problem = null;
  try { problem = JSON.parse(text); } catch { /* not JSON: keep the text */ }
  if (!problem || typeof problem !== 'object') {
    problem = { title: res.statusText || `HTTP ${res.status}`, status: res.status, detail: text };
  }
  return new ApiError(res.status, problem);
}

/**
 * One request. `as`: 'json' (default), 'buffer' (ArrayBuffer) or 'response'.
 * A 401 shows the key prompt and rejects with an ApiError of status 401.
 */
export async function request(path, { method = 'GET', body, headers = {}, as = 'json', signal } = {}) {
  let res;
  try {
    res = await fetch(path, { method, body, headers: authHeaders(headers), signal });
  } catch (e) {
    if (e.name === 'AbortError') throw e;
    throw new ApiError(0, { title: 'Network error', detail: `${method} ${path}: ${e.message}` });
  }
  if (res.status === 401) {
    askForKey();
    throw new ApiError(401, { title: 'Unauthorized', detail: 'an API key is needed' });
  }
  if (!res.ok) throw await errorOf(res);
  if (as === 'buffer') return res.arrayBuffer();
  if (as === 'response') return res;
  return res.json();
}

/** POST a JSON document. */
export function postJson(path, doc) {
  return request(path, {
    method: 'POST',
    body: JSON.stringify(doc),
    headers: { 'Content-Type': 'application/json' },
  });
}

/** One page of a listing (`kind`: jobs, meshes, sequences), newest first. */
export function listPage(kind, pageToken, pageSize = 20) {
  const q = new URLSearchParams({ page_size: String(pageSize), order: 'newest' });
  if (pageToken) q.set('page_token', pageToken);
  return request(`/v1/${kind}?${q}`);
}

/**
 * Fills `el` with a readable problem (an ApiError or a problem object): `context` first,
 * then title, status, detail, the errors list, the limit and the type. `null` clears it.
 */
export function showProblem(el, err, context = '') {
  el.replaceChildren();
  el.hidden = !err;
  if (!err) return;
  const p = err instanceof ApiError ? err.problem : err.problem || err;
  if (context) el.append(line(context, ''));
  const head = document.createElement('p');
  const title = document.createElement('strong');
  title.textContent = p.title || 'Error';
  head.append(title);
  if (p.status) head.append(` (${p.status})`);
  if (p.detail || err.message) head.append(`: ${p.detail || err.message}`);
  el.append(head);
  if (Array.isArray(p.errors) && p.errors.length) {
    const list = document.createElement('ul');
    for (const e of p.errors) {
      const li = document.createElement('li');
      const where = document.createElement('code');
      where.textContent = e.location ?? '';
      li.append(where, `: ${e.message ?? ''}`);
      if (e.frame != null) li.append(` (frame ${e.frame})`);
      list.append(li);
    }
    el.append(list);
  }
  if (p.limit) el.append(line(`limit: ${p.limit}${p.value != null ? ` = ${p.value}` : ''}`));
  if (p.type) el.append(line(`type: ${p.type}`));
}

function line(text, className = 'muted') {
  const small = document.createElement('p');
  small.className = className;
  small.textContent = text;
  return small;
}

export const isFinal = (status) => ['succeeded', 'failed', 'cancelled', 'deleted'].includes(status);

/** Reads an SSE stream from a fetch Response, calling onEvent(name, data) per event. */
async function readEvents(res, onEvent) {
  const reader = res.body.pipeThrough(new TextDecoderStream()).getReader();
  let buffer = '';
  let name = 'message';
  let data = [];
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return;
    buffer += value;
    const lines = buffer.split(/\r\n|\r|\n/);
    buffer = lines.pop(); // an unfinished line waits for the next chunk
    for (const l of lines) {
      if (l === '') {
        if (data.length) onEvent(name, data.join('\n'));
        name = 'message';
        data = [];
      } else if (!l.startsWith(':')) {
        const colon = l.indexOf(':');
        const field = colon < 0 ? l : l.slice(0, colon);
        const val = colon < 0 ? '' : l.slice(colon + 1).replace(/^ /, '');
        if (field === 'event') name = val;
        else if (field === 'data') data.push(val);
      }
    }
  }
}

/**
 * Follows job `id` until it is final: onUpdate(job) after every change (progress events
 * are merged into the last job seen). Uses the event stream unless `poll` is set, and
 * falls back to polling GET /v1/jobs/{id} every second if the stream fails or ends early.
 * Returns a function that stops following.
 */
export function watchJob(id, onUpdate, { poll = false } = {}) {
  const abort = new AbortController();
  let job = null;
  let final = false;
  const update = (next) => {
    job = next;
    final = isFinal(job.status);
    onUpdate(job);
  };
  const path = `/v1/jobs/${encodeURIComponent(id)}`;

  async function stream() {
    const res = await request(`${path}/events`, {
      headers: { Accept: 'text/event-stream' },
      as: 'response',
      signal: abort.signal,
    });
    await readEvents(res, (name, text) => {
      const data = JSON.parse(text);
      if (name === 'progress') {
        if (job) update({ ...job, progress: data });
      } else if (name === 'status' || name === 'done') {
        update(job && data.status === 'deleted' ? { ...job, status: 'deleted' } : data);
      }
    });
  }

  async function polling() {
    while (!final && !abort.signal.aborted) {
      try {
        update(await request(path, { signal: abort.signal }));
      } catch (e) {
        if (e.name === 'AbortError' || e.status === 401) return;
        if (e.status === 404) return update({ ...(job || { id }), status: 'deleted' });
      }
      if (!final) await new Promise((r) => setTimeout(r, 1000));
    }
  }

  (async () => {
    if (!poll) {
      try {
        await stream();
      } catch (e) {
        if (e.name === 'AbortError' || e.status === 401) return;
      }
    }
    if (!final && !abort.signal.aborted) await polling();
  })();
  return () => abort.abort();
}

/** "12.3" seconds between two RFC 3339 times, or "" when either is missing. */
export function seconds(from, to) {
  if (!from || !to) return '';
  return ((Date.parse(to) - Date.parse(from)) / 1000).toFixed(1);
}

/** A local date and time for an RFC 3339 time. */
export function when(t) {
  return t ? new Date(t).toLocaleString() : '';
}
