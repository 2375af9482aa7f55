// Login page: POST /api/v1/auth/login, then go to ?next= (same-origin paths only).

import { login } from './api.js';
import { byId, replace } from './dom.js';
import { errorBox } from './notices.js';

function safeNext() {
  const next = new URLSearchParams(location.search).get('next');
  if (!next || !next.startsWith('/')) return '/';
  // Resolve it as the browser will: the URL parser drops tabs and newlines and reads "/\t/host", "//host" and
  // "/\\host" as another host. Only a path on this origin is followed.
  let url;
  try {
    url = new URL(next, location.origin);
  } catch (err) {
    return '/';
  }
  if (url.origin !== location.origin || url.pathname.startsWith('/login')) return '/';
  return url.pathname + url.search + url.hash;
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
