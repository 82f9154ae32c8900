// The dashboard's panels, each drawn whole from one snapshot (docs/dashboard.md). Every
// value may be null; text goes in with textContent only (names come from phones).

import {
  bytes, count, counted, fixed, hourLabel, localTime, NONE, percent, signed, text,
} from './format.js';
import { drawBarChart, drawHistogram, drawLineChart } from './plots.js';

const VALIDITY_GOOD = 0.9;
const VALIDITY_FAIR = 0.5;
const FORESIGHT_STALE_S = 5;  // a connected phone's plan older than this is marked
const HOUR_NS = 3600e9;
const MAX_HOURS = 48;  // the server keeps 48 hours
const EPISODE_COLOURS = { saved: '#1fbf5b', discarded: '#9aa5ae', rejected: '#e5383b' };

const $ = (id) => document.getElementById(id);

// ---- DOM helpers ------------------------------------------------------------------------

/** A `tag` element with `content` as its text and the given class (if any). */
function element(tag, content, className = '') {
  const node = document.createElement(tag);
  node.textContent = content;
  if (className) node.className = className;
  return node;
}

/**
 * Replace the rows of `table`'s body: one <tr> per item with `attrs(item)` as data-*
 * attributes and `cells(item)` as its cells (a string, or {text, className, title}); a
 * single muted row saying `empty` when there are no items.
 */
function fillTable(table, items, { attrs = () => ({}), cells, empty }) {
  const body = table.tBodies[0];
  const labels = [...table.tHead.rows[0].cells].map((th) => th.textContent.trim());
  const rows = items.map((item) => {
    const tr = document.createElement('tr');
    for (const [key, value] of Object.entries(attrs(item))) tr.dataset[key] = value;
    cells(item).forEach((cell, i) => {
      const spec = typeof cell === 'object' && cell !== null ? cell : { text: cell };
      const td = element('td', spec.text, spec.className);
      if (spec.title) td.title = spec.title;
      td.dataset.label = labels[i] ?? '';   // the column's name, shown as a card on a phone
      tr.append(td);
    });
    return tr;
  });
  if (rows.length === 0) {
    const td = element('td', empty, 'empty');
    td.colSpan = table.tHead.rows[0].cells.length;
    rows.push(document.createElement('tr'));
    rows[0].append(td);
  }
  body.replaceChildren(...rows);
}

/** Replace the items of a list with one <li> per string, or one muted `empty` item. */
function fillList(list, lines, empty) {
  const items = lines.map((line) => element('li', line));
  list.replaceChildren(...(items.length ? items : [element('li', empty, 'empty')]));
}

function setText(id, value) {
  const node = $(id);
  if (node.textContent !== value) node.textContent = value;
}

const num = (value, className = '') => ({ text: value, className: `num ${className}`.trim() });

// ---- devices ----------------------------------------------------------------------------

/** 'good' (≥ 90 %), 'fair' (≥ 50 %) or 'bad' for a validity share; '' when unknown. */
function validityClass(rate) {
  if (rate === null || rate === undefined) return '';
  if (rate >= VALIDITY_GOOD) return 'good';
  return rate >= VALIDITY_FAIR ? 'fair' : 'bad';
}

function connectedSince(d) {
  if (!d.connected) return 'offline';
  return d.connected_ns === null || d.connected_ns === undefined ? 'online'
    : localTime(d.connected_ns);
}

function clockText(d) {
  if (d.clock_offset_ms === null || d.clock_offset_ms === undefined) return NONE;
  const spread = d.clock_uncertainty_ms ?? null;
  const offset = signed(d.clock_offset_ms);
  return spread === null ? offset : `${offset} ± ${fixed(spread)}`;
}

function reasonsText(d) {
  const reasons = (d.top_reasons ?? []).map(([reason, n]) => `${reason} ×${n}`);
  return reasons.length ? reasons.join(', ') : NONE;
}

