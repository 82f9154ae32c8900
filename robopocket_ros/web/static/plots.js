// Canvas charts of the dashboard: a line chart, a stacked bar chart and a histogram. Each
// has axes with tick values and labels and draws with no, one or many points.

const FONT = '12px system-ui, -apple-system, "Segoe UI", Roboto, sans-serif';
const INK = { axis: '#9aa5ae', grid: '#2a3138', text: '#c8d0d6', empty: '#6b767f' };
const MARGIN = { left: 58, right: 14, top: 22, bottom: 42 };
const TICKS = 5;
const MIN_LABEL_GAP_PX = 8;
const DOTS_BELOW = 60;  // a line chart with fewer points marks each one
const MAX_BAR_PX = 48;

// ---- ranges and ticks -------------------------------------------------------------------

/** [lo, hi] of finite `values`, widened so that it is never empty: [0, 1] without values. */
function span(values, { fromZero = false } = {}) {
  const finite = values.filter(Number.isFinite);
  let lo = finite.length ? Math.min(...finite) : 0;
  let hi = finite.length ? Math.max(...finite) : 1;
  if (fromZero) lo = Math.min(0, lo);
  if (hi === lo) {
    const pad = lo === 0 ? 1 : Math.abs(lo) * 0.1;
    hi += pad;
    if (!fromZero || lo !== 0) lo -= pad;
  }
  return [lo, hi];
}

/**
 * [0, hi] of counts: at least [0, TICKS] (whole-number ticks), hi rounded up to the next
 * tick so that the tallest bar has room.
 */
function countSpan(values) {
  const [lo, hi] = span([...values, TICKS], { fromZero: true });
  const step = niceStep(lo, hi, TICKS);
  return [lo, Math.ceil(hi / step) * step];
}

/** A step of 1, 2 or 5 times a power of ten giving about `count` ticks over [lo, hi]. */
function niceStep(lo, hi, count) {
  const raw = (hi - lo) / count;
  const power = 10 ** Math.floor(Math.log10(raw));
  const unit = [1, 2, 5, 10].find((m) => m * power >= raw) ?? 10;
  return unit * power;
}

/** Tick values at multiples of a nice step inside [lo, hi]. */
function niceTicks(lo, hi, count = TICKS) {
  const step = niceStep(lo, hi, count);
  const first = Math.ceil(lo / step);
  const ticks = [];
  // Bounded: a step below the values' precision must not loop for ever.
  for (let k = 0; k <= 4 * count; k += 1) {
    const v = (first + k) * step;
    if (v > hi + step * 1e-9) break;
    ticks.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  }
  return { ticks, step };
}

/** A tick value as text: the decimals the step needs; steps of thousands in k, millions M. */
function tickText(value, step) {
  if (value === 0) return '0';
  for (const [unit, suffix] of [[1e6, 'M'], [1e3, 'k']]) {
    if (step >= unit) return `${tickText(value / unit, step / unit)}${suffix}`;
  }
  const decimals = Math.max(0, Math.min(6, -Math.floor(Math.log10(step))));
  return value.toFixed(decimals);
}

/** A bin edge as text: three significant digits, thousands as k. */
function edgeText(value) {
  return Math.abs(value) >= 1e4 ? `${+(value / 1e3).toPrecision(3)}k`
    : String(+value.toPrecision(3));
}

// ---- canvas and axes --------------------------------------------------------------------

/**
 * Size the canvas backing store to its CSS box (times devicePixelRatio) and clear it.
 * Returns {ctx, area} in CSS pixels, or null while the canvas is not laid out.
 */
function prepare(canvas) {
  const width = Math.round(canvas.clientWidth);
  const height = Math.round(canvas.clientHeight);
  if (width <= 0 || height <= 0) return null;
  const ratio = window.devicePixelRatio || 1;
  if (canvas.width !== Math.round(width * ratio)) canvas.width = Math.round(width * ratio);
  if (canvas.height !== Math.round(height * ratio)) canvas.height = Math.round(height * ratio);
  const ctx = canvas.getContext('2d');
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  ctx.clearRect(0, 0, width, height);
  ctx.font = FONT;
  const area = { x: MARGIN.left, y: MARGIN.top, w: Math.max(1, width - MARGIN.left - MARGIN.right),
                 h: Math.max(1, height - MARGIN.top - MARGIN.bottom) };
  return { ctx, area };
}

/** A linear map from [lo, hi] onto [from, to] pixels. */
function scale([lo, hi], from, to) {
  return (v) => from + ((v - lo) / (hi - lo)) * (to - from);
}

