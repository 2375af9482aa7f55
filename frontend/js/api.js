// Fetch wrapper for the TrackScope HTTP API (docs/api.md).
// Session cookie auth; state-changing requests carry X-CSRF-Token (double-submit of the ts_csrf cookie).

export class ApiError extends Error {
  /** @param {number} status @param {string} detail */
  constructor(status, detail) {
    super(detail || `HTTP ${status}`);
    this.status = status;
    this.detail = detail;
  }
}

let csrfToken = null;
let mePromise = null;

function cookie(name) {
  const prefix = `${name}=`;
  for (const part of document.cookie.split(';')) {
    const p = part.trim();
    if (p.startsWith(prefix)) return decodeURIComponent(p.slice(prefix.length));
  }
  return null;
}

/** The CSRF token: the ts_csrf cookie when readable, otherwise the one GET /auth/me returned. */
export function csrf() {
  return cookie('ts_csrf') || csrfToken || '';
}

/** Turn an error body into one human line (FastAPI validation errors are lists). */
export function detailText(body, fallback) {
  if (!body) return fallback;
  const d = body.detail;
  if (typeof d === 'string') return d;
  if (Array.isArray(d)) {
    return d.map((e) => {
      if (typeof e === 'string') return e;
      const loc = Array.isArray(e.loc) ? e.loc.filter((x) => x !== 'body').join('.') : '';
      return loc ? `${loc}: ${e.msg}` : (e.msg || JSON.stringify(e));
    }).join('; ');
  }
  if (d !== undefined) return JSON.stringify(d);
  return fallback;
}

/** Send the browser to the login page, coming back here afterwards. */
export function toLogin() {
  const next = location.pathname + location.search + location.hash;
  location.assign(`/login?next=${encodeURIComponent(next)}`);
}

/**
 * Call the API.
 * @param {string} path e.g. "/api/v1/runs"
 * @param {object} [opts] {method, json, body, params, redirectOn401=true}
 * @returns {Promise<any>} parsed JSON (null for 204)
 */
export async function api(path, opts = {}) {
  const method = (opts.method || 'GET').toUpperCase();
  const headers = { Accept: 'application/json' };
  let body = opts.body;
  if (opts.json !== undefined) {
    headers['Content-Type'] = 'application/json';
    body = JSON.stringify(opts.json);
  }
  if (method !== 'GET' && method !== 'HEAD') headers['X-CSRF-Token'] = csrf();
  const url = withParams(path, opts.params);
  let response;
  try {
    response = await fetch(url, { method, headers, body, credentials: 'same-origin' });
  } catch (err) {
    throw new ApiError(0, `network error: ${err.message}`);
  }
  if (response.status === 401 && opts.redirectOn401 !== false) {
    toLogin();
    throw new ApiError(401, 'not logged in');
  }
  if (!response.ok) {
    let parsed = null;
    try { parsed = await response.json(); } catch { /* not JSON */ }
    throw new ApiError(response.status, detailText(parsed, `${response.status} ${response.statusText}`));
  }
  if (response.status === 204) return null;
  const text = await response.text();
  return text ? JSON.parse(text) : null;
}

/** Append query parameters, skipping null/undefined/NaN. */
export function withParams(path, params) {
  if (!params) return path;
  const q = new URLSearchParams();
  for (const [k, v] of Object.entries(params)) {
    if (v === null || v === undefined || (typeof v === 'number' && !Number.isFinite(v)) || v === '') continue;
    q.set(k, String(v));
  }
  const s = q.toString();
  return s ? `${path}${path.includes('?') ? '&' : '?'}${s}` : path;
}

/** The logged-in user {username, role, csrf_token}; cached for the page's lifetime. */
export function me() {
  if (!mePromise) {
    mePromise = api('/api/v1/auth/me').then((user) => {
      if (user && user.csrf_token) csrfToken = user.csrf_token;
      return user;
    });
  }
  return mePromise;
}

const ROLE_RANK = { viewer: 0, engineer: 1, admin: 2 };

/** True when `user` has at least `role`. */
export function hasRole(user, role) {
  return !!user && (ROLE_RANK[user.role] ?? -1) >= ROLE_RANK[role];
}

export async function login(username, password) {
  const user = await api('/api/v1/auth/login', { method: 'POST', json: { username, password }, redirectOn401: false });
  mePromise = null;
  return user;
}

export async function logout() {
  try {
    await api('/api/v1/auth/logout', { method: 'POST', redirectOn401: false });
  } finally {
    mePromise = null;
  }
}

/**
 * Upload a run log with XMLHttpRequest so that the transfer progress is observable.
 * @param {File} file
 * @param {object|null} metadata spec section 2
 * @param {(loaded:number,total:number)=>void} onProgress
 * @returns {Promise<{status:number, body:any}>} resolves for 2xx, rejects with ApiError otherwise
 */
export function uploadRun(file, metadata, onProgress) {
  return new Promise((resolve, reject) => {
    const form = new FormData();
    form.append('file', file, file.name);
    if (metadata && Object.keys(metadata).length) form.append('metadata', JSON.stringify(metadata));
    const xhr = new XMLHttpRequest();
    xhr.open('POST', '/api/v1/runs');
    xhr.withCredentials = true;
    xhr.setRequestHeader('X-CSRF-Token', csrf());
    xhr.setRequestHeader('Accept', 'application/json');
    xhr.upload.onprogress = (ev) => { if (ev.lengthComputable) onProgress(ev.loaded, ev.total); };
    xhr.onerror = () => reject(new ApiError(0, 'network error during upload'));
    xhr.onload = () => {
      let body = null;
      try { body = xhr.responseText ? JSON.parse(xhr.responseText) : null; } catch { /* not JSON */ }
      if (xhr.status >= 200 && xhr.status < 300) resolve({ status: xhr.status, body });
      else reject(new ApiError(xhr.status, detailText(body, `${xhr.status} ${xhr.statusText}`)));
    };
    xhr.send(form);
  });
}
