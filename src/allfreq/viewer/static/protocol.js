// The viewer's side of the wire protocol (allfreq.viewer.protocol): binary frames with an 80-byte header,
// float16 payloads, and the JSON messages it sends.
export const HEADER_BYTES = 80;
export const KIND_TRANSFER = 1, KIND_INSET = 2, KIND_REFERENCE = 3, KIND_LIGHT = 4;

// float16 bit pattern -> value, every one of the 65,536 (subnormals, infinities and NaN included)
export const HALF = new Float32Array(65536);
for (let h = 0; h < 65536; h++) {
  const s = h & 0x8000 ? -1 : 1, e = (h >> 10) & 0x1f, m = h & 0x3ff;
  HALF[h] = e === 0 ? s * m * 2 ** -24 : e === 31 ? (m ? NaN : s * Infinity) : s * (1 + m / 1024) * 2 ** (e - 15);
}

// A frame's header: kind, sequence number, requests dropped, two sizes (a, b: objects and K for a transfer
// frame, width and height for an image), the float16 scale, the server's and the kernel's milliseconds, the
// light terms M, the light rotation R (row-major) and the sharp lights' count.
export function header(buf) {
  const dv = new DataView(buf);
  return {
    dv,
    kind: dv.getUint32(4, true), seq: dv.getUint32(8, true), dropped: dv.getUint32(12, true),
    a: dv.getUint32(16, true), b: dv.getUint32(20, true), scale: dv.getFloat32(24, true),
    serverMs: dv.getFloat32(28, true), kernelMs: dv.getFloat32(32, true), terms: dv.getUint32(36, true),
    rotation: [...Array(9).keys()].map((i) => dv.getFloat32(40 + 4 * i, true)),
    lights: dv.getUint32(76, true),
  };
}

// The sharp lights after a transfer frame's t payload (at byte `off`): nl directions, then nl powers (RGB),
// float32, padded to the shader's 16 lights.
export function readLights(dv, off, nl) {
  const dirs = new Float32Array(48), power = new Float32Array(48);
  for (let j = 0; j < nl; j++)
    for (let c = 0; c < 3; c++) {
      dirs[3 * j + c] = dv.getFloat32(off + 4 * (3 * j + c), true);
      power[3 * j + c] = dv.getFloat32(off + 4 * (3 * nl + 3 * j + c), true);
    }
  return { dirs, power };
}

// A kind-4 frame's three lights (whole, smooth rest, blurred: { idx, val } or null), and where the sharp
// lights begin (allfreq.viewer.protocol.pack_light_frame).
export function readLightFrame(buf, count) {
  const dv = new DataView(buf), lights = [];
  let off = HEADER_BYTES;
  for (let c = 0; c < count; c++) {
    const m = dv.getUint32(off, true);
    off += 4;
    if (!m) { lights.push(null); continue; }
    lights.push({ idx: new Uint32Array(buf.slice(off, off + 4 * m)),
                  val: new Float32Array(buf.slice(off + 4 * m, off + 16 * m)) });
    off += 16 * m;
  }
  return { lights, off };
}

// clusters: the page holds the compressed objects' weights (readWeights) and takes their light projections
export const lightMessage = (st) => ({ type: "light", env: st.env, yaw: st.yaw, pitch: st.pitch, terms: st.terms,
                                       k: st.k, inset: st.inset, side: st.side,
                                       ...(st.clusters && st.side === "server" ? { clusters: true } : {}) });

// A compressed object's labels and 8-bit weights (/api/weights/{i}: "AFW2", V, K, C, B, flags;
// allfreq.viewer.server): each cluster's weight scales come folded into the frames' projections
export function readWeights(buf) {
  const dv = new DataView(buf);
  if (dv.getUint32(0, true) !== 0x32574641) throw new Error("not a weights payload (AFW2)"); // "AFW2"
  const [V, K, C, B, flags] = [4, 8, 12, 16, 20].map((o) => dv.getUint32(o, true));
  const wBytes = V * K * B, at = 24 + 4 * V + wBytes + ((4 - (wBytes % 4)) % 4);
  return { V, K, C, B, lab: new Uint32Array(buf, 24, V), w: new Int8Array(buf, 24 + 4 * V, V * K * B),
           tint: flags & 2 ? new Uint16Array(buf, at, V * K * 3) : null, halves: flags & 2 ? 2 : 1 };
}

// float32 -> float16 bit pattern (round to nearest; subnormals kept, overflow to infinity)
const F32 = new Float32Array(1), U32 = new Uint32Array(F32.buffer);
export function toHalf(x) {
  F32[0] = x;
  const b = U32[0], s = (b >>> 16) & 0x8000, e = ((b >>> 23) & 0xff) - 112, m = b & 0x7fffff;
  if (e >= 31) return ((b >>> 23) & 0xff) === 0xff && m ? s | 0x7e00 : s | 0x7c00;
  if (e <= 0) {
    if (e < -10) return s;
    const mm = m | 0x800000, sh = 14 - e;
    return s | ((mm >> sh) + ((mm >> (sh - 1)) & 1));
  }
  return (s | (e << 10) | (m >> 13)) + ((m >> 12) & 1);
}

