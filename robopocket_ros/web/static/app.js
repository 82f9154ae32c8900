// The RoboPocket web phone: protocol v1 (docs/phone-protocol.md) from a browser.
//
// URL: /?device=NAME&user=U&task=T[&pose=synthetic][&images_hz=10][&poses_hz=60]
//      [&width=640&height=480]#token=TOKEN
// Test and bench hooks on window.robopocket (docs/web-phone.md).

import { decode, encode } from './msgpack.js';
import {
  OUTCOMES, buildEpisode, buildFrame, buildHello, buildIntervene, buildPong, buildRobotBase,
  checkServer, checkTags, tagsProblem,
} from './messages.js';
import {
  pointAhead, poseFromXR, robotBaseAt, syntheticPose, syntheticRobotBase,
} from './pose.js';
import { cameraModel, clearCalibration, sameCamera, storeCalibration, tcpInCamera,
} from './camera.js';
import { drawPreview } from './draw.js';
import { captureVideo, encodeJpeg, startCamera, stopCamera } from './media.js';
import { bluetoothAvailable, connectGripper } from './gripper.js';
import { ARSession, arSupported } from './xr.js';

// ---- configuration ----------------------------------------------------------------------

const FATAL_CLOSES = {
  4001: ['wrong token', 'The bridge refused the pairing token (4001). Open the link from '
         + 'robopocket pair again.'],
  4002: ['bad hello', 'The bridge refused this page\'s hello (4002): check the device name '
         + 'in the link ([a-z][a-z0-9_]*) and the camera calibration.'],
  4003: ['unsupported protocol', 'The bridge does not speak protocol v1 (4003): update it.'],
  4004: ['wrong path', 'The bridge has no phone endpoint at /v1 (4004).'],
  4011: ['device not allowed', 'The bridge does not serve this device name (4011): use a '
         + 'name from its devices list.'],
  4012: ['too many devices', 'The bridge serves as many devices as it may (4012): try later '
         + 'or reuse a known device name.'],
};
const BACKOFF_FIRST_S = 0.5;
const BACKOFF_MAX_S = 8;
const START_TRIES = 5;
const START_RETRY_MS = 1200;
const REPLAY_SHOW_MS = 5000;
const RENDER_PERIOD_MS = 500;  // the status line's counters
const MAX_BUFFERED_BYTES = 2 * 1024 * 1024;  // above this, frames go without their image
const SYNTHETIC_FEATURES = 200;
const RESTING_POSE = [0, 1.2, 0, 0, 0, 0, 1];  // sent (as not_available) with no pose source

/** The page's settings from its URL. */
function readParams() {
  const query = new URLSearchParams(window.location.search);
  const hash = new URLSearchParams(window.location.hash.slice(1));
  const positive = (key, fallback) => {
    const value = Number(query.get(key));
    return query.has(key) && Number.isFinite(value) && value >= 0 ? value : fallback;
  };
  return {
    token: hash.get('token') ?? '',
    device: query.get('device') || 'web_phone',
    user: query.get('user') ?? '',
    task: query.get('task') ?? '',
    synthetic: query.get('pose') === 'synthetic',
    imagesHz: positive('images_hz', 10),
    posesHz: Math.min(positive('poses_hz', 60) || 60, 120),
    width: Math.round(positive('width', 640)) || 640,
    height: Math.round(positive('height', 480)) || 480,
  };
}

const params = readParams();
const imageEvery = params.imagesHz > 0 ? Math.max(1, Math.round(params.posesHz / params.imagesHz))
  : Infinity;

/** One monotonic clock in nanoseconds for every stamp and pong. */
const nowNs = () => Math.round(performance.now() * 1e6);

// ---- state ------------------------------------------------------------------------------

