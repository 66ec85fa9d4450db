// The labeling page: synchronised camera frames, keyboard-first segment labeling, runs and the Rerun viewer.
import { api, get, el, showMessage, colorFor, setLabelColors, ApiError } from '/static/api.js';

const $ = (id) => document.getElementById(id);
const seqId = decodeURIComponent(location.pathname.split('/').filter(Boolean).pop());
const DRAFT_KEY = `actrec-draft:${seqId}`;
const LAYERS_OF = { tabletop: ['primitive', 'task'], workcell: ['action'] };
const PREFETCH = 12;

const S = {
  seq: null, fps: 15, n: 1, cams: [], frame: 0, shown: -1, playing: false, speed: 1,
  labels: [], revision: 0, savedJson: '[]', undo: [], redo: [], selected: null, pendingStart: null,
  layer: 'primitive', vocab: {}, current: 0, runEvents: [], runId: null, hand: {},
};

// ---------------------------------------------------------------- frames

const frameCache = new Map(); // frame -> Promise<boolean> (all cameras decoded)

function frameUrl(cam, f) { return `/api/sequences/${encodeURIComponent(seqId)}/frames/${encodeURIComponent(cam)}/${f}.jpg`; }

function loadFrame(f) {
  if (frameCache.has(f)) return frameCache.get(f);
  const p = Promise.all(S.cams.filter((c) => c.has_video).map((c) => {
    const img = new Image();
    img.src = frameUrl(c.id, f);
    return img.decode().then(() => true, () => false);
  })).then((oks) => oks.every(Boolean));
  frameCache.set(f, p);
  if (frameCache.size > 400) frameCache.delete(frameCache.keys().next().value);
  return p;
}

let showToken = 0;
async function show(f) {
  f = Math.max(0, Math.min(S.n - 1, Math.round(f)));
  S.frame = f;
  const token = ++showToken;
  updateReadout();
  drawPlayhead();
  await loadFrame(f);
  if (token !== showToken) return; // a newer request won: keep all cameras on one frame
  for (const c of S.cams) {
    const fig = document.querySelector(`figure[data-camera="${CSS.escape(c.id)}"]`);
    if (!fig) continue;
    const img = fig.querySelector('img');
    if (c.has_video) { img.src = frameUrl(c.id, f); }
    img.dataset.frame = f;
    const dot = fig.querySelector('.hand-dot');
    const xy = S.hand[c.id] && S.hand[c.id][f];
    if (xy) { dot.style.left = `${(100 * xy[0]) / c.width}%`; dot.style.top = `${(100 * xy[1]) / c.height}%`; dot.classList.remove('hidden'); }
    else dot.classList.add('hidden');
  }
  S.shown = f;
  document.body.dataset.frame = f;
  for (let k = 1; k <= PREFETCH; k++) if (f + k < S.n) loadFrame(f + k);
}

function updateReadout() {
  $('frame-input').value = S.frame;
  $('time-readout').textContent = `${(S.frame / S.fps).toFixed(3)} s`;
}

// ---------------------------------------------------------------- playback

let playTimer = null;
function play() {
  if (S.playing) return;
  if (S.frame >= S.n - 1) show(0);
  S.playing = true;
  $('b-play').textContent = '⏸';
  let t0 = performance.now(), f0 = S.frame;
  const tick = async () => {
    if (!S.playing) return;
    const target = f0 + Math.floor(((performance.now() - t0) / 1000) * S.fps * S.speed);
    if (target >= S.n) { pause(); return show(S.n - 1); }
    if (target !== S.frame) {
      const ready = await Promise.race([loadFrame(target), new Promise((r) => setTimeout(() => r(false), 250))]);
      if (!ready) { t0 = performance.now(); f0 = S.frame; } // stall rather than drop cameras out of sync
      else await show(target);
    }
    playTimer = setTimeout(tick, Math.max(4, 1000 / (S.fps * S.speed) / 2));
  };
  tick();
}
function pause() {
  S.playing = false;
  clearTimeout(playTimer);
  $('b-play').textContent = '▶';
}
function step(df) { pause(); show(S.frame + df); }

