// job.js — the job page: its header (status, live progress, parameters, attempts, timings,
// the problem of a failed or cancelled job) and, once it has succeeded, the result: the 3D
// view with playback, each frame's points, the toggles, the charts and the parts table.

import { request, showProblem, watchJob, seconds, when, isFinal } from './api.js';
import { Viewer } from './viewer.js';
import { Chart, EVENT_COLORS, fmt } from './charts.js';

const $ = (id) => document.getElementById(id);
const jobId = decodeURIComponent(location.pathname.split('/').filter(Boolean)[1] || '');
const jobPath = `/v1/jobs/${encodeURIComponent(jobId)}`;
const pageError = $('page-error');
const fail = (e, context) => { if (e.status !== 401) showProblem(pageError, e, context); };

// What the automated tests read; kept up to date as the page runs.
let setFrame = () => {};
const state = {
  loaded: false,
  frame: 0,
  playing: false,
  pointsShown: 0,
  pointsFrame: null,
  frames: 0,
  renderedFrames: 0,
  firstRenderMs: null,
  setFrame: (f) => setFrame(f),
};
window.viewer = state;

// --- the header -------------------------------------------------------------------------

function facts(dl, entries) {
  dl.replaceChildren();
  for (const [name, value] of entries) {
    if (value === '' || value == null) continue;
    const dt = document.createElement('dt');
    const dd = document.createElement('dd');
    dt.textContent = name;
    dd.textContent = value;
    dl.append(dt, dd);
  }
}

function showJob(job) {
  document.title = `rigidity — job ${job.id.slice(0, 8)} (${job.status})`;
  $('job-id').textContent = job.id;
  $('job-status').textContent = job.status;
  $('job-status').className = `status ${job.status}`;
  const { frames_done: done, frames_total: total, iteration } = job.progress;
  $('job-progress').max = total || 1;
  $('job-progress').value = done;
  $('job-progress-text').textContent =
    `${done} / ${total} frames${job.status === 'running' ? `, iteration ${iteration}` : ''}`;
  facts($('job-facts'), [
    ['mesh', job.mesh_id],
    ['sequence', job.sequence_id],
    ['frames', job.frame_count],
    ['attempts', job.attempts],
    ['created', when(job.created_at)],
    ['started', when(job.started_at)],
    ['finished', when(job.finished_at)],
    ['seconds', seconds(job.started_at, job.finished_at)],
    ['cancel requested', job.cancel_requested && job.status === 'running' ? 'yes' : ''],
  ]);
  facts($('job-params'), Object.entries(job.params).map(([k, v]) => [k, JSON.stringify(v)]));
  const failed = job.status === 'failed' || job.status === 'cancelled';
  showProblem($('job-error'), failed && job.error ? job.error : null);
}

// --- the result -------------------------------------------------------------------------

/** The colour of part k, as CSS: the palette of src/io/skinned.rs `part_color`, whose
 * sRGB values the GLB stores linearised (c^2.2) as COLOR_0. */
function partColor(k) {
  const hue = (k * 0.6180339887498949) % 1;
  const v = k % 2 === 0 ? 0.95 : 0.75;
  const s = 0.75;
  const h = hue * 6;
  const i = Math.floor(h);
  const f = h - i;
  const [p, q, t] = [v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))];
  const rgb = [[v, t, p], [q, v, p], [p, v, t], [p, q, v], [t, p, v], [v, p, q]][i % 6];
  return `rgb(${rgb.map((c) => Math.round(c * 255)).join(' ')})`;
}

/** Frames per second of the capture: 1 / the median time step (30 without times). */
function captureFps(frames) {
  const dts = frames.slice(1).map((f, i) => f.time - frames[i].time).filter((d) => d > 0 && Number.isFinite(d));
  if (!dts.length) return 30;
  dts.sort((a, b) => a - b);
  const fps = 1 / dts[Math.floor(dts.length / 2)];
  return Number.isFinite(fps) && fps > 0 ? fps : 30;
}