const state = {
  ws: null,
  connected: false,       // the welcome of the open session has arrived
  synced: false,          // a pong has been sent in this session
  restartAtOnce: false,   // the next close is ours, for a new hello: reconnect at once
  backoffS: BACKOFF_FIRST_S,
  reconnects: 0,
  error: null,
  lastPing: null,
  modelVersion: null,
  seq: 0,
  sessionFrames: 0,
  framesSent: 0,
  imagesSent: 0,
  pendingFrame: null,     // a frame waiting for its JPEG
  encoding: false,
  lastJpeg: null,
  hasImage: false,        // the capture canvas holds a camera image
  displayedPose: null,    // camera pose of the frame shown in the preview
  heldPose: null,
  gripper: 0,
  camera: null,           // the hello camera map of the current (or next) session
  foresight: null,
  foresightCameraPose: null,
  foresightDrawn: null,   // what the preview drew of it: {tube_px, colours}
  foresightReceived: 0,
  replay: null,
  replayTimer: null,
  valid: null,
  lastAck: null,
  recording: null,        // {id, kind} once the writer answered recording
  pendingStart: null,     // {id, kind, tries, timer}
  lostTake: null,
  robotBase: null,
  malformed: 0,
  malformedKinds: new Set(),
  pingsAnswered: 0,
  video: null,
  ar: null,               // the ARSession while in AR
  arPose: null,           // {pose, tracking, features} of the latest XR frame
  lastXRPose: null,       // the last tracked viewer pose (sent while tracking is lost)
  arCameraSet: false,
  arFrameMs: 0,
  hitPoint: null,
};

const $ = (id) => document.getElementById(id);
const captureCanvas = document.createElement('canvas');
captureCanvas.width = params.width;
captureCanvas.height = params.height;

// ---- camera model -----------------------------------------------------------------------

/** The camera without WebXR intrinsics (calibration or default) for the image size. */
const camera2D = () => cameraModel(params.width, params.height);

/** Use `camera` from now on; a changed camera needs a new hello, so the session restarts. */
function setCamera(camera) {
  if (state.camera && sameCamera(state.camera, camera)) return;
  state.camera = camera;
  if (state.ws) restartSession();
}

// ---- connection -------------------------------------------------------------------------

function socketUrl() {
  const scheme = window.location.protocol === 'https:' ? 'wss' : 'ws';
  return `${scheme}://${window.location.host}/v1`;
}

function helloMessage() {
  return buildHello({ token: params.token, device: params.device, user: params.user,
                      camera: state.camera, tcpInCamera: tcpInCamera() });
}

function connect() {
  setText('connection', 'connecting');
  const ws = new WebSocket(socketUrl());
  ws.binaryType = 'arraybuffer';
  ws.onopen = () => ws.send(encode(helloMessage()));
  ws.onmessage = (event) => onMessage(event);
  ws.onclose = (event) => onClose(ws, event.code);
  state.ws = ws;
}

/** Close the session for a new hello (a changed camera); reconnects at once. */
function restartSession() {
  if (!state.ws) return;
  state.restartAtOnce = true;
  state.ws.close(1000, 'new hello');
}

function send(message) {
  const ws = state.ws;
  if (!ws || ws.readyState !== WebSocket.OPEN) return false;
  ws.send(encode(message));
  return true;
}

/** No verdict can be trusted without a bridge: neither green nor red. */
function forgetValidity() {
  state.valid = null;
  document.body.classList.remove('valid', 'invalid');
  setText('validity', 'unknown (not connected)');
}

function onClose(ws, code) {
  if (ws !== state.ws) return;
  state.ws = null;
  state.connected = false;
  state.synced = false;
  state.pendingFrame = null;
  forgetValidity();
  loseTake();
  const fatal = FATAL_CLOSES[code];
  if (fatal) {
    state.error = fatal[0];
    say(fatal[1]);
    setText('connection', `refused (${code})`);
  } else if (state.restartAtOnce) {
    state.restartAtOnce = false;
    connect();
  } else {
    scheduleReconnect(code);
  }
  render();
}

function scheduleReconnect(code) {
  const delay = state.backoffS;
  state.backoffS = Math.min(delay * 2, BACKOFF_MAX_S);
  setText('connection', `reconnecting in ${delay} s`);
  console.info(`robopocket: connection closed (${code}); reconnecting in ${delay} s`);
  window.setTimeout(() => {
    state.reconnects += 1;
    connect();
  }, delay * 1000);
}