// ---------------------------------------------------------------- labels and undo

function snapshot() { return JSON.stringify(S.labels); }
function change(fn) {
  const before = snapshot();
  fn();
  if (snapshot() === before) { renderTimeline(); return; } // no-op (e.g. relabel to the same label): no undo step
  S.undo.push(before);
  if (S.undo.length > 500) S.undo.shift();
  S.redo = [];
  afterChange();
}
function afterChange() {
  const dirty = snapshot() !== S.savedJson;
  $('save-state').textContent = dirty ? 'unsaved changes' : 'saved';
  document.body.dataset.dirty = dirty ? '1' : '0';
  document.body.dataset.undoDepth = S.undo.length;
  if (dirty) localStorage.setItem(DRAFT_KEY, JSON.stringify({ revision: S.revision, labels: S.labels, at: Date.now() }));
  else localStorage.removeItem(DRAFT_KEY);
  renderTimeline();
}
function undo() { if (!S.undo.length) return; S.redo.push(snapshot()); S.labels = JSON.parse(S.undo.pop()); fixSelection(); afterChange(); }
function redo() { if (!S.redo.length) return; S.undo.push(snapshot()); S.labels = JSON.parse(S.redo.pop()); fixSelection(); afterChange(); }
function fixSelection() { if (S.selected && !S.labels.some((l) => l.id === S.selected)) S.selected = null; }
const isDirty = () => snapshot() !== S.savedJson;

function newId() { return (crypto.randomUUID ? crypto.randomUUID() : `${Date.now()}-${Math.random()}`).replace(/-/g, ''); }
function currentEntry() { const v = S.vocab[S.layer] || []; return v[S.current] || null; }
function selectedLabel() { return S.labels.find((l) => l.id === S.selected) || null; }

function markStart() {
  const sel = selectedLabel();
  if (sel) { change(() => { sel.start_frame = Math.min(S.frame, sel.end_frame); }); return; }
  S.pendingStart = S.frame;
  renderTimeline();
}
function markEnd() {
  const sel = selectedLabel();
  if (sel) { change(() => { sel.end_frame = Math.max(S.frame, sel.start_frame); }); return; }
  const entry = currentEntry();
  if (!entry) { flash(`No label to use on layer ${S.layer}: pick or type one in the palette first.`); return; }
  const start = S.pendingStart === null ? S.frame : S.pendingStart;
  const lab = { id: newId(), layer: S.layer, label: entry.label, start_frame: Math.min(start, S.frame), end_frame: Math.max(start, S.frame) };
  if (S.layer === 'primitive') lab.object = entry.object || entry.label;
  // not selected: the next s / e start the next segment rather than move this one's edges
  S.selected = null;
  S.pendingStart = null;
  change(() => { S.labels.push(lab); });
  document.body.dataset.lastCreated = lab.id;
}
function pickLabel(i) {
  const v = S.vocab[S.layer] || [];
  if (i >= v.length) return;
  S.current = i;
  const sel = selectedLabel();
  if (sel && sel.layer === S.layer) change(() => { sel.label = v[i].label; if (sel.layer === 'primitive') sel.object = v[i].object || sel.object; });
  renderPalette();
}
function removeSelected() {
  const sel = selectedLabel();
  if (!sel) return;
  change(() => { S.labels = S.labels.filter((l) => l.id !== sel.id); });
  S.selected = null;
  renderTimeline();
}
function cycleLayer() {
  const layers = LAYERS_OF[S.seq.scenario];
  S.layer = layers[(layers.indexOf(S.layer) + 1) % layers.length];
  S.current = 0;
  renderPalette();
}

// ---------------------------------------------------------------- saving

