// Text of the dashboard's numbers: every formatter turns null (unknown) into a dash.

export const NONE = '—';

const known = (v) => v !== null && v !== undefined
  && !(typeof v === 'number' && !Number.isFinite(v));

/** A string, or the dash when null or empty. */
export function text(v) {
  return known(v) && v !== '' ? String(v) : NONE;
}

/** A number with `digits` decimals. */
export function fixed(v, digits = 1) {
  return known(v) ? Number(v).toFixed(digits) : NONE;
}

/** A count with thousands separators. */
export function count(v) {
  return known(v) ? Number(v).toLocaleString('en-US') : NONE;
}

/** A share (0..1) as a whole percent, rounded down: 100 % only when nothing is missing. */
export function percent(share) {
  return known(share) ? `${Math.floor(share * 100 + 1e-9)} %` : NONE;
}

/** Nanoseconds since the epoch as a Date. */
const dateOf = (ns) => new Date(Number(ns) / 1e6);

/** Local wall time of `ns` (HH:MM:SS), with the date when it is not today. */
export function localTime(ns) {
  if (!known(ns)) return NONE;
  const date = dateOf(ns);
  const time = date.toLocaleTimeString('en-GB', { hour12: false });
  if (date.toDateString() === new Date().toDateString()) return time;
  return `${date.toLocaleDateString('en-CA')} ${time}`;
}

/** Local hour of `ns` as 'HH:00'. */
export function hourLabel(ns) {
  return known(ns) ? `${String(dateOf(ns).getHours()).padStart(2, '0')}:00` : NONE;
}

/** Bytes in binary units (KiB, MiB, GiB, TiB). */
export function bytes(n) {
  if (!known(n)) return NONE;
  const units = ['B', 'KiB', 'MiB', 'GiB', 'TiB', 'PiB'];
  let value = Number(n);
  let unit = 0;
  while (Math.abs(value) >= 1024 && unit + 1 < units.length) {
    value /= 1024;
    unit += 1;
  }
  return unit === 0 ? `${value} B` : `${value.toFixed(1)} ${units[unit]}`;
}

/** A signed number: '+1.2', '-0.4'. */
export function signed(v, digits = 1) {
  if (!known(v)) return NONE;
  const body = Math.abs(v).toFixed(digits);
  return v < 0 ? `-${body}` : `+${body}`;
}

/** A count with its noun, plural unless one: '1 query', '3 queries'. */
export function counted(n, one, many) {
  return `${count(n)} ${Number(n) === 1 ? one : many}`;
}