/** A take in progress when the socket drops is lost: never continued across sessions. */
function loseTake() {
  const id = state.recording?.id ?? state.pendingStart?.id;
  clearStart();
  state.recording = null;
  if (!id) return;
  state.lostTake = id;
  say(`The connection dropped during take ${id}: the take is lost (the bridge aborts it and `
      + 'the writer marks it incomplete). Record it again.');
}

// ---- server messages --------------------------------------------------------------------

function onMessage(event) {
  const rxNs = nowNs();
  if (typeof event.data === 'string') { malformed('text frame'); return; }
  let message;
  try {
    message = decode(new Uint8Array(event.data));
  } catch (err) {
    malformed('not msgpack', err);
    return;
  }
  const problem = checkServer(message);
  if (problem !== null) { malformed(problem, message); return; }
  if (message.type === 'ping') { answerPing(message, rxNs); return; }
  HANDLERS[message.type](message);
  render();
}

function malformed(kind, detail) {
  state.malformed += 1;
  if (state.malformedKinds.has(kind)) return;
  state.malformedKinds.add(kind);
  console.warn(`robopocket: ignored a malformed server message (${kind})`, detail ?? '');
}

function answerPing(ping, rxNs) {
  state.lastPing = ping;
  if (!send(buildPong(ping, rxNs, nowNs()))) return;
  state.pingsAnswered += 1;
  if (!state.synced) {
    state.synced = true;
    state.sessionFrames = 0;
    render();
  }
}

const HANDLERS = {
  welcome(message) {
    state.connected = true;
    state.backoffS = BACKOFF_FIRST_S;
    state.modelVersion = message.model_version ?? null;
    setText('connection', `connected as ${params.device}`);
  },
  foresight(message) {
    state.foresight = message;
    state.foresightReceived += 1;
    if (state.ar) state.ar.paths.foresight = message;
    redrawPreview();
  },
  feedback(message) {
    const changed = state.valid !== message.valid;
    state.valid = message.valid;
    document.body.classList.toggle('valid', message.valid);
    document.body.classList.toggle('invalid', !message.valid);
    setText('validity', message.valid ? 'valid'
      : `invalid: ${message.reasons.join(', ') || 'no reason given'}`);
    // Browsers allow vibration only after the user touched the page.
    const mayVibrate = navigator.userActivation?.hasBeenActive ?? true;
    if (changed && !message.valid && mayVibrate) navigator.vibrate?.(100);
  },
  episode_ack(message) {
    state.lastAck = message;
    onAck(message);
  },
  replay(message) {
    state.replay = message;
    if (state.ar) state.ar.paths.replay = message;
    window.clearTimeout(state.replayTimer);
    state.replayTimer = window.setTimeout(() => {
      state.replay = null;
      if (state.ar) state.ar.paths.replay = null;
      redrawPreview();
    }, REPLAY_SHOW_MS);
    redrawPreview();
  },
  model(message) {
    state.modelVersion = message.version ?? null;
  },
  error(message) {
    console.warn(`robopocket: bridge error ${message.code}: ${message.message}`);
    if (message.code === 'not_ready') onNotReady(message);
  },
};

/**
 * The page's handling of one server message given as byte values, without side effects:
 * {type, ok, value, problem}. BigInt and bin values are made JSON-safe.
 */
function decodeServer(bytes) {
  let value;
  try {
    value = decode(Uint8Array.from(bytes));
  } catch (err) {
    return { type: null, ok: false, value: null, problem: `not msgpack: ${err.message}` };
  }
  const problem = checkServer(value);
  const type = typeof value?.type === 'string' ? value.type : null;
  return { type, ok: problem === null, value: jsonSafe(value), problem };
}

function jsonSafe(value) {
  if (typeof value === 'bigint') return value.toString();
  if (value instanceof Uint8Array) return Array.from(value);
  if (Array.isArray(value)) return value.map(jsonSafe);
  if (value && typeof value === 'object') {
    return Object.fromEntries(Object.entries(value).map(([k, v]) => [k, jsonSafe(v)]));
  }
  return value;
}