function flash(text, kind = 'warn') {
  const b = el('div', { class: `msg ${kind}` }, text);
  $('banner').replaceChildren(b);
  if (kind !== 'error') setTimeout(() => { if (b.parentNode) b.remove(); }, 6000);
}

async function save(force = false) {
  try {
    const res = await api('PUT', `/api/sequences/${encodeURIComponent(seqId)}/annotations`, { revision: S.revision, labels: S.labels });
    S.revision = res.revision;
    S.labels = res.labels.map(stripNulls);
    S.savedJson = snapshot();
    afterChange();
    flash(`Saved revision ${res.revision}.`, 'ok');
    return true;
  } catch (err) {
    if (err instanceof ApiError && err.status === 409 && err.current) {
      const cur = err.current;
      const box = el('div', { class: 'msg error' }, `Not saved: ${err.message} `,
        el('button', { onclick: () => { S.labels = cur.labels.map(stripNulls); S.revision = cur.revision; S.savedJson = snapshot(); S.undo = []; S.redo = []; afterChange(); $('banner').replaceChildren(); } }, 'load theirs (drop mine)'), ' ',
        el('button', { onclick: () => { S.revision = cur.revision; $('banner').replaceChildren(); save(true); } }, 'keep mine (overwrite theirs)'));
      $('banner').replaceChildren(box);
    } else {
      flash(`Not saved: ${err.message}`, 'error');
    }
    return false;
  }
}

async function exportClick(e) {
  if (!isDirty()) return;
  e.preventDefault();
  const href = e.currentTarget.href;
  if (!confirm('The export holds the saved labels, not your unsaved changes. Save first, then export?')) { location.href = href; return; }
  if (await save()) location.href = href;
}

function stripNulls(l) { const o = {}; for (const [k, v] of Object.entries(l)) if (v !== null && v !== undefined) o[k] = v; return o; }

async function importFile(file) {
  const format = file.name.toLowerCase().endsWith('.eaf') ? 'eaf' : 'csv';
  if (isDirty() && !confirm('Importing replaces the labels on the server; your unsaved changes will be lost. Continue?')) return;
  try {
    const text = await file.text();
    const res = await api('POST', `/api/sequences/${encodeURIComponent(seqId)}/annotations/import?format=${format}&revision=${S.revision}`, text, { headers: { 'Content-Type': 'text/plain' } });
    S.revision = res.revision; S.labels = res.labels.map(stripNulls); S.savedJson = snapshot(); S.undo = []; S.redo = [];
    offerUsedLabels();
    renderPalette();
    afterChange();
    flash(`Imported ${res.labels.length} labels (revision ${res.revision}).`, 'ok');
  } catch (err) { flash(`Import refused: ${err.message}`, 'error'); }
}

// ---------------------------------------------------------------- rendering

function renderPalette() {
  const v = S.vocab[S.layer] || [];
  const layerSel = el('select', { id: 'layer-select', onchange: (e) => { S.layer = e.target.value; S.current = 0; renderPalette(); } }, // re-rendered: focus goes back to the page
    LAYERS_OF[S.seq.scenario].map((l) => el('option', { value: l, selected: l === S.layer }, l)));
  const chips = v.map((entry, i) => el('span', { class: `chip${i === S.current ? ' active' : ''}`, dataset: { index: i, name: entryName(entry) }, style: `border-color:${colorFor(entryName(entry))}`, onclick: () => pickLabel(i) },
    i < 10 ? el('b', {}, (i + 1) % 10) : null, entryName(entry)));
  const add = el('input', { id: 'new-label', size: 14, placeholder: S.layer === 'primitive' ? 'new: verb object' : 'new label',
    onkeydown: (e) => {
      if (e.key !== 'Enter') return;
      const txt = e.target.value.trim();
      if (!txt) return;
      const [label, ...rest] = txt.split(/\s+/);
      const entry = S.layer === 'primitive' ? { label, object: rest.join(' ') || label } : { label: txt };
      (S.vocab[S.layer] = S.vocab[S.layer] || []).push(entry);
      S.current = S.vocab[S.layer].length - 1;
      e.target.value = '';
      e.target.blur();
      renderPalette();
    } });
  $('palette').replaceChildren(el('span', {}, 'layer '), layerSel, ...chips, add,
    el('span', { class: 'muted' }, S.vocabSource ? ` suggestions from ${S.vocabSource}` : ''));
}
function offerUsedLabels() { // labels already used are offered in the palette too
  for (const l of S.labels) {
    const list = (S.vocab[l.layer] = S.vocab[l.layer] || []);
    const entry = l.object ? { label: l.label, object: l.object } : { label: l.label };
    if (!list.some((x) => x.label === entry.label && x.object === entry.object)) list.push(entry);
  }
}
function entryName(e) { return e.object && e.object !== e.label ? `${e.label} ${e.object}` : e.label; }
function labName(l) { return l.object ? `${l.label} ${l.object}` : l.label; }

