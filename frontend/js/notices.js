// Messages on the page: what happened and what to do. Server text always goes in as text (dom.el).
//
//   errorBox(title, detail, advice)   a red box (role=alert): title, the server's message verbatim, advice
//   infoBox(title, detail, advice)    the same in blue (role=status)
//   new Notices(node)                 keyed notices that replace themselves (e.g. "lost contact, retrying")
//   describeError(err)                a failed request as {title, advice} by HTTP status

import { el, replace } from './dom.js';

function box(kind, role, title, detail, advice, actions) {
  return el('div', { class: `message ${kind}`, role },
    title ? el('strong', {}, title) : null,
    detail ? el('div', { class: 'detail' }, detail) : null,
    advice ? el('div', { class: 'advice' }, advice) : null,
    actions && actions.length ? el('div', { class: 'message-actions' }, actions) : null);
}

/** Error banner: the detail (server message) is shown verbatim as text; `advice` says what to do. */
export function errorBox(title, detail, advice, actions) {
  return box('error', 'alert', title, detail, advice, actions);
}

/** Information banner (role=status, read out politely). */
export function infoBox(title, detail, advice, actions) {
  return box('info', 'status', title, detail, advice, actions);
}

/** Warning banner: something failed but the page still works. */
export function warnBox(title, detail, advice, actions) {
  return box('warn', 'status', title, detail, advice, actions);
}

/**
 * What a failed API call means for the reader, by status (ApiError from api.js).
 * @returns {{title: string, advice: string, transient: boolean}}
 */
export function describeError(err) {
  const s = err && err.status;
  if (s === 0) return { title: 'No answer from the TrackScope service.', advice: 'Check the network connection; the page tries again by itself.', transient: true };
  if (s === 401) return { title: 'You are no longer logged in.', advice: 'Log in again.', transient: false };
  if (s === 403) return { title: 'Not allowed.', advice: 'Your role does not allow this; ask an engineer or an administrator.', transient: false };
  if (s === 404) return { title: 'Not found.', advice: 'It may have been removed; go back to the list.', transient: false };
  if (s === 409) return { title: 'Not ready.', advice: 'The results are not available yet; wait for the analysis to finish.', transient: true };
  if (s === 408 || s === 429 || (s >= 500 && s < 600)) return { title: `The service had a problem (HTTP ${s}).`, advice: 'The page tries again by itself; if this stays, ask the administrator to look at the service log.', transient: true };
  if (s >= 400 && s < 500) return { title: `The request was refused (HTTP ${s}).`, advice: 'Correct the input named in the message and try again.', transient: false };
  return { title: 'Something went wrong.', advice: 'Reload the page; if this stays, ask the administrator.', transient: false };
}

/** A box for a failed request: `what` says what could not be done ("Could not load the runs."). */
export function requestErrorBox(what, err) {
  const d = describeError(err);
  return errorBox(what, err && err.message ? err.message : d.title, d.advice);
}

/** Keyed notices in one container: show(key, node) replaces the notice of that key; clear(key) removes it. */
export class Notices {
  /** @param {HTMLElement} [node] container (created when absent; insert `this.node` into the page) */
  constructor(node) {
    this.node = node || el('div', { class: 'notices' });
    this.byKey = new Map();
  }

  show(key, notice) {
    const old = this.byKey.get(key);
    if (old) old.replaceWith(notice);
    else this.node.appendChild(notice);
    this.byKey.set(key, notice);
    return notice;
  }

  clear(key) {
    const old = this.byKey.get(key);
    if (old) old.remove();
    this.byKey.delete(key);
  }

  clearAll() {
    replace(this.node);
    this.byKey.clear();
  }
}
