// home.js — the home page: the jobs, meshes and sequences tables (newest first, paged as
// the API pages; queued and running jobs followed live) and the form that uploads a
// mesh and a sequence, submits a job and opens its page.

import { listPage, postJson, request, seconds, showProblem, watchJob, when, isFinal } from './api.js';

const PAGE_SIZE = 20;
// Browsers keep about 6 connections per origin: stream this many jobs, poll the others.
const MAX_STREAMS = 3;

const pageError = document.getElementById('page-error');
const fail = (e) => { if (e.status !== 401) showProblem(pageError, e); };

function cell(row, content) {
  const td = row.insertCell();
  if (content instanceof Node) td.append(content);
  else td.textContent = content ?? '';
  return td;
}

function code(text) {
  const c = document.createElement('code');
  c.textContent = text;
  return c;
}

/** A table paged with `page_token`; `reset` runs before each page is drawn. */
function pagedTable(kind, columns, renderRow, reset = () => {}) {
  const tbody = document.querySelector(`#${kind}-table tbody`);
  const pager = document.querySelector(`.pager[data-for="${kind}"]`);
  const tokens = [null]; // the token of each page on the way here
  let nextToken = null;
  const prev = Object.assign(document.createElement('button'), { textContent: 'Previous page', type: 'button' });
  const next = Object.assign(document.createElement('button'), { textContent: 'Next page', type: 'button' });
  const info = Object.assign(document.createElement('span'), { className: 'muted' });
  pager.append(prev, next, info);

  async function load() {
    const page = await listPage(kind, tokens.at(-1), PAGE_SIZE);
    reset();
    tbody.replaceChildren();
    for (const item of page.items) renderRow(tbody.insertRow(), item);
    if (!page.items.length) {
      const td = cell(tbody.insertRow(), `No ${kind} yet.`);
      td.colSpan = columns;
      td.className = 'muted';
    }
    nextToken = page.next_page_token;
    next.disabled = !nextToken;
    prev.disabled = tokens.length === 1;
    info.textContent = `page ${tokens.length}`;
    document.body.dataset[`${kind}Loaded`] = '1'; // for automated tests: jobsLoaded, …
  }
  next.onclick = () => { tokens.push(nextToken); load().catch(fail); };
  prev.onclick = () => { tokens.pop(); load().catch(fail); };
  return load;
}

// --- jobs -------------------------------------------------------------------------------

let stoppers = [];
let streams = 0;
const partsCache = new Map();
let partsQueue = Promise.resolve(); // results are fetched one at a time

/** Parts learnt: the active parts of a succeeded job's result, fetched lazily. */
function showPartsLearnt(job, td) {
  if (job.status !== 'succeeded') { td.textContent = ''; return; }
  if (partsCache.has(job.id)) { td.textContent = partsCache.get(job.id); return; }
  td.textContent = '…';
  partsQueue = partsQueue.then(async () => {
    if (!td.isConnected) return;
    if (partsCache.has(job.id)) { td.textContent = partsCache.get(job.id); return; }
    try {
      const result = await request(`/v1/jobs/${encodeURIComponent(job.id)}/result`);
      const n = result.parts.filter((p) => p.status === 'active').length;
      partsCache.set(job.id, n);
      td.textContent = n;
    } catch (e) {
      td.textContent = '?';
      td.title = e.message;
    }
  });
}

function fillJobRow(tr, job) {
  const [, status, progress, parts, secs] = tr.cells;
  status.replaceChildren(Object.assign(document.createElement('span'), {
    className: `status ${job.status}`, textContent: job.status,
  }));
  const { frames_done: done, frames_total: total } = job.progress;
  const bar = Object.assign(document.createElement('progress'), { max: total || 1, value: done });
  progress.replaceChildren(bar, ` ${done}/${total}`);
  showPartsLearnt(job, parts);
  secs.textContent = seconds(job.started_at, job.finished_at);
}

function renderJob(tr, job) {
  const link = Object.assign(document.createElement('a'), {
    href: `/jobs/${encodeURIComponent(job.id)}`, textContent: job.id.slice(0, 8),
  });
  link.title = job.id;
  cell(tr, link);
  for (let i = 0; i < 4; i++) cell(tr, '');
  cell(tr, when(job.created_at));
  fillJobRow(tr, job);
  if (!isFinal(job.status)) {
    const poll = streams >= MAX_STREAMS;
    if (!poll) streams++;
    stoppers.push(watchJob(job.id, (j) => { if (j.status !== 'deleted') fillJobRow(tr, j); }, { poll }));
  }
}

const loadJobs = pagedTable('jobs', 6, renderJob, () => {
  stoppers.forEach((stop) => stop());
  stoppers = [];
  streams = 0;
});