const pct = (f) => `${(100 * f) / S.n}%`;

function lane(name, cls, layerKey) {
  const track = el('div', { class: 'track', dataset: { lane: layerKey } });
  track.addEventListener('pointerdown', (e) => {
    if (e.target !== track) return;
    const r = track.getBoundingClientRect();
    pause();
    show(Math.floor(((e.clientX - r.left) / r.width) * S.n));
    S.selected = null;
    renderTimeline();
  });
  return [el('div', { class: `lane ${cls}` }, el('div', { class: 'lane-name', title: name }, name), track), track];
}

// Rows for overlapping segments: each label goes to the first row where it overlaps nothing (greedy interval packing).
function packRows(items, startOf, endOf) {
  const ends = [];
  const rowOf = new Map();
  for (const it of [...items].sort((a, b) => startOf(a) - startOf(b) || endOf(a) - endOf(b))) {
    let r = ends.findIndex((e) => e < startOf(it));
    if (r < 0) { r = ends.length; ends.push(-1); }
    ends[r] = endOf(it);
    rowOf.set(it, r);
  }
  return [rowOf, Math.max(1, ends.length)];
}

function ruler() {
  const track = el('div', { class: 'track ruler' });
  const seconds = S.n / S.fps;
  const stepS = [1, 2, 5, 10, 15, 30, 60, 120, 300].find((s) => seconds / s <= 24) || 600;
  for (let t = 0; t * S.fps < S.n; t += stepS) {
    const f = Math.round(t * S.fps);
    track.append(el('div', { class: 'tick-mark', style: `left:${pct(f)}` }, `${t} s`));
  }
  track.addEventListener('pointerdown', (e) => {
    const r = track.getBoundingClientRect();
    pause();
    show(Math.floor(((e.clientX - r.left) / r.width) * S.n));
  });
  return el('div', { class: 'lane ruler-lane' }, el('div', { class: 'lane-name' }, `frame 0 … ${S.n - 1}`), track);
}

