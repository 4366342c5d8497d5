// allfreq viewer: WebGL2 page for a .prt file served by `allfreq view` (an ES module; no build step).
//
// The geometry, the per-vertex t_k (float16, streamed by the server) and the view maps G_k (a float texture)
// live here; the fragment shader evaluates sum_k G_k(wo) t_k per pixel exactly as allfreq.render.render_prt
// does (same frame, same concentric map, same bilinear lookup with clamped edges), so orbiting needs no
// server. Conventions (docs/conventions.md): cube faces +X -X +Y -Y +Z -Z in OpenGL's orientation (row 0 on
// top), so they upload as they are; the camera is a look-at camera with a horizontal field of view; the light
// rotation R turns the environment into L(R^T d).
//
// Modules: shaders.js (GLSL), gl.js (programs, textures, uploads), protocol.js (frames and messages),
// camera.js (orbit camera, the sharp lights' taps), controls.js (panel and pointer).
import { basis, eye, orbit, rad, taps, viewProj } from "./camera.js";
import { $, attachPointer, buildControls, showLight, showTerms } from "./controls.js";
import { accumTarget, environmentTexture, frameTexture, imageTexture, lightsTarget, objectTexture, occluderTextures,
         programs, smoothTexture, uploadObject, uploadTransfer } from "./gl.js";
import { LightBase, ihaarCube } from "./envlight.js";
import { GpuLight, gpuUnavailable } from "./gpulight.js";
import { EMBEDDED, HALF, HEADER_BYTES, KIND_INSET, KIND_LIGHT, KIND_REFERENCE, KIND_TRANSFER, STATIC, fetchData, header,
         expandClusters, lightMessage, readLightFrame, readLights, readWeights, referenceMessage } from "./protocol.js";

const canvas = $("view");
const MAX_K = 8;
const SLOW_FRAME_MS = 30; // a full frame slower than this: drags draw coarse triangles at a lower resolution
const DRAG_SCALE = 0.5;    // ... of this scale per axis (a quarter of the pixels)
// ... where near-mirror objects (--glossy lobe) take their window per vertex, this many samples a vertex (a
// full frame takes lobe_samples, 16, a pixel; docs/viewer.md, "Near-mirror objects")
const LOBE_DRAG_SAMPLES = 8;
// ... and where the page is slow, a still view spreads a pixel's lobe_samples over frames of this many each
// (accumulated: the running mean of the frames' estimates, exactly the lobe_samples estimate once all are in).
// In SwiftShader a frame then costs about 1.25× the frame without the window (2 samples: 1.5–1.7×; all 16 in
// one frame: 3.5–4.3×), and a still view settles in 16 frames (docs/viewer.md, "Near-mirror objects")
const LOBE_FRAME_SAMPLES = 1;

const api = {
  ready: false,
  stats: { updates: 0, relightMs: null, serverMs: null, latencyMs: null, bytes: null, dropped: 0,
           references: 0, errors: [], draws: 0, lastSeq: 0, latencies: [], serverTimes: [], breakdown: [],
           lightsMs: [], occluders: null },
};
window.allfreq = api;

function status(text, ok) {
  const el = $("status");
  el.textContent = text;
  el.className = ok ? "ok" : "";
}

const srgb = (x) => {
  x = Math.min(Math.max(x, 0), 1);
  return x <= 0.0031308 ? 12.92 * x : 1.055 * Math.pow(x, 1 / 2.4) - 0.055;
};

const gl = canvas.getContext("webgl2", { antialias: false, preserveDrawingBuffer: true, alpha: false });
if (!gl) status("WebGL2 is not available in this browser");
else start();

