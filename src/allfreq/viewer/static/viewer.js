// allfreq viewer: WebGL2 page for a .prt file served by `allfreq view`.
//
// The geometry, the per-vertex t_k (float16, streamed by the server) and the view maps G_k (a float texture)
// live here; the fragment shader evaluates sum_k G_k(wo) t_k per pixel exactly as allfreq.render.render_prt
// does (same frame, same concentric map, same bilinear lookup with clamped edges), so orbiting needs no
// server. Conventions (docs/conventions.md): cube faces +X -X +Y -Y +Z -Z in OpenGL's orientation (row 0 on
// top), so they upload as they are; the camera is a look-at camera with a horizontal field of view; the light
// rotation R turns the environment into L(R^T d).
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  const canvas = $("view");
  const MAX_K = 8;
  const HEADER_BYTES = 80;
  const SLOW_FRAME_MS = 30; // a full frame slower than this: drags draw coarse triangles at a lower resolution
  const DRAG_SCALE = 0.5;    // ... of this scale per axis (a quarter of the pixels)
  const KIND_TRANSFER = 1, KIND_INSET = 2, KIND_REFERENCE = 3;

  const api = {
    ready: false,
    stats: { updates: 0, relightMs: null, serverMs: null, latencyMs: null, bytes: null, dropped: 0,
             references: 0, errors: [], draws: 0, lastSeq: 0, latencies: [], serverTimes: [], breakdown: [] },
  };
  window.allfreq = api;

  function status(text, ok) {
    const el = $("status");
    el.textContent = text;
    el.className = ok ? "ok" : "";
  }

  const gl = canvas.getContext("webgl2", { antialias: false, preserveDrawingBuffer: true, alpha: false });
  if (!gl) {
    status("WebGL2 is not available in this browser");
    return;
  }
  gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);

  // ------------------------------------------------------------------------------------------- float16
  const HALF = new Float32Array(65536);
  for (let h = 0; h < 65536; h++) {
    const s = h & 0x8000 ? -1 : 1, e = (h >> 10) & 0x1f, m = h & 0x3ff;
    HALF[h] = e === 0 ? s * m * 2 ** -24 : e === 31 ? (m ? NaN : s * Infinity) : s * (1 + m / 1024) * 2 ** (e - 15);
  }
  const srgb = (x) => {
    x = Math.min(Math.max(x, 0), 1);
    return x <= 0.0031308 ? 12.92 * x : 1.055 * Math.pow(x, 1 / 2.4) - 0.055;
  };

  // ------------------------------------------------------------------------------------------- shaders
  const SRGB_GLSL = `
    vec3 srgb(vec3 x) {
      x = clamp(x, 0.0, 1.0);
      return mix(1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055, 12.92 * x, vec3(lessThanEqual(x, vec3(0.0031308))));
    }`;
  // The object program is compiled per K (on first use): only K t-varyings are interpolated, which matters
  // for software rasterisers (SwiftShader), whose cost grows with the varyings.
  // With sharp lights (split glossy mode) the vertex shader looks the J <= 16 lights' visibility up in the
  // vertex's bits (a texture loaded once) and hands them on as four vec4 varyings; in the coarse drag mode it
  // shades the sharp lights per vertex instead (a vec3 varying), the full frame per pixel as render does.
  const VIS_SLOTS = [0, 1, 2, 3];
  const SHARP_UNIFORMS = `
    uniform int uJ;
    uniform vec3 uLdir[16];`;
  // The sharp lights (allfreq.sharp.shade_sharp): sum_j v_j f(w_j, wo) max(0, n.w_j) P_j, with f from the
  // tabulated BRDF (allfreq.brdftable._lookup_one: half/difference angles, trilinear on a vertex-centred grid).
  const SHARP_BRDF = `
    uniform sampler2D uTab;   // BRDF table: width N_HALF, rows theta_d * N_PHI + phi_d
    uniform ivec3 uTabN;      // (N_HALF, N_DIFF, N_PHI)
    uniform vec3 uLpow[16];
    vec3 T(int i, int j, int k) { return texelFetch(uTab, ivec2(i, j * uTabN.z + k), 0).rgb; }
    vec3 brdf(vec3 wi, vec3 wo) {
      vec3 h = wi + wo;
      float hn = length(h);
      if (hn < 1e-12) return vec3(0.0);
      h /= hn;
      float th = acos(clamp(h.z, -1.0, 1.0)), st = length(h.xy);  // sin(theta_h)
      vec2 cs = st > 1e-12 ? h.xy / st : vec2(1.0, 0.0);          // (cos, sin) of phi_h
      float x = cs.x * wi.x + cs.y * wi.y, y = -cs.y * wi.x + cs.x * wi.y;
      float ct = h.z;
      float dx = ct * x - st * wi.z, dz = st * x + ct * wi.z;
      float td = acos(clamp(dz, -1.0, 1.0)), pd = abs(atan(y, dx));
      float nh = float(uTabN.x - 1), nd = float(uTabN.y - 1), np = float(uTabN.z - 1);
      float fu = clamp(sqrt(max(th, 0.0) / (0.5 * PI)) * nh, 0.0, nh);
      float fv = clamp(td / (0.5 * PI) * nd, 0.0, nd);
      float fw = clamp(pd / PI * np, 0.0, np);
      int i0 = min(int(fu), uTabN.x - 2), j0 = min(int(fv), uTabN.y - 2), k0 = min(int(fw), uTabN.z - 2);
      float a = fu - float(i0), b = fv - float(j0), g = fw - float(k0);
      vec3 lo = mix(mix(T(i0, j0, k0), T(i0, j0, k0 + 1), g), mix(T(i0, j0 + 1, k0), T(i0, j0 + 1, k0 + 1), g), b);
      vec3 hi = mix(mix(T(i0 + 1, j0, k0), T(i0 + 1, j0, k0 + 1), g), mix(T(i0 + 1, j0 + 1, k0), T(i0 + 1, j0 + 1, k0 + 1), g), b);
      return mix(lo, hi, a);
    }
    vec3 sharpSum(vec3 n, vec3 t, vec3 b, vec3 o, float v[16]) {
      vec3 wo = vec3(dot(o, t), dot(o, b), dot(o, n));
      const float HZ = 1e-3; // below-horizon views are projected onto the horizon (allfreq.render.HORIZON_Z)
      if (wo.z < HZ) {
        float l = length(wo.xy);
        wo = vec3(l > 0.0 ? wo.xy * (sqrt(1.0 - HZ * HZ) / l) : vec2(1.0, 0.0), HZ);
      }
      vec3 c = vec3(0.0);
      for (int j = 0; j < 16; j++) {
        if (j >= uJ) break;
        vec3 d = uLdir[j];
        float iz = dot(d, n);
        if (v[j] <= 0.0 || iz <= 0.0) continue;
        c += v[j] * iz * brdf(vec3(dot(d, t), dot(d, b), iz), wo) * uLpow[j];
      }
      return c;
    }`;
  const BITS_GLSL = `
    precision highp usampler2D;
    uniform usampler2D uBits;  // the vertices' visibility bits: uPer RGBA32UI texels per vertex, uVpr vertices a row
    uniform int uPer;
    uniform int uVpr;
    uniform ivec4 uTap[16];    // each light's bilinear taps on the bits' cube (flat texel indices) ...
    uniform vec4 uTapW[16];    // ... and their weights (allfreq.sharp._taps)
    float bit(int i) {
      int word = i >> 5;
      uvec4 t = texelFetch(uBits, ivec2((gl_VertexID % uVpr) * uPer + (word >> 2), gl_VertexID / uVpr), 0);
      uint w = t[word & 3];
      return float((w >> uint(i & 31)) & 1u);
    }
    float lightVis(int j) {
      if (j >= uJ || dot(aNrm, uLdir[j]) <= 0.0) return 0.0;
      ivec4 k = uTap[j];
      return dot(uTapW[j], vec4(bit(k.x), bit(k.y), bit(k.z), bit(k.w)));
    }
`;
  const OBJECT_VS = (tVaryings, sharp, perVertex) => `#version 300 es
    precision highp float; precision highp int; precision highp sampler2D;
    layout(location = 0) in vec3 aPos;
    layout(location = 1) in vec3 aNrm;
    layout(location = 2) in vec3 aTng;
    ${tVaryings.map((k) => `layout(location = ${3 + k}) in vec3 aT${k};`).join("\n")}
    ${sharp ? SHARP_UNIFORMS + BITS_GLSL : ""}
    ${sharp && !perVertex ? VIS_SLOTS.map((i) => `out vec4 vV${i};`).join(" ") : ""}
    ${perVertex ? "const float PI = 3.14159265358979;\nuniform vec3 uEye;\nout vec3 vSharp;\n" + SHARP_BRDF : ""}
    uniform mat4 uViewProj;
    out vec3 vPos; out vec3 vNrm; out vec3 vTng;
    ${tVaryings.map((k) => `out vec3 vT${k};`).join("\n")}
    void main() {
      vPos = aPos; vNrm = aNrm; vTng = aTng;
      ${tVaryings.map((k) => `vT${k} = aT${k};`).join("\n")}
      ${sharp && !perVertex ? VIS_SLOTS.map((i) => `vV${i} = vec4(lightVis(${4 * i}), lightVis(${4 * i + 1}), lightVis(${4 * i + 2}), lightVis(${4 * i + 3}));`).join("\n") : ""}
      ${perVertex ? `float v[16];
      for (int j = 0; j < 16; j++) v[j] = lightVis(j);
      vec3 n = normalize(aNrm), t = normalize(aTng - dot(aTng, n) * n);
      vSharp = sharpSum(n, t, cross(n, t), normalize(uEye - aPos), v);` : ""}
      gl_Position = uViewProj * vec4(aPos, 1.0);
    }`;
  const OBJECT_FS = (tVaryings, sharp, perVertex) => `#version 300 es
    precision highp float; precision highp int; precision highp sampler2D;
    in vec3 vPos; in vec3 vNrm; in vec3 vTng;
    ${tVaryings.map((k) => `in vec3 vT${k};`).join("\n")}
    uniform sampler2D uG;     // view maps: K maps of R x R texels stacked vertically (map k at rows kR..kR+R-1)
    uniform int uRes;         // R
    uniform float uScale;     // float16 scale of the transfer frame
    uniform float uExposure;  // stops
    uniform vec3 uEye;
    out vec4 outColor;
    const float PI = 3.14159265358979;
    ${SRGB_GLSL}
    // inverse concentric hemisphere map (allfreq.transport._concentric); below-horizon views land on the rim
    vec2 concentric(vec3 l) {
      float r = sqrt(max(1.0 - clamp(l.z, 0.0, 1.0), 0.0));
      if (abs(l.x) >= abs(l.y)) {
        if (l.x == 0.0) return vec2(r, 0.0);
        float p = l.x > 0.0 ? r : -r;
        return vec2(p, 4.0 / PI * p * atan(l.y / l.x));
      }
      float q = l.y > 0.0 ? r : -r;
      return vec2(4.0 / PI * q * atan(l.x / l.y), q);
    }
    ${sharp && !perVertex ? SHARP_UNIFORMS + SHARP_BRDF + `
    in vec4 vV0; in vec4 vV1; in vec4 vV2; in vec4 vV3;  // each light's visibility, interpolated like t` : ""}
    ${perVertex ? "in vec3 vSharp;" : ""}
    vec3 G(int k, int x, int y) { return texelFetch(uG, ivec2(x, y + k * uRes), 0).rgb; }
    void main() {
      vec3 n = normalize(vNrm);
      vec3 t = normalize(vTng - dot(vTng, n) * n);
      vec3 b = cross(n, t);
      vec3 o = normalize(uEye - vPos);
      vec2 pq = concentric(vec3(dot(o, t), dot(o, b), dot(o, n)));
      float fx = (pq.x + 1.0) * 0.5 * float(uRes) - 0.5;
      float fy = (pq.y + 1.0) * 0.5 * float(uRes) - 0.5;
      int x0 = clamp(int(fx), 0, uRes - 1), y0 = clamp(int(fy), 0, uRes - 1);
      int x1 = min(x0 + 1, uRes - 1), y1 = min(y0 + 1, uRes - 1);
      float wx = clamp(fx - float(x0), 0.0, 1.0), wy = clamp(fy - float(y0), 0.0, 1.0);
      float w00 = (1.0 - wx) * (1.0 - wy), w01 = wx * (1.0 - wy), w10 = (1.0 - wx) * wy, w11 = wx * wy;
      vec3 c = vec3(0.0);
      ${tVaryings.map((k) => `c += (w00 * G(${k}, x0, y0) + w01 * G(${k}, x1, y0)
                                     + w10 * G(${k}, x0, y1) + w11 * G(${k}, x1, y1)) * vT${k};`).join("\n")}
      c *= uScale;  // t arrives divided by the frame's scale
      ${sharp && !perVertex ? `c += sharpSum(n, t, b, o, float[16](vV0.x, vV0.y, vV0.z, vV0.w, vV1.x, vV1.y, vV1.z,
                                vV1.w, vV2.x, vV2.y, vV2.z, vV2.w, vV3.x, vV3.y, vV3.z, vV3.w));` : ""}
      ${perVertex ? "c += vSharp;" : ""}
      outColor = vec4(srgb(max(c, 0.0) * exp2(uExposure)), 1.0);
    }`;
  // a triangle covering the viewport, at the far plane (depth 1): drawn after the objects with LEQUAL, the
  // background shader runs only where no object is (early depth test)
  const QUAD_VS = `#version 300 es
    void main() {
      vec2 p = vec2(float((gl_VertexID & 1) * 4 - 1), float((gl_VertexID & 2) * 2 - 1));
      gl_Position = vec4(p, 1.0, 1.0);
    }`;
  const BACKGROUND_FS = `#version 300 es
    precision highp float;
    uniform samplerCube uEnv;
    uniform mat3 uRt;          // R^T: the environment seen along d is L(R^T d)
    uniform vec3 uF, uR, uU;   // camera basis: forward, right, up
    uniform vec2 uTan;         // tan of the half field of view, horizontal and vertical
    uniform vec2 uSize;
    uniform float uScale, uExposure;
    out vec4 outColor;
    ${SRGB_GLSL}
    void main() {
      vec2 ndc = 2.0 * gl_FragCoord.xy / uSize - 1.0;
      vec3 d = normalize(uF + ndc.x * uTan.x * uR + ndc.y * uTan.y * uU);
      outColor = vec4(srgb(texture(uEnv, uRt * d).rgb * uScale * exp2(uExposure)), 1.0);
    }`;
  const IMAGE_FS = `#version 300 es
    precision highp float;
    uniform sampler2D uImg;    // a linear image, row 0 on top
    uniform vec2 uSize;
    uniform float uScale, uExposure;
    out vec4 outColor;
    ${SRGB_GLSL}
    void main() {
      vec2 uv = gl_FragCoord.xy / uSize;
      outColor = vec4(srgb(texture(uImg, vec2(uv.x, 1.0 - uv.y)).rgb * uScale * exp2(uExposure)), 1.0);
    }`;

  function program(vs, fs) {
    const p = gl.createProgram();
    for (const [type, src] of [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]]) {
      const s = gl.createShader(type);
      gl.shaderSource(s, src);
      gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
      gl.attachShader(p, s);
    }
    gl.linkProgram(p);
    if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(p));
    const u = {};
    const n = gl.getProgramParameter(p, gl.ACTIVE_UNIFORMS);
    for (let i = 0; i < n; i++) {
      const name = gl.getActiveUniform(p, i).name;
      u[name] = gl.getUniformLocation(p, name);
    }
    return { p, u };
  }
  const objectProgs = new Map();
  function objectProgram(k, sharp, perVertex) {
    const key = `${k}:${sharp ? 1 : 0}:${perVertex ? 1 : 0}`;
    if (!objectProgs.has(key)) {
      const terms = [...Array(k).keys()];
      objectProgs.set(key, program(OBJECT_VS(terms, sharp, perVertex), OBJECT_FS(terms, sharp, perVertex)));
    }
    return objectProgs.get(key);
  }
  const backgroundProg = program(QUAD_VS, BACKGROUND_FS);
  const imageProg = program(QUAD_VS, IMAGE_FS);
  const emptyVao = gl.createVertexArray();

  // ------------------------------------------------------------------------------------------- state
  const st = {
    info: null, objects: [], ws: null, seq: 0, sentAt: new Map(),
    env: 0, yaw: 0, pitch: 0, terms: 200, k: 1, exposure: 0, background: true, inset: false,
    scale: 1, rotation: [1, 0, 0, 0, 1, 0, 0, 0, 1], lights: 0, lightDirs: null, lightPow: null, taps: new Map(),
    envTex: null, envScale: 1, envLoaded: -1,
    refTex: null, refScale: 1, showRef: false, refSeq: 0,
    cam: { target: [0, 0, 0], radius: 1, azimuth: 0, elevation: 0, fov: 40 },
    dirty: true, drawTimes: [],
  };

  // ------------------------------------------------------------------------------------------- camera
  const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  const norm = (a) => { const l = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / l, a[1] / l, a[2] / l]; };
  const rad = (d) => (d * Math.PI) / 180;

  function eye() {
    const c = st.cam, ce = Math.cos(c.elevation);
    return [c.target[0] + c.radius * ce * Math.sin(c.azimuth), c.target[1] + c.radius * Math.sin(c.elevation),
            c.target[2] + c.radius * ce * Math.cos(c.azimuth)];
  }

  function setCamera(origin, target, fov) {
    const d = sub(origin, target), r = Math.hypot(d[0], d[1], d[2]);
    st.cam = { target: [...target], radius: r, azimuth: Math.atan2(d[0], d[2]),
               elevation: Math.asin(Math.max(-1, Math.min(1, d[1] / r))), fov: fov ?? st.cam.fov };
    viewChanged();
  }

  function basis() {
    const e = eye(), f = norm(sub(st.cam.target, e)), r = norm(cross(f, [0, 1, 0])), u = cross(r, f);
    return { e, f, r, u };
  }

  function viewProj(w, h) {
    const { e, f, r, u } = basis();
    const tx = Math.tan(rad(st.cam.fov) / 2), ty = (tx * h) / w;
    const b = st.info.bounds, diag = Math.hypot(...sub(b[1], b[0]));
    const near = Math.max(1e-4 * diag, st.cam.radius - 2 * diag), far = st.cam.radius + 2 * diag;
    const view = [r[0], u[0], -f[0], 0, r[1], u[1], -f[1], 0, r[2], u[2], -f[2], 0,
                  -dot(r, e), -dot(u, e), dot(f, e), 1];
    const proj = [1 / tx, 0, 0, 0, 0, 1 / ty, 0, 0, 0, 0, (far + near) / (near - far), -1,
                  0, 0, (2 * far * near) / (near - far), 0];
    const out = new Float32Array(16);
    for (let c = 0; c < 4; c++)
      for (let rr = 0; rr < 4; rr++) {
        let s = 0;
        for (let k = 0; k < 4; k++) s += proj[k * 4 + rr] * view[c * 4 + k];
        out[c * 4 + rr] = s;
      }
    return { m: out, e, f, r, u, tx, ty };
  }

  // ------------------------------------------------------------------------------------------- loading
  async function fetchOk(url, kind) {
    const r = await fetch(url);
    if (!r.ok) throw new Error(`${url}: HTTP ${r.status}`);
    return kind === "json" ? r.json() : r.arrayBuffer();
  }

  async function load() {
    st.info = await fetchOk("/api/scene", "json");
    st.info.max_k = Math.min(st.info.max_k, MAX_K); // vertex attributes: position, normal, tangent and 8 t_k
    const [geo, vms, tabs, bitsData] = await Promise.all([fetchOk("/api/geometry"), fetchOk("/api/viewmaps"),
                                                         fetchOk("/api/brdftables"), fetchOk("/api/visbits")]);
    let go = 0, vo = 0, to = 0, bo = 0;
    for (const o of st.info.objects) {
      const nv = o.vertices, nf = o.faces, vao = gl.createVertexArray();
      gl.bindVertexArray(vao);
      for (let a = 0; a < 3; a++) {
        const buf = gl.createBuffer();
        gl.bindBuffer(gl.ARRAY_BUFFER, buf);
        gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(geo, go, nv * 3), gl.STATIC_DRAW);
        gl.enableVertexAttribArray(a);
        gl.vertexAttribPointer(a, 3, gl.FLOAT, false, 0, 0);
        go += nv * 12;
      }
      const ibuf = gl.createBuffer();
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, ibuf);
      gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, new Uint32Array(geo, go, nf * 3), gl.STATIC_DRAW);
      go += nf * 12;
      const cbuf = gl.createBuffer(); // the coarse triangles over the same vertices, for slow drags
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, cbuf);
      gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, new Uint32Array(geo, go, o.coarse_faces * 3), gl.STATIC_DRAW);
      go += o.coarse_faces * 12;
      const tbuf = gl.createBuffer();
      gl.bindBuffer(gl.ARRAY_BUFFER, tbuf);
      gl.bufferData(gl.ARRAY_BUFFER, nv * 6, gl.DYNAMIC_DRAW);
      let bits = null, tab = null, bitsPer = 0, bitsVpr = 64;
      if (o.sharp) {
        // visibility bits (V, 6 c^2 / 8) bytes -> RGBA32UI, 48 texels (768 bytes, c = 32) per vertex, vertex-major;
        // 64 vertices a row where the texture's size allows, fewer where a row would be too wide, more where
        // the rows would be too many (the same linear layout either way: vertex v starts at texel v * per)
        const nb = (6 * o.vis_cube * o.vis_cube) / 8, per = (bitsPer = Math.ceil(nb / 16));
        const maxTex = gl.getParameter(gl.MAX_TEXTURE_SIZE);
        bitsVpr = Math.max(Math.ceil(nv / maxTex), Math.min(64, Math.floor(maxTex / per)));
        if (bitsVpr * per > maxTex) console.warn(`visibility bits of ${nv} vertices exceed a ${maxTex}² texture`);
        const rows = Math.ceil(nv / bitsVpr);
        const words = new Uint32Array(rows * bitsVpr * per * 4), src = new Uint8Array(bitsData, bo, nv * nb);
        new Uint8Array(words.buffer).set(src.length === nv * per * 16 ? src : padBits(src, nv, nb, per * 16));
        bo += nv * nb;
        bits = gl.createTexture();
        gl.bindTexture(gl.TEXTURE_2D, bits);
        gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32UI, bitsVpr * per, rows, 0, gl.RGBA_INTEGER, gl.UNSIGNED_INT,
                      words);
        gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
        gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
        const [nh, nd, np] = o.table, cells = nh * nd * np, rgb = new Float32Array(tabs, to, cells * 3);
        to += cells * 12;
        // (N_HALF, N_DIFF, N_PHI, 3) -> texel (i, j * N_PHI + k)
        const rgba = new Float32Array(cells * 4);
        for (let i = 0; i < nh; i++)
          for (let jk = 0; jk < nd * np; jk++) {
            const src = 3 * (i * nd * np + jk), dst = 4 * (jk * nh + i);
            rgba[dst] = rgb[src]; rgba[dst + 1] = rgb[src + 1]; rgba[dst + 2] = rgb[src + 2]; rgba[dst + 3] = 1;
          }
        tab = gl.createTexture();
        gl.bindTexture(gl.TEXTURE_2D, tab);
        gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, nh, nd * np, 0, gl.RGBA, gl.FLOAT, rgba);
        gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
        gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
      }
      gl.bindVertexArray(null);
      // view maps (K, R, R, 3) float32 -> RGBA32F texture R x KR
      const R = o.resolution, K = o.k, rgb = new Float32Array(vms, vo, K * R * R * 3);
      vo += K * R * R * 12;
      const rgba = new Float32Array(K * R * R * 4);
      for (let i = 0; i < K * R * R; i++) {
        rgba[4 * i] = rgb[3 * i]; rgba[4 * i + 1] = rgb[3 * i + 1]; rgba[4 * i + 2] = rgb[3 * i + 2]; rgba[4 * i + 3] = 1;
      }
      const tex = gl.createTexture();
      gl.bindTexture(gl.TEXTURE_2D, tex);
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, R, K * R, 0, gl.RGBA, gl.FLOAT, rgba);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
      st.objects.push({ ...o, vao, tbuf, tex, ibuf, cbuf, bits, bitsPer, bitsVpr, tab, kSent: 0 });
    }
    const c = st.info.camera;
    setCamera(c.origin, c.target, c.fov);
    st.k = st.info.max_k;
    st.terms = Math.min(200, st.info.max_terms);
    buildControls();
    await loadEnvironment(0);
    connect();
  }

  async function loadEnvironment(i) {
    const buf = await fetchOk(`/api/env/${i}`);
    const dv = new DataView(buf), size = dv.getUint32(4, true);
    st.envScale = dv.getFloat32(8, true);
    if (!st.envTex) st.envTex = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_CUBE_MAP, st.envTex);
    for (let f = 0; f < 6; f++) {
      const face = new Uint16Array(buf, 16 + f * size * size * 8, size * size * 4);
      gl.texImage2D(gl.TEXTURE_CUBE_MAP_POSITIVE_X + f, 0, gl.RGBA16F, size, size, 0, gl.RGBA, gl.HALF_FLOAT, face);
    }
    gl.texParameteri(gl.TEXTURE_CUBE_MAP, gl.TEXTURE_MIN_FILTER, gl.LINEAR);
    gl.texParameteri(gl.TEXTURE_CUBE_MAP, gl.TEXTURE_MAG_FILTER, gl.LINEAR);
    gl.texParameteri(gl.TEXTURE_CUBE_MAP, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
    gl.texParameteri(gl.TEXTURE_CUBE_MAP, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
    st.envLoaded = i;
    st.dirty = true;
  }

  // ------------------------------------------------------------------------------------------- server
  function connect() {
    const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
    ws.binaryType = "arraybuffer";
    ws.onopen = () => { status("connected", true); requestLight(); };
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
    if (st.lightInFlight) { st.lightStale = true; return; }
    st.lightStale = false;
    st.lightInFlight = send({ type: "light", env: st.env, yaw: st.yaw, pitch: st.pitch, terms: st.terms, k: st.k,
                              inset: st.inset });
    if (st.lightInFlight) st.lightSeq = st.seq;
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
    const dv = new DataView(buf);
    const kind = dv.getUint32(4, true), seq = dv.getUint32(8, true), dropped = dv.getUint32(12, true);
    const a = dv.getUint32(16, true), b = dv.getUint32(20, true), scale = dv.getFloat32(24, true);
    const serverMs = dv.getFloat32(28, true), kernelMs = dv.getFloat32(32, true);
    const rot = [...Array(9).keys()].map((i) => dv.getFloat32(40 + 4 * i, true));
    if (kind === KIND_TRANSFER) {
      let off = HEADER_BYTES;
      for (const o of st.objects) {
        const k = Math.min(b, o.k), n = o.vertices * k * 3;
        gl.bindVertexArray(o.vao);
        gl.bindBuffer(gl.ARRAY_BUFFER, o.tbuf);
        // repack RGB float16 to 8-byte slots: a 6-byte stride is not 4-byte aligned, and ANGLE converts such
        // vertex data on every upload (measured: 15-25 ms per 950 KB update in SwiftShader, against 4-15 ms)
        const src = new Uint16Array(buf, off, n), need = (n / 3) * 4;
        const resized = !o.pack || o.pack.length !== need; // K changed (or first frame): a new GPU buffer
        if (resized) o.pack = new Uint16Array(need);
        const dst = o.pack;
        for (let i = 0, j = 0; i < n; i += 3, j += 4) { dst[j] = src[i]; dst[j + 1] = src[i + 1]; dst[j + 2] = src[i + 2]; }
        if (resized) gl.bufferData(gl.ARRAY_BUFFER, dst, gl.DYNAMIC_DRAW);
        else gl.bufferSubData(gl.ARRAY_BUFFER, 0, dst);
        for (let j = 0; j < MAX_K; j++) {
          if (j < k) {
            gl.enableVertexAttribArray(3 + j);
            gl.vertexAttribPointer(3 + j, 3, gl.HALF_FLOAT, false, k * 8, j * 8);
          } else gl.disableVertexAttribArray(3 + j);
        }
        gl.bindVertexArray(null);
        o.kSent = k;
        off += n * 2;
      }
      const nl = dv.getUint32(76, true);
      st.lights = nl;
      st.lightDirs = new Float32Array(48);
      st.lightPow = new Float32Array(48);
      for (let j = 0; j < nl; j++)
        for (let c = 0; c < 3; c++) {
          st.lightDirs[3 * j + c] = dv.getFloat32(off + 4 * (3 * j + c), true);
          st.lightPow[3 * j + c] = dv.getFloat32(off + 4 * (3 * nl + 3 * j + c), true);
        }
      st.taps = new Map(); // per visibility-cube size: the lights' bilinear taps (uniform for all vertices)
      st.scale = scale;
      st.rotation = rot;
      const s = api.stats;
      s.updates += 1;
      s.lastSeq = seq;
      s.relightMs = kernelMs;
      s.serverMs = serverMs;
      s.bytes = buf.byteLength;
      s.dropped += dropped;
      const sent = st.sentAt.get(seq);
      if (sent !== undefined) {
        s.latencyMs = performance.now() - sent;
        s.latencies.push(s.latencyMs);
        s.breakdown.push([arrived - sent, performance.now() - arrived, serverMs]);
        if (s.breakdown.length > 1000) s.breakdown.shift();
        s.serverTimes.push(serverMs);
        if (s.latencies.length > 1000) { s.latencies.shift(); s.serverTimes.shift(); }
      }
      for (const key of st.sentAt.keys()) if (key <= seq) st.sentAt.delete(key);
      $("relight-ms").textContent = `${kernelMs.toFixed(1)} ms (server ${serverMs.toFixed(1)})`;
      $("latency-ms").textContent = s.latencyMs === null ? "–" : `${s.latencyMs.toFixed(0)} ms round trip`;
      $("bytes").textContent = `${(buf.byteLength / 1024).toFixed(0)} KiB (M = ${dv.getUint32(36, true)})`;
      $("dropped").textContent = String(s.dropped);
      st.dirty = true;
      st.pendingReady = true;
      if (seq === st.lightSeq) lightAnswered();
    } else if (kind === KIND_INSET) {
      drawInset(new Uint16Array(buf, HEADER_BYTES, a * b * 3), a, b, scale);
    } else if (kind === KIND_REFERENCE) {
      if (seq !== st.refSeq) return; // a superseded reference
      if (!st.refTex) st.refTex = gl.createTexture();
      gl.bindTexture(gl.TEXTURE_2D, st.refTex);
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGB16F, a, b, 0, gl.RGB, gl.HALF_FLOAT, new Uint16Array(buf, HEADER_BYTES, a * b * 3));
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.LINEAR);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.LINEAR);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
      st.refScale = scale;
      api.stats.references += 1;
      $("show-ref").disabled = false;
      $("show-ref").checked = true;
      st.showRef = true;
      status(`reference: ${a}×${b} in ${(serverMs / 1000).toFixed(1)} s`, true);
      st.dirty = true;
    }
  }

  function drawInset(data, w, h, scale) {
    const c = $("inset-canvas");
    c.width = w;
    c.height = h;
    const ctx = c.getContext("2d"), img = ctx.createImageData(w, h), gain = scale * 2 ** st.exposure;
    for (let i = 0; i < w * h; i++) {
      for (let ch = 0; ch < 3; ch++) img.data[4 * i + ch] = Math.round(255 * srgb(HALF[data[3 * i + ch]] * gain));
      img.data[4 * i + 3] = 255;
    }
    ctx.putImageData(img, 0, 0);
  }

  // The lights' bilinear taps on a c x c visibility cube: allfreq.sharp._taps (face and (s, t) by
  // cubemap.dir_to_face_st: OpenGL's major axis, ties x before y before z; texel centres at (i + 0.5) / c).
  function taps(c) {
    const idx = new Int32Array(64), w = new Float32Array(64);
    for (let j = 0; j < st.lights; j++) {
      const x = st.lightDirs[3 * j], y = st.lightDirs[3 * j + 1], z = st.lightDirs[3 * j + 2];
      const ax = Math.abs(x), ay = Math.abs(y), az = Math.abs(z);
      let f, sc, tc, ma;
      if (ax >= ay && ax >= az) { ma = ax; f = x >= 0 ? 0 : 1; sc = x >= 0 ? -z : z; tc = -y; }
      else if (ay >= az) { ma = ay; f = y >= 0 ? 2 : 3; sc = x; tc = y >= 0 ? z : -z; }
      else { ma = az; f = z >= 0 ? 4 : 5; sc = z >= 0 ? x : -x; tc = -y; }
      const s = Math.min(Math.max(0.5 * (sc / ma + 1), 0), 1), t = Math.min(Math.max(0.5 * (tc / ma + 1), 0), 1);
      const fx = Math.min(Math.max(s * c - 0.5, 0), c - 1), fy = Math.min(Math.max(t * c - 0.5, 0), c - 1);
      const x0 = Math.min(Math.floor(fx), c - 1), y0 = Math.min(Math.floor(fy), c - 1);
      const x1 = Math.min(x0 + 1, c - 1), y1 = Math.min(y0 + 1, c - 1), wx = fx - x0, wy = fy - y0, base = f * c * c;
      idx.set([base + y0 * c + x0, base + y0 * c + x1, base + y1 * c + x0, base + y1 * c + x1], 4 * j);
      w.set([(1 - wx) * (1 - wy), wx * (1 - wy), (1 - wx) * wy, wx * wy], 4 * j);
    }
    return [idx, w];
  }

  function padBits(src, nv, nb, stride) {
    const out = new Uint8Array(nv * stride);
    for (let v = 0; v < nv; v++) out.set(src.subarray(v * nb, (v + 1) * nb), v * stride);
    return out;
  }

  // ------------------------------------------------------------------------------------------- drawing
  function draw() {
    const dpr = window.devicePixelRatio || 1;
    // adaptive detail: where a frame is slow (software WebGL), drags render at DRAG_SCALE with the coarse
    // triangles, and the full picture comes back when the pointer is released
    const coarse = st.interacting && st.slowFrames;
    const s = coarse ? DRAG_SCALE : 1;
    const w = Math.max(1, Math.round(canvas.clientWidth * dpr * s)), h = Math.max(1, Math.round(canvas.clientHeight * dpr * s));
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    gl.viewport(0, 0, w, h);
    gl.clearColor(0, 0, 0, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    const vp = viewProj(w, h);
    if (st.showRef && st.refTex) {
      gl.disable(gl.DEPTH_TEST);
      gl.useProgram(imageProg.p);
      gl.activeTexture(gl.TEXTURE0);
      gl.bindTexture(gl.TEXTURE_2D, st.refTex);
      gl.uniform1i(imageProg.u.uImg, 0);
      gl.uniform2f(imageProg.u.uSize, w, h);
      gl.uniform1f(imageProg.u.uScale, st.refScale);
      gl.uniform1f(imageProg.u.uExposure, st.exposure);
      gl.bindVertexArray(emptyVao);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
      return;
    }
    gl.enable(gl.DEPTH_TEST);
    gl.depthFunc(gl.LESS);
    gl.activeTexture(gl.TEXTURE0);
    for (const o of st.objects) {
      if (!o.kSent) continue;
      const sharp = o.sharp && st.lights > 0;
      // coarse drags shade the sharp lights per vertex (cheap in software GL); full frames per pixel, as render
      const prog = objectProgram(Math.min(o.kSent, st.k), sharp, sharp && coarse), u = prog.u;
      gl.useProgram(prog.p);
      if (sharp) {
        if (!st.taps.has(o.vis_cube)) st.taps.set(o.vis_cube, taps(o.vis_cube));
        const [tapI, tapW] = st.taps.get(o.vis_cube);
        gl.uniform4iv(u["uTap[0]"], tapI);
        gl.uniform4fv(u["uTapW[0]"], tapW);
        gl.uniform1i(u.uBits, 2);
        gl.uniform1i(u.uPer, o.bitsPer);
        gl.uniform1i(u.uVpr, o.bitsVpr);
        gl.activeTexture(gl.TEXTURE2);
        gl.bindTexture(gl.TEXTURE_2D, o.bits);
        gl.uniform1i(u.uJ, st.lights);
        gl.uniform3fv(u["uLdir[0]"], st.lightDirs);
        gl.uniform3fv(u["uLpow[0]"], st.lightPow);
        gl.uniform3i(u.uTabN, ...o.table);
        gl.uniform1i(u.uTab, 1);
        gl.activeTexture(gl.TEXTURE1);
        gl.bindTexture(gl.TEXTURE_2D, o.tab);
        gl.activeTexture(gl.TEXTURE0);
      }
      gl.uniformMatrix4fv(u.uViewProj, false, vp.m);
      gl.uniform3fv(u.uEye, vp.e);
      gl.uniform1f(u.uScale, st.scale);
      gl.uniform1f(u.uExposure, st.exposure);
      gl.uniform1i(u.uG, 0);
      gl.uniform1i(u.uRes, o.resolution);
      gl.bindTexture(gl.TEXTURE_2D, o.tex);
      gl.bindVertexArray(o.vao);
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, coarse ? o.cbuf : o.ibuf);
      gl.drawElements(gl.TRIANGLES, (coarse ? o.coarse_faces : o.faces) * 3, gl.UNSIGNED_INT, 0);
    }
    if (st.background && st.envTex) {
      gl.depthFunc(gl.LEQUAL);
      gl.depthMask(false);
      const u = backgroundProg.u;
      gl.useProgram(backgroundProg.p);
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
      gl.bindVertexArray(emptyVao);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
      gl.depthMask(true);
    }
    gl.bindVertexArray(null);
  }

  function frame(now) {
    if (st.dirty && st.info) {
      st.dirty = false;
      draw();
      api.stats.draws += 1;
      st.drawTimes.push(now);
      if (st.pendingReady) {
        st.pendingReady = false;
        if (!api.ready) st.slowFrames = api.timeDraw(2) > SLOW_FRAME_MS;
        api.ready = true;
      }
    }
    while (st.drawTimes.length && now - st.drawTimes[0] > 1000) st.drawTimes.shift();
    const n = st.drawTimes.length;
    $("fps").textContent = n > 1 ? `${((1000 * (n - 1)) / (st.drawTimes[n - 1] - st.drawTimes[0] || 1)).toFixed(0)}`
      + (st.interacting && st.slowFrames ? " (coarse while dragging)" : "") : "idle";
    requestAnimationFrame(frame);
  }

  // ------------------------------------------------------------------------------------------- controls
  const termsFromSlider = (v) => Math.max(1, Math.round(Math.exp((v / 1000) * Math.log(st.info.max_terms))));
  const sliderFromTerms = (m) => Math.round((1000 * Math.log(m)) / Math.log(st.info.max_terms));

  function lightChanged() {
    $("yaw").value = st.yaw;
    $("pitch").value = st.pitch;
    $("yaw-out").textContent = `${st.yaw.toFixed(0)}°`;
    $("pitch-out").textContent = `${st.pitch.toFixed(0)}°`;
    hideReference();
    requestLight();
  }

  function viewChanged() {
    hideReference();
    st.dirty = true;
  }

  function hideReference() {
    if (st.showRef) { st.showRef = false; $("show-ref").checked = false; }
  }

  function setLight(yaw, pitch) {
    st.yaw = ((((yaw + 180) % 360) + 360) % 360) - 180;
    st.pitch = Math.max(-90, Math.min(90, pitch));
    lightChanged();
  }

  function buildControls() {
    $("file").textContent = st.info.file;
    const env = $("env");
    st.info.environments.forEach((name, i) => env.add(new Option(name.split("/").pop(), String(i))));
    env.onchange = async () => {
      st.env = Number(env.value);
      await loadEnvironment(st.env);
      lightChanged();
    };
    const k = $("k");
    for (let i = 1; i <= st.info.max_k; i++) k.add(new Option(String(i), String(i)));
    k.value = String(st.k);
    k.onchange = () => { st.k = Number(k.value); lightChanged(); };
    const terms = $("terms");
    terms.value = sliderFromTerms(st.terms);
    $("terms-out").textContent = String(st.terms);
    terms.oninput = () => {
      st.terms = termsFromSlider(Number(terms.value));
      $("terms-out").textContent = String(st.terms);
      lightChanged();
    };
    $("yaw").oninput = () => setLight(Number($("yaw").value), st.pitch);
    $("pitch").oninput = () => setLight(st.yaw, Number($("pitch").value));
    $("exposure").oninput = () => {
      st.exposure = Number($("exposure").value);
      $("exposure-out").textContent = `${st.exposure.toFixed(1)} EV`;
      st.dirty = true;
    };
    $("background").onchange = () => { st.background = $("background").checked; st.dirty = true; };
    $("inset").onchange = () => {
      st.inset = $("inset").checked;
      $("inset-canvas").hidden = !st.inset;
      requestLight();
    };
    $("show-ref").onchange = () => { st.showRef = $("show-ref").checked; st.dirty = true; };
    $("reference").onclick = requestReference;
    $("collapse").onclick = () => $("panel").classList.toggle("collapsed");
    if (window.innerWidth < 640) $("panel").classList.add("collapsed"); // small windows: the object first
  }

  function requestReference() {
    // brute force is slow: computed at most this wide (the canvas aspect), stretched to the canvas
    const s = Math.min(1, Number($("ref-width").value) / canvas.width);
    const width = Math.max(8, Math.round(canvas.width * s)), height = Math.max(8, Math.round(canvas.height * s));
    const { e } = basis();
    const ok = send({ type: "reference", env: st.env, yaw: st.yaw, pitch: st.pitch, terms: st.terms,
                      camera: { origin: e, target: st.cam.target, up: [0, 1, 0], fov: st.cam.fov },
                      width, height, cube: Number($("ref-cube").value),
                      background: st.background });
    if (ok) {
      st.refSeq = st.seq;
      $("ref-progress").value = 0;
      status(`reference ${width}×${height} requested`, true);
    }
  }

  // pointers: one drags (orbit, shift: light, right/ctrl: pan), two pinch (zoom) and pan
  const pointers = new Map();
  let mode = null;
  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  const release = () => { if (!pointers.size) { mode = null; st.interacting = false; st.dirty = true; } };
  canvas.addEventListener("pointerdown", (e) => {
    st.interacting = true;
    canvas.setPointerCapture(e.pointerId);
    pointers.set(e.pointerId, { x: e.clientX, y: e.clientY });
    mode = pointers.size > 1 ? "pinch" : e.shiftKey ? "light" : e.button === 2 || e.ctrlKey ? "pan" : "orbit";
  });
  canvas.addEventListener("pointerup", (e) => { pointers.delete(e.pointerId); release(); });
  canvas.addEventListener("pointercancel", (e) => { pointers.delete(e.pointerId); release(); });
  canvas.addEventListener("pointermove", (e) => {
    const p = pointers.get(e.pointerId);
    if (!p || !st.info) return;
    const dx = e.clientX - p.x, dy = e.clientY - p.y;
    if (mode === "pinch" && pointers.size === 2) {
      const [a, b] = [...pointers.values()];
      const before = Math.hypot(a.x - b.x, a.y - b.y);
      p.x = e.clientX; p.y = e.clientY;
      const after = Math.hypot(a.x - b.x, a.y - b.y);
      if (before > 0 && after > 0) st.cam.radius *= before / after;
      pan(dx / 2, dy / 2);
      viewChanged();
      return;
    }
    p.x = e.clientX; p.y = e.clientY;
    if (mode === "light") setLight(st.yaw + dx * 0.5, st.pitch + dy * 0.5);
    else if (mode === "pan") { pan(dx, dy); viewChanged(); }
    else if (mode === "orbit") {
      st.cam.azimuth -= dx * 0.008;
      st.cam.elevation = Math.max(-1.55, Math.min(1.55, st.cam.elevation + dy * 0.008));
      viewChanged();
    }
  });
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    st.cam.radius *= Math.exp(e.deltaY * 0.001);
    viewChanged();
  }, { passive: false });
  window.addEventListener("resize", () => { st.dirty = true; });

  function pan(dx, dy) {
    const { r, u } = basis(), s = (2 * st.cam.radius * Math.tan(rad(st.cam.fov) / 2)) / canvas.clientWidth;
    for (let i = 0; i < 3; i++) st.cam.target[i] += (-dx * r[i] + dy * u[i]) * s;
  }

  // ------------------------------------------------------------------------------------------- test hooks
  api.setCamera = (origin, target, fov) => setCamera(origin, target, fov);
  api.setLight = (yaw, pitch) => setLight(yaw, pitch);
  api.snapshot = () => { draw(); return canvas.toDataURL("image/png"); };
  api.state = st;
  // true when the picture shows the newest light: nothing in flight, nothing stale
  api.idle = () => !st.lightInFlight && !st.lightStale && api.stats.lastSeq === st.lightSeq;
  // milliseconds per frame, GPU work included (a one-pixel readPixels waits for it), over n frames: what
  // bounds the orbit frame rate
  const px = new Uint8Array(4);
  const sync = () => gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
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

  requestAnimationFrame(frame);
  load().catch((err) => { status(String(err.message || err)); api.stats.errors.push(String(err)); });
})();
