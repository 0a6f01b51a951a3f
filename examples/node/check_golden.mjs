// Check this directory's decoder against the golden vectors in tests/data: decode each
// .msgpack, compare with its .json (every field, exactly), print one line per vector and exit
// non-zero on any difference. Run: npm ci && node check_golden.mjs
//
// The .json files hold stamp_ns as a 19-digit number, which JSON.parse would round like any
// double (pitfall 1 again): big integers are parsed losslessly, as BigInt.

import { readFileSync } from "node:fs";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

import { decodeGrid, decodeScan } from "./localmap.mjs";

const DATA = join(dirname(fileURLToPath(import.meta.url)), "..", "..", "tests", "data");
const SPECIAL = { inf: Infinity, "-inf": -Infinity, nan: NaN };

/** JSON.parse, but integers beyond 2^53 become BigInt and "inf"/"-inf"/"nan" floats. */
export function parseGoldenJson(text) {
  const quoted = text.replace(/([:[,]\s*)(-?\d{16,})(?=\s*[,}\]])/g, '$1"$2n"');
  return JSON.parse(quoted, (_key, v) => {
    if (typeof v !== "string") return v;
    if (/^-?\d+n$/.test(v)) return BigInt(v.slice(0, -1));
    return v in SPECIAL ? SPECIAL[v] : v;
  });
}

/** The first difference between a decoded message and the golden JSON, or null. */
function difference(got, want, path) {
  if (ArrayBuffer.isView(got)) got = Array.from(got);
  if (Array.isArray(want)) {
    if (!Array.isArray(got)) return `${path}: expected a list, got ${typeof got}`;
    if (got.length !== want.length) return `${path}: ${got.length} items, expected ${want.length}`;
    for (let i = 0; i < want.length; i++) {
      const d = difference(got[i], want[i], `${path}[${i}]`);
      if (d) return d;
    }
    return null;
  }
  if (want !== null && typeof want === "object") {
    if (got === null || typeof got !== "object") return `${path}: expected a map`;
    for (const k of new Set([...Object.keys(want), ...Object.keys(got)])) {
      if (!(k in want)) return `${path}.${k}: not in the golden vector`;
      if (!(k in got)) return `${path}.${k}: missing`;
      const d = difference(got[k], want[k], `${path}.${k}`);
      if (d) return d;
    }
    return null;
  }
  if (typeof got !== typeof want) {
    return `${path}: ${typeof got} ${String(got)}, expected ${typeof want} ${String(want)}`;
  }
  return Object.is(got, want) || got === want ? null : `${path}: ${got}, expected ${want}`;
}

function check(name, decode, summary) {
  const payload = readFileSync(join(DATA, `${name}.msgpack`));
  const want = parseGoldenJson(readFileSync(join(DATA, `${name}.json`), "utf8"));
  // Decode twice: from the file's Buffer, and from a copy in Node's shared pool (pitfall 3).
  const pooled = Buffer.from(payload);
  for (const [how, buf] of [["file", payload], ["pooled", pooled]]) {
    const diff = difference(decode(buf), want, name);
    if (diff) {
      console.log(`${name}: FAIL (${how} buffer) ${diff}`);
      return false;
    }
  }
  console.log(`${name}: ok, ${summary(decode(pooled))}`);
  return true;
}

const scanSummary = (s) => `seq ${s.seq}, stamp_ns ${s.stamp_ns}, ${s.ranges.length} beams`;
const gridSummary = (g) => `seq ${g.seq}, stamp_ns ${g.stamp_ns}, ${g.width} x ${g.height} cells`;
const results = [
  check("scan_v1", decodeScan, scanSummary),
  check("scan_v1_intensity", decodeScan, scanSummary),
  check("scan_v1_echoes", decodeScan, scanSummary),
  check("grid_v1", decodeGrid, gridSummary),
];
process.exitCode = results.every(Boolean) ? 0 : 1;