// ---- episodes ---------------------------------------------------------------------------

function newEpisodeId() {
  const bytes = crypto.getRandomValues(new Uint8Array(6));
  return `web-${Array.from(bytes, (b) => b.toString(16).padStart(2, '0')).join('')}`;
}

function sendStart() {
  const start = state.pendingStart;
  send(buildEpisode({ action: 'start', episode: start.id, kind: start.kind, task: params.task,
                      stampNs: nowNs() }));
}

/** Start a take of `kind`; returns its id, or null when one is already going. */
function startTake(kind) {
  if (state.recording || state.pendingStart) {
    say('A take is already going: stop or discard it first.');
    return null;
  }
  if (!state.synced) {
    say('Not connected to the bridge yet.');
    return null;
  }
  state.pendingStart = { id: newEpisodeId(), kind, tries: 1, timer: null };
  state.lostTake = null;
  sendStart();
  render();
  return state.pendingStart.id;
}

function clearStart() {
  if (state.pendingStart) window.clearTimeout(state.pendingStart.timer);
  state.pendingStart = null;
}

/** The bridge gave up on a start (no writer answered): send it again, up to 5 tries. */
function onNotReady(error) {
  const start = state.pendingStart;
  if (!start || !error.message.includes(start.id)) return;
  if (start.tries >= START_TRIES) {
    clearStart();
    say(`No dataset writer recorded take ${start.id} in ${START_TRIES} tries: is the writer `
        + 'running?');
    return;
  }
  start.tries += 1;
  start.timer = window.setTimeout(() => { if (state.pendingStart === start) sendStart(); },
                                  START_RETRY_MS);
}

function onAck(ack) {
  const start = state.pendingStart;
  if (ack.action === 'start' && start && ack.episode === start.id) {
    clearStart();
    if (ack.status === 'recording') state.recording = { id: ack.episode, kind: start.kind };
    else say(`The dataset writer refused take ${ack.episode}: ${ack.reason || ack.status}`);
  } else if (ack.action === 'start' && ack.status === 'recording' && !state.recording) {
    // a rig take the other arm's phone started: this phone can stop or discard it too
    state.recording = { id: ack.episode, kind: 'demo' };
  }
  if (ack.action !== 'start' && ack.episode === state.recording?.id) state.recording = null;
  if (ack.status === 'saved' && ack.reason) {
    say(`Take ${ack.episode} saved incomplete: ${ack.reason}`);
  }
}

/**
 * Stop (save) or discard the take going on, a stop with `labels` ({outcome, tags}, checked);
 * false when there is none.
 */
function endTake(action, labels = {}) {
  const take = state.recording ?? state.pendingStart;
  if (!take) {
    say('Nothing is recording.');
    return false;
  }
  clearStart();
  state.recording = null;
  send(buildEpisode({ action, episode: take.id, kind: take.kind, task: params.task,
                      stampNs: nowNs(), ...labels }));
  render();
  return true;
}

/** The tags field checked (checkTags); what it leaves out is shown under the field. */
function fieldTags() {
  const checked = checkTags($('tags').value);
  const problem = tagsProblem(checked);
  setText('tags-problem', problem);
  $('tags-problem').hidden = !problem;
  $('tags').toggleAttribute('aria-invalid', Boolean(problem));
  return checked;
}

/**
 * Stop (save) the take going on, labelled with `outcome` (success | failure; none: not
 * labelled) and `tags` (a list or text; default: the tags field). Tags that do not fit the
 * bridge's rules are said and not sent. False when nothing is recording.
 */
function stopTake({ outcome = null, tags } = {}) {
  if (outcome !== null && !OUTCOMES.includes(outcome)) {
    say(`An outcome is ${OUTCOMES.join(' or ')}, not ${outcome}.`);
    return false;
  }
  const checked = tags === undefined ? fieldTags() : checkTags(tags);
  const stopped = endTake('stop', { outcome, tags: checked.tags });
  const problem = tagsProblem(checked);
  if (stopped && problem) say(problem);
  return stopped;
}

