// Talking to the actrec API: JSON helpers, the write token, uploads with progress.

export class ApiError extends Error {
  constructor(status, detail, current) { super(detail); this.status = status; this.current = current; }
}

export function getCookie(name) {
  const m = document.cookie.match(new RegExp('(?:^|; )' + name + '=([^;]*)'));
  return m ? decodeURIComponent(m[1]) : null;
}

export function setToken(token) {
  document.cookie = `actrec_token=${encodeURIComponent(token)}; path=/; SameSite=Strict`;
}

function tokenHeaders() {
  const t = getCookie('actrec_token');
  return t ? { 'X-Actrec-Token': t } : {};
}

async function parse(res) {
  const text = await res.text();
  let body = null;
  try { body = text ? JSON.parse(text) : null; } catch { body = text; }
  if (!res.ok) {
    const detail = body && body.detail ? body.detail : `${res.status} ${res.statusText}`;
    throw new ApiError(res.status, typeof detail === 'string' ? detail : JSON.stringify(detail), body && body.current);
  }
  return body;
}

export async function api(method, path, body, opts = {}) {
  const headers = { ...tokenHeaders(), ...(opts.headers || {}) };
  let payload = body;
  if (body !== undefined && !(body instanceof Blob) && !(body instanceof FormData) && typeof body !== 'string') {
    headers['Content-Type'] = 'application/json';
    payload = JSON.stringify(body);
  }
  const res = await fetch(path, { method, headers, body: payload });
  if (res.status === 401 && !opts.retried) {
    const t = window.prompt('This server needs its access token for changes:');
    if (t) { setToken(t); return api(method, path, body, { ...opts, retried: true }); }
  }
  return parse(res);
}

export const get = (p) => api('GET', p);

// Upload with a progress callback (fetch has no upload progress; XHR does).
export function upload(method, path, body, contentType, onProgress) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open(method, path);
    for (const [k, v] of Object.entries(tokenHeaders())) xhr.setRequestHeader(k, v);
    if (contentType) xhr.setRequestHeader('Content-Type', contentType);
    xhr.upload.onprogress = (e) => { if (e.lengthComputable && onProgress) onProgress(e.loaded / e.total); };
    xhr.onload = () => {
      let data = null;
      try { data = JSON.parse(xhr.responseText); } catch { data = null; }
      if (xhr.status >= 200 && xhr.status < 300) resolve(data);
      else reject(new ApiError(xhr.status, (data && data.detail) || `${xhr.status} ${xhr.statusText}`, data && data.current));
    };
    xhr.onerror = () => reject(new ApiError(0, 'the upload failed: the server could not be reached'));
    xhr.send(body);
  });
}

export function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === 'class') e.className = v;
    else if (k === 'dataset') Object.assign(e.dataset, v);
    else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
    else if (v !== undefined && v !== null && v !== false) e.setAttribute(k, v === true ? '' : v);
  }
  for (const c of children.flat()) if (c !== null && c !== undefined) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return e;
}

export function showMessage(node, text, kind = 'error') {
  node.className = `msg ${kind}`;
  node.textContent = text;
  node.classList.remove('hidden');
}

// One colour per label name, the same as in the Rerun viewer: the server assigns distinct ones to the
// scenario's vocabulary (GET /api/vocabulary/{scenario} -> colors); other names hash into the palette (app/colors.py).
const PALETTE = ['#1f77b4', '#ff7f0e', '#2ca02c', '#d62728', '#9467bd', '#8c564b', '#e377c2', '#7f7f7f', '#bcbd22', '#17becf',
  '#393b79', '#e7ba52', '#637939', '#ad494a', '#7b4173', '#3182bd', '#e6550d', '#31a354', '#843c39', '#a55194'];
const assigned = new Map();
export function setLabelColors(colors) { for (const [k, v] of Object.entries(colors || {})) assigned.set(k, v); }
export function colorFor(name) {
  if (name === 'rejected' || name === '(rejected)') return '#969696'; // a task no model accepted (grey, as in the viewer)
  const known = assigned.get(String(name));
  if (known) return known;
  let h = 0;
  for (const ch of String(name)) h = (h * 131 + ch.codePointAt(0)) >>> 0;
  return PALETTE[h % PALETTE.length];
}

export function fmt(v, digits = 1) {
  if (v === null || v === undefined) return '–';
  if (typeof v === 'number') return Number.isInteger(v) ? String(v) : v.toFixed(digits);
  return String(v);
}
