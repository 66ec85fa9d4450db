import { api, get, upload, el, showMessage, setToken, getCookie } from '/static/api.js';

const $ = (id) => document.getElementById(id);

async function loadSequences() {
  const seqs = await get('/api/sequences');
  const body = $('sequences').querySelector('tbody');
  body.replaceChildren(...seqs.map((s) => el('tr', { dataset: { sequence: s.id } },
    el('td', {}, el('a', { href: `/label/${encodeURIComponent(s.id)}` }, s.id)),
    el('td', {}, s.scenario), el('td', { class: 'num' }, s.frame_count), el('td', { class: 'num' }, +s.fps.toFixed(3)),
    el('td', {}, s.cameras.map((c) => c.id).join(', ')), el('td', { class: 'num' }, s.labels), el('td', { class: 'num' }, s.revision),
    el('td', {}, el('a', { class: 'button', href: `/label/${encodeURIComponent(s.id)}` }, 'label / run')))));
  $('no-sequences').classList.toggle('hidden', seqs.length > 0);
}

async function loadModels() {
  const models = await get('/api/models');
  const body = $('models').querySelector('tbody');
  body.replaceChildren(...models.map((m) => el('tr', {},
    el('td', {}, m.name), el('td', {}, m.scenario || '?'),
    el('td', {}, (m.trained_on || []).join(', ') || el('span', { class: 'muted' }, m.source || '')),
    el('td', {}, Object.entries(m.default_params || {}).map(([k, v]) => `${k}=${v}`).join(' ') || el('span', { class: 'muted' }, m.unavailable || '')),
    el('td', {}, el('a', { class: 'button', href: `/api/models/${encodeURIComponent(m.name)}/file` }, 'download')))));
}

$('zip-form').addEventListener('submit', async (e) => {
  e.preventDefault();
  const file = $('zip-file').files[0];
  if (!file) return;
  const bar = $('zip-progress');
  bar.classList.remove('hidden'); bar.value = 0;
  $('zip-msg').classList.add('hidden');
  try {
    const q = new URLSearchParams({ filename: file.name, replace: $('zip-replace').checked });
    const res = await upload('POST', `/api/sequences?${q}`, file, 'application/zip', (f) => { bar.value = f; });
    showMessage($('zip-msg'), `Accepted ${res.sequence.id}: ${res.sequence.frame_count} frames, ${res.sequence.cameras.length} cameras; ${res.annotations}.`, 'ok');
    $('zip-msg').append(' ', el('a', { href: `/label/${encodeURIComponent(res.sequence.id)}`, id: 'open-uploaded' }, 'open it'));
    await loadSequences();
  } catch (err) {
    showMessage($('zip-msg'), `Upload refused: ${err.message}`);
  } finally { bar.classList.add('hidden'); }
});

let camCount = 0;
function addCamera() {
  camCount += 1;
  const n = camCount;
  const box = el('div', { class: 'upload-cam row', dataset: { cam: n } },
    el('label', { class: 'field' }, 'camera id', el('input', { name: 'id', value: `cam${n}`, required: true, size: 6 })),
    el('label', { class: 'field' }, 'video', el('input', { name: 'video', type: 'file', accept: 'video/*,.avi,.mp4,.mkv,.mov', required: true })),
    ...['fx', 'fy', 'cx', 'cy'].map((k) => el('label', { class: 'field' }, k, el('input', { name: k, type: 'number', step: 'any', required: true }))),
    el('label', { class: 'field' }, 'pan °', el('input', { name: 'pan_deg', type: 'number', step: 'any', value: 0 })),
    el('label', { class: 'field' }, 'tilt °', el('input', { name: 'tilt_deg', type: 'number', step: 'any', value: 0 })),
    el('label', { class: 'field' }, 'R (optional, 3x3 JSON)', el('input', { name: 'R', size: 18 })),
    el('label', { class: 'field' }, 't (optional, JSON)', el('input', { name: 't', size: 10 })),
    el('button', { type: 'button', onclick: () => box.remove() }, 'remove'));
  $('v-cams').append(box);
}
$('v-add-cam').addEventListener('click', addCamera);
addCamera();