function intervene() {
  return send(buildIntervene(nowNs()));
}

function placeRobot(pose) {
  state.robotBase = pose.slice();
  return send(buildRobotBase(state.robotBase, nowNs()));
}

/** The robot where the camera points: the AR hit point, else on a plane 0.4 m below (the
 * synthetic path's own placement with ?pose=synthetic). */
function placeRobotAhead() {
  if (params.synthetic && !state.ar) return placeRobot(syntheticRobotBase());
  const pose = currentPose().pose;
  const point = state.ar ? state.hitPoint : pointAhead(pose);
  if (!point) { say('No surface found yet: point the phone at the table.'); return false; }
  return placeRobot(robotBaseAt(point, pose));
}

function setGripper(width) {
  state.gripper = Math.min(1, Math.max(0, Number(width) || 0));
  $('gripper').value = String(state.gripper);
  setText('gripper-value', `${state.gripper.toFixed(3)} m`);
}

// ---- frames -----------------------------------------------------------------------------

/** The pose to send now, without WebXR: held, synthetic, or none. */
function currentPose() {
  if (state.heldPose) return { pose: state.heldPose, tracking: 'normal', features: 0 };
  if (state.arPose) return state.arPose;
  if (params.synthetic) {
    return { pose: syntheticPose(performance.now() / 1000), tracking: 'normal',
             features: SYNTHETIC_FEATURES };
  }
  return { pose: RESTING_POSE, tracking: 'not_available', features: 0 };
}

function frameMessage(seq, stampNs, source, image) {
  return buildFrame({ seq, stampNs, pose: source.pose, tracking: source.tracking,
                      features: source.features, gripper: state.gripper, image });
}

function sendFrame(frame) {
  if (!send(frame)) return;
  state.framesSent += 1;
  if (frame.image) state.imagesSent += 1;
}

/** A frame still waiting for its JPEG goes without it (poses never wait for images). */
function flushPendingFrame() {
  const frame = state.pendingFrame;
  state.pendingFrame = null;
  if (frame) sendFrame(frame);
}

/**
 * Produce one frame from `source` ({pose, tracking, features}); `capture(canvas)` draws the
 * camera image into the capture canvas and says whether there was one.
 */
function produceFrame(source, capture) {
  if (!state.synced) return;
  flushPendingFrame();
  state.seq += 1;
  const frame = frameMessage(state.seq, nowNs(), source, null);
  const imageDue = state.sessionFrames % imageEvery === 0;
  state.sessionFrames += 1;
  if (!imageDue) { sendFrame(frame); return; }
  state.hasImage = capture(captureCanvas);
  state.displayedPose = source.pose;
  redrawPreview();
  if (!state.hasImage || state.encoding || state.ws.bufferedAmount > MAX_BUFFERED_BYTES) {
    sendFrame(frame);
    return;
  }
  state.pendingFrame = frame;
  state.encoding = true;
  encodeJpeg(captureCanvas).then((jpeg) => {
    state.lastJpeg = jpeg;
    if (state.pendingFrame === frame) {
      state.pendingFrame = null;
      frame.image = jpeg;
      sendFrame(frame);
    }
  }, (err) => console.warn('robopocket:', err)).finally(() => { state.encoding = false; });
}

/** The 2-D loop's tick (poses_hz): held or synthetic pose, getUserMedia image. */
function tick() {
  if (state.ar) return;
  produceFrame(currentPose(), (canvas) => captureVideo(state.video, canvas));
}

// ---- WebXR ------------------------------------------------------------------------------

async function enterAR() {
  if (state.ar) { state.ar.end(); return; }
  if (state.recording || state.pendingStart) { say('Stop the take before entering AR.'); return; }
  const ar = new ARSession({ onFrame: onXRFrame, onSelect: placeRobotAhead, onEnd: onAREnd });
  try {
    await ar.start($('app'));
  } catch (err) {
    say(`Cannot start AR: ${err.message}`);
    return;
  }
  state.ar = ar;
  state.arCameraSet = false;
  ar.paths.foresight = state.foresight;
  ar.paths.replay = state.replay;
  if (ar.cameraAccess) { stopCamera(state.video); state.video = null; }
  document.body.classList.add('in-ar');
  setText('enter-ar', 'Exit AR');
}

