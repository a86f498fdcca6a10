// The WebSocket session at /ws: connects (with the page's `?token=`), reconnects with exponential
// backoff, shows the connection in #status (and `<body data-status>`), checks every server message
// with protocol.js before handing it on, and sends client messages under the server's size and
// rate limits (from `hello.limits`).
//
//   const socket = new Socket({ statusEl, onMessage: (msg) => ..., notify: toasts.show });
//   socket.connect();
//   socket.ready(hello.limits); // once the hello has arrived
//   socket.send(() => P.fork()); // false when it could not go out (a toast says why)
//   socket.send(() => P.preview(q), { quiet: true, reserve: 5 }); // no toast; leaves 5 sends spare

import * as P from './protocol.js';

const token = new URLSearchParams(location.search).get('token');

/** The URL with the page's `?token=` added, when the page has one. */
export function withToken(url) {
  return token ? `${url}${url.includes('?') ? '&' : '?'}token=${encodeURIComponent(token)}` : url;
}

/** The longest wait between two connection attempts. */
const MAX_RETRY_MS = 10000;

export class Socket {
  /**
   * @param {object} o
   * @param {HTMLElement} o.statusEl where the connection state is shown
   * @param {(msg: object) => void} o.onMessage receives every server message that passes protocol.js
   * @param {(code: string, message: string, opts?: object) => void} o.notify shows an error to the operator
   */
  constructor({ statusEl, onMessage, notify }) {
    this.statusEl = statusEl;
    this.onMessage = onMessage;
    this.notify = notify;
    /** The open WebSocket, or null. */
    this.ws = null;
    /** Whether the server's hello has arrived on the open WebSocket. */
    this.connected = false;
    this.retry = 0;
    /** `hello.limits`, once known. */
    this.limits = null;
    this.bucket = { tokens: 60, last: performance.now() };
  }

  url() {
    return withToken(`${location.protocol === 'https:' ? 'wss' : 'ws'}://${location.host}/ws`);
  }

  setStatus(kind, text) {
    this.statusEl.className = `status ${kind}`;
    this.statusEl.textContent = text;
    document.body.dataset.status = kind;
  }

  connect() {
    this.setStatus('connecting', 'connecting');
    let ws;
    try {
      ws = new WebSocket(this.url());
    } catch (e) {
      this.notify('connection', e.message);
      this.scheduleReconnect();
      return;
    }
    this.ws = ws;
    ws.addEventListener('message', (ev) => {
      if (typeof ev.data !== 'string') return;
      let msg;
      try {
        msg = P.parseServer(ev.data);
      } catch (e) {
        console.warn('unreadable server message', e, ev.data.slice(0, 300));
        this.notify('protocol', e.message);
        return;
      }
      try {
        this.onMessage(msg);
      } catch (e) {
        console.error(e);
        this.notify('ui', `${msg.type}: ${e.message}`);
      }
    });
    ws.addEventListener('close', (ev) => {
      if (this.ws !== ws) return;
      this.connected = false;
      this.ws = null;
      this.setStatus('disconnected', ev.code === 1008 || ev.code === 4401 ? `refused (${ev.reason || ev.code})` : 'disconnected');
      this.scheduleReconnect();
    });
    ws.addEventListener('error', () => {
      // "close" follows and schedules the retry.
    });
  }

  scheduleReconnect() {
    const delay = Math.min(MAX_RETRY_MS, 500 * 2 ** this.retry++);
    this.setStatus('disconnected', `disconnected, retrying in ${Math.round(delay / 1000)} s`);
    setTimeout(() => this.connect(), delay);
  }

  /** The server's hello arrived: the session is up, under these limits. */
  ready(limits) {
    this.limits = limits;
    this.connected = true;
    this.retry = 0;
    this.bucket = { tokens: limits.max_messages_per_second * 1.8, last: performance.now() };
    this.setStatus('connected', 'connected');
  }

  /**
   * Sends a client message built by protocol.js (or a function building one); returns whether it
   * went out. `quiet`: no toast when it cannot go out; `reserve`: go out only while this many
   * sends of the rate budget are left over for the operator's own requests (for background
   * requests such as previews).
   */
  send(build, { quiet = false, reserve = 0 } = {}) {
    let text;
    try {
      const msg = typeof build === 'function' ? build() : build;
      text = P.encodeClient(msg, this.limits ? this.limits.max_message_bytes : Infinity);
    } catch (e) {
      this.notify('client', e.message);
      return false;
    }
    if (!this.ws || this.ws.readyState !== WebSocket.OPEN || !this.connected) {
      if (!quiet) this.notify('offline', 'not connected to the server');
      return false;
    }
    // Stay under the server's rate limit (a burst of twice the rate), with a margin.
    const rate = this.limits ? this.limits.max_messages_per_second * 0.9 : 20;
    const now = performance.now();
    const b = this.bucket;
    b.tokens = Math.min(rate * 2, b.tokens + ((now - b.last) / 1000) * rate);
    b.last = now;
    if (b.tokens < 1 + reserve) {
      if (!quiet) this.notify('rate_limited', 'too many requests: slow down a little', { timeout: 3000 });
      return false;
    }
    b.tokens -= 1;
    this.ws.send(text);
    return true;
  }
}
