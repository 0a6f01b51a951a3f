// Decode localmap wire messages (docs/wire-format.md) in Node with @msgpack/msgpack.
//
// The three pitfalls, each handled below:
//  1. stamp_ns (host UNIX ns, ~1.8e18) is beyond 2^53: as a JS number it silently rounds to
//     the nearest 256 ns. Decode with useBigInt64 so every 64-bit int is a BigInt.
//  2. Arrays travel as msgpack bin, which @msgpack/msgpack returns as a view into the message:
//     its byteOffset is wherever the bin sits, usually not a multiple of 4, and a Float32Array
//     or Uint16Array cannot start there (RangeError). Copy the bytes first.
//  3. Node's small Buffers share one pooled ArrayBuffer: `buf.buffer` is the whole pool, not
//     the message. Always go through byteOffset/byteLength (a Buffer's .slice() is a view, not
//     a copy: copy with `new Uint8Array(view)`).

import { Decoder } from "@msgpack/msgpack";

const decoder = new Decoder({ useBigInt64: true }); // pitfall 1

const LITTLE_ENDIAN = new Uint8Array(new Uint16Array([1]).buffer)[0] === 1;

export class MessageError extends Error {}

/** A little-endian typed array (Float32Array, Uint16Array, Int8Array) from a bin field. */
export function typedArray(bytes, Type, field) {
  if (!(bytes instanceof Uint8Array)) {
    throw new MessageError(`${field} is not bin`);
  }
  const size = Type.BYTES_PER_ELEMENT;
  if (bytes.byteLength % size !== 0) {
    throw new MessageError(`${field} is ${bytes.byteLength} bytes, not a multiple of ${size}`);
  }
  const n = bytes.byteLength / size;
  if (LITTLE_ENDIAN || size === 1) {
    // Pitfalls 2 and 3: copy exactly byteOffset..byteOffset+byteLength into a fresh, aligned
    // ArrayBuffer of its own (new Uint8Array(view) copies; Buffer.prototype.slice would not).
    const copy = new Uint8Array(bytes);
    return new Type(copy.buffer, 0, n);
  }
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const out = new Type(n);
  const get = { 2: "getUint16", 4: "getFloat32" }[size];
  for (let i = 0; i < n; i++) out[i] = view[get](i * size, true);
  return out;
}

function unpack(payload, schema, version) {
  let m;
  try {
    m = decoder.decode(payload);
  } catch (e) {
    throw new MessageError(`not msgpack: ${e.message}`);
  }
  if (m === null || typeof m !== "object" || Array.isArray(m)) {
    throw new MessageError("top level is not a map");
  }
  if (m.schema !== schema) throw new MessageError(`schema ${m.schema}, expected ${schema}`);
  if (m.version !== version) throw new MessageError(`version ${m.version} is not supported`);
  return m;
}

/** Ints that fit in 32 bits decode as numbers, 64-bit ones as BigInt: one type per field. */
const big = (v) => (typeof v === "bigint" ? v : BigInt(v));
const num = (v) => (typeof v === "bigint" ? Number(v) : v);

/** Scan v1: ranges/angles Float32Array (m, rad), raw Uint16Array, stamp_ns BigInt, and
 * intensities Float32Array when the scan has them. */
export function decodeScan(payload) {
  const m = unpack(payload, "localmap.Scan", 1);
  const ranges = typedArray(m.ranges, Float32Array, "ranges");
  const angles = typedArray(m.angles, Float32Array, "angles");
  if (ranges.length !== angles.length) {
    throw new MessageError(`${ranges.length} ranges but ${angles.length} angles`);
  }
  const raw = typedArray(m.raw ?? new Uint8Array(0), Uint16Array, "raw");
  // Optional: per-beam intensities (a device with ME); absent from a scan without them.
  // Optional, multi-echo: echo_ranges and echo_intensities, three a beam (NaN past its last).
  const extra = {};
  for (const [key, per] of [["intensities", 1], ["echo_ranges", 3], ["echo_intensities", 3]]) {
    if (m[key] === undefined) continue;
    extra[key] = typedArray(m[key], Float32Array, key);
    if (extra[key].length !== per * ranges.length) {
      throw new MessageError(`${extra[key].length} ${key} for ${ranges.length} ranges`);
    }
  }
  return {
    ...m,
    ...extra,
    seq: num(m.seq),
    stamp_ns: big(m.stamp_ns),
    device_stamp_ms: num(m.device_stamp_ms ?? 0),
    time_increment: m.time_increment ?? 0,
    scan_time: m.scan_time ?? 0,
    ranges,
    angles,
    raw,
    device: { model: "", serial: "", firmware: "", protocol: "", ...(m.device ?? {}) },
  };
}

/** Grid v1: data Int8Array (index = col + row * width), stamp_ns BigInt; read `values`. */
export function decodeGrid(payload) {
  const m = unpack(payload, "localmap.Grid", 1);
  const data = typedArray(m.data, Int8Array, "data");
  if (data.length !== m.width * m.height) {
    throw new MessageError(`${data.length} cells for ${m.width} x ${m.height}`);
  }
  return { ...m, seq: num(m.seq), stamp_ns: big(m.stamp_ns), scan_seq: num(m.scan_seq), data };
}