/** One XR frame: the viewer pose at the XR rate (at most poses_hz), images every n-th. */
function onXRFrame({ pose, tracking, intrinsics, captureImage, hitPoint }) {
  state.hitPoint = hitPoint;
  if (pose) state.lastXRPose = pose;
  if (!state.arCameraSet && state.ar?.cameraAccess) {
    const k = intrinsics(params.width, params.height);
    if (k) {
      state.arCameraSet = true;
      setCamera({ ...camera2D(), ...k });
    }
  }
  const now = performance.now();
  if (now - state.arFrameMs < 1000 / params.posesHz - 2) return;
  state.arFrameMs = now;
  state.arPose = { pose: pose ?? state.lastXRPose ?? RESTING_POSE, tracking, features: 0 };
  const capture = state.ar?.cameraAccess ? captureImage
    : (canvas) => captureVideo(state.video, canvas);
  produceFrame(currentPose(), capture);
}

async function onAREnd() {
  state.ar = null;
  state.arPose = null;
  document.body.classList.remove('in-ar');
  setText('enter-ar', 'Enter AR');
  if (state.recording || state.pendingStart) stopTake();
  setCamera(camera2D());
  if (!state.video) state.video = await startCamera(params.width, params.height);
}

// ---- the preview and the status line ----------------------------------------------------

function redrawPreview() {
  if (!state.displayedPose || !state.camera) return;
  const drawn = drawPreview($('preview'), {
    image: state.hasImage ? captureCanvas : null, cam: state.camera,
    cameraPose: state.displayedPose, foresight: state.foresight, replay: state.replay });
  if (state.foresight) {
    state.foresightCameraPose = state.displayedPose.slice();
    state.foresightDrawn = drawn;
  }
}

function setText(id, text) {
  const element = $(id);
  if (element && element.textContent !== text) element.textContent = text;
}

function say(text) {
  setText('message', text);
  $('message').hidden = !text;
}

function ackText(ack) {
  if (!ack) return 'no episode yet';
  const counts = ack.frames ? `, ${ack.frames} frames (${ack.invalid_frames} invalid)` : '';
  const reason = ack.reason ? ` — ${ack.reason}` : '';
  return `${ack.episode}: ${ack.action} → ${ack.status}${counts}${reason}`;
}

function render() {
  setText('sync', state.synced ? `synced (${state.pingsAnswered} pongs)` : 'not synced');
  setText('model', state.modelVersion ? `model ${state.modelVersion}` : 'no model');
  setText('ack', ackText(state.lastAck));
  const take = state.recording ? `recording ${state.recording.kind} ${state.recording.id}`
    : state.pendingStart ? `starting ${state.pendingStart.id}…` : '';
  document.body.classList.toggle('recording', Boolean(state.recording));
  if (take) setText('ack', take);
}

// ---- hooks for tests and benches --------------------------------------------------------

function status() {
  return {
    connected: state.connected,
    synced: state.synced,
    frames_sent: state.framesSent,
    images_sent: state.imagesSent,
    foresight_received: state.foresightReceived,
    model_version: state.modelVersion,
    last_ack: state.lastAck ? jsonSafe(state.lastAck) : null,
    recording: state.recording?.id ?? null,
    lost_take: state.lostTake,
    error: state.error,
    reconnects: state.reconnects,
    malformed_received: state.malformed,
    pings_answered: state.pingsAnswered,
  };
}

function lastForesight() {
  const f = state.foresight;
  if (!f) return null;
  return jsonSafe({ poses: f.poses, gripper: f.gripper, camera_pose: state.foresightCameraPose,
                    model_version: f.model_version ?? null, query: f.query,
                    spread: f.spread ?? null,
                    gripper_disagreement: f.gripper_disagreement ?? null,
                    tube_px: state.foresightDrawn?.tube_px ?? null,
                    colours: state.foresightDrawn?.colours ?? null });
}