function deviceCells(d) {
  const age = d.foresight_age_s ?? null;
  const stale = d.connected && age !== null && age > FORESIGHT_STALE_S ? 'warn' : '';
  return [
    text(d.device), text(d.user), `${text(d.rig)} / ${text(d.arm)}`, connectedSince(d),
    num(fixed(d.frames_per_s)), num(fixed(d.images_per_s)), text(d.tracking),
    num(clockText(d)),
    { text: percent(d.valid_rate ?? null),
      className: `num validity ${validityClass(d.valid_rate)}`,
      title: `${counted(d.verdicts, 'verdict', 'verdicts')} in the last 10 s` },
    reasonsText(d), text(d.model_version),
    { ...num(fixed(age), stale),
      title: `${counted(d.foresights, 'foresight', 'foresights')} received` },
    text(d.recording),
  ];
}

function renderDevices(devices) {
  fillTable($('devices-table'), devices, {
    attrs: (d) => ({ device: d.device }),
    cells: deviceCells,
    empty: 'no devices',
  });
  // Offline phones stay listed, dimmed.
  for (const [i, d] of devices.entries()) {
    $('devices-table').tBodies[0].rows[i].classList.toggle('offline', !d.connected);
  }
}

// ---- episodes ---------------------------------------------------------------------------

function invalidShare(row) {
  return row.frames > 0 ? percent((row.invalid_frames ?? 0) / row.frames) : NONE;
}

function recentLine(e) {
  const frames = e.frames ? `, ${count(e.frames)} frames (${count(e.invalid_frames)} invalid)`
    : '';
  const reason = e.reason ? ` — ${e.reason}` : '';
  return `${localTime(e.t_ns)} ${text(e.device)} ${text(e.user)} ${text(e.episode)}: `
    + `${text(e.action)} → ${text(e.status)}${frames}${reason}`;
}

/**
 * The hours from the first to the last in `perHour` (the server lists only hours with
 * takes), the missing ones as zeros, so that the bars are a time axis.
 */
function everyHour(perHour) {
  const known = perHour.filter((h) => Number.isFinite(h.hour_ns));
  if (known.length === 0) return [];
  const byHour = new Map(known.map((h) => [h.hour_ns, h]));
  const first = Math.min(...byHour.keys());
  const last = Math.max(...byHour.keys());
  const hours = [];
  for (let t = first; t <= last && hours.length < MAX_HOURS; t += HOUR_NS) {
    hours.push(byHour.get(t) ?? { hour_ns: t, saved: 0, discarded: 0, rejected: 0 });
  }
  return hours;
}

function renderEpisodes(episodes) {
  fillTable($('episodes-table'), episodes.by_user ?? [], {
    attrs: (r) => ({ user: r.user, kind: r.kind }),
    cells: (r) => [text(r.user), text(r.kind), num(count(r.saved)), num(count(r.incomplete)),
                   num(count(r.discarded)), num(count(r.rejected)), num(count(r.frames)),
                   num(invalidShare(r))],
    empty: 'no episodes yet',
  });
  const hours = everyHour(episodes.per_hour ?? []);
  drawBarChart($('episodes-per-hour'), {
    labels: hours.map((h) => hourLabel(h.hour_ns)),
    series: Object.entries(EPISODE_COLOURS).map(([name, colour]) => ({
      name, colour, values: hours.map((h) => h[name] ?? 0) })),
    xLabel: 'hour (local time)', yLabel: 'episodes',
  });
  fillList($('episodes-recent'), (episodes.recent ?? []).map(recentLine), 'none yet');
}

// ---- models -----------------------------------------------------------------------------

function trainerText(t) {
  if (!t) return 'no trainer';
  const loss = t.loss === null || t.loss === undefined ? NONE : Number(t.loss).toPrecision(4);
  return `trainer ${text(t.state)}, step ${count(t.step)}, loss ${loss}`;
}

function trainerCounts(t) {
  if (!t) return '';
  return `training ${text(t.version)}; published ${count(t.published)}; `
    + `${counted(t.demos, 'demo', 'demos')}, `
    + `${counted(t.corrections, 'correction', 'corrections')}`;
}