/** Horizontal grid lines and values of the y ticks. */
function drawYAxis(ctx, area, yRange, y) {
  const { ticks, step } = niceTicks(...yRange);
  ctx.textAlign = 'right';
  ctx.textBaseline = 'middle';
  for (const v of ticks) {
    const py = Math.round(y(v)) + 0.5;
    ctx.strokeStyle = INK.grid;
    ctx.beginPath();
    ctx.moveTo(area.x, py);
    ctx.lineTo(area.x + area.w, py);
    ctx.stroke();
    ctx.fillStyle = INK.text;
    ctx.fillText(tickText(v, step), area.x - 6, py);
  }
}

/** Tick marks and texts along the x axis at the given pixels, skipping texts that collide. */
function drawXTicks(ctx, area, ticks) {
  ctx.textAlign = 'center';
  ctx.textBaseline = 'top';
  ctx.strokeStyle = INK.axis;
  ctx.fillStyle = INK.text;
  let freeFrom = -Infinity;
  for (const { px, text } of ticks) {
    const half = ctx.measureText(text).width / 2;
    ctx.beginPath();
    ctx.moveTo(Math.round(px) + 0.5, area.y + area.h);
    ctx.lineTo(Math.round(px) + 0.5, area.y + area.h + 4);
    ctx.stroke();
    if (px - half < freeFrom) continue;
    ctx.fillText(text, px, area.y + area.h + 6);
    freeFrom = px + half + MIN_LABEL_GAP_PX;
  }
}

/** The axis lines and the axis labels (the y label turned along the axis). */
function drawFrame(ctx, area, xLabel, yLabel) {
  ctx.strokeStyle = INK.axis;
  ctx.beginPath();
  ctx.moveTo(area.x + 0.5, area.y);
  ctx.lineTo(area.x + 0.5, area.y + area.h + 0.5);
  ctx.lineTo(area.x + area.w, area.y + area.h + 0.5);
  ctx.stroke();
  ctx.fillStyle = INK.axis;
  ctx.textAlign = 'center';
  ctx.textBaseline = 'bottom';
  ctx.fillText(xLabel, area.x + area.w / 2, area.y + area.h + MARGIN.bottom - 2);
  ctx.save();
  ctx.translate(12, area.y + area.h / 2);
  ctx.rotate(-Math.PI / 2);
  ctx.textBaseline = 'middle';
  ctx.fillText(yLabel, 0, 0);
  ctx.restore();
}

/** 'no data' in the middle of the plot area. */
function drawEmpty(ctx, area, text = 'no data') {
  ctx.fillStyle = INK.empty;
  ctx.textAlign = 'center';
  ctx.textBaseline = 'middle';
  ctx.fillText(text, area.x + area.w / 2, area.y + area.h / 2);
}

/** Coloured squares with names along the top edge, right-aligned. */
function drawLegend(ctx, area, entries) {
  ctx.textAlign = 'left';
  ctx.textBaseline = 'middle';
  let x = area.x + area.w;
  for (const { name, colour } of [...entries].reverse()) {
    x -= ctx.measureText(name).width + 22;
    ctx.fillStyle = colour;
    ctx.fillRect(x, 5, 10, 10);
    ctx.fillStyle = INK.text;
    ctx.fillText(name, x + 14, 10);
  }
}

// ---- charts -----------------------------------------------------------------------------

/**
 * A line through `points` ([[x, y], …]; points with a null or non-finite value are left
 * out), x and y axes linear.
 */
export function drawLineChart(canvas, { points, xLabel, yLabel, colour = '#2d7ff9' }) {
  const frame = prepare(canvas);
  if (!frame) return;
  const { ctx, area } = frame;
  const good = (points ?? []).filter((p) => Array.isArray(p) && Number.isFinite(p[0])
                                            && Number.isFinite(p[1]));
  const xRange = span(good.map((p) => p[0]));
  const yRange = span(good.map((p) => p[1]), { fromZero: good.length === 0 });
  const x = scale(xRange, area.x, area.x + area.w);
  const y = scale(yRange, area.y + area.h, area.y);
  drawYAxis(ctx, area, yRange, y);
  const { ticks, step } = niceTicks(...xRange);
  drawXTicks(ctx, area, ticks.map((v) => ({ px: x(v), text: tickText(v, step) })));
  drawFrame(ctx, area, xLabel, yLabel);
  if (good.length === 0) { drawEmpty(ctx, area); return; }
  ctx.strokeStyle = colour;
  ctx.fillStyle = colour;
  ctx.lineWidth = 2;
  ctx.beginPath();
  good.forEach(([px, py], i) => (i ? ctx.lineTo(x(px), y(py)) : ctx.moveTo(x(px), y(py))));
  ctx.stroke();
  ctx.lineWidth = 1;
  if (good.length >= DOTS_BELOW) return;
  for (const [px, py] of good) {
    ctx.beginPath();
    ctx.arc(x(px), y(py), 3, 0, 2 * Math.PI);
    ctx.fill();
  }
}