/** One example of each client message, built by the page's own builders from its state. */
function clientMessages() {
  const source = currentPose();
  const ping = state.lastPing ?? { id: 1, server_ns: 1_800_000_000_123_456_789n };
  const rx = nowNs();
  return {
    hello: helloMessage(),
    pong: buildPong(ping, rx, nowNs()),
    frame: frameMessage(state.seq + 1, nowNs(), source, state.lastJpeg),
    episode: buildEpisode({ action: 'start', episode: newEpisodeId(), kind: 'demo',
                            task: params.task, stampNs: nowNs() }),
    intervene: buildIntervene(nowNs()),
    robot_base: buildRobotBase(state.robotBase ?? robotBaseAt(pointAhead(source.pose),
                                                              source.pose), nowNs()),
  };
}

window.robopocket = {
  status,
  recordDemo: () => startTake('demo'),
  recordCorrection: () => startTake('correction'),
  stop: stopTake,
  discard: () => endTake('discard'),
  intervene,
  setGripper,
  placeRobot,
  lastForesight,
  camera: () => ({ ...state.camera, distortion: [...state.camera.distortion] }),
  tcpInCamera,
  holdPose: (pose) => { state.heldPose = pose ? pose.slice() : null; },
  poseFromXR,
  codec: { encode, decode },
  clientMessages,
  decodeServer,
};

// ---- start ------------------------------------------------------------------------------

function bindControls() {
  const actions = {
    'record-demo': () => startTake('demo'),
    'record-correction': () => startTake('correction'),
    stop: () => stopTake(),
    'stop-success': () => stopTake({ outcome: 'success' }),
    'stop-failure': () => stopTake({ outcome: 'failure' }),
    discard: () => endTake('discard'),
    intervene,
    'place-robot': placeRobotAhead,
    'enter-ar': enterAR,
    'connect-gripper': onConnectGripper,
    'cal-save': saveCalibration,
    'cal-reset': resetCalibration,
  };
  for (const [id, action] of Object.entries(actions)) $(id).addEventListener('click', action);
  // A tap on the page's own controls in AR is not a tap on the scene (no robot placement).
  for (const id of ['status', 'controls']) {
    $(id).addEventListener('beforexrselect', (event) => event.preventDefault());
  }
  $('gripper').addEventListener('input', (event) => setGripper(event.target.value));
  $('tags').addEventListener('input', fieldTags);
  if (!bluetoothAvailable()) $('connect-gripper').hidden = true;
}

async function onConnectGripper() {
  try {
    const name = await connectGripper(setGripper, () => say('The gripper board disconnected.'));
    setText('connect-gripper', name);
  } catch (err) {
    say(`No gripper board: ${err.message}`);
  }
}

function showCalibration() {
  const cam = camera2D();
  for (const k of ['fx', 'fy', 'cx', 'cy']) $(`cal-${k}`).value = String(cam[k]);
}

function saveCalibration() {
  const cal = { width: params.width, height: params.height };
  for (const k of ['fx', 'fy', 'cx', 'cy']) cal[k] = Number($(`cal-${k}`).value || NaN);
  if (!storeCalibration(cal)) {
    say('The calibration needs fx, fy > 0 and numbers for cx, cy.');
    return;
  }
  if (!state.ar) setCamera(camera2D());
}

function resetCalibration() {
  clearCalibration();
  showCalibration();
  if (!state.ar) setCamera(camera2D());
}

async function main() {
  const preview = $('preview');
  preview.width = params.width;
  preview.height = params.height;
  preview.style.width = `${params.width}px`;
  preview.style.height = `${params.height}px`;
  state.camera = camera2D();
  bindControls();
  showCalibration();
  render();
  if (!params.token) {
    state.error = 'no token';
    say('This link has no pairing token (#token=…). Open the link from robopocket pair.');
    return;
  }
  connect();
  window.setInterval(tick, 1000 / params.posesHz);
  window.setInterval(render, RENDER_PERIOD_MS);
  if (await arSupported()) $('enter-ar').hidden = false;
  state.video = await startCamera(params.width, params.height);
}

main();
