// The service's HTTP API and its SSE stream (CONTRACT.md "Live service").

// The API's read token, when it needs one: given once as `?token=...` in the page's
// address, kept in sessionStorage (this tab only, gone when it closes) and taken out of
// the address bar (so it is not bookmarked or shared). Sent as `Authorization: Bearer`
// on every request, and to /api/stream as `access_token` (EventSource sends no headers).
const TOKEN_KEY = "busenergy.token";
function takeToken() {
  let token = null;
  try {
    const url = new URL(window.location.href);
    const given = url.searchParams.get("token");
    if (given) {
      sessionStorage.setItem(TOKEN_KEY, given);
      url.searchParams.delete("token");
      window.history.replaceState(window.history.state, "", url.pathname + url.search + url.hash);
    }
    token = sessionStorage.getItem(TOKEN_KEY);
  } catch { /* no storage: no token */ }
  return token;
}
const apiToken = takeToken();
export function token() { return apiToken; }

export async function getJSON(path, { signal } = {}) {
  const headers = { Accept: "application/json" };
  if (apiToken) headers.Authorization = `Bearer ${apiToken}`;
  const res = await fetch(path, { signal, headers });
  if (!res.ok) {
    let detail = `${res.status} ${res.statusText}`;
    try { detail = (await res.json()).detail || detail; } catch { /* not JSON */ }
    const err = new Error(detail);
    err.status = res.status;
    throw err;
  }
  return res.json();
}

// Connection state shown in the app bar and the "connection lost" banner. Every
// LiveStream reports here; the page is "lost" while its stream is down.
const listeners = new Set();
let connState = "connecting";
export function onConnection(fn) { listeners.add(fn); fn(connState); return () => listeners.delete(fn); }
export function setConnection(state) {
  if (state === connState) return;
  connState = state;
  for (const fn of listeners) fn(state);
}
export function connection() { return connState; }

// One EventSource on /api/stream with the given filters. The server sends an `id:` with
// every event and a `retry:`; when the connection drops, the browser's EventSource
// reconnects by itself and sends Last-Event-ID, so the service resumes after the last event
// this page saw. When the browser gives up (readyState CLOSED, e.g. the service answered
// an error while restarting), we open a new EventSource ourselves, passing the last id as
// the `last_event_id` query parameter.
let totalEvents = 0; // shown as body[data-events], for the tests and the curious

export class LiveStream {
  constructor(params, handlers) {
    this.params = params;
    this.handlers = handlers;
    this.lastId = null;
    this.closed = false;
    this.retryTimer = null;
    this.events = 0;
    this.reconnects = 0;
    this.open();
  }

  url() {
    const q = new URLSearchParams();
    for (const [k, v] of Object.entries(this.params)) if (v !== undefined && v !== null) q.set(k, v);
    if (this.lastId !== null) q.set("last_event_id", this.lastId);
    if (apiToken) q.set("access_token", apiToken);
    return `/api/stream?${q}`;
  }

  open() {
    if (this.closed) return;
    const es = new EventSource(this.url());
    this.es = es;
    es.onopen = () => setConnection("live");
    es.onerror = () => {
      if (this.closed) return;
      setConnection("lost");
      if (es.readyState === EventSource.CLOSED) {
        this.reconnects += 1;
        clearTimeout(this.retryTimer);
        this.retryTimer = setTimeout(() => this.open(), 2000);
      }
    };
    const take = (kind) => (ev) => {
      if (ev.lastEventId) this.lastId = ev.lastEventId;
      this.events += 1;
      totalEvents += 1;
      document.body.dataset.events = String(totalEvents);
      setConnection("live");
      let data;
      try { data = JSON.parse(ev.data); } catch { return; }
      const fn = this.handlers[kind];
      if (fn) fn(data, ev);
    };
    es.addEventListener("prediction", take("prediction"));
    es.addEventListener("trip", take("trip"));
  }

  close() {
    this.closed = true;
    clearTimeout(this.retryTimer);
    if (this.es) this.es.close();
  }
}

// Re-run `fn` every `ms` while the view is shown (errors mark the connection lost).
export function poll(fn, ms) {
  let stopped = false;
  let timer = null;
  const tick = async () => {
    if (stopped) return;
    try { await fn(); } catch (err) {
      if (err && err.name !== "AbortError") setConnection("lost");
    }
    if (!stopped) timer = setTimeout(tick, ms);
  };
  tick();
  return () => { stopped = true; clearTimeout(timer); };
}
