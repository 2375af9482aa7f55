// Polling with backoff: the runs list, the run page and the upload page watch runs this way.
// A transient error (no answer, HTTP 5xx / 408 / 429 / 409) does not stop the polling: the next try
// comes later each time (interval × 2, 4, ... up to maxDelayMs) and the page shows a notice that says
// so, with a "Try now" button; the notice goes away at the next success. Other errors (401, 403, 404,
// 422...) stop the polling and are reported once.

import { el } from './dom.js';
import { describeError, warnBox, errorBox } from './notices.js';
import { duration } from './times.js';

/** True for errors worth retrying. */
export function isTransient(err) {
  const s = err && err.status;
  return s === 0 || s === 408 || s === 409 || s === 429 || (s >= 500 && s < 600);
}

export class Poller {
  /**
   * @param {() => Promise<boolean>} step one poll; resolves true to keep polling, false when done
   * @param {object} [o]
   * @param {number} [o.intervalMs=1000] delay between successful polls
   * @param {number} [o.maxDelayMs=30000] longest delay after repeated errors
   * @param {import('./notices.js').Notices} [o.notices] where to show "lost contact" notices
   * @param {string} [o.what] what is being watched, for the notice ("the analysis of run #12")
   * @param {(err: Error) => void} [o.onFatal] called once with a non-transient error (polling stops)
   */
  constructor(step, o = {}) {
    Object.assign(this, { intervalMs: 1000, maxDelayMs: 30_000, notices: null, what: 'the service', onFatal: null }, o);
    this.step = step;
    this.failures = 0;
    this.timer = null;
    this.stopped = true;
    this.key = `poll-${Math.random().toString(36).slice(2)}`;
  }

  /** Start polling after `delayMs` (now by default; also restarts after stop()). */
  start(delayMs = 0) {
    this.stopped = false;
    this.failures = 0;
    this.schedule(delayMs);
    return this;
  }

  stop() {
    this.stopped = true;
    clearTimeout(this.timer);
    this.timer = null;
  }

  /** Delay before the next try after `failures` consecutive errors. */
  delayMs() {
    if (!this.failures) return this.intervalMs;
    return Math.min(this.maxDelayMs, this.intervalMs * 2 ** this.failures);
  }

  schedule(ms) {
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.tick(), ms);
  }

  async tick() {
    if (this.stopped) return;
    let more;
    try {
      more = await this.step();
    } catch (err) {
      if (this.stopped) return;
      if (!isTransient(err)) {
        this.stop();
        if (this.notices) {
          const d = describeError(err);
          this.notices.show(this.key, errorBox(`Stopped following ${this.what}: ${d.title}`, err.message, d.advice));
        }
        if (this.onFatal) this.onFatal(err);
        return;
      }
      this.failures += 1;
      const wait = this.delayMs();
      if (this.notices) this.notices.show(this.key, this.retryNotice(err, wait));
      this.schedule(wait);
      return;
    }
    if (this.stopped) return;
    if (this.failures && this.notices) this.notices.clear(this.key);
    this.failures = 0;
    if (more) this.schedule(this.intervalMs);
    else this.stop();
  }

  retryNotice(err, waitMs) {
    const now = el('button', { type: 'button', class: 'retry-now' }, 'Try now');
    now.addEventListener('click', () => this.schedule(0));
    const d = describeError(err);
    return warnBox(`Lost contact with ${this.what}: ${d.title}`, err.message,
      `Trying again in ${duration(waitMs / 1000)} (attempt ${this.failures + 1}); the page keeps what it showed so far.`,
      [now]);
  }
}