function eventText(e) {
  switch (e.kind) {
    case 'split': return `part ${e.part} split off part ${e.from} (${e.vertices} vertices)`;
    case 'merged': return `part ${e.part} merged into part ${e.into}`;
    case 'retired': return `part ${e.part} retired`;
    case 'reseeded': return `part ${e.part} re-seeded at vertex ${e.vertex}`;
    default: return `part ${e.part}: ${e.kind}`;
  }
}

/** Part events placed on result frames: the last frame whose sequence index ≤ theirs. */
function placeEvents(result) {
  return (result.part_events || []).map((e) => {
    let f = 0;
    result.frames.forEach((fr, i) => { if (fr.index <= e.frame) f = i; });
    return { f, kind: e.kind, text: `frame ${e.frame}: ${eventText(e)}` };
  });
}

function partsTable(result, sizes, solo) {
  const tbody = $('parts').tBodies[0];
  tbody.replaceChildren();
  result.parts.forEach((part, k) => {
    const tr = tbody.insertRow();
    const swatch = Object.assign(document.createElement('span'), { className: 'swatch' });
    swatch.style.background = partColor(k);
    tr.insertCell().append(swatch);
    for (const text of [k, sizes[k], part.status, part.weight.toFixed(3)]) tr.insertCell().textContent = text;
    tr.className = part.status;
    tr.title = 'click to show this part alone';
    tr.onclick = () => solo(solo.current === k ? 'all' : String(k));
  });
}

function timelineEvents(events, n) {
  const strip = $('timeline-events');
  strip.replaceChildren();
  for (const e of events) {
    const mark = Object.assign(document.createElement('span'), { className: 'mark', title: e.text });
    mark.style.left = `${n > 1 ? (e.f / (n - 1)) * 100 : 50}%`;
    mark.style.background = EVENT_COLORS[e.kind] || '#000';
    mark.onclick = () => setFrame(e.f);
    strip.append(mark);
  }
  const legend = $('event-legend');
  legend.replaceChildren();
  for (const kind of new Set(events.map((e) => e.kind))) {
    const dot = Object.assign(document.createElement('span'), { className: 'dot' });
    dot.style.background = EVENT_COLORS[kind];
    legend.append(dot, ` ${kind} `);
  }
}

