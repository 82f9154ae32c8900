// The RoboPocket fleet dashboard: the bridge's /dashboard/v1 snapshots drawn as panels.
//
// URL: /dashboard#token=TOKEN (or the login form). Protocol, panels and the test hooks on
// window.robopocketDashboard: docs/dashboard.md.

import { localTime } from './format.js';
import { renderSnapshot } from './panels.js';

const WRONG_TOKEN = 4001;
const WRONG_TOKEN_TEXT = 'The bridge refused the token (4001)';
const BACKOFF_FIRST_S = 1;
const BACKOFF_MAX_S = 10;
const STALE_PERIODS = 3;  // no snapshot for this many periods: the shown data is marked stale

const state = {
  token: '',
  ws: null,
  open: false,          // the socket of this session is open
  authorized: false,    // a snapshot arrived in this session: the bridge took the token
  snapshots: 0,
  last: null,
  lastAtMs: 0,          // performance.now() when the last snapshot arrived
  error: null,
  reconnects: 0,
  backoffS: BACKOFF_FIRST_S,
  retryTimer: null,
  malformedKinds: new Set(),
};

const $ = (id) => document.getElementById(id);

function setText(id, value) {
  const node = $(id);
  if (node.textContent !== value) node.textContent = value;
}

/** The red line under the bar; an empty text hides it. */
function showError(message) {
  setText('dash-error', message);
  $('dash-error').hidden = !message;
}

// ---- login ------------------------------------------------------------------------------

function tokenFromHash() {
  return new URLSearchParams(window.location.hash.slice(1)).get('token') ?? '';
}

/** The login form alone (no token yet, or the last one was refused). */
function showLogin() {
  $('login').hidden = false;
  $('dash').hidden = true;
  $('token').value = '';
  $('token').focus();
}

/** Submitting the form puts the token in the fragment and connects with it. */
function onLogin(event) {
  event.preventDefault();
  const token = $('token').value;
  if (!token) return;
  start(token);
  window.location.hash = `token=${encodeURIComponent(token)}`;
}

/** A link with another token opened in this tab (only the fragment changed). */
function onHashChange() {
  const token = tokenFromHash();
  if (token && token !== state.token) start(token);
}

// ---- connection -------------------------------------------------------------------------

function socketUrl() {
  const scheme = window.location.protocol === 'https:' ? 'wss' : 'ws';
  return `${scheme}://${window.location.host}/dashboard/v1`;
}

/** Begin with `token`: drop any session and reconnect plan, then connect. */
function start(token) {
  state.token = token;
  state.error = null;
  state.backoffS = BACKOFF_FIRST_S;
  window.clearInterval(state.retryTimer);
  state.retryTimer = null;
  showError('');
  $('login').hidden = true;
  $('dash-bar').hidden = false;
  const old = state.ws;
  state.ws = null;
  old?.close(1000, 'new token');
  connect();
}

function connect() {
  setText('dash-connection', 'connecting');
  const ws = new WebSocket(socketUrl());
  ws.onopen = () => {
    state.open = true;
    ws.send(JSON.stringify({ token: state.token }));
  };
  ws.onmessage = (event) => { if (ws === state.ws) onMessage(event.data); };
  ws.onclose = (event) => onClose(ws, event.code);
  state.ws = ws;
}

function onClose(ws, code) {
  if (ws !== state.ws) return;
  state.ws = null;
  state.open = false;
  state.authorized = false;
  markStale();
  if (code === WRONG_TOKEN) {
    state.error = WRONG_TOKEN_TEXT;
    showError(WRONG_TOKEN_TEXT);
    setText('dash-connection', `refused (${code})`);
    showLogin();
    return;
  }
  scheduleReconnect(code);
}

/** Reconnect after the backoff (1 s doubling to 10 s), counting the seconds down. */
function scheduleReconnect(code) {
  let left = state.backoffS;
  state.backoffS = Math.min(state.backoffS * 2, BACKOFF_MAX_S);
  console.info(`robopocket dashboard: connection closed (${code}); reconnecting in ${left} s`);
  setText('dash-connection', `reconnecting in ${left} s`);
  state.retryTimer = window.setInterval(() => {
    left -= 1;
    if (left > 0) { setText('dash-connection', `reconnecting in ${left} s`); return; }
    window.clearInterval(state.retryTimer);
    state.retryTimer = null;
    state.reconnects += 1;
    connect();
  }, 1000);
}

// ---- snapshots --------------------------------------------------------------------------

/** Warn once per kind of message the page cannot use; it is ignored. */
function malformed(kind, detail) {
  if (state.malformedKinds.has(kind)) return;
  state.malformedKinds.add(kind);
  console.warn(`robopocket dashboard: ignored a server message (${kind})`, detail ?? '');
}

function onMessage(data) {
  if (typeof data !== 'string') { malformed('binary frame'); return; }
  let message;
  try {
    message = JSON.parse(data);
  } catch (err) {
    malformed('not JSON', err);
    return;
  }
  if (message === null || typeof message !== 'object' || message.type !== 'snapshot') {
    malformed(`type ${message?.type}`, message);
    return;
  }
  onSnapshot(message);
}

/** A snapshot is the whole state: every panel is drawn again from it. */
function onSnapshot(snapshot) {
  state.authorized = true;
  state.backoffS = BACKOFF_FIRST_S;
  state.snapshots += 1;
  state.last = snapshot;
  state.lastAtMs = performance.now();
  setText('dash-connection', 'connected');
  $('dash').hidden = false;
  $('dash').classList.remove('stale');
  $('dash-updated').classList.remove('stale');
  const at = snapshot.server_time_ns ?? Date.now() * 1e6;
  setText('dash-updated', `updated ${localTime(at)}`);
  draw();
}

function draw() {
  if (!state.last || $('dash').hidden) return;
  try {
    renderSnapshot(state.last);
  } catch (err) {
    malformed('unreadable snapshot', err);
  }
}

/** Dim the panels when snapshots stopped coming (a dropped socket or a stalled bridge). */
function markStale() {
  $('dash').classList.add('stale');
  $('dash-updated').classList.add('stale');
}

function watchStaleness() {
  if (!state.last) return;
  const periodS = Number(state.last.period_s) > 0 ? Number(state.last.period_s) : 1;
  if (performance.now() - state.lastAtMs > STALE_PERIODS * periodS * 1000) markStale();
}

// ---- hooks for tests --------------------------------------------------------------------

window.robopocketDashboard = {
  status: () => ({ connected: state.open, authorized: state.authorized,
                   snapshots: state.snapshots, error: state.error,
                   reconnects: state.reconnects }),
  last: () => state.last,
};

// ---- start ------------------------------------------------------------------------------

function main() {
  $('login').addEventListener('submit', onLogin);
  window.addEventListener('hashchange', onHashChange);
  // Charts follow the width of their panels.
  let pending = false;
  window.addEventListener('resize', () => {
    if (pending) return;
    pending = true;
    window.requestAnimationFrame(() => { pending = false; draw(); });
  });
  window.setInterval(watchStaleness, 1000);
  const token = tokenFromHash();
  if (token) start(token);
  else showLogin();
}

main();
