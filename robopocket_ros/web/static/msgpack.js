// A small msgpack encoder/decoder for protocol v1 (docs/phone-protocol.md).
//
// encode(value) -> Uint8Array, decode(Uint8Array) -> value.
// - Safe-integer JS numbers encode as msgpack ints, other numbers as float64; wrap a value
//   as `new Float(x)` to force float64 (poses, gripper width, intrinsics).
// - BigInt encodes as int64/uint64; 64-bit ints beyond 2^53 decode to BigInt, so a ping's
//   server_ns echoes exactly.
// - Uint8Array (or ArrayBuffer) <-> bin; plain objects <-> maps with string keys; arrays;
//   null (and undefined) -> nil; booleans; strings as UTF-8 str. Map entries whose value is
//   undefined are left out. Ext types are not supported (decode throws).

/** A number that always encodes as msgpack float64. */
export class Float {
  constructor(value) {
    this.value = Number(value);
  }
}

const utf8Encoder = new TextEncoder();
const utf8Decoder = new TextDecoder('utf-8', { fatal: true });

/** A growable byte buffer with big-endian writers. */
class Writer {
  constructor() {
    this.bytes = new Uint8Array(256);
    this.view = new DataView(this.bytes.buffer);
    this.length = 0;
  }

  reserve(n) {
    if (this.length + n <= this.bytes.length) return;
    let size = this.bytes.length * 2;
    while (size < this.length + n) size *= 2;
    const bigger = new Uint8Array(size);
    bigger.set(this.bytes.subarray(0, this.length));
    this.bytes = bigger;
    this.view = new DataView(bigger.buffer);
  }

  u8(v) { this.reserve(1); this.view.setUint8(this.length, v); this.length += 1; }
  u16(v) { this.reserve(2); this.view.setUint16(this.length, v); this.length += 2; }
  u32(v) { this.reserve(4); this.view.setUint32(this.length, v); this.length += 4; }
  u64(v) { this.reserve(8); this.view.setBigUint64(this.length, v); this.length += 8; }
  i64(v) { this.reserve(8); this.view.setBigInt64(this.length, v); this.length += 8; }
  f64(v) { this.reserve(8); this.view.setFloat64(this.length, v); this.length += 8; }
  raw(b) { this.reserve(b.length); this.bytes.set(b, this.length); this.length += b.length; }

  result() { return this.bytes.slice(0, this.length); }
}

/** Encode one value as msgpack bytes. */
export function encode(value) {
  const out = new Writer();
  write(out, value);
  return out.result();
}

function write(out, value) {
  if (value === null || value === undefined) out.u8(0xc0);
  else if (value === false) out.u8(0xc2);
  else if (value === true) out.u8(0xc3);
  else if (value instanceof Float) { out.u8(0xcb); out.f64(value.value); }
  else if (typeof value === 'number') writeNumber(out, value);
  else if (typeof value === 'bigint') writeBigInt(out, value);
  else if (typeof value === 'string') writeString(out, value);
  else if (value instanceof Uint8Array) writeBin(out, value);
  else if (value instanceof ArrayBuffer) writeBin(out, new Uint8Array(value));
  else if (Array.isArray(value)) writeArray(out, value);
  else if (typeof value === 'object') writeMap(out, value);
  else throw new TypeError(`msgpack cannot encode a ${typeof value}`);
}

function writeNumber(out, n) {
  if (!Number.isSafeInteger(n)) { out.u8(0xcb); out.f64(n); return; }
  if (n >= 0) {
    if (n < 0x80) out.u8(n);
    else if (n <= 0xff) { out.u8(0xcc); out.u8(n); }
    else if (n <= 0xffff) { out.u8(0xcd); out.u16(n); }
    else if (n <= 0xffffffff) { out.u8(0xce); out.u32(n); }
    else { out.u8(0xcf); out.u64(BigInt(n)); }
  } else if (n >= -32) out.u8(n & 0xff);
  else if (n >= -0x80) { out.u8(0xd0); out.u8(n & 0xff); }
  else if (n >= -0x8000) { out.u8(0xd1); out.u16(n & 0xffff); }
  else if (n >= -0x80000000) { out.u8(0xd2); out.u32(n >>> 0); }
  else { out.u8(0xd3); out.i64(BigInt(n)); }
}

function writeBigInt(out, n) {
  if (n >= -(2n ** 63n) && n < 0n) { out.u8(0xd3); out.i64(n); }
  else if (n >= 0n && n < 2n ** 64n) { out.u8(0xcf); out.u64(n); }
  else throw new RangeError(`msgpack cannot encode ${n}: beyond 64 bits`);
}

function writeHeader(out, length, fix, fixMax, codes) {
  // codes: [8-bit, 16-bit, 32-bit] type bytes (8-bit may be null for arrays and maps).
  if (length <= fixMax) out.u8(fix | length);
  else if (codes[0] !== null && length <= 0xff) { out.u8(codes[0]); out.u8(length); }
  else if (length <= 0xffff) { out.u8(codes[1]); out.u16(length); }
  else { out.u8(codes[2]); out.u32(length); }
}