function start() {
  gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
  let progs = programs(gl);
  // a one-pixel readPixels waits for the GPU's work (the light change's and the frame's timings include it)
  const px = new Uint8Array(4);
  const sync = () => gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);

  // a texture's addressing as RELIEF_GLSL's manual lookups take it (allfreq.texture: repeat, mirror, clamp)
  const WRAP_CODE = { repeat: 0, mirror: 1, clamp: 2 };

  // ----------------------------------------------------------------------------------------- state
  const st = {
    info: null, objects: [], ws: null, seq: 0, sentAt: new Map(),
    env: 0, yaw: 0, pitch: 0, terms: 200, k: 1, exposure: 0, background: true, inset: false,
    scale: 1, rotation: [1, 0, 0, 0, 1, 0, 0, 0, 1], lights: 0, lightDirs: null, lightPow: null, taps: new Map(),
    envTex: null, envScale: 1, envLoaded: -1,
    refTex: null, refScale: 1, showRef: false, refSeq: 0,
    cam: { target: [0, 0, 0], radius: 1, azimuth: 0, elevation: 0, fov: 40 },
    dirty: true, drawTimes: [], pass: 0, refine: false, acc: null, accOk: true,
    // the light side: "server" (it relights and streams t) or "page" (envlight.js makes the lights from the
    // environment's base cubes, gpulight.js meets them: nothing crosses the network); ?side=server|page forces
    // one, else the page measures both at load and keeps the faster. A static export has the page's side only.
    side: "server", sideAsked: STATIC ? "page" : new URLSearchParams(location.search).get("side") || "auto",
    gpu: null, lightBase: null, sideNote: "", waiter: null, choosing: !STATIC, localStale: false,
    // the server side with compressed objects: the page holds their weights and the server sends the light's
    // projections on their clusters in 8 bits (0.97 MB at 1M vertices, 1.94 MB where the bounce tint varies by
    // vertex, against 24 MB of t), summed here (expandClusters)
    clusters: false,
  };

  function setCamera(origin, target, fov) {
    st.cam = orbit(origin, target, fov ?? st.cam.fov);
    viewChanged();
  }

  // ----------------------------------------------------------------------------------------- loading

  // every payload through fetchData: the server's routes, or a static export's files (protocol.js)
  async function load() {
    st.info = await fetchData("/api/scene", "json");
    if (STATIC) for (const id of ["reference", "ref-width", "show-ref"]) $(id).closest("label, .row").hidden = true;
    st.info.max_k = Math.min(st.info.max_k, MAX_K); // vertex attributes: position, normal, tangent and 8 t_k
    await upload();
    const c = st.info.camera;
    setCamera(c.origin, c.target, c.fov);
    st.k = st.info.max_k;
    st.terms = Math.min(200, st.info.max_terms);
    buildControls(st, { loadEnvironment, lightChanged, requestLight, requestReference, setLight,
                        exposureChanged: () => api.onchange?.("exposure") });
    await loadEnvironment(0);
    if (STATIC) {
      if (!st.gpu) throw new Error(`this page relights on the GPU, and cannot here: ${st.sideNote}`);
      const where = EMBEDDED ? "notebook widget" : "static export";
      $("light-side").textContent = `page (GPU memory ${(st.gpu.bytes / 2 ** 20).toFixed(0)} MiB; ${where})`;
      status(EMBEDDED ? "notebook widget: relit on this GPU" : "static export: no server", true);
      requestLight();
    } else connect();
  }

  // Everything the GPU holds, from the payloads (again after a lost context: fetched again, from the browser's
  // cache where it kept them).
  async function upload() {
    const [geo, vms, tabs, bits] = await Promise.all([fetchData("/api/geometry"), fetchData("/api/viewmaps"),
                                                     fetchData("/api/brdftables"), fetchData("/api/visbits")]);
    const at = { geo: 0, vms: 0, tabs: 0, bits: 0 };
    st.objects = st.info.objects.map((o) => uploadObject(gl, o, { geo, vms, tabs, bits }, at));
    st.lobe = st.objects.find((o) => o.lobe) || null; // --glossy lobe: the frames carry the smooth light
    await loadOccluders(geo);
    await Promise.all(st.objects.map((o, i) => Promise.all((o.textures || []).map(async (t, j) => {
      const up = objectTexture(gl, t, await fetchData(`/api/texture/${i}/${j}`));
      o[{ emission: "emitTex", weight: "mixTex", metallic: "mixTex", roughness: "rghTex", opacity: "cutTex",
          normal: "nrmTex", bump: "nrmTex", occlusion: "occTex" }[t.role]
        || "baseTex"] = up;
    }))));
    await setupGpu();
    if (!st.gpu && !STATIC) await loadWeights();
  }

  // The bounce inside the near-mirrors' windows (the scene's "occluders"; allfreq.relight.PRTScene.occluders, as
  // render shades it): the windowed objects' rays, the scene's triangles and the vertices' radiance target
  // (gl.js occluderTextures); every object keeps its t in a texture for the radiance pass (occluderPass).
  // Without it (no float render target, a texture too large) the windows' blocked samples are black, as before.
  async function loadOccluders(geo) {
    st.occ = null;
    const info = st.info.occluders;
    api.stats.occluders = info ? { cube: info.cube, bytes: 0, ms: null, note: info.note } : null;
    if (!info) return;
    if (!info.objects.length) { console.warn(`the windows' bounce is left out: ${info.note}`); return; }
    const why = gpuUnavailable(gl);
    const made = why ? { fail: why } : occluderTextures(gl, await fetchData("/api/occluders"), info, st.info.objects);
    if (made.fail) {
      api.stats.occluders.note = made.fail;
      console.warn(`the windows' bounce is left out: ${made.fail}`);
      return;
    }
    for (const [j, [i, t]] of made.tables.entries()) {
      st.objects[i].occ = t;
      // its hits on itself take their own window and glint (render's HitWindows): its normals and tangents
      const hit = info.hits ? info.hits[j] : null, o = st.objects[i];
      if (hit && o.bits) {
        t.frame = frameTexture(gl, geo, o.geoAt, o.vertices);
        t.lights = lightsTarget(gl, o.vertices); // null: its hits' glints are left out
        t.hit = { albedo: Float32Array.from(hit.albedo.flat()), lod: hit.lod };
        made.bytes += t.frame.bytes + (t.lights ? t.lights.bytes : 0);
      }
    }
    st.objects.forEach((o, i) => {
      o.keepT = true;
      o.gn = new Float32Array(24);
      o.gn.set(st.info.objects[i].g_normal.flat().slice(0, 24));
    });
    st.occ = made;
    api.stats.occluders.bytes = made.bytes;
  }

  // The windows' occluders' radiance for this light (allfreq.relight.PRTScene._occluder_radiance): every vertex
  // seen along its normal, one point a vertex into st.occ.rad (shaders.js OCC_RADIANCE_VS), after the light
  // change's t and sharp lights are in.
  // A slow page (software GL: 100–170 ms for the pass) keeps the last light's occluders while the pointer is
  // down, as it keeps the coarse triangles, and makes them when it is released (frame: st.occStale).
  function occluderPass() {
    if (!st.occ) return;
    if (st.interacting && st.slowFrames) { st.occStale = true; return; }
    st.occStale = false;
    const t0 = performance.now(), R = st.occ.rad;
    gl.bindFramebuffer(gl.FRAMEBUFFER, R.fb);
    gl.viewport(0, 0, R.w, R.h);
    gl.disable(gl.DEPTH_TEST);
    gl.disable(gl.BLEND);
    gl.clearColor(0, 0, 0, 0);
    gl.clear(gl.COLOR_BUFFER_BIT);
    for (const o of st.objects) {
      const tk = tTexture(o);
      if (!tk || !o.kSent) continue;
      const sharp = o.sharp && st.lights > 0 && !o.lobe; // a window's own sharp lights: not along its normal
      // (an anisotropic conductor seen along its normal: its isotropic stand-in table, as render's occluders)
      const tex = { parts: o.parts ? o.parts.count : 0, model: o.model ? 0 : sharpModel(o) };
      const { p, u } = progs.occRadiance(sharp, tex);
      gl.useProgram(p);
      gl.activeTexture(gl.TEXTURE5);
      gl.bindTexture(gl.TEXTURE_2D, tk.tex);
      gl.uniform1i(u.uTk, 5);
      gl.uniform1i(u.uTkW, tk.w);
      gl.uniform1i(u.uK, tk.k);
      gl.uniform1i(u.uKn, Math.min(o.kSent, st.k, tk.k));
      gl.activeTexture(gl.TEXTURE0);
      gl.uniform1f(u.uScale, o.gpuT ? 1 : st.scale * (o.tScale ?? 1));
      gl.uniform3fv(u["uGn[0]"], o.gn);
      gl.uniform1i(u.uStart, o.vertex_start);
      gl.uniform1i(u.uOW, R.w);
      gl.uniform2f(u.uOSize, R.w, R.h);
      if (sharp) bindSharp(u, o);
      if (o.parts) bindParts(u, o);
      gl.bindVertexArray(o.vao);
      gl.drawArrays(gl.POINTS, 0, o.vertices);
    }
    // a near-mirror's sharp lights' visibility at its vertices, for its hits' glints (OCC_LIGHTS_VS)
    for (const [i, T] of st.occ.tables) {
      const o = st.objects[i];
      if (!T.hit || !T.lights || !(st.lights > 0)) continue; // (T.hit: an object with bits, so sharp lights)
      const { p, u } = progs.occLights;
      gl.useProgram(p);
      gl.bindFramebuffer(gl.FRAMEBUFFER, T.lights.fb);
      gl.viewport(0, 0, T.lights.w, T.lights.h);
      bindSharp(u, o);
      gl.uniform1i(u.uOW, T.lights.w);
      gl.uniform2f(u.uOSize, T.lights.w, T.lights.h);
      gl.bindVertexArray(o.vao);
      gl.drawArrays(gl.POINTS, 0, o.vertices);
    }
    gl.bindVertexArray(null);
    const { p, u } = progs.occCube; // each windowed vertex's cube of the hits' radiance
    const bindOccCube = (q) => {
      for (const [unit, tex] of [[13, st.occ.faces.tex], [14, R.tex]]) {
        gl.activeTexture(gl.TEXTURE0 + unit);
        gl.bindTexture(gl.TEXTURE_2D, tex);
      }
      gl.uniform1i(q.uFaces, 13);
      gl.uniform1i(q.uOrad, 14);
      gl.uniform1i(q.uFW, st.occ.faces.w);
      gl.uniform1i(q.uORW, R.w);
      gl.uniform1i(q.uOccT, 12);
    };
    gl.useProgram(p);
    bindOccCube(u);
    gl.bindVertexArray(progs.emptyVao);
    for (const [i, T] of st.occ.tables) {
      const hit = !!(T.hit && st.smooth);
      if (hit) { // a near-mirror's hits on itself: their windows and glints (OCC_CUBE_HIT_FS)
        const o = st.objects[i], sharp = !!(T.lights && st.lights > 0);
        const { p: hp, u: q } = progs.occCubeHit(sharp, { parts: o.parts ? o.parts.count : 0 });
        gl.useProgram(hp);
        bindOccCube(q);
        gl.uniform1i(q.uOn, st.occ.n);
        gl.uniform1i(q.uStart, o.vertex_start);
        gl.uniform1i(q.uCount, o.vertices);
        gl.activeTexture(gl.TEXTURE11);
        gl.bindTexture(gl.TEXTURE_2D, T.frame.tex);
        gl.uniform1i(q.uFrame, 11);
        gl.uniform1i(q.uFrW, T.frame.w);
        gl.uniform1i(q.uFrRows, T.frame.rows);
        gl.uniform3fv(q["uAlb[0]"], T.hit.albedo);
        gl.uniform1f(q.uHitLod, T.hit.lod);
        bindSmooth(q, o);
        if (sharp) {
          bindSharp(q, o);
          gl.activeTexture(gl.TEXTURE10);
          gl.bindTexture(gl.TEXTURE_2D_ARRAY, T.lights.tex);
          gl.uniform1i(q.uLv, 10);
          gl.uniform1i(q.uLvW, T.lights.w);
          gl.activeTexture(gl.TEXTURE0);
        } else bindBitsTable(q, o); // its bits alone, for its window's visibility
        if (o.parts) bindParts(q, o);
      }
      gl.activeTexture(gl.TEXTURE12);
      gl.bindTexture(gl.TEXTURE_2D, T.rays);
      gl.bindFramebuffer(gl.FRAMEBUFFER, T.fb);
      gl.viewport(0, 0, T.w, T.h);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
      if (hit) gl.useProgram(p); // the hits' radiance alone for the next table, its textures still bound
    }
    gl.activeTexture(gl.TEXTURE0);
    gl.bindVertexArray(null);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    sync(); // the GPU's work (a light change's, not the frame's), read back from the canvas
    api.stats.occluders.ms = performance.now() - t0;
  }

  // an object's t as a texture (texel v K + k): the page's own light side's, or the streamed t's copy
  function tTexture(o) {
    if (o.gpuT) return { tex: o.gpu.out.tex, w: o.gpu.ow, k: o.gpu.K };
    const L = o.lobe || o.tHold;
    return L && L.ttex ? { tex: L.ttex, w: L.tw, k: L.tk } : null;
  }

  // The compressed objects' labels and weights, for the server side (the page sums them: expandClusters).
  async function loadWeights() {
    const cpca = st.info.objects.map((o, i) => (o.cpca ? i : -1)).filter((i) => i >= 0);
    // ?clusters=0: every vertex's t from the server, as for uncompressed objects (more bytes, no summing here:
    // the faster choice over a loopback connection)
    if (!cpca.length || new URLSearchParams(location.search).get("clusters") === "0") return;
    try {
      for (const i of cpca) st.objects[i].cw = readWeights(await fetchData(`/api/weights/${i}`));
      st.clusters = true;
    } catch (err) { // the server then sends t as for any object
      api.stats.errors.push(`weights: ${err.message || err}`);
      st.clusters = false;
    }
  }

  // A lost WebGL context (a GPU reset, a driver update, too many pages on the GPU): nothing is drawn until the
  // browser restores it; then every program, buffer and texture is made again and the light redone.
  let lost = false;
  canvas.addEventListener("webglcontextlost", (ev) => {
    ev.preventDefault(); // ask for the context back
    lost = true;
    status("the GPU context was lost: waiting for the browser to restore it");
  });
  canvas.addEventListener("webglcontextrestored", () => {
    const side = st.side;
    progs = programs(gl);
    st.gpu = null; st.lightBase = null; st.envTex = null; st.refTex = null; st.showRef = false;
    st.acc = null; st.accOk = true; st.fence = null;
    st.taps = new Map();
    upload().then(() => loadEnvironment(st.env)).then(() => {
      if (st.gpu || side === "server") st.side = side;
      lost = false;
      api.restored = (api.restored || 0) + 1;
      status("GPU context restored", true);
      requestLight();
      st.dirty = true;
    }).catch((err) => { status(String(err.message || err)); api.stats.errors.push(String(err)); });
  });

  // The page's own light side: every object's transport uploaded once (gpulight.js), or the reason it cannot.
  async function setupGpu() {
    st.needs = { sharp: st.objects.some((o) => o.sharp), plain: st.objects.some((o) => !o.sharp),
                 bounce: !!st.info.bounce, lobe: st.lobe ? st.lobe.vis_cube : 0, relief: !!st.info.relief };
    if (st.sideAsked === "server") { st.sideNote = "server (asked)"; return; }
    const why = new URLSearchParams(location.search).has("nofloat") ? "float render targets disabled (?nofloat)"
      : gpuUnavailable(gl);
    if (why) { st.sideNote = `server (${why})`; return; }
    const gpu = new GpuLight(gl, st.info.cube);
    const need = gpu.estimate(st.info.objects, st.info.keep);
    if (need.fail) { st.sideNote = `server (${need.fail})`; return; }
    for (let i = 0; i < st.objects.length; i++) {
      let fail;
      try { fail = gpu.upload(st.objects[i], await fetchData(`/api/transport/${i}`)); }
      catch (err) { fail = String(err.message || err); }
      if (fail) { st.sideNote = `server (${fail})`; return; }
    }
    st.gpu = gpu;
    st.side = "page";
  }

  async function loadEnvironment(i) {
    const [bg, base] = await Promise.all([fetchData(`/api/env/${i}`), st.gpu ? fetchData(`/api/lightbase/${i}`) : null]);
    const { tex, scale } = environmentTexture(gl, st.envTex, bg);
    st.envTex = tex;
    st.envScale = scale;
    st.envLoaded = i;
    if (base) st.lightBase = new LightBase(base);
    st.dirty = true;
  }

  // ----------------------------------------------------------------------------------------- server
  function connect() {
    const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
    ws.binaryType = "arraybuffer";
    ws.onopen = () => {
      status("connected", true);
      chooseSide().then(() => { st.choosing = false; requestLight(); });
    };
    ws.onclose = () => { status("disconnected from the server"); st.ws = null; st.lightInFlight = false; };
    ws.onmessage = (ev) => (typeof ev.data === "string" ? onText(JSON.parse(ev.data)) : onFrame(ev.data));
    st.ws = ws;
  }

  function send(msg) {
    if (!st.ws || st.ws.readyState !== WebSocket.OPEN) return false;
    msg.seq = ++st.seq;
    st.sentAt.set(msg.seq, performance.now());
    st.ws.send(JSON.stringify(msg));
    return true;
  }

  // One light request in flight: while the server relights, later changes only mark the light stale, and the
  // newest state is sent when the answer arrives (the server also drops superseded requests: latest wins).
  function requestLight() {
    if (st.side === "page" && st.lightBase) { // made in the next frame(); a newer change there supersedes it
      if (st.localStale) api.stats.dropped += 1;
      else st.localAsked = performance.now();
      st.localStale = true;
      return;
    }
    if (st.lightInFlight) { st.lightStale = true; return; }
    st.lightStale = false;
    st.lightInFlight = send(lightMessage(st));
    if (st.lightInFlight) st.lightSeq = st.seq;
  }

  // One light change on `side`, answered: its round trip in milliseconds (the page's GPU work included).
  function lightRound(side) {
    return new Promise((resolve) => {
      st.side = side;
      st.yaw += 0.25; // a new light each time: nothing cached on either side
      if (side === "page" && st.lightBase) { resolve(relightHere()); return; }
      if (!send(lightMessage(st))) { resolve(Infinity); return; }
      st.waiter = { seq: st.seq, resolve };
    });
  }

  // The faster light side, measured here (three light changes on each, the first a warm-up, the best of the
  // other two kept; no frames drawn meanwhile) unless ?side= asks for one.
  async function chooseSide() {
    const mb = st.gpu ? ` (GPU memory ${(st.gpu.bytes / 2 ** 20).toFixed(0)} MiB)` : "";
    if (!st.gpu) { st.side = "server"; $("light-side").textContent = st.sideNote; return; }
    if (st.sideAsked === "page") { $("light-side").textContent = `page${mb} (asked)`; return; }
    const yaw = st.yaw, times = { page: [], server: [] };
    for (let round = 0; round < 3; round++) // the first of each side warms it up (first uploads, first kernels)
      for (const side of ["page", "server"]) { const ms = await lightRound(side); if (round) times[side].push(ms); }
    st.yaw = yaw;
    const best = (a) => Math.min(...a);
    st.side = best(times.page) <= best(times.server) ? "page" : "server";
    api.stats.sides = { page: best(times.page), server: best(times.server) };
    $("light-side").textContent = `${st.side}${st.side === "page" ? mb : ""}: page ${best(times.page).toFixed(0)} ms, `
      + `server ${best(times.server).toFixed(0)} ms (measured)`;
    st.dirty = true;
  }

  function answered(seq, ms) {
    if (st.waiter && seq === st.waiter.seq) {
      st.waiter.resolve(ms ?? Infinity);
      st.waiter = null;
    }
  }

  function lightAnswered() {
    st.lightInFlight = false;
    if (st.lightStale) requestLight();
  }

  function onText(m) {
    if (m.type === "error") {
      if (m.seq === st.lightSeq) lightAnswered();
      api.stats.errors.push(m.message);
      status(`server: ${m.message}`);
    } else if (m.type === "progress") {
      $("ref-progress").max = m.total;
      $("ref-progress").value = m.done;
      status(`reference: ${m.done} / ${m.total} pixels`, true);
    } else if (m.type === "cancelled") {
      status("reference cancelled", true);
    }
  }

  function onFrame(buf) {
    const arrived = performance.now();
    const h = header(buf), { kind, seq, a, b, scale, serverMs } = h;
    if (kind === KIND_TRANSFER) onTransfer(buf, h, arrived);
    else if (kind === KIND_LIGHT) onLightFrame(buf, h, arrived);
    else if (kind === KIND_INSET) drawInset(new Uint16Array(buf, HEADER_BYTES, a * b * 3), a, b, scale);
    else if (kind === KIND_REFERENCE) {
      if (seq !== st.refSeq) return; // a superseded reference
      st.refTex = imageTexture(gl, st.refTex, new Uint16Array(buf, HEADER_BYTES, a * b * 3), a, b);
      st.refScale = scale;
      api.stats.references += 1;
      $("show-ref").disabled = false;
      $("show-ref").checked = true;
      st.showRef = true;
      status(`reference: ${a}×${b} in ${(serverMs / 1000).toFixed(1)} s`, true);
      st.dirty = true;
    }
  }

  function onTransfer(buf, h, arrived) {
    const { b, scale } = h;
    let off = HEADER_BYTES;
    for (const o of st.objects) {
      const k = Math.min(b, o.k);
      if (st.clusters && o.cw) { // its light projections (C, k, B + 1, H, 3) in 8 bits: its weights summed here
        const e = expandClusters(o.cw, buf, off, k, scale);
        uploadTransfer(gl, o, e.bits, k, MAX_K);
        o.tScale = e.scale;
        off += e.bytes;
      } else {
        const n = o.vertices * k * 3;
        uploadTransfer(gl, o, new Uint16Array(buf, off, n), k, MAX_K);
        o.tScale = 1;
        off += n * 2;
      }
      o.gpuT = false;
    }
    lightApplied(buf, h, arrived, off, scale);
  }

  // The page's light side, all of it here: the lights made from the base cubes (envlight.js) and met by every
  // object's gather pass (gpulight.js). Returns its milliseconds.
  function relightHere() {
    const t0 = performance.now();
    const L = st.lightBase.lights(st.yaw, st.pitch, st.terms, st.needs);
    if (L.lobe) st.smooth = smoothTexture(gl, st.smooth && st.smooth.tex, L.lobe, st.lobe.vis_cube);
    if (L.moments) st.moments = L.moments;
    const made = performance.now();
    st.gpu.setLights(L.lights);
    for (const o of st.objects) {
      st.gpu.relight(o, o.sharp && L.J > 0);
      o.gpuT = true;
      o.kSent = o.k;
    }
    sync(); // the GPU's work belongs to the light change's time
    const done = performance.now(), ms = done - t0, asked = st.localAsked ?? t0;
    st.localAsked = null;
    const dirs = new Float32Array(48), power = new Float32Array(48);
    dirs.set(L.dirs.subarray(0, 48));
    power.set(L.power.subarray(0, 48));
    if (st.inset) drawInsetLight(L.lights[0] || L.lights[1]);
    const s = api.stats;
    s.updates += 1;
    s.relightMs = ms;
    s.serverMs = 0;
    s.latencyMs = done - asked; // from the change (the pointer event) to the new t on the GPU
    recordLatency(s, s.latencyMs, [0, s.latencyMs, 0], 0);
    s.lightsMs.push(made - t0); // the lights alone: rotation, resample, Haar, top M (envlight.js)
    if (s.lightsMs.length > 1000) s.lightsMs.shift();
    s.bytes = 0;
    s.lastSeq = st.lightSeq = ++st.seq;
    setLights(L.J, dirs, power, 1, L.rotation.map(Math.fround));
    occluderPass();
    $("relight-ms").textContent = `${ms.toFixed(1)} ms in the page (lights ${(made - t0).toFixed(1)} ms, GPU `
      + `${(ms - (made - t0)).toFixed(1)} ms)`;
    $("latency-ms").textContent = `${s.latencyMs.toFixed(0)} ms (no round trip)`;
    $("bytes").textContent = `0 (M = ${L.terms}; made in the page)`;
    st.dirty = true;
    st.pendingReady = true;
    return ms;
  }

  // One light change's latency, its parts (wire, page, server) and the server's time, the last 1000 kept.
  function recordLatency(s, ms, parts, serverMs) {
    s.latencies.push(ms);
    s.breakdown.push(parts);
    s.serverTimes.push(serverMs);
    if (s.latencies.length > 1000) { s.latencies.shift(); s.serverTimes.shift(); s.breakdown.shift(); }
  }

  function setLights(count, dirs, power, scale, rotation) {
    st.lights = count;
    st.lightDirs = dirs;
    st.lightPow = power;
    st.taps = new Map(); // per visibility-cube size: the lights' bilinear taps (uniform for all vertices)
    st.scale = scale;
    st.rotation = rotation;
  }

  // The server's kind-4 frame (its lights, for this page's gather pass).
  function onLightFrame(buf, h, arrived) {
    if (!st.gpu) return;
    const { lights, off } = readLightFrame(buf, h.b);
    const t0 = performance.now();
    st.gpu.setLights(lights);
    for (const o of st.objects) {
      st.gpu.relight(o, o.sharp && h.lights > 0);
      o.gpuT = true;
      o.kSent = o.k;
    }
    sync(); // the GPU's work belongs to the light change's time
    lightApplied(buf, h, arrived, off, 1, performance.now() - t0);
  }

  // `gpuMs`: the page's own relight time (its light side), else the server's kernel time is shown.
  function lightApplied(buf, h, arrived, off, scale, gpuMs) {
    const { seq, serverMs } = h, kernelMs = gpuMs ?? h.kernelMs;
    const { dirs, power } = readLights(h.dv, off, h.lights);
    setLights(h.lights, dirs, power, scale, h.rotation);
    let at = off + 24 * h.lights;
    if (st.lobe) { // the smooth light on the bits' cube, after the sharp lights (kinds 1 and 4)
      const c = st.lobe.vis_cube, n = 6 * c * c * 3;
      st.smooth = smoothTexture(gl, st.smooth && st.smooth.tex, new Float32Array(buf.slice(at, at + 4 * n)), c);
      at += 4 * n;
    }
    if (st.info.relief) // normal maps: the moments of the whole light and of its smooth rest, last
      st.moments = [new Float32Array(buf.slice(at, at + 120)), new Float32Array(buf.slice(at + 120, at + 240))];
    occluderPass();
    const s = api.stats;
    s.updates += 1;
    s.lastSeq = seq;
    s.relightMs = kernelMs;
    s.serverMs = serverMs;
    s.bytes = buf.byteLength;
    s.dropped += h.dropped;
    const sent = st.sentAt.get(seq);
    if (sent !== undefined) {
      s.latencyMs = performance.now() - sent;
      recordLatency(s, s.latencyMs, [arrived - sent, performance.now() - arrived, serverMs], serverMs);
    }
    for (const key of st.sentAt.keys()) if (key <= seq) st.sentAt.delete(key);
    $("relight-ms").textContent = `${kernelMs.toFixed(1)} ms ${gpuMs === undefined ? "on the server" : "on the GPU"}`
      + ` (server ${serverMs.toFixed(1)})`;
    $("latency-ms").textContent = s.latencyMs === null ? "–" : `${s.latencyMs.toFixed(0)} ms round trip`;
    $("bytes").textContent = `${(buf.byteLength / 1024).toFixed(0)} KiB (M = ${h.terms})`;
    $("dropped").textContent = String(s.dropped);
    st.dirty = true;
    st.pendingReady = true;
    answered(seq, s.latencyMs);
    if (seq === st.lightSeq) lightAnswered();
  }

  // The inset: an RGB cross image (h, w, 3), float16 bits (the server's frame) or values.
  function drawInset(data, w, h, scale, half = true) {
    const c = $("inset-canvas");
    c.width = w;
    c.height = h;
    const ctx = c.getContext("2d"), img = ctx.createImageData(w, h), gain = scale * 2 ** st.exposure;
    for (let i = 0; i < w * h; i++) {
      for (let ch = 0; ch < 3; ch++) {
        const x = half ? HALF[data[3 * i + ch]] : data[3 * i + ch];
        img.data[4 * i + ch] = Math.round(255 * srgb(x * gain));
      }
      img.data[4 * i + 3] = 255;
    }
    ctx.putImageData(img, 0, 0);
  }

  // The inset of the page's own M-term light: its cube (the inverse Haar transform) unfolded as the server's
  // cross (allfreq.cubemap.cube_to_cross, "hcross"; st.info.cross: each face's row, column and half turn).
  function drawInsetLight(li) {
    const n = st.info.cube, dense = new Float32Array(6 * n * n * 3);
    for (let m = 0; m < li.idx.length; m++) for (let ch = 0; ch < 3; ch++) dense[3 * li.idx[m] + ch] = li.val[3 * m + ch];
    const cube = ihaarCube(dense, n), [rows, cols] = st.info.cross.grid, w = cols * n;
    const img = new Float32Array(rows * n * w * 3);
    st.info.cross.faces.forEach(([r, c, turn], f) => {
      for (let y = 0; y < n; y++)
        for (let x = 0; x < n; x++) {
          const sy = turn ? n - 1 - y : y, sx = turn ? n - 1 - x : x;
          for (let ch = 0; ch < 3; ch++)
            img[((r * n + y) * w + c * n + x) * 3 + ch] = cube[((f * n + sy) * n + sx) * 3 + ch];
        }
    });
    drawInset(img, w, rows * n, 1, false);
  }

  // ----------------------------------------------------------------------------------------- drawing
  // A frame. Where an object takes the lobe window per pixel, the frame is drawn into an accumulation target
  // (linear radiance, float16) and resolved onto the canvas; on a slow page (`st.slowFrames`) a still view's
  // pixel takes LOBE_FRAME_SAMPLES of the window's samples per frame: pass 0 draws everything, pass p > 0 only
  // the lobe objects (their front surfaces: the depth of pass 0, LEQUAL) with the next share of the samples,
  // blended as the running mean of the passes. After the last pass the picture is the full estimate.
  // Returns whether more passes are to come (frame() draws them while nothing changes).
  function draw(pass = 0) {
    const dpr = window.devicePixelRatio || 1;
    // adaptive detail: where a frame is slow (software WebGL), drags render at DRAG_SCALE with the coarse
    // triangles, and the full picture comes back when the pointer is released
    const coarse = st.interacting && st.slowFrames;
    const s = coarse ? DRAG_SCALE : 1;
    const w = Math.max(1, Math.round(canvas.clientWidth * dpr * s));
    const h = Math.max(1, Math.round(canvas.clientHeight * dpr * s));
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    gl.viewport(0, 0, w, h);
    const vp = viewProj(st.cam, st.info.bounds, w, h);
    if (st.showRef && st.refTex) {
      gl.clearColor(0, 0, 0, 1);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      drawImage(w, h);
      return false;
    }
    const lobes = !coarse && !!st.smooth && st.objects.some((o) => o.lobe && o.kSent);
    if (lobes && st.accOk) {
      st.acc = accumTarget(gl, st.acc, w, h);
      st.accOk = !!st.acc;
    }
    const acc = lobes && st.acc ? st.acc : null;
    const passes = acc && st.slowFrames ? Math.ceil(lobeSamples() / LOBE_FRAME_SAMPLES) : 1;
    pass = Math.min(pass, passes - 1);
    const share = { first: pass, step: passes };
    gl.bindFramebuffer(gl.FRAMEBUFFER, acc ? acc.fb : null);
    gl.enable(gl.DEPTH_TEST);
    gl.activeTexture(gl.TEXTURE0);
    if (pass === 0) {
      gl.clearColor(0, 0, 0, 1);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      gl.depthFunc(gl.LESS);
      for (const o of st.objects) if (o.kSent) drawObject(o, vp, coarse, !!acc, share);
      if (st.background && st.envTex) drawBackground(vp, w, h, !!acc);
    } else { // the lobe objects' next samples, averaged in: mean_p = mean_{p-1} + (x_p - mean_{p-1}) / (p + 1)
      gl.enable(gl.BLEND);
      gl.blendColor(0, 0, 0, 1 / (pass + 1));
      gl.blendFunc(gl.CONSTANT_ALPHA, gl.ONE_MINUS_CONSTANT_ALPHA);
      gl.depthFunc(gl.LEQUAL);
      gl.depthMask(false);
      for (const o of st.objects) if (o.kSent && o.lobe) drawObject(o, vp, coarse, true, share);
      gl.depthMask(true);
      gl.disable(gl.BLEND);
    }
    gl.bindVertexArray(null);
    if (acc) resolve(acc);
    return pass + 1 < passes;
  }

  // the window's samples a pixel in a full frame: the fewest of the lobe objects' (each pass takes one of each's)
  function lobeSamples() {
    return Math.min(32, st.lobeSamples || Math.min(...st.objects.filter((o) => o.lobe).map((o) => o.lobe_samples)));
  }

  function resolve(acc) {
    const { p, u } = progs.resolve;
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.disable(gl.DEPTH_TEST);
    gl.useProgram(p);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, acc.tex);
    gl.uniform1i(u.uAcc, 0);
    gl.uniform1f(u.uExposure, st.exposure);
    gl.bindVertexArray(progs.emptyVao);
    gl.drawArrays(gl.TRIANGLES, 0, 3);
    gl.bindVertexArray(null);
  }

  function drawImage(w, h) {
    const { p, u } = progs.image;
    gl.disable(gl.DEPTH_TEST);
    gl.useProgram(p);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, st.refTex);
    gl.uniform1i(u.uImg, 0);
    gl.uniform2f(u.uSize, w, h);
    gl.uniform1f(u.uScale, st.refScale);
    gl.uniform1f(u.uExposure, st.exposure);
    gl.bindVertexArray(progs.emptyVao);
    gl.drawArrays(gl.TRIANGLES, 0, 3);
  }

  function drawObject(o, vp, coarse, linear, share) {
    const lobe = !!o.lobe && !!st.smooth;
    // the window is per pixel, on the unindexed triangles (gl.js lobeArrays); a slow frame's drag draws the
    // coarse triangles and takes it per vertex (LOBE_DRAG_SAMPLES a vertex, its own bits), the frame after it
    // per pixel again
    const samples = Math.min(32, st.lobeSamples || (coarse ? LOBE_DRAG_SAMPLES : o.lobe_samples));
    const sharp = (o.sharp && st.lights > 0) || lobe;
    // coarse drags shade the sharp lights per vertex (cheap in software GL); full frames per pixel, as render
    // the unindexed draw reads t from a texture by vertex index: the page's own (gpuT) or the streamed t's
    const tk = o.gpuT ? { tex: o.gpu.out.tex, w: o.gpu.ow, k: o.gpu.K }
      : lobe && !coarse && o.lobe.ttex ? { tex: o.lobe.ttex, w: o.lobe.tw, k: o.lobe.tk } : null;
    const relief = o.nrmTex && o.relief ? o.relief : null;
    const tex = { base: !!o.baseTex, emit: !!o.emitTex, mix: !!o.mixTex, cut: !!o.cutTex, col: !!o.colors, gpu: !!tk,
                  lobe, nrm: relief ? (relief.role === "bump" ? 3 : relief.convention === "mitsuba" ? 2 : 1) : 0,
                  hand: !!relief && relief.handedness, occ: !!o.occTex, rgh: !!o.rghTex,
                  model: sharpModel(o),
                  parts: o.parts ? o.parts.count : 0, split: !!o.parts && o.parts.tail === "split",
                  occl: lobe && !!st.occ && !!o.occ };
    const prog = progs.object(Math.min(o.kSent, st.k), sharp, sharp && coarse, tex), u = prog.u;
    gl.useProgram(prog.p);
    for (const [name, t, unit] of [["Base", o.baseTex, 3], ["Emit", o.emitTex, 4], ["Mix", o.mixTex, 7],
                                   ["Cut", o.cutTex, 8], ["Nrm", relief && o.nrmTex, 9], ["Occ", o.occTex, 10],
                                   ["Rgh", o.rghTex, 11]]) {
      if (!t) continue;
      gl.activeTexture(gl.TEXTURE0 + unit);
      gl.bindTexture(gl.TEXTURE_2D, t.tex);
      gl.uniform1i(u[`u${name}`], unit);
      gl.uniformMatrix3fv(u[`u${name}Xf`], false, t.xf);
      gl.uniform3fv(u[`u${name}Mul`], t.mul);
      gl.uniform3fv(u[`u${name}Add`], t.add);
      gl.activeTexture(gl.TEXTURE0);
    }
    if (relief) { // a normal or bump map (shaders.js RELIEF_GLSL): its wrap, the tail's light and factor table
      const t = o.nrmTex;
      gl.uniform2i(u.uNrmWrap, WRAP_CODE[t.wrap[0]] ?? 0, WRAP_CODE[t.wrap[1]] ?? 0);
      gl.uniform1i(u.uNrmNearest, t.nearest ? 1 : 0);
      gl.uniform1i(u.uNrmLevels, t.levels);
      const m = st.moments ? st.moments[o.sharp && st.lights > 0 ? 1 : 0] : null;
      gl.uniform3fv(u["uMom[0]"], m || new Float32Array(30));
      gl.uniform1i(u.uHasMom, m ? 1 : 0);
      gl.uniform1fv(u["uTailF[0]"], st.tailF || (st.tailF = Float32Array.from(st.info.tail_factor)));
      gl.uniform1iv(u["uDiffuse[0]"], Int32Array.from(relief.diffuse.map(Number)));
    }
    if (sharp) bindSharp(u, o);
    if (o.parts) bindParts(u, o);
    else if (o.model) bindModel(u, o);
    gl.uniformMatrix4fv(u.uViewProj, false, vp.m);
    gl.uniform3fv(u.uEye, vp.e);
    gl.uniform1f(u.uScale, o.gpuT ? 1 : st.scale * (o.tScale ?? 1));
    if (tk) {
      gl.activeTexture(gl.TEXTURE5);
      gl.bindTexture(gl.TEXTURE_2D, tk.tex);
      gl.uniform1i(u.uTk, 5);
      gl.uniform1i(u.uTkW, tk.w);
      gl.uniform1i(u.uK, tk.k);
      gl.activeTexture(gl.TEXTURE0);
    }
    gl.uniform1f(u.uExposure, st.exposure);
    gl.uniform1i(u.uLinear, linear ? 1 : 0);
    gl.uniform1i(u.uG, 0);
    gl.uniform1i(u.uRes, o.resolution);
    if (lobe) {
      bindSmooth(u, o);
      gl.uniform1f(u.uWindow, o.lobe_window);
      gl.uniform1f(u.uAlpha, o.lobe_alpha);
      gl.uniform1f(u.uLodBias, o.lobe_lod_bias);
      gl.uniform1i(u.uLobeN, samples);
      gl.uniform1i(u.uLobeFirst, coarse ? 0 : share.first);
      gl.uniform1i(u.uLobeStep, coarse ? 1 : share.step);
      if (!hamCache.has(samples)) hamCache.set(samples, hammersley(samples));
      gl.uniform3fv(u["uHam[0]"], hamCache.get(samples));
      if (tex.occl) { // the bounce inside the window: its vertices' cubes of what their rays hit
        gl.activeTexture(gl.TEXTURE12);
        gl.bindTexture(gl.TEXTURE_2D, o.occ.cube);
        gl.activeTexture(gl.TEXTURE0);
        gl.uniform1i(u.uOccC, 12);
        gl.uniform1i(u.uOccVpr, o.occ.vpr);
        gl.uniform1i(u.uOn, st.occ.n);
        gl.uniform2f(u.uOccSize, o.occ.w, o.occ.h);
      }
    }
    gl.bindTexture(gl.TEXTURE_2D, o.tex);
    if (lobe && !coarse) {
      gl.bindVertexArray(o.lobe.vao);
      gl.drawArrays(gl.TRIANGLES, 0, o.faces * 3);
      return;
    }
    gl.bindVertexArray(o.vao);
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, coarse ? o.cbuf : o.ibuf);
    gl.drawElements(gl.TRIANGLES, (coarse ? o.coarse_faces : o.faces) * 3, gl.UNSIGNED_INT, 0);
  }

  // the smooth rest of the light and its mip levels (st.smooth, on object o's bits' cube) for a program's window
  function bindSmooth(u, o) {
    gl.activeTexture(gl.TEXTURE6);
    gl.bindTexture(gl.TEXTURE_2D, st.smooth.tex);
    gl.uniform1i(u.uSmooth, 6);
    gl.uniform2f(u.uSmoothSize, ...st.smooth.size);
    gl.activeTexture(gl.TEXTURE0);
    gl.uniform1iv(u["uMipRow[0]"], Int32Array.from({ length: 8 }, (_, l) => st.smooth.rows[l] ?? 0));
    gl.uniform1i(u.uLevels, st.smooth.levels);
    gl.uniform1i(u.uVc, o.vis_cube);
  }

  // the sharp lights' uniforms of an object's program: their taps on its bits' cube, its bits and BRDF table
  function bindSharp(u, o) {
    if (!st.taps.has(o.vis_cube)) st.taps.set(o.vis_cube, taps(o.vis_cube, st.lightDirs, st.lights));
    const [tapI, tapW] = st.taps.get(o.vis_cube);
    gl.uniform4iv(u["uTap[0]"], tapI);
    gl.uniform4fv(u["uTapW[0]"], tapW);
    gl.uniform1i(u.uJ, st.lights);
    gl.uniform3fv(u["uLdir[0]"], st.lightDirs);
    gl.uniform3fv(u["uLpow[0]"], st.lightPow);
    bindBitsTable(u, o);
  }

  // an object's visibility bits (unit 2) and BRDF table (unit 1)
  function bindBitsTable(u, o) {
    gl.uniform1i(u.uBits, 2);
    gl.uniform1i(u.uPer, o.bitsPer);
    gl.uniform1i(u.uVpr, o.bitsVpr);
    gl.activeTexture(gl.TEXTURE2);
    gl.bindTexture(gl.TEXTURE_2D, o.bits);
    gl.uniform3i(u.uTabN, ...o.table);
    gl.uniform1i(u.uTab, 1);
    gl.activeTexture(gl.TEXTURE1);
    gl.bindTexture(gl.TEXTURE_2D, o.tab);
    gl.activeTexture(gl.TEXTURE0);
  }

  // which model the sharp lights evaluate per point (shaders.js SHARP_MODEL; 0: the tables): a colour parts'
  // roughness per pixel, or an anisotropic rough conductor's (the server's "model")
  function sharpModel(o) {
    return o.parts && o.parts.roughens ? o.parts.sharp_model : o.model ? o.model.sharp_model : 0;
  }

  // an anisotropic rough conductor's constants (allfreq.sharp.shade_sharp_anisotropic)
  function bindModel(u, o) {
    const q = o.model;
    gl.uniform3fv(u.uCondEta, q.eta);
    gl.uniform3fv(u.uCondK, q.k);
    gl.uniform3fv(u.uCondColour, q.colour);
    gl.uniform2fv(u.uCondAlpha, q.alpha);
  }

  // the material's colour parts: their weights' recipes (allfreq.brdf.parts.evaluate)
  function bindParts(u, o) {
    const q = o.parts;
    gl.uniform3fv(u.uPartColour, q.colour);
    gl.uniform3fv(u["uPartKappa[0]"], q.kappa.flat());
    gl.uniform2iv(u["uPartCode[0]"], q.code.flat());
    gl.uniform1fv(u["uPartFbar[0]"], q.fbar);
    gl.uniform3fv(u["uPartNominal[0]"], q.nominal.flat());
    gl.uniform1f(u.uPartMix, q.mix);
    gl.uniform3fv(u["uPartRough[0]"], q.rough.flat());
    gl.uniform1f(u.uPartRoughness, q.rough_nominal);
    if (q.sharp_model >= 2) {
      gl.uniform3fv(u.uCondEta, q.eta);
      gl.uniform3fv(u.uCondK, q.k);
    }
    gl.uniform1i(u.uKall, o.k);
  }

  // (n, 3): ((i + ½) / n, cos 2π r, sin 2π r), r the radical inverse of i in base 2 (allfreq.viewside.hammersley),
  // made once per sample count
  const hamCache = new Map();
  function hammersley(n) {
    const out = new Float32Array(96);
    for (let i = 0; i < n; i++) {
      let r = 0, f = 0.5;
      for (let k = i; k; k >>= 1, f *= 0.5) r += f * (k & 1);
      out.set([(i + 0.5) / n, Math.cos(2 * Math.PI * r), Math.sin(2 * Math.PI * r)], 3 * i);
    }
    return out;
  }

  function drawBackground(vp, w, h, linear) {
    const { p, u } = progs.background;
    gl.depthFunc(gl.LEQUAL);
    gl.depthMask(false);
    gl.useProgram(p);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_CUBE_MAP, st.envTex);
    gl.uniform1i(u.uEnv, 0);
    gl.uniformMatrix3fv(u.uRt, false, st.rotation); // row-major R read column-major is R^T
    gl.uniform3fv(u.uF, vp.f);
    gl.uniform3fv(u.uR, vp.r);
    gl.uniform3fv(u.uU, vp.u);
    gl.uniform2f(u.uTan, vp.tx, vp.ty);
    gl.uniform2f(u.uSize, w, h);
    gl.uniform1f(u.uScale, st.envScale);
    gl.uniform1f(u.uExposure, st.exposure);
    gl.uniform1i(u.uLinear, linear ? 1 : 0);
    gl.bindVertexArray(progs.emptyVao);
    gl.drawArrays(gl.TRIANGLES, 0, 3);
    gl.depthMask(true);
  }

  // Whether the last accumulation pass is done on the GPU (a fence, polled: it never waits). One pass at a time:
  // passes queued on a slow GPU (SwiftShader, the same cores as the server) would hold up the next light change
  // and view change behind them.
  function fence() {
    if (st.fence) gl.deleteSync(st.fence);
    st.fence = gl.fenceSync(gl.SYNC_GPU_COMMANDS_COMPLETE, 0);
    gl.flush();
  }

  function passDone() {
    if (!st.fence) return true;
    if (gl.getSyncParameter(st.fence, gl.SYNC_STATUS) !== gl.SIGNALED) return false;
    gl.deleteSync(st.fence);
    st.fence = null;
    return true;
  }

  function frame(now) {
    if (st.localStale && !st.choosing && st.gpu && !lost) { st.localStale = false; relightHere(); }
    if (st.occStale && !st.interacting && !lost) { occluderPass(); st.dirty = true; } // a drag's last light
    if (st.dirty && st.info && !st.choosing && !lost) { // no frames while the light sides are timed (frames would delay them)
      st.dirty = false;
      st.pass = 0;
      st.refine = draw();
      if (st.refine) fence();
      api.stats.draws += 1;
      st.drawTimes.push(now);
      if (st.pendingReady) {
        st.pendingReady = false;
        if (!api.ready) st.slowFrames = api.timeDraw(2) > SLOW_FRAME_MS;
        api.ready = true;
      }
    } else if (st.refine && !lost && !st.interacting && passDone()) { // a still view's next share of the lobe
      st.pass += 1;                                                      // samples (draw)
      st.refine = draw(st.pass);
      fence();
    }
    while (st.drawTimes.length && now - st.drawTimes[0] > 1000) st.drawTimes.shift();
    const n = st.drawTimes.length;
    $("fps").textContent = n > 1 ? `${((1000 * (n - 1)) / (st.drawTimes[n - 1] - st.drawTimes[0] || 1)).toFixed(0)}`
      + (st.interacting && st.slowFrames ? " (coarse while dragging)" : "") : "idle";
    requestAnimationFrame(frame);
  }

  // ----------------------------------------------------------------------------------------- actions
  function lightChanged() {
    showLight(st);
    hideReference();
    requestLight();
    api.onchange?.("light");
  }

  function viewChanged() {
    hideReference();
    st.dirty = true;
    api.onchange?.("view");
  }

  function hideReference() {
    if (st.showRef) { st.showRef = false; $("show-ref").checked = false; }
  }

  function setLight(yaw, pitch) {
    st.yaw = ((((yaw + 180) % 360) + 360) % 360) - 180;
    st.pitch = Math.max(-90, Math.min(90, pitch));
    lightChanged();
  }

  function requestReference() {
    // brute force is slow: computed at most this wide (the canvas aspect), stretched to the canvas
    const s = Math.min(1, Number($("ref-width").value) / canvas.width);
    const width = Math.max(8, Math.round(canvas.width * s)), height = Math.max(8, Math.round(canvas.height * s));
    const ok = send(referenceMessage(st, eye(st.cam), width, height, Number($("ref-cube").value)));
    if (ok) {
      st.refSeq = st.seq;
      $("ref-progress").value = 0;
      status(`reference ${width}×${height} requested`, true);
    }
  }

  function pan(dx, dy) {
    const { r, u } = basis(st.cam), s = (2 * st.cam.radius * Math.tan(rad(st.cam.fov) / 2)) / canvas.clientWidth;
    for (let i = 0; i < 3; i++) st.cam.target[i] += (-dx * r[i] + dy * u[i]) * s;
  }

  attachPointer(canvas, st, { setLight, viewChanged, pan });

  // ----------------------------------------------------------------------------------------- test hooks
  api.setCamera = (origin, target, fov) => setCamera(origin, target, fov);
  api.setLight = (yaw, pitch) => setLight(yaw, pitch);
  // an embedding page's hooks (the notebook widget): the exposure, the camera as setCamera takes it, and
  // api.onchange(what), called with "light", "view" or "exposure" after each change
  api.setExposure = (ev) => {
    st.exposure = Math.max(-8, Math.min(8, ev));
    $("exposure").value = st.exposure;
    $("exposure-out").textContent = `${st.exposure.toFixed(1)} EV`;
    st.dirty = true;
  };
  api.camera = () => ({ origin: eye(st.cam), target: [...st.cam.target], fov: st.cam.fov });
  api.setTerms = (m) => {
    st.terms = Math.max(1, Math.min(st.info.max_terms, Math.round(m)));
    showTerms(st);
    lightChanged();
  };
  // the picture after `passes` passes of draw's accumulation (every pass: the still view's settled picture)
  api.snapshot = (passes = Infinity) => {
    let p = 0;
    while (p < passes && draw(p)) p += 1;
    api.stats.snapshotPasses = Math.min(p + 1, passes); // the passes drawn
    return canvas.toDataURL("image/png");
  };
  api.state = st;
  // true when the picture shows the newest light: the light side chosen, nothing in flight, nothing stale
  api.idle = () => !st.choosing && !st.lightInFlight && !st.lightStale && !st.localStale && !lost
    && api.stats.lastSeq === st.lightSeq;
  // ... and its still view settled (every pass of draw's accumulation drawn)
  api.settled = () => api.idle() && !st.dirty && !st.refine;
  // milliseconds per frame, GPU work included (a one-pixel readPixels waits for it), over n frames: what
  // bounds the orbit frame rate
  api.gpuT = (i) => Array.from(st.gpu.readback(st.objects[i]));
  // a compressed object's t as the page summed it from the server's projections (in the frame's scale)
  api.clusterT = (i) => (st.objects[i].cw?.t ? Array.from(st.objects[i].cw.t, (x) => x * st.scale) : null);
  api.timeDraw = (n) => {
    const azimuth = st.cam.azimuth;
    draw(); sync();
    const t0 = performance.now();
    for (let i = 0; i < n; i++) { st.cam.azimuth += 0.01; draw(); sync(); }
    const ms = (performance.now() - t0) / n;
    st.cam.azimuth = azimuth;
    st.dirty = true;
    return ms;
  };
  // a still view until it settles (every pass of draw's accumulation): { ms, passes }, the GPU's work included
  api.timeSettle = () => {
    sync();
    const t0 = performance.now();
    let passes = 1;
    while (draw(passes - 1)) passes += 1;
    sync();
    st.dirty = true;
    return { ms: performance.now() - t0, passes };
  };

  requestAnimationFrame(frame);
  load().catch((err) => { status(String(err.message || err)); api.stats.errors.push(String(err)); });
}
