// Page frame: top bar (TrackScope, Lines, Runs, Upload, user + role, log out) and page start-up.

import { me, logout, hasRole, ApiError } from './api.js';
import { el } from './dom.js';
import { errorBox } from './notices.js';
import { browserZoneName, browserOffset, offsetLabel } from './times.js';

/**
 * Build the top bar for `user` and mark `active` ("lines" | "runs" | "upload") as the current page.
 * Viewers do not get the Upload link (the upload page itself also refuses them).
 */
export function topBar(user, active) {
  const link = (key, href, label) => el('a', { href, class: key === active ? 'active' : null, id: `nav-${key}` }, label);
  const logoutButton = el('button', { type: 'button', id: 'logout' }, 'Log out');
  logoutButton.addEventListener('click', async () => {
    logoutButton.disabled = true;
    try { await logout(); } catch { /* the session is gone either way */ }
    location.assign('/login');
  });
  return el('header', { class: 'topbar' },
    el('a', { class: 'brand', href: '/' }, 'Track', el('span', {}, 'Scope')),
    el('nav', {},
      link('lines', '/', 'Lines'),
      link('runs', '/runs', 'Runs'),
      hasRole(user, 'engineer') ? link('upload', '/upload', 'Upload') : null),
    el('div', { class: 'spacer' }),
    el('span', { class: 'user', id: 'current-user' },
      el('span', { class: 'name' }, user.username),
      el('span', { class: 'role', id: 'current-role' }, user.role)),
    logoutButton);
}

/**
 * Start a page: fetch the user, insert the top bar, run `render(user, main)`.
 * Failures are shown in the page instead of leaving it blank.
 * @param {string} active
 * @param {(user:object, main:HTMLElement)=>Promise<void>} render
 */
export async function startPage(active, render) {
  const main = document.querySelector('main');
  let user;
  try {
    user = await me();
  } catch (err) {
    if (err instanceof ApiError && err.status === 401) return; // redirected to /login
    main.replaceChildren(errorBox('Could not reach the TrackScope service.', err.message,
      'Check that the service is running and the network is up, then reload the page.'));
    document.body.dataset.ready = '1';
    return;
  }
  document.body.insertBefore(topBar(user, active), document.body.firstChild);
  try {
    await render(user, main);
  } catch (err) {
    console.error(err);
    main.appendChild(errorBox('This page could not be shown completely.', err.message,
      'Reload the page; if the message stays, tell the administrator what it says.'));
  }
  document.body.appendChild(footer());
  document.body.dataset.ready = '1';
}

/** Page footer: which zones the times are in. */
function footer() {
  const zone = browserZoneName();
  return el('footer', { class: 'page-foot', id: 'time-zones' },
    'Times: a run\'s recording time is shown in the time zone the recording gave (UTC when it gave none); '
    + `upload and analysis times in your browser's zone, ${offsetLabel(browserOffset())}${zone ? ` (${zone})` : ''}.`);
}