// t (V, k, 3) of a compressed object from its light projections in a transfer frame (at byte `off`;
// allfreq.viewer.protocol.pack_projections: a base f32, the scales (C, k, H, 2) float16, the numbers
// (C, k, B + 1, H, 3) int8, each cluster's weight scales folded in) and its 8-bit weights (readWeights), as
// allfreq.compress.expand: each vertex's cluster's mean projection plus its B weighted ones, the bounce half
// (H = 2) times the vertex's tint, in units of the frame's `frameScale`. Returns the float16 bits of t / s and s,
// a power of two that keeps them inside float16's range (the object's own scale, on top of the frame's), t and
// the bytes read. Its arrays are cw's own, made again only when k changes (72 MB at 1M vertices: not a new one
// each light change); the bits are read before the next call (uploadTransfer copies them).
export function expandClusters(cw, buf, off, k, frameScale) {
  const { V, K, B, C, lab, w, tint, halves } = cw, H = halves, stride = (B + 1) * 3 * H;
  const ns = C * k * H * 2, n = C * k * stride, base = new DataView(buf).getFloat32(off, true);
  const sc = new Uint16Array(buf, off + 4, ns), q = new Int8Array(buf, off + 4 + 2 * ns, n);
  const used = 4 + 2 * ns + n, step = base / frameScale / 127;
  if (!cw.P || cw.P.length !== n) cw.P = new Float32Array(n);
  const P = cw.P;
  for (let ck = 0; ck < C * k; ck++) // the mean's scale (vector 0) and the vectors' (1..B), per half
    for (let h = 0; h < H; h++) {
      const s0 = HALF[sc[(ck * H + h) * 2]] * step, s1 = HALF[sc[(ck * H + h) * 2 + 1]] * step;
      for (let b = 0; b <= B; b++) {
        const i = ((ck * (B + 1) + b) * H + h) * 3, s = b ? s1 : s0;
        P[i] = q[i] * s; P[i + 1] = q[i + 1] * s; P[i + 2] = q[i + 2] * s;
      }
    }
  if (!cw.t || cw.t.length !== V * k * 3) { cw.t = new Float32Array(V * k * 3); cw.bits = new Uint16Array(V * k * 3); }
  const t = cw.t;
  for (let v = 0; v < V; v++) { // scalar sums: 3-4× faster in V8 than a small accumulator array
    const c = lab[v];
    for (let kk = 0; kk < k; kk++) {
      let p = (c * k + kk) * stride;
      const wb = (v * K + kk) * B, o = (v * k + kk) * 3;
      let r = P[p], g = P[p + 1], bl = P[p + 2];
      if (H === 1) {
        for (let b = 0; b < B; b++) {
          p += 3;
          const wt = w[wb + b];
          r += wt * P[p]; g += wt * P[p + 1]; bl += wt * P[p + 2];
        }
      } else { // the bounce half after the direct one, tinted per vertex
        let rb = P[p + 3], gb = P[p + 4], bb = P[p + 5];
        for (let b = 0; b < B; b++) {
          p += 6;
          const wt = w[wb + b];
          r += wt * P[p]; g += wt * P[p + 1]; bl += wt * P[p + 2];
          rb += wt * P[p + 3]; gb += wt * P[p + 4]; bb += wt * P[p + 5];
        }
        const tb = (v * K + kk) * 3;
        r += HALF[tint[tb]] * rb; g += HALF[tint[tb + 1]] * gb; bl += HALF[tint[tb + 2]] * bb;
      }
      t[o] = r; t[o + 1] = g; t[o + 2] = bl;
    }
  }
  let top = 0;
  for (let i = 0; i < t.length; i++) { const a = Math.abs(t[i]); if (a > top) top = a; }
  const s = top > 2 ** 15 ? 2 ** (Math.ceil(Math.log2(top)) - 15) : 1, inv = 1 / s, out = cw.bits;
  for (let i = 0; i < t.length; i++) out[i] = toHalf(t[i] * inv);
  return { bits: out, scale: s, t, bytes: used + ((4 - (used % 4)) % 4) };
}

export const referenceMessage = (st, eye, width, height, cube) => ({
  type: "reference", env: st.env, yaw: st.yaw, pitch: st.pitch, terms: st.terms,
  camera: { origin: eye, target: st.cam.target, up: [0, 1, 0], fov: st.cam.fov },
  width, height, cube, background: st.background });

// Where the payloads come from: the server's routes (/api/...), or, in a static export (allfreq export: its
// index.html names the data folder in <meta name="allfreq-static">), the files the export wrote there. The
// export's scene.json lists them ("export": {"files": {route: file}}); gzip files are inflated here (checked by
// their magic bytes: a host that serves them with Content-Encoding has inflated them already).
// An embedding page (the notebook widget, allfreq.viewer.widget) names every payload by an absolute URL (blob:)
// instead, scene.json in the meta's data-scene.
const meta = typeof document === "undefined" ? null : document.querySelector('meta[name="allfreq-static"]');
export const STATIC = meta ? meta.content || "data/" : null;
const SCENE = meta?.dataset.scene || null;
export const EMBEDDED = Boolean(SCENE);
const resolve = (file) => (/^[a-z]+:/.test(file) ? file : STATIC + file);
let files = null;

export async function fetchData(route, kind) {
  const url = STATIC ? (route === "/api/scene" ? SCENE || STATIC + "scene.json" : resolve(files?.[route])) : route;
  if (STATIC && route !== "/api/scene" && !files?.[route]) throw new Error(`${route}: not in this export`);
  const r = await fetch(url);
  if (!r.ok) throw new Error(`${url}: HTTP ${r.status}${r.status === 409 ? `: ${await r.text()}` : ""}`);
  if (kind === "json") {
    const info = await r.json();
    if (STATIC) files = info.export.files;
    return info;
  }
  const buf = await r.arrayBuffer(), head = new Uint8Array(buf, 0, Math.min(2, buf.byteLength));
  if (!url.endsWith(".gz") || head[0] !== 0x1f || head[1] !== 0x8b) return buf;
  return new Response(new Blob([buf]).stream().pipeThrough(new DecompressionStream("gzip"))).arrayBuffer();
}