function renderTimeline() {
  const tl = $('timeline');
  const rows = [ruler()];
  for (const layer of LAYERS_OF[S.seq.scenario]) {
    const [row, track] = lane(`truth · ${layer}`, 'truth', `truth-${layer}`);
    const mine = S.labels.filter((x) => x.layer === layer);
    const [rowOf, nRows] = packRows(mine, (l) => l.start_frame, (l) => l.end_frame);
    row.style.setProperty('--rows', nRows);
    for (const l of mine) { const s = segment(l); s.style.setProperty('--row', rowOf.get(l)); track.append(s); }
    if (layer === S.layer && S.pendingStart !== null) {
      const a = Math.min(S.pendingStart, S.frame), b = Math.max(S.pendingStart, S.frame);
      track.append(el('div', { class: 'pending', style: `left:${pct(a)};width:${pct(b - a + 1)}` }));
    }
    rows.push(row);
  }
  if (S.runId) {
    const layers = [...new Set(S.runEvents.map((e) => e.layer))];
    for (const layer of (layers.length ? layers : LAYERS_OF[S.seq.scenario])) {
      const [row, track] = lane(`run · ${layer}`, 'run', `run-${layer}`);
      const evs = S.runEvents.filter((x) => x.layer === layer);
      const [rowOf, nRows] = packRows(evs, (ev) => (ev.layer === 'primitive' ? ev.frame : ev.start_frame), (ev) => (ev.layer === 'primitive' ? ev.frame : ev.end_frame));
      if (layer !== 'primitive') row.style.setProperty('--rows', nRows);
      for (const ev of evs) {
        const name = ev.label === null || ev.label === undefined ? '(rejected)' : labName(ev);
        if (ev.layer === 'primitive') {
          track.append(el('div', { class: 'tick', title: `${name} @ ${ev.frame}`, style: `left:${pct(ev.frame)};background:${colorFor(name)}` }),
            el('div', { class: 'tick-label', style: `left:${pct(ev.frame)}` }, name));
        } else {
          track.append(el('div', { class: 'seg run-seg', title: `${name} ${ev.start_frame}–${ev.end_frame}`, style: `left:${pct(ev.start_frame)};width:${pct(ev.end_frame - ev.start_frame + 1)};background:${colorFor(name)};--row:${rowOf.get(ev)}` }, name));
        }
      }
      rows.push(row);
    }
  }
  const head = $('playhead');
  tl.replaceChildren(...rows, head);
  drawPlayhead();
}

function segment(l) {
  const name = labName(l);
  const seg = el('div', { class: `seg${l.id === S.selected ? ' selected' : ''}`, dataset: { id: l.id, start: l.start_frame, end: l.end_frame, label: name },
    title: `${name}: ${l.start_frame}–${l.end_frame}`, style: `left:${pct(l.start_frame)};width:${pct(l.end_frame - l.start_frame + 1)};background:${colorFor(name)}` },
  el('div', { class: 'h l', dataset: { edge: 'start' } }), name, el('div', { class: 'h r', dataset: { edge: 'end' } }));
  seg.addEventListener('pointerdown', (e) => {
    e.stopPropagation();
    const edge = e.target.dataset.edge;
    S.selected = l.id;
    S.layer = l.layer;
    if (!edge) { pause(); renderPalette(); renderTimeline(); show(l.start_frame); return; }
    // drag an edge: live preview, one undo step on release
    const track = seg.parentElement;
    const r = track.getBoundingClientRect();
    const before = snapshot();
    seg.classList.add('selected');
    seg.setPointerCapture(e.pointerId);
    const move = (m) => {
      const f = Math.max(0, Math.min(S.n - 1, Math.floor(((m.clientX - r.left) / r.width) * S.n)));
      if (edge === 'start') l.start_frame = Math.min(f, l.end_frame); else l.end_frame = Math.max(f, l.start_frame);
      seg.style.left = pct(l.start_frame); seg.style.width = pct(l.end_frame - l.start_frame + 1);
      seg.dataset.start = l.start_frame; seg.dataset.end = l.end_frame;
      show(edge === 'start' ? l.start_frame : l.end_frame);
    };
    const up = () => {
      seg.removeEventListener('pointermove', move);
      seg.removeEventListener('pointerup', up);
      if (snapshot() !== before) { S.undo.push(before); S.redo = []; }
      afterChange();
    };
    seg.addEventListener('pointermove', move);
    seg.addEventListener('pointerup', up);
  });
  return seg;
}

function drawPlayhead() {
  const track = document.querySelector('#timeline .track');
  const head = $('playhead');
  head.style.height = `${$('timeline').getBoundingClientRect().height}px`;
  if (!track) return;
  const tl = $('timeline').getBoundingClientRect();
  const r = track.getBoundingClientRect();
  head.style.left = `${r.left - tl.left + ((S.frame + 0.5) / S.n) * r.width}px`;
}

// ---------------------------------------------------------------- keyboard

