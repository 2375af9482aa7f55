// Login page: POST /api/v1/auth/login, then go to ?next= (same-origin paths only).

import { login } from './api.js';
import { byId, replace } from './dom.js';
import { errorBox } from './notices.js';

function safeNext() {
  const next = new URLSearchParams(location.search).get('next');
  // Only local absolute paths: no scheme, no protocol-relative "//host", no back-slash tricks.
  if (next && next.startsWith('/') && !next.startsWith('//') && !next.includes('\\') && !next.startsWith('/login')) return next;
  return '/';
}

const form = byId('login-form');
form.addEventListener('submit', async (ev) => {
  ev.preventDefault();
  const button = byId('login-submit');
  button.disabled = true;
  replace(byId('login-error'));
  try {
    await login(byId('username').value.trim(), byId('password').value);
    location.assign(safeNext());
  } catch (err) {
    const msg = err.status === 401 ? 'Wrong user name or password.' : err.message;
    const advice = err.status === 401 ? 'Check both and try again; an administrator can reset a password.'
      : 'Check that the service is running, then try again.';
    replace(byId('login-error'), errorBox('Login failed.', msg, advice));
    button.disabled = false;
  }
});
document.body.dataset.ready = '1';
