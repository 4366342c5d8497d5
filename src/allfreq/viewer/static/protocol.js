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

export const lightMessage = (st) => ({ type: "light", env: st.env, yaw: st.yaw, pitch: st.pitch, terms: st.terms,
                                       k: st.k, inset: st.inset, side: st.side });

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