document.addEventListener('keydown', (e) => {
  const tag = (e.target.tagName || '').toLowerCase();
  if (['input', 'select', 'textarea'].includes(tag) && !(e.ctrlKey && e.key.toLowerCase() === 's')) return;
  const ctrl = e.ctrlKey || e.metaKey;
  const k = e.key;
  let handled = true;
  if (k === ' ') { S.playing ? pause() : play(); }
  else if (k === 'ArrowLeft') step(e.shiftKey ? -Math.round(S.fps) : -1);
  else if (k === 'ArrowRight') step(e.shiftKey ? Math.round(S.fps) : 1);
  else if (k === 'Home') step(-S.n);
  else if (k === 'End') step(S.n);
  else if (ctrl && k.toLowerCase() === 'z') { e.shiftKey ? redo() : undo(); }
  else if (ctrl && k.toLowerCase() === 'y') redo();
  else if (ctrl && k.toLowerCase() === 's') save();
  else if (ctrl) handled = false;
  else if (k === 's') markStart();
  else if (k === 'e') markEnd();
  else if (k === 'l') cycleLayer();
  else if (/^[0-9]$/.test(k)) pickLabel((Number(k) + 9) % 10);
  else if (k === 'Delete' || k === 'Backspace') removeSelected();
  else if (k === 'Escape') { S.selected = null; S.pendingStart = null; renderTimeline(); }
  else handled = false;
  if (handled) e.preventDefault();
});

window.addEventListener('beforeunload', (e) => {
  if (isDirty()) { e.preventDefault(); e.returnValue = ''; }
});
window.addEventListener('resize', drawPlayhead);

// ---------------------------------------------------------------- runs and the viewer

let models = [];
async function loadModels() {
  models = (await get(`/api/models?scenario=${S.seq.scenario}`)).filter((m) => !m.unavailable);
  $('run-model').replaceChildren(...models.map((m) => el('option', { value: m.name }, m.name)));
  $('run-start').disabled = models.length === 0;
  if (!models.length) $('run-status').textContent = `no ${S.seq.scenario} model yet: train one on the start page`;
  renderParams();
}
function renderParams() {
  const m = models.find((x) => x.name === $('run-model').value);
  const params = (m && m.default_params) || {};
  // the view the model was trained from is the natural first choice (Li et al. train on one camera)
  if (m && m.camera && S.cams.some((c) => c.id === m.camera) && !$('run-camera').dataset.touched) $('run-camera').value = m.camera;
  $('run-params-count').textContent = Object.keys(params).length;
  $('run-params').replaceChildren(...Object.entries(params).map(([k, v]) => typeof v === 'boolean'
    ? el('label', { class: 'field' }, k, el('input', { type: 'checkbox', name: k, checked: v, dataset: { kind: 'bool' } }))
    : el('label', { class: 'field' }, k, el('input', { type: typeof v === 'number' ? 'number' : 'text', step: 'any', name: k, size: Array.isArray(v) ? 16 : undefined,
      value: Array.isArray(v) || (v && typeof v === 'object') ? JSON.stringify(v) : v, dataset: { kind: Array.isArray(v) || (v && typeof v === 'object') ? 'json' : typeof v } }))));
}
$('run-model').addEventListener('change', (e) => { renderParams(); e.target.blur(); });
$('run-camera').addEventListener('change', (e) => { e.target.dataset.touched = '1'; e.target.blur(); });

async function loadRuns() {
  const runs = await get(`/api/runs?sequence=${encodeURIComponent(seqId)}`);
  $('runs').querySelector('tbody').replaceChildren(...runs.map((r) => el('tr', { dataset: { run: r.id } },
    el('td', {}, r.id), el('td', {}, r.model), el('td', {}, r.camera || '–'),
    el('td', {}, Object.entries(r.params || {}).map(([k, v]) => `${k}=${v}`).join(' ')),
    el('td', {}, r.status + (r.error ? `: ${r.error}` : '')),
    el('td', {},
      r.status === 'done' ? el('button', { onclick: () => showRun(r) }, 'lanes + viewer') : null, ' ',
      r.status === 'done' ? el('a', { class: 'button', href: r.rrd_url }, '.rrd') : null, ' ',
      r.status === 'done' ? el('a', { class: 'button', href: `/api/runs/${r.id}/result` }, 'result') : null))));
}