function parseJsonField(value, what) {
  if (!value.trim()) return null;
  try { return JSON.parse(value); } catch { throw new Error(`${what} is not valid JSON`); }
}

$('video-form').addEventListener('submit', async (e) => {
  e.preventDefault();
  const bar = $('v-progress');
  $('v-msg').classList.add('hidden');
  try {
    const form = new FormData();
    const cameras = [];
    for (const box of $('v-cams').querySelectorAll('.upload-cam')) {
      const q = (n) => box.querySelector(`[name=${n}]`);
      const cam = { id: q('id').value.trim() };
      for (const k of ['fx', 'fy', 'cx', 'cy', 'pan_deg', 'tilt_deg']) cam[k] = q(k).value === '' ? null : Number(q(k).value);
      const R = parseJsonField(q('R').value, `camera ${cam.id} R`), t = parseJsonField(q('t').value, `camera ${cam.id} t`);
      if (R || t) { cam.R = R; cam.t = t; }
      cameras.push(cam);
      form.append(`video:${cam.id}`, q('video').files[0]);
    }
    const spec = { id: $('v-id').value.trim(), scenario: $('v-scenario').value, fps: Number($('v-fps').value), cameras };
    const sites = parseJsonField($('v-sites').value, 'sites');
    if (sites) spec.sites = sites;
    form.append('sequence', JSON.stringify(spec));
    if ($('v-ann').files[0]) form.append('annotations', $('v-ann').files[0]);
    bar.classList.remove('hidden'); bar.value = 0;
    const res = await upload('POST', '/api/sequences/from-videos', form, null, (f) => { bar.value = f; });
    showMessage($('v-msg'), `Accepted ${res.sequence.id}: ${res.sequence.frame_count} frames, ${res.sequence.cameras.length} cameras; ${res.annotations}.`, 'ok');
    await loadSequences();
  } catch (err) {
    showMessage($('v-msg'), `Upload refused: ${err.message}`);
  } finally { bar.classList.add('hidden'); }
});

$('train-form').addEventListener('submit', async (e) => {
  e.preventDefault();
  const bar = $('t-progress');
  try {
    const body = { name: $('t-name').value.trim(), scenario: $('t-scenario').value };
    if ($('t-camera').value.trim()) body.camera = $('t-camera').value.trim();
    const job = await api('POST', '/api/models/train', body);
    bar.classList.remove('hidden'); bar.removeAttribute('value');
    showMessage($('m-msg'), `Training ${body.name} on ${job.sequences.length} sequences…`, 'warn');
    const es = new EventSource(`/api/jobs/${job.id}/events`);
    es.addEventListener('status', (ev) => {
      const s = JSON.parse(ev.data);
      if (s.status === 'done') { showMessage($('m-msg'), s.message, 'ok'); loadModels(); }
      if (s.status === 'failed') showMessage($('m-msg'), `Training failed: ${s.error}`);
    });
    es.addEventListener('end', () => { es.close(); bar.classList.add('hidden'); });
  } catch (err) { showMessage($('m-msg'), err.message); }
});

$('model-form').addEventListener('submit', async (e) => {
  e.preventDefault();
  try {
    const f = $('m-file').files[0];
    const m = await upload('POST', `/api/models?name=${encodeURIComponent($('m-name').value.trim())}`, f, 'application/json');
    showMessage($('m-msg'), `Model ${m.name} (${m.scenario}) accepted.`, 'ok');
    loadModels();
  } catch (err) { showMessage($('m-msg'), `Model refused: ${err.message}`); }
});

async function init() {
  const health = await get('/api/health');
  if (health.token_required) {
    $('token-box').classList.remove('hidden');
    $('token').value = getCookie('actrec_token') || '';
    $('token-save').addEventListener('click', () => setToken($('token').value));
  }
  await Promise.all([loadSequences(), loadModels()]);
  document.body.dataset.ready = '1';
}
init().catch((err) => { document.body.prepend(el('div', { class: 'msg error' }, err.message)); });