async function loadResult(job) {
  const [result, glb] = await Promise.all([
    request(`${jobPath}/result`),
    request(`${jobPath}/skinned.glb`, { as: 'buffer', headers: { Accept: 'model/gltf-binary' } }),
  ]);
  const frames = result.frames;
  const n = frames.length;
  state.frames = n;
  $('result').hidden = false;

  let pos = 0; // the shown position in result frames; fractional while playing
  let speed = 1;
  const fps = captureFps(frames);
  const viewer = new Viewer($('view'), {
    tick(dt) {
      if (!state.playing || !viewer.mesh) return;
      pos += dt * fps * speed;
      if (pos >= n) pos = 0; // the last frame shows for one step, then it starts over
      viewer.setTime(timeAt(pos));
      const f = Math.min(n - 1, Math.floor(pos));
      if (f !== state.frame) showFrame(f);
    },
    rendered() {
      state.renderedFrames++;
      if (!state.loaded && viewer.mesh) {
        state.loaded = true;
        state.firstRenderMs = performance.now();
        document.body.dataset.ready = '1';
      }
    },
  });
  await viewer.load(glb, result.labels);
  const keys = viewer.keyTimes?.length === n ? viewer.keyTimes : frames.map((f) => f.time);
  const timeAt = (p) => {
    const i = Math.min(n - 1, Math.floor(p));
    return i >= n - 1 ? keys[n - 1] : keys[i] + (p - i) * (keys[i + 1] - keys[i]);
  };

  // Points of a frame: one load at a time; the latest frame asked for goes next.
  const cache = new Map(); // result frame → points geometry
  let loading = false;
  let wanted = null;
  let broken = false;
  const drawPoints = (f) => {
    const g = f == null ? null : cache.get(f);
    viewer.showPoints(g);
    state.pointsShown = g ? g.attributes.position.count : 0;
    state.pointsFrame = g ? f : null;
    $('points-count').textContent = state.pointsShown;
  };
  async function loadPoints(f) {
    loading = true;
    const index = frames[f].index;
    try {
      const [xyz, doc] = await Promise.all([
        request(`/v1/sequences/${encodeURIComponent(job.sequence_id)}/frames/${index}`,
          { as: 'buffer', headers: { Accept: 'application/octet-stream' } }),
        request(`${jobPath}/frames/${index}`),
      ]);
      cache.set(f, viewer.makePoints(new Float32Array(xyz), doc.outlier_probability));
      if (cache.size > 300) { // keep memory bounded on long sequences
        const [oldest, g] = cache.entries().next().value;
        if (oldest !== state.pointsFrame) { g.dispose(); cache.delete(oldest); }
      }
    } catch (e) {
      broken = true; // one readable error, not one per frame
      fail(e, `The points of frame ${index} could not be loaded:`);
    }
    loading = false;
    if (wanted != null && !broken) showPoints(wanted);
  }
  function showPoints(f) {
    if (!$('show-points').checked) { wanted = null; return drawPoints(null); }
    wanted = f;
    if (cache.has(f)) { wanted = null; drawPoints(f); } else if (!loading && !broken) loadPoints(f);
  }

  const charts = [
    ['rms', (f) => f.rms],
    ['sigma', (f) => f.sigma],
    ['outlier rate', (f) => f.outlier_rate],
    ['parts in use', (f) => f.parts],
    ['iterations', (f) => f.iterations],
  ].map(([title, get]) => new Chart($('charts'), {
    title, values: frames.map(get), events: placeEvents(result), onPick: (f) => setFrame(f),
  }));
  timelineEvents(placeEvents(result), n);

  function showFrame(f) {
    state.frame = f;
    $('timeline').value = f;
    $('frame-index').textContent = f;
    $('frame-time').textContent = `(${fmt(frames[f].time)} s, sequence frame ${frames[f].index})`;
    for (const c of charts) c.setFrame(f);
    showPoints(f);
  }
  const play = (on) => {
    state.playing = on && n > 1;
    $('play').textContent = state.playing ? 'Pause' : 'Play';
  };
  setFrame = (f) => {
    play(false);
    pos = Math.min(n - 1, Math.max(0, Math.round(Number(f)) || 0));
    viewer.setTime(keys[pos]);
    showFrame(pos);
  };

  // Controls.
  $('timeline').max = Math.max(0, n - 1);
  $('timeline').addEventListener('input', (e) => setFrame(e.target.value));
  $('play').addEventListener('click', () => {
    if (!state.playing && pos >= n - 1) pos = 0;
    play(!state.playing);
  });
  $('speed').addEventListener('change', (e) => { speed = Number(e.target.value); });
  $('show-points').addEventListener('change', () => showPoints(state.frame));
  $('show-deformed').addEventListener('change', (e) => { viewer.mesh.visible = e.target.checked; });
  $('show-reference').addEventListener('change', (e) => { viewer.reference.visible = e.target.checked; });
  $('wireframe').addEventListener('change', (e) => viewer.setWireframe(e.target.checked));

  const sizes = result.parts.map(() => 0);
  for (const k of result.labels) sizes[k]++;
  const select = $('part-solo');
  result.parts.forEach((p, k) => select.add(new Option(`${k} (${sizes[k]} vertices, ${p.status})`, String(k))));
  const solo = (value) => {
    select.value = value;
    solo.current = value === 'all' ? null : Number(value);
    viewer.setSolo(solo.current);
  };
  select.addEventListener('change', () => solo(select.value));
  partsTable(result, sizes, solo);

  setFrame(0);
}

// --- start ------------------------------------------------------------------------------

async function main() {
  const job = await request(jobPath);
  showJob(job);
  if (job.status === 'succeeded') return loadResult(job);
  if (isFinal(job.status)) return;
  let started = false;
  watchJob(job.id, (j) => {
    if (j.status === 'deleted') return showProblem(pageError, { title: 'Deleted', detail: 'the job no longer exists' });
    showJob(j);
    if (j.status === 'succeeded' && !started) {
      started = true;
      loadResult(j).catch((e) => fail(e, 'The result could not be loaded:'));
    }
  });
}

main().catch((e) => fail(e));
