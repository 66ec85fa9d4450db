import { api, get, el, showMessage, fmt } from '/static/api.js';

const $ = (id) => document.getElementById(id);

function selected() { return [...document.querySelectorAll('#run-table input:checked')].map((i) => i.value); }

function updateLinks() {
  const q = new URLSearchParams({ runs: selected().join(',') });
  $('dl-csv').href = `/api/evaluation.csv?${q}`;
  $('dl-json').href = `/api/evaluation.json?${q}`;
}

function renderTable(t) {
  const paperCol = t.columns.map((c) => c.includes('paper'));
  return el('section', { class: 'card', dataset: { table: t.id } }, el('h2', {}, t.title),
    el('table', {}, el('thead', {}, el('tr', {}, t.columns.map((c, i) => el('th', { class: i ? 'num' : '' }, c)))),
      el('tbody', {}, t.rows.map((r) => el('tr', {}, r.map((v, i) => el('td', { class: `${i ? 'num' : ''}${paperCol[i] ? ' paper' : ''}` }, fmt(v))))))));
}

async function evaluate() {
  $('msg').classList.add('hidden');
  try {
    const doc = await api('POST', '/api/evaluation', { runs: selected() });
    $('tables').replaceChildren(...doc.tables.map(renderTable));
    $('text').textContent = doc.text;
    $('text-card').classList.remove('hidden');
    if (doc.skipped.length) showMessage($('msg'), `Not scored: ${doc.skipped.map((s) => `${s.run} (${s.why})`).join('; ')}`, 'warn');
    document.body.dataset.evaluated = '1';
  } catch (err) { showMessage($('msg'), err.message); }
}

async function init() {
  const runs = (await get('/api/runs')).filter((r) => r.status === 'done');
  const seen = new Set();
  $('run-table').querySelector('tbody').replaceChildren(...runs.map((r) => {
    const key = `${r.sequence}|${r.camera}|${r.model}`;
    const latest = !seen.has(key);
    seen.add(key);
    return el('tr', {}, el('td', {}, el('input', { type: 'checkbox', value: r.id, checked: latest, onchange: updateLinks })),
      el('td', {}, r.id), el('td', {}, el('a', { href: `/label/${encodeURIComponent(r.sequence)}` }, r.sequence)), el('td', {}, r.camera || '–'), el('td', {}, r.model),
      el('td', {}, Object.entries(r.params || {}).map(([k, v]) => `${k}=${v}`).join(' ')));
  }));
  if (!runs.length) showMessage($('msg'), 'No finished runs yet: start one from a sequence\'s page.', 'warn');
  updateLinks();
  $('evaluate').onclick = evaluate;
  if (runs.length) await evaluate();
  document.body.dataset.ready = '1';
}
init().catch((err) => showMessage($('msg'), err.message));