async function showRun(r) {
  const res = await get(`/api/runs/${r.id}/result`);
  S.runId = r.id; S.runEvents = res.events;
  renderTimeline();
  const fresh = await get(`/api/runs/${r.id}`);
  openViewer(fresh);
}

function openViewer(run) {
  if (!run.viewer_url) { $('viewer-box').classList.add('hidden'); return; }
  $('viewer-box').classList.remove('hidden');
  $('viewer-run').textContent = `${run.id}${run.live ? ' (live)' : ''}`;
  $('viewer-open').href = run.viewer_url;
  const frame = $('viewer-frame');
  if (frame.src !== run.viewer_url) frame.src = run.viewer_url;
}

$('run-form').addEventListener('submit', async (e) => {
  e.preventDefault();
  const params = {};
  for (const inp of $('run-params').querySelectorAll('input')) {
    const kind = inp.dataset.kind;
    try {
      params[inp.name] = kind === 'bool' ? inp.checked : kind === 'number' ? Number(inp.value) : kind === 'json' ? JSON.parse(inp.value) : inp.value;
    } catch { showMessage($('run-msg'), `Parameter ${inp.name}: ${inp.value} is not valid JSON`); return; }
  }
  const body = { sequence: seqId, model: $('run-model').value, params };
  if (S.seq.scenario === 'tabletop') body.camera = $('run-camera').value;
  $('run-msg').classList.add('hidden');
  try {
    const run = await api('POST', '/api/runs', body);
    S.runId = run.id; S.runEvents = [];
    renderTimeline();
    openViewer(run);
    follow(run);
  } catch (err) { showMessage($('run-msg'), `Run refused: ${err.message}`); }
});

function follow(run) {
  const bar = $('run-progress');
  bar.classList.remove('hidden'); bar.value = 0;
  $('run-cancel').classList.remove('hidden');
  $('run-cancel').onclick = () => api('POST', `/api/runs/${run.id}/cancel`).catch(() => {});
  document.body.dataset.run = run.id;
  document.body.dataset.runStatus = 'running';
  const es = new EventSource(`/api/runs/${run.id}/events`);
  es.addEventListener('progress', (ev) => {
    const p = JSON.parse(ev.data);
    bar.value = p.progress;
    $('run-status').textContent = p.message || `frame ${p.frame} of ${p.total}`;
  });
  es.addEventListener('event', (ev) => { S.runEvents.push(JSON.parse(ev.data)); renderTimeline(); });
  es.addEventListener('status', (ev) => {
    const s = JSON.parse(ev.data);
    $('run-status').textContent = `${s.status}: ${s.message || ''}`;
    if (s.status === 'failed') showMessage($('run-msg'), `Run failed: ${s.error}`);
  });
  es.addEventListener('end', async (ev) => {
    es.close();
    const { status } = JSON.parse(ev.data);
    bar.classList.add('hidden');
    $('run-cancel').classList.add('hidden');
    document.body.dataset.runStatus = status;
    if (status === 'done') { const res = await get(`/api/runs/${run.id}/result`); S.runEvents = res.events; renderTimeline(); }
    loadRuns();
  });
}

// ---------------------------------------------------------------- start