/**
 * Bars per category (`labels`), the `series` ({name, colour, values}) stacked on each other,
 * with a legend.
 */
export function drawBarChart(canvas, { labels, series, xLabel, yLabel }) {
  const frame = prepare(canvas);
  if (!frame) return;
  const { ctx, area } = frame;
  const n = labels.length;
  const value = (s, i) => (Number.isFinite(s.values[i]) ? Math.max(0, s.values[i]) : 0);
  const totals = labels.map((_, i) => series.reduce((sum, s) => sum + value(s, i), 0));
  const yRange = countSpan(totals);
  const y = scale(yRange, area.y + area.h, area.y);
  drawYAxis(ctx, area, yRange, y);
  const slot = area.w / Math.max(1, n);
  drawXTicks(ctx, area, labels.map((text, i) => ({ px: area.x + slot * (i + 0.5), text })));
  drawFrame(ctx, area, xLabel, yLabel);
  drawLegend(ctx, area, series);
  if (n === 0) { drawEmpty(ctx, area); return; }
  const barWidth = Math.max(1, Math.min(MAX_BAR_PX, slot * 0.7));
  labels.forEach((_, i) => {
    let base = 0;
    for (const s of series) {
      const top = base + value(s, i);
      ctx.fillStyle = s.colour;
      ctx.fillRect(area.x + slot * (i + 0.5) - barWidth / 2, y(top), barWidth, y(base) - y(top));
      base = top;
    }
  });
}

/** The x pixel of `v` on a histogram drawn with equal-width bins between `edges`. */
function binPixel(edges, v, x0, binWidth) {
  for (let i = 0; i + 1 < edges.length; i += 1) {
    if (v <= edges[i + 1] || i + 2 === edges.length) {
      const fraction = (v - edges[i]) / (edges[i + 1] - edges[i] || 1);
      return x0 + binWidth * (i + Math.min(1, Math.max(0, fraction)));
    }
  }
  return x0;
}

/**
 * A histogram of `counts` between `edges` (n + 1 values for n bins). Bins are drawn equally
 * wide whatever their edges (latency bins are usually spaced geometrically); `markers`
 * ({value, name, colour}) are vertical lines at values inside the bins.
 */
export function drawHistogram(canvas, { edges, counts, markers = [], xLabel, yLabel }) {
  const frame = prepare(canvas);
  if (!frame) return;
  const { ctx, area } = frame;
  const bins = Math.max(0, Math.min((counts ?? []).length, (edges ?? []).length - 1));
  const values = (counts ?? []).slice(0, bins).map((c) => (Number.isFinite(c) ? c : 0));
  const yRange = countSpan(values);
  const y = scale(yRange, area.y + area.h, area.y);
  drawYAxis(ctx, area, yRange, y);
  const binWidth = area.w / Math.max(1, bins);
  const edgeTicks = bins ? edges.slice(0, bins + 1) : [];
  drawXTicks(ctx, area, edgeTicks.map((v, i) => ({ px: area.x + binWidth * i,
                                                   text: edgeText(v) })));
  drawFrame(ctx, area, xLabel, yLabel);
  const shown = bins ? markers.filter((m) => Number.isFinite(m.value)) : [];
  drawLegend(ctx, area, shown);
  if (bins === 0 || values.every((c) => c === 0)) drawEmpty(ctx, area);
  ctx.fillStyle = '#2d7ff9';
  values.forEach((c, i) => {
    ctx.fillRect(area.x + binWidth * i + 1, y(c), Math.max(1, binWidth - 2), y(0) - y(c));
  });
  ctx.lineWidth = 2;
  for (const m of shown) {
    const px = binPixel(edges, m.value, area.x, binWidth);
    ctx.strokeStyle = m.colour;
    ctx.beginPath();
    ctx.moveTo(px, area.y);
    ctx.lineTo(px, area.y + area.h);
    ctx.stroke();
  }
  ctx.lineWidth = 1;
}