/** One row per correction episode the trainer has picked up or drawn samples from. */
function correctionRows(t) {
  const picked = t?.picked_up ?? {};
  const drawn = t?.drawn ?? {};
  const episodes = [...new Set([...Object.keys(picked), ...Object.keys(drawn)])].sort();
  return episodes.map((episode) => ({ episode, step: picked[episode] ?? null,
                                      samples: drawn[episode] ?? null }));
}

function renderModels(models) {
  setText('model-current', models.current ? String(models.current) : 'no model');
  setText('model-since', models.current && models.since_ns ? `since ${localTime(models.since_ns)}`
    : '');
  const trainer = models.trainer ?? null;
  setText('trainer-state', trainerText(trainer));
  setText('trainer-counts', trainerCounts(trainer));
  drawLineChart($('loss-curve'), { points: models.loss_curve ?? [], xLabel: 'step',
                                   yLabel: 'loss' });
  fillTable($('corrections-table'), correctionRows(trainer), {
    attrs: (r) => ({ episode: r.episode }),
    cells: (r) => [r.episode, num(count(r.step)), num(count(r.samples))],
    empty: 'no corrections in training',
  });
  fillTable($('correction-latency'), models.correction_to_foresight_s ?? [], {
    attrs: (r) => ({ episode: r.episode }),
    cells: (r) => [text(r.episode), num(fixed(r.seconds))],
    empty: 'no correction served yet',
  });
  const history = [...(models.history ?? [])].reverse();
  fillList($('model-history'),
           history.map((h) => `${localTime(h.t_ns)} ${h.version ?? 'no model'}`), 'none yet');
}

// ---- inference --------------------------------------------------------------------------

function latencyText(inf) {
  const p50 = inf.latency_p50_ms ?? null;
  const p95 = inf.latency_p95_ms ?? null;
  if (!inf.queries && p50 === null) return 'no queries';
  const queries = counted(inf.queries, 'query', 'queries');
  return `p50 ${fixed(p50)} ms, p95 ${fixed(p95)} ms (${queries})`;
}

function renderInference(inf) {
  setText('latency-summary', latencyText(inf));
  setText('queue-depth', count(inf.queue_last ?? null));
  const hist = inf.latency_hist ?? {};
  drawHistogram($('latency-hist'), {
    edges: hist.edges_ms ?? [], counts: hist.counts ?? [],
    markers: [{ value: inf.latency_p50_ms, name: 'p50', colour: '#1fbf5b' },
              { value: inf.latency_p95_ms, name: 'p95', colour: '#f0a020' }],
    xLabel: 'latency (ms)', yLabel: 'queries',
  });
  const sizes = Object.entries(inf.batch_sizes ?? {})
    .sort((a, b) => Number(a[0]) - Number(b[0]));
  fillTable($('batch-sizes'), sizes, {
    attrs: ([size]) => ({ size }),
    cells: ([size, n]) => [num(size), num(count(n))],
    empty: 'no batches yet',
  });
}

// ---- dataset ----------------------------------------------------------------------------

function renderDataset(ds) {
  $('dataset-none').hidden = Boolean(ds);
  $('dataset-facts').hidden = !ds;
  const d = ds ?? {};
  setText('dataset-episodes', count(d.episodes ?? null));
  setText('dataset-hours', fixed(d.hours ?? null, 2));
  setText('dataset-disk', bytes(d.disk_bytes ?? null));
  const free = bytes(d.free_bytes ?? null);
  setText('dataset-free', d.free_warning ? `${free} free — low` : free === NONE ? NONE
    : `${free} free`);
  $('dataset-free').classList.toggle('warning', Boolean(d.free_warning));
  setText('dataset-root', text(d.data_root));
}

// ---- all --------------------------------------------------------------------------------

/** Draw every panel from `snapshot` (missing sections count as empty). */
export function renderSnapshot(snapshot) {
  renderDevices(snapshot.devices ?? []);
  renderEpisodes(snapshot.episodes ?? {});
  renderModels(snapshot.models ?? {});
  renderInference(snapshot.inference ?? {});
  renderDataset(snapshot.dataset ?? null);
}