// --- meshes and sequences ---------------------------------------------------------------

const kib = (n) => (n >= 1 << 20 ? `${(n / (1 << 20)).toFixed(1)} MiB` : `${(n / 1024).toFixed(1)} KiB`);

const loadMeshes = pagedTable('meshes', 6, (tr, m) => {
  cell(tr, m.name);
  cell(tr, code(m.id));
  cell(tr, m.vertex_count);
  cell(tr, m.triangle_count);
  cell(tr, kib(m.size_bytes));
  cell(tr, when(m.created_at));
});

const loadSequences = pagedTable('sequences', 5, (tr, s) => {
  cell(tr, s.name);
  cell(tr, code(s.id));
  cell(tr, s.frame_count);
  cell(tr, s.point_counts.reduce((a, b) => a + b, 0));
  cell(tr, when(s.created_at));
});

Promise.all([loadJobs(), loadMeshes(), loadSequences()]).catch(fail);

// --- the submit form --------------------------------------------------------------------

const form = document.getElementById('submit-form');
const submitError = document.getElementById('submit-error');
const submitButton = document.getElementById('submit');
const submitStatus = document.getElementById('submit-status');

function uploadMesh(file) {
  const type = /\.gltf$/i.test(file.name) ? 'model/gltf+json' : 'model/gltf-binary';
  return request(`/v1/meshes?${new URLSearchParams({ name: file.name })}`, {
    method: 'POST', body: file, headers: { 'Content-Type': type },
  });
}

/** One JSON document, or PLY files (one per frame, in name order) as multipart parts. */
function uploadSequence(files) {
  if (files.length === 1 && /\.json$/i.test(files[0].name)) {
    return request(`/v1/sequences?${new URLSearchParams({ name: files[0].name })}`, {
      method: 'POST', body: files[0], headers: { 'Content-Type': 'application/json' },
    });
  }
  const sorted = [...files].sort((a, b) => a.name.localeCompare(b.name, undefined, { numeric: true }));
  const body = new FormData();
  // The service reads the parts in order; their field names are not used.
  sorted.forEach((f, i) => body.append(`frame${i}`, new Blob([f], { type: 'application/x-ply' }), f.name));
  const name = sorted.length > 1 ? `${sorted[0].name} … ${sorted.at(-1).name}` : sorted[0].name;
  return request(`/v1/sequences?${new URLSearchParams({ name })}`, { method: 'POST', body });
}

/** The job's params from the form, or a problem object naming the bad field. */
function params() {
  const clusters = document.getElementById('clusters').value.trim().toLowerCase();
  const win = Number(document.getElementById('window').value);
  const seed = Number(document.getElementById('seed').value);
  const bad = (location, message) => ({ title: 'Invalid parameters', detail: `${location}: ${message}`, errors: [{ location, message }] });
  if (clusters !== 'auto' && !/^[1-9][0-9]*$/.test(clusters)) return bad('clusters', 'must be "auto" or a whole number of parts');
  if (!Number.isInteger(win) || win < 1) return bad('window', 'must be a whole number, at least 1');
  if (!Number.isInteger(seed) || seed < 0) return bad('seed', 'must be a whole number, at least 0');
  return { params: { clusters: clusters === 'auto' ? 'auto' : Number(clusters), window: win, seed } };
}

form.addEventListener('submit', async (e) => {
  e.preventDefault();
  showProblem(submitError, null);
  const mesh = document.getElementById('mesh-file').files[0];
  const frames = [...document.getElementById('sequence-file').files];
  const p = params();
  if (!p.params) return showProblem(submitError, p);
  const json = frames.filter((f) => /\.json$/i.test(f.name));
  if (!mesh || !frames.length || (json.length && frames.length > 1) || (!json.length && frames.some((f) => !/\.ply$/i.test(f.name)))) {
    return showProblem(submitError, { title: 'Files missing', detail: 'choose a mesh, and one .json sequence or one .ply file per frame' });
  }
  submitButton.disabled = true;
  let step = 'The mesh upload failed';
  try {
    submitStatus.textContent = 'Uploading the mesh…';
    const meshDoc = await uploadMesh(mesh);
    step = 'The sequence upload failed';
    submitStatus.textContent = 'Uploading the sequence…';
    const sequence = await uploadSequence(frames);
    step = 'The job was refused';
    submitStatus.textContent = 'Submitting the job…';
    const job = await postJson('/v1/jobs', { mesh_id: meshDoc.id, sequence_id: sequence.id, ...p });
    location.href = `/jobs/${encodeURIComponent(job.id)}`;
  } catch (err) {
    if (err.status !== 401) showProblem(submitError, err, `${step}:`);
    submitButton.disabled = false;
    submitStatus.textContent = '';
  }
});