async function init() {
  S.seq = await get(`/api/sequences/${encodeURIComponent(seqId)}`);
  S.fps = S.seq.fps; S.n = S.seq.frame_count; S.cams = S.seq.cameras;
  S.layer = LAYERS_OF[S.seq.scenario][0];
  document.title = `actrec — ${seqId}`;
  $('seq-title').textContent = seqId;
  $('seq-info').textContent = `${S.seq.scenario} · ${S.n} frames at ${+S.fps.toFixed(3)} fps · ${S.cams.length} cameras`;
  $('frame-total').textContent = S.n - 1;
  $('frame-input').max = S.n - 1;
  $('export-csv').href = `/api/sequences/${encodeURIComponent(seqId)}/annotations.csv`;
  $('export-eaf').href = `/api/sequences/${encodeURIComponent(seqId)}/annotations.eaf`;
  $('videos').replaceChildren(...S.cams.map((c) => el('figure', { dataset: { camera: c.id }, style: `--aspect:${c.width}/${c.height}` },
    el('img', { alt: `camera ${c.id}`, width: c.width, height: c.height }), el('div', { class: 'hand-dot hidden' }), el('figcaption', {}, c.id))));
  $('run-camera').replaceChildren(...S.cams.map((c) => el('option', { value: c.id }, c.id)));
  $('run-camera-field').classList.toggle('hidden', S.seq.scenario !== 'tabletop');

  const [ann, vocab, obs] = await Promise.all([
    get(`/api/sequences/${encodeURIComponent(seqId)}/annotations`),
    get(`/api/vocabulary/${S.seq.scenario}`),
    get(`/api/sequences/${encodeURIComponent(seqId)}/observations`).catch(() => ({ hand: {} })),
  ]);
  S.hand = obs.hand || {};
  S.revision = ann.revision;
  S.labels = ann.labels.map(stripNulls);
  S.savedJson = snapshot();
  S.vocab = vocab.layers || {};
  S.vocabSource = vocab.source;
  setLabelColors(vocab.colors);
  offerUsedLabels();
  const draft = JSON.parse(localStorage.getItem(DRAFT_KEY) || 'null');
  if (draft && JSON.stringify(draft.labels) !== S.savedJson) {
    const when = new Date(draft.at).toLocaleString();
    $('banner').replaceChildren(el('div', { class: 'msg warn', id: 'draft-banner' }, `Unsaved changes from ${when} (based on revision ${draft.revision}) were kept in this browser. `,
      el('button', { onclick: () => { S.undo.push(snapshot()); S.labels = draft.labels; if (draft.revision !== S.revision) flash(`The draft was based on revision ${draft.revision}; the server has ${S.revision}. Saving will replace it.`); afterChange(); $('draft-banner').remove(); } }, 'restore them'), ' ',
      el('button', { onclick: () => { localStorage.removeItem(DRAFT_KEY); $('draft-banner').remove(); } }, 'discard')));
  }
  $('b-play').onclick = () => (S.playing ? pause() : play());
  $('b-back').onclick = () => step(-1); $('b-fwd').onclick = () => step(1);
  $('b-back-s').onclick = () => step(-Math.round(S.fps)); $('b-fwd-s').onclick = () => step(Math.round(S.fps));
  $('b-start').onclick = () => step(-S.n); $('b-end').onclick = () => step(S.n);
  $('speed').onchange = (e) => { const was = S.playing; pause(); S.speed = Number(e.target.value); e.target.blur(); if (was) play(); };
  $('frame-input').onchange = (e) => { pause(); show(Number(e.target.value)); };
  $('frame-input').onkeydown = (e) => { if (e.key === 'Enter' || e.key === 'Escape') e.target.blur(); };
  for (const id of ['export-csv', 'export-eaf']) $(id).addEventListener('click', exportClick);
  $('save').onclick = () => save();
  $('import-file').onchange = (e) => { if (e.target.files[0]) importFile(e.target.files[0]); e.target.value = ''; };
  renderPalette();
  renderTimeline();
  afterChange();
  await show(0);
  await Promise.all([loadModels(), loadRuns()]);
  document.body.dataset.ready = '1';
}

init().catch((err) => { $('banner').replaceChildren(el('div', { class: 'msg error' }, `Cannot open ${seqId}: ${err.message}`)); });