function writeString(out, s) {
  const bytes = utf8Encoder.encode(s);
  writeHeader(out, bytes.length, 0xa0, 31, [0xd9, 0xda, 0xdb]);
  out.raw(bytes);
}

function writeBin(out, bytes) {
  writeHeader(out, bytes.length, 0xc4, -1, [0xc4, 0xc5, 0xc6]);
  out.raw(bytes);
}

function writeArray(out, items) {
  writeHeader(out, items.length, 0x90, 15, [null, 0xdc, 0xdd]);
  for (const item of items) write(out, item);
}

function writeMap(out, map) {
  const entries = Object.entries(map).filter(([, v]) => v !== undefined);
  writeHeader(out, entries.length, 0x80, 15, [null, 0xde, 0xdf]);
  for (const [key, value] of entries) {
    writeString(out, key);
    write(out, value);
  }
}

/** Decode exactly one msgpack value from bytes (throws on truncated or trailing data). */
export function decode(bytes) {
  const data = bytes instanceof Uint8Array ? bytes : new Uint8Array(bytes);
  const view = new DataView(data.buffer, data.byteOffset, data.byteLength);
  const reader = { data, view, pos: 0 };
  const value = read(reader);
  if (reader.pos !== data.length) {
    throw new Error(`msgpack: ${data.length - reader.pos} bytes after the value`);
  }
  return value;
}

function take(r, n) {
  if (r.pos + n > r.data.length) throw new Error('msgpack: data ends inside a value');
  const at = r.pos;
  r.pos += n;
  return at;
}

function int64(big) {
  const asNumber = Number(big);
  return Number.isSafeInteger(asNumber) ? asNumber : big;
}

function read(r) {
  const code = r.view.getUint8(take(r, 1));
  if (code < 0x80) return code;
  if (code >= 0xe0) return code - 0x100;
  if (code >= 0xa0 && code <= 0xbf) return readString(r, code & 0x1f);
  if (code >= 0x90 && code <= 0x9f) return readArray(r, code & 0x0f);
  if (code >= 0x80 && code <= 0x8f) return readMap(r, code & 0x0f);
  switch (code) {
    case 0xc0: return null;
    case 0xc2: return false;
    case 0xc3: return true;
    case 0xc4: return readBin(r, r.view.getUint8(take(r, 1)));
    case 0xc5: return readBin(r, r.view.getUint16(take(r, 2)));
    case 0xc6: return readBin(r, r.view.getUint32(take(r, 4)));
    case 0xca: return r.view.getFloat32(take(r, 4));
    case 0xcb: return r.view.getFloat64(take(r, 8));
    case 0xcc: return r.view.getUint8(take(r, 1));
    case 0xcd: return r.view.getUint16(take(r, 2));
    case 0xce: return r.view.getUint32(take(r, 4));
    case 0xcf: return int64(r.view.getBigUint64(take(r, 8)));
    case 0xd0: return r.view.getInt8(take(r, 1));
    case 0xd1: return r.view.getInt16(take(r, 2));
    case 0xd2: return r.view.getInt32(take(r, 4));
    case 0xd3: return int64(r.view.getBigInt64(take(r, 8)));
    case 0xd9: return readString(r, r.view.getUint8(take(r, 1)));
    case 0xda: return readString(r, r.view.getUint16(take(r, 2)));
    case 0xdb: return readString(r, r.view.getUint32(take(r, 4)));
    case 0xdc: return readArray(r, r.view.getUint16(take(r, 2)));
    case 0xdd: return readArray(r, r.view.getUint32(take(r, 4)));
    case 0xde: return readMap(r, r.view.getUint16(take(r, 2)));
    case 0xdf: return readMap(r, r.view.getUint32(take(r, 4)));
    default: throw new Error(`msgpack: unsupported type byte 0x${code.toString(16)}`);
  }
}

function readString(r, n) {
  const at = take(r, n);
  return utf8Decoder.decode(r.data.subarray(at, at + n));
}

function readBin(r, n) {
  const at = take(r, n);
  return r.data.slice(at, at + n);
}

function readArray(r, n) {
  if (n > r.data.length - r.pos) throw new Error('msgpack: array longer than the data');
  const items = new Array(n);
  for (let i = 0; i < n; i += 1) items[i] = read(r);
  return items;
}

function readMap(r, n) {
  if (2 * n > r.data.length - r.pos) throw new Error('msgpack: map longer than the data');
  const map = {};
  for (let i = 0; i < n; i += 1) {
    const key = read(r);
    if (typeof key !== 'string') throw new Error('msgpack: map keys must be strings');
    // defineProperty: a key such as "__proto__" becomes data, never the prototype.
    Object.defineProperty(map, key, { value: read(r), enumerable: true, writable: true,
                                      configurable: true });
  }
  return map;
}
