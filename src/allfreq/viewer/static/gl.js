// WebGL2 plumbing of the allfreq viewer: programs (with their uniform locations), the textures it uploads,
// and the GPU side of an object (docs/conventions.md, "The viewer").
import { BACKGROUND_FS, IMAGE_FS, OBJECT_FS, OBJECT_VS, OCC_CUBE_FS, OCC_CUBE_HIT_FS, OCC_LIGHTS_FS, OCC_LIGHTS_VS,
         OCC_RADIANCE_FS, OCC_RADIANCE_VS, QUAD_VS, RESOLVE_FS } from "./shaders.js";

export function program(gl, vs, fs) {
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

// The viewer's programs: the background and the reference image at once, the object program per
// (K, sharp lights, per-vertex sharp lights) on first use.
export function programs(gl) {
  const objects = new Map();
  return {
    object(k, sharp, perVertex, tex = {}) {
      const key = [k, sharp, perVertex, tex.base, tex.emit, tex.col, tex.gpu, tex.lobe, tex.parts, tex.split, tex.mix,
                   tex.cut, tex.nrm, tex.hand, tex.occ, tex.rgh, tex.model, tex.occl]
        .map((x) => Number(x || 0)).join(":");
      if (!objects.has(key)) {
        const terms = [...Array(k).keys()];
        objects.set(key, program(gl, OBJECT_VS(terms, sharp, perVertex, tex),
                                 OBJECT_FS(terms, sharp, perVertex, tex)));
      }
      return objects.get(key);
    },
    // the occluders' radiance pass (viewer.js occluderPass), per (sharp lights, colour parts, sharp model)
    occRadiance(sharp, tex = {}) {
      const key = ["occ", sharp, tex.parts, tex.model].map((x) => String(Number(x || 0))).join(":");
      if (!objects.has(key)) objects.set(key, program(gl, OCC_RADIANCE_VS(sharp, tex), OCC_RADIANCE_FS));
      return objects.get(key);
    },
    occCube: program(gl, QUAD_VS, OCC_CUBE_FS),
    occLights: program(gl, OCC_LIGHTS_VS, OCC_LIGHTS_FS),
    // ... and a windowed object's cube with its hits on itself (their windows and glints), per (sharp lights,
    // colour parts)
    occCubeHit(sharp, tex = {}) {
      const key = ["occhit", sharp, tex.parts].map((x) => String(Number(x || 0))).join(":");
      if (!objects.has(key)) objects.set(key, program(gl, QUAD_VS, OCC_CUBE_HIT_FS(sharp, tex)));
      return objects.get(key);
    },
    background: program(gl, QUAD_VS, BACKGROUND_FS),
    image: program(gl, QUAD_VS, IMAGE_FS),
    resolve: program(gl, QUAD_VS, RESOLVE_FS),
    emptyVao: gl.createVertexArray(),
  };
}

// The accumulation target of a still frame (viewer.js draw): RGBA16F linear radiance, blended as a running mean,
// with its own depth buffer, `w` x `h`; `prev` kept where it has that size. Null where float16 is not renderable
// (EXT_color_buffer_float): such a page draws every frame in one pass.
export function accumTarget(gl, prev, w, h) {
  if (prev && prev.w === w && prev.h === h) return prev;
  if (prev) { gl.deleteFramebuffer(prev.fb); gl.deleteTexture(prev.tex); gl.deleteRenderbuffer(prev.depth); }
  if (!gl.getExtension("EXT_color_buffer_float")) return null;
  const tex = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, tex);
  gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA16F, w, h, 0, gl.RGBA, gl.HALF_FLOAT, null);
  nearest(gl, gl.TEXTURE_2D);
  const depth = gl.createRenderbuffer();
  gl.bindRenderbuffer(gl.RENDERBUFFER, depth);
  gl.renderbufferStorage(gl.RENDERBUFFER, gl.DEPTH_COMPONENT24, w, h);
  const fb = gl.createFramebuffer();
  gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
  gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, tex, 0);
  gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.DEPTH_ATTACHMENT, gl.RENDERBUFFER, depth);
  const ok = gl.checkFramebufferStatus(gl.FRAMEBUFFER) === gl.FRAMEBUFFER_COMPLETE;
  gl.bindFramebuffer(gl.FRAMEBUFFER, null);
  if (!ok) { gl.deleteFramebuffer(fb); gl.deleteTexture(tex); gl.deleteRenderbuffer(depth); return null; }
  return { fb, tex, depth, w, h };
}

function nearest(gl, target) {
  gl.texParameteri(target, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
  gl.texParameteri(target, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
}

// A float format the GPU filters: RGBA32F where OES_texture_float_linear is there (SwiftShader and most GPUs),
// else RGBA16F (filterable in every WebGL2)
function filterableFloat(gl) {
  return gl.getExtension("OES_texture_float_linear") ? gl.RGBA32F : gl.RGBA16F;
}

function linearClamped(gl, target) {
  gl.texParameteri(target, gl.TEXTURE_MIN_FILTER, gl.LINEAR);
  gl.texParameteri(target, gl.TEXTURE_MAG_FILTER, gl.LINEAR);
  gl.texParameteri(target, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
  gl.texParameteri(target, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
}

// RGB float32 (n, 3) -> RGBA float32 (n, 4), alpha 1
function rgbToRgba(rgb, n) {
  const rgba = new Float32Array(n * 4);
  for (let i = 0; i < n; i++) {
    rgba[4 * i] = rgb[3 * i]; rgba[4 * i + 1] = rgb[3 * i + 1]; rgba[4 * i + 2] = rgb[3 * i + 2]; rgba[4 * i + 3] = 1;
  }
  return rgba;
}

function padBits(src, nv, nb, stride) {
  const out = new Uint8Array(nv * stride);
  for (let v = 0; v < nv; v++) out.set(src.subarray(v * nb, (v + 1) * nb), v * stride);
  return out;
}

// Visibility bits (V, 6 c^2 / 8) bytes -> RGBA32UI, 48 texels (768 bytes, c = 32) per vertex, vertex-major;
// 64 vertices a row where the texture's size allows, fewer where a row would be too wide, more where the rows
// would be too many (the same linear layout either way: vertex v starts at texel v * per).
function bitsTexture(gl, src, nv, visCube) {
  const nb = (6 * visCube * visCube) / 8, per = Math.ceil(nb / 16);
  const maxTex = gl.getParameter(gl.MAX_TEXTURE_SIZE);
  const vpr = Math.max(Math.ceil(nv / maxTex), Math.min(64, Math.floor(maxTex / per)));
  if (vpr * per > maxTex) console.warn(`visibility bits of ${nv} vertices exceed a ${maxTex}² texture`);
  const rows = Math.ceil(nv / vpr);
  const words = new Uint32Array(rows * vpr * per * 4);
  new Uint8Array(words.buffer).set(src.length === nv * per * 16 ? src : padBits(src, nv, nb, per * 16));
  const tex = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, tex);
  gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32UI, vpr * per, rows, 0, gl.RGBA_INTEGER, gl.UNSIGNED_INT, words);
  nearest(gl, gl.TEXTURE_2D);
  return { tex, per, vpr };
}

// The tabulated BRDF (N_HALF, N_DIFF, N_PHI, 3) -> float texel (i, j * N_PHI + k), filtered by the GPU
function tableTexture(gl, rgb, [nh, nd, np]) {
  const rgba = new Float32Array(nh * nd * np * 4);
  for (let i = 0; i < nh; i++)
    for (let jk = 0; jk < nd * np; jk++) {
      const src = 3 * (i * nd * np + jk), dst = 4 * (jk * nh + i);
      rgba[dst] = rgb[src]; rgba[dst + 1] = rgb[src + 1]; rgba[dst + 2] = rgb[src + 2]; rgba[dst + 3] = 1;
    }
  const tex = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, tex);
  gl.texImage2D(gl.TEXTURE_2D, 0, filterableFloat(gl), nh, nd * np, 0, gl.RGBA, gl.FLOAT, rgba);
  linearClamped(gl, gl.TEXTURE_2D); // shaders.js brdf: the GPU's bilinear taps, two a lookup
  return tex;
}

// A static float vertex attribute at `loc` of the bound vertex array, `width` floats per vertex.
function attribute(gl, loc, data, width) {
  const buf = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, buf);
  gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
  gl.enableVertexAttribArray(loc);
  gl.vertexAttribPointer(loc, width, gl.FLOAT, false, 0, 0);
}

// One object of /api/scene on the GPU, its data read from the binary payloads at the offsets in `at`
// (advanced past what it reads): positions, normals, tangents, faces and coarse faces from `geo`, the view
// maps from `vms`, and for the sharp lights the BRDF table from `tabs` and the visibility bits from `bits`.
export function uploadObject(gl, o, { geo, vms, tabs, bits }, at) {
  const nv = o.vertices, nf = o.faces, vao = gl.createVertexArray(), at0 = at.geo;
  gl.bindVertexArray(vao);
  for (let a = 0; a < 3; a++) {
    attribute(gl, a, new Float32Array(geo, at.geo, nv * 3), 3);
    at.geo += nv * 12;
  }
  const ibuf = gl.createBuffer();
  gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, ibuf);
  gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, new Uint32Array(geo, at.geo, nf * 3), gl.STATIC_DRAW);
  at.geo += nf * 12;
  const cbuf = gl.createBuffer(); // the coarse triangles over the same vertices, for slow drags
  gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, cbuf);
  gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, new Uint32Array(geo, at.geo, o.coarse_faces * 3), gl.STATIC_DRAW);
  at.geo += o.coarse_faces * 12;
  if (o.uvs) { // texture coordinates (V, 2), after the coarse triangles
    attribute(gl, 15, new Float32Array(geo, at.geo, nv * 2), 2);
    at.geo += nv * 8;
  }
  if (o.colors) { // vertex-colour factors (V, 3), after the texture coordinates (allfreq.texture.apply)
    attribute(gl, 14, new Float32Array(geo, at.geo, nv * 3), 3);
    at.geo += nv * 12;
  }
  if (o.relief && o.relief.handedness) { // a glTF normal map's handedness (V,), last (allfreq.normalmap)
    attribute(gl, 12, new Float32Array(geo, at.geo, nv), 1);
    at.geo += nv * 4;
  }
  const tbuf = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, tbuf);
  gl.bufferData(gl.ARRAY_BUFFER, nv * 6, gl.DYNAMIC_DRAW);
  let vis = { tex: null, per: 0, vpr: 64 }, tab = null;
  if (o.sharp) {
    const nb = (6 * o.vis_cube * o.vis_cube) / 8;
    vis = bitsTexture(gl, new Uint8Array(bits, at.bits, nv * nb), nv, o.vis_cube);
    at.bits += nv * nb;
    const P = o.parts ? o.parts.tables : 1; // a material of colour parts: its parts' tables, stacked
    const cells = o.table[0] * o.table[1] * o.table[2] * P;
    tab = tableTexture(gl, new Float32Array(tabs, at.tabs, cells * 3), [o.table[0], o.table[1] * P, o.table[2]]);
    at.tabs += cells * 12;
  }
  gl.bindVertexArray(null);
  const lobe = o.lobe_window > 0 ? lobeArrays(gl, o, geo, at0) : null;
  // view maps (K, R, R, 3) float32 -> RGBA32F texture R x KR (colour parts of tail split: (P, K, R, R, 3), P K maps)
  const R = o.resolution, K = o.k * (o.parts && o.parts.tail === "split" ? o.parts.count : 1);
  const rgba = rgbToRgba(new Float32Array(vms, at.vms, K * R * R * 3), K * R * R);
  at.vms += K * R * R * 12;
  const tex = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, tex);
  gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, R, K * R, 0, gl.RGBA, gl.FLOAT, rgba);
  nearest(gl, gl.TEXTURE_2D);
  return { ...o, vao, tbuf, tex, ibuf, cbuf, bits: vis.tex, bitsPer: vis.per, bitsVpr: vis.vpr, tab, kSent: 0, lobe,
           geoAt: at0 };
}

// An object with a lobe window (--glossy lobe) is drawn without an index buffer: every triangle's three corners
// are vertices of their own, each with the triangle's vertex indices (location 13, flat), so that the fragment
// shader interpolates the corners' visibility bits as allfreq.viewside.shade_lobe does. Its attributes are the
// indexed ones gathered by the faces (`geo` read again from `at0`, the object's first geometry byte); its t is
// read from a texture by the corner's vertex index (uploadTransfer, or the page's own light side's).
function lobeArrays(gl, o, geo, at0) {
  const nv = o.vertices, nf = o.faces;
  const faces = new Uint32Array(geo, at0 + nv * 36, nf * 3);
  const vao = gl.createVertexArray();
  gl.bindVertexArray(vao);
  const gather = (src, width) => {
    const out = new Float32Array(nf * 3 * width);
    for (let e = 0; e < nf * 3; e++) for (let c = 0; c < width; c++) out[e * width + c] = src[faces[e] * width + c];
    return out;
  };
  for (let a = 0; a < 3; a++) attribute(gl, a, gather(new Float32Array(geo, at0 + a * nv * 12, nv * 3), 3), 3);
  let off = at0 + nv * 36 + (nf + o.coarse_faces) * 12;
  if (o.uvs) { attribute(gl, 15, gather(new Float32Array(geo, off, nv * 2), 2), 2); off += nv * 8; }
  if (o.colors) { attribute(gl, 14, gather(new Float32Array(geo, off, nv * 3), 3), 3); off += nv * 12; }
  if (o.relief && o.relief.handedness) attribute(gl, 12, gather(new Float32Array(geo, off, nv), 1), 1);
  const corners = new Uint32Array(nf * 9);
  for (let f = 0; f < nf; f++)
    for (let c = 0; c < 3; c++) for (let j = 0; j < 3; j++) corners[9 * f + 3 * c + j] = faces[3 * f + j];
  const cb = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, cb);
  gl.bufferData(gl.ARRAY_BUFFER, corners, gl.STATIC_DRAW);
  gl.enableVertexAttribArray(13);
  gl.vertexAttribIPointer(13, 3, gl.UNSIGNED_INT, 0, 0);
  gl.bindVertexArray(null);
  return { vao, faces, ttex: null }; // t: uploadTransfer's texture, read by the corners' indices
}

// The smooth rest of the light on the bits' cube ((6 c², 3) float32, a transfer frame's tail) and its mip
// levels (each the mean of 2 × 2 texels of the one above, allfreq.viewside.mip_cube) into one float texture
// `tex` (made if null): level l's 6 faces of c_l rows each from row `rows[l]`, c_l texels wide.
export function smoothTexture(gl, tex, rgb, c) {
  const levels = [], rows = [];
  let n = c, cur = rgb, row = 0;
  for (;;) {
    levels.push({ n, data: cur });
    rows.push(row);
    row += 6 * n;
    if (n === 1 || n % 2) break;
    const m = n / 2, next = new Float32Array(6 * m * m * 3);
    for (let f = 0; f < 6; f++)
      for (let y = 0; y < m; y++)
        for (let x = 0; x < m; x++)
          for (let ch = 0; ch < 3; ch++) {
            let acc = 0;
            for (let dy = 0; dy < 2; dy++)
              for (let dx = 0; dx < 2; dx++) acc += cur[((f * n + 2 * y + dy) * n + 2 * x + dx) * 3 + ch];
            next[((f * m + y) * m + x) * 3 + ch] = 0.25 * acc;
          }
    n = m;
    cur = next;
  }
  const img = new Float32Array(c * row * 4);
  levels.forEach(({ n: nl, data }, l) => {
    for (let r = 0; r < 6 * nl; r++)
      for (let x = 0; x < nl; x++)
        for (let ch = 0; ch < 3; ch++) img[((rows[l] + r) * c + x) * 4 + ch] = data[(r * nl + x) * 3 + ch];
  });
  tex = tex || gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, tex);
  gl.texImage2D(gl.TEXTURE_2D, 0, filterableFloat(gl), c, row, 0, gl.RGBA, gl.FLOAT, img);
  linearClamped(gl, gl.TEXTURE_2D); // shaders.js smoothAt: one bilinear tap, its coordinates clamped in the face
  return { tex, rows, levels: levels.length, size: [c, row] };
}

const WRAP = { repeat: "REPEAT", mirror: "MIRRORED_REPEAT", clamp: "CLAMP_TO_EDGE" };

// A texture of an object (the AFT1 payload of /api/texture/i/j; `t` its entry of the scene JSON): 8-bit texels
// as stored (sRGB ones decoded by the GPU: SRGB8_ALPHA8), others float16; the pyramid made by the GPU (2 × 2 box
// filters, as allfreq.texture's), filtered trilinearly from each pixel's footprint.
export function objectTexture(gl, t, buf) {
  const dv = new DataView(buf), w = dv.getUint32(4, true), h = dv.getUint32(8, true), kind = dv.getUint32(12, true);
  const tex = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, tex);
  gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
  let mip = t.mipmap;
  if (kind === 2) {
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA16F, w, h, 0, gl.RGBA, gl.HALF_FLOAT, new Uint16Array(buf, 16, w * h * 4));
    mip = mip && !!gl.getExtension("EXT_color_buffer_float"); // a float pyramid needs renderable float16
  } else {
    gl.texImage2D(gl.TEXTURE_2D, 0, kind === 0 ? gl.SRGB8_ALPHA8 : gl.RGBA8, w, h, 0, gl.RGBA, gl.UNSIGNED_BYTE,
                  new Uint8Array(buf, 16, w * h * 4));
  }
  if (mip) gl.generateMipmap(gl.TEXTURE_2D);
  const near = t.filter === "nearest";
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, near ? gl.NEAREST : gl.LINEAR);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER,
                   mip ? (near ? gl.NEAREST_MIPMAP_LINEAR : gl.LINEAR_MIPMAP_LINEAR) : (near ? gl.NEAREST : gl.LINEAR));
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl[WRAP[t.wrap[0]]]);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl[WRAP[t.wrap[1]]]);
  // allfreq's (u, v) have row 0 of the image at v = 0, as WebGL's texImage2D rows: no flip
  const m = t.transform; // rows -> column-major mat3
  const xf = new Float32Array([m[0][0], m[1][0], m[2][0], m[0][1], m[1][1], m[2][1], m[0][2], m[1][2], m[2][2]]);
  return { tex, xf, mul: new Float32Array(t.mul), add: new Float32Array(t.add), wrap: t.wrap, nearest: near,
           levels: mip ? Math.floor(Math.log2(Math.max(w, h))) + 1 : 1 };
}

// The environment's cube map (the AFC1 payload of /api/env/i: RGBA float16 faces) into `tex` (made if null).
export function environmentTexture(gl, tex, buf) {
  const dv = new DataView(buf), size = dv.getUint32(4, true);
  tex = tex || gl.createTexture();
  gl.bindTexture(gl.TEXTURE_CUBE_MAP, tex);
  for (let f = 0; f < 6; f++) {
    const face = new Uint16Array(buf, 16 + f * size * size * 8, size * size * 4);
    gl.texImage2D(gl.TEXTURE_CUBE_MAP_POSITIVE_X + f, 0, gl.RGBA16F, size, size, 0, gl.RGBA, gl.HALF_FLOAT, face);
  }
  linearClamped(gl, gl.TEXTURE_CUBE_MAP);
  return { tex, scale: dv.getFloat32(8, true) };
}

// A linear RGB float16 image (w, h), row 0 on top, into `tex` (made if null).
export function imageTexture(gl, tex, data, w, h) {
  tex = tex || gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, tex);
  gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGB16F, w, h, 0, gl.RGB, gl.HALF_FLOAT, data);
  linearClamped(gl, gl.TEXTURE_2D);
  return tex;
}

// A transfer frame's t_k of one object (RGB float16, k per vertex) into its vertex buffer. RGB is repacked to
// 8-byte slots: a 6-byte stride is not 4-byte aligned, and ANGLE converts such vertex data on every upload
// (measured: 15-25 ms per 950 KB update in SwiftShader, against 4-15 ms).
export function uploadTransfer(gl, o, src, k, maxK) {
  const n = src.length, need = (n / 3) * 4;
  gl.bindVertexArray(o.vao);
  gl.bindBuffer(gl.ARRAY_BUFFER, o.tbuf);
  const resized = !o.pack || o.pack.length !== need; // K changed (or first frame): a new GPU buffer
  if (resized) o.pack = new Uint16Array(need);
  const dst = o.pack;
  for (let i = 0, j = 0; i < n; i += 3, j += 4) { dst[j] = src[i]; dst[j + 1] = src[i + 1]; dst[j + 2] = src[i + 2]; }
  if (resized) gl.bufferData(gl.ARRAY_BUFFER, dst, gl.DYNAMIC_DRAW);
  else gl.bufferSubData(gl.ARRAY_BUFFER, 0, dst);
  const point = () => {
    for (let j = 0; j < maxK; j++) {
      if (j < k) {
        gl.enableVertexAttribArray(3 + j);
        gl.vertexAttribPointer(3 + j, 3, gl.HALF_FLOAT, false, k * 8, j * 8);
      } else gl.disableVertexAttribArray(3 + j);
    }
  };
  point();
  gl.bindVertexArray(null);
  // the unindexed draw (lobeArrays) reads t by its corners' vertex indices from a texture: texel v K + k (RGBA16F,
  // as the page's own light side's uTk), the same half floats, no gather per corner; so does the occluders'
  // radiance pass (o.keepT: every object, where a window meets them)
  const L = o.lobe || (o.keepT ? (o.tHold ||= { ttex: null }) : null);
  if (L) {
    const texels = n / 3, w = Math.min(texels, 4096), rows = Math.max(1, Math.ceil(texels / w));
    const grow = !L.ttex || L.tw !== w || L.trows !== rows;
    if (grow) L.tpack = new Uint16Array(w * rows * 4);
    L.tpack.set(dst);
    if (grow) {
      if (L.ttex) gl.deleteTexture(L.ttex);
      L.ttex = gl.createTexture();
      gl.bindTexture(gl.TEXTURE_2D, L.ttex);
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA16F, w, rows, 0, gl.RGBA, gl.HALF_FLOAT, L.tpack);
      nearest(gl, gl.TEXTURE_2D);
    } else {
      gl.bindTexture(gl.TEXTURE_2D, L.ttex);
      gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, w, rows, gl.RGBA, gl.HALF_FLOAT, L.tpack);
    }
    Object.assign(L, { tw: w, trows: rows, tk: k });
  }
  o.kSent = k;
}

// The bounce inside the near-mirrors' windows (/api/occluders, "AFO1"; allfreq.viewer.server): each windowed
// object's rays as an RG32UI texture of (triangle + 1, u | v << 16) laid out as its cube of the hits' radiance,
// which is made at each light change into `cube` (viewer.js occluderPass; read by shaders.js occluderAt): per
// vertex a block of its 6 faces side by side, n rows, `vpr` blocks a row, so that one bilinear fetch stays in a
// face; the scene's triangles as RGB32UI (`w` a row) and the vertices' radiance target (RGBA32F, one texel a
// scene vertex, `w` a row). `{ fail }` where a texture would exceed this GPU's.
export function occluderTextures(gl, buf, info, objects) {
  const dv = new DataView(buf);
  if (dv.getUint32(0, true) !== 0x314f4641) return { fail: "not an occluder payload (AFO1)" };
  const n = dv.getUint32(4, true), count = dv.getUint32(8, true), F = dv.getUint32(12, true);
  if (count !== info.objects.length) return { fail: "the occluder payload does not match the scene" };
  const maxTex = gl.getParameter(gl.MAX_TEXTURE_SIZE), per = 6 * n * n;
  const made = [], fbs = [];
  let at = 16, bytes = 0;
  const free = () => { for (const t of made) gl.deleteTexture(t); for (const f of fbs) gl.deleteFramebuffer(f); };
  const texture = (internal, format, type, w, h, data, filter) => {
    const tex = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, tex);
    gl.texImage2D(gl.TEXTURE_2D, 0, internal, w, h, 0, format, type, data);
    if (filter) linearClamped(gl, gl.TEXTURE_2D);
    else nearest(gl, gl.TEXTURE_2D);
    made.push(tex);
    return tex;
  };
  const target = (tex) => {
    const fb = gl.createFramebuffer();
    fbs.push(fb);
    gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, tex, 0);
    const ok = gl.checkFramebufferStatus(gl.FRAMEBUFFER) === gl.FRAMEBUFFER_COMPLETE;
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    return ok ? fb : null;
  };
  const tables = [];
  for (const i of info.objects) {
    const nv = objects[i].vertices, vpr = Math.max(1, Math.floor(maxTex / (6 * n)));
    const w = vpr * 6 * n, h = Math.ceil(nv / vpr) * n;
    if (6 * n > maxTex || h > maxTex) {
      free();
      return { fail: `the window's occluder rays of ${nv} vertices exceed a ${maxTex}² texture` };
    }
    const src = new Uint32Array(buf, at, nv * per * 2), data = new Uint32Array(w * h * 2);
    at += nv * per * 8;
    for (let v = 0; v < nv; v++) { // ray j = (f n + y) n + x of vertex v -> texel (block x + f n + x, block y + y)
      const bx = (v % vpr) * 6 * n, by = Math.floor(v / vpr) * n;
      for (let f = 0; f < 6; f++)
        for (let y = 0; y < n; y++)
          for (let x = 0; x < n; x++) {
            const s = 2 * (v * per + (f * n + y) * n + x), d = 2 * ((by + y) * w + bx + f * n + x);
            data[d] = src[s];
            data[d + 1] = src[s + 1];
          }
    }
    const rays = texture(gl.RG32UI, gl.RG_INTEGER, gl.UNSIGNED_INT, w, h, data, false);
    const cube = texture(gl.RGBA16F, gl.RGBA, gl.HALF_FLOAT, w, h, null, true);
    const fb = target(cube);
    if (!fb) { free(); return { fail: "float16 render targets are not complete here" }; }
    bytes += w * h * 16;
    tables.push([i, { rays, cube, fb, vpr, w, h }]);
  }
  const fw = Math.max(1, Math.min(F, 4096)), frows = Math.max(1, Math.ceil(F / fw));
  if (frows > maxTex) { free(); return { fail: `${F} triangles exceed a ${maxTex}² texture` }; }
  const fdata = new Uint32Array(fw * frows * 3);
  fdata.set(new Uint32Array(buf, at, F * 3));
  const faces = texture(gl.RGB32UI, gl.RGB_INTEGER, gl.UNSIGNED_INT, fw, frows, fdata, false);
  const nv = objects.reduce((a, o) => a + o.vertices, 0);
  const rw = Math.max(1, Math.min(nv, 4096)), rh = Math.max(1, Math.ceil(nv / rw));
  const rad = texture(gl.RGBA32F, gl.RGBA, gl.FLOAT, rw, rh, null, false);
  const fb = target(rad);
  if (!fb) { free(); return { fail: "float render targets are not complete here" }; }
  return { n, tables, faces: { tex: faces, w: fw }, rad: { tex: rad, fb, w: rw, h: rh },
           bytes: bytes + fw * frows * 12 + rw * rh * 16 };
}

// A windowed object's frame for its hits on itself (shaders.js OCC_CUBE_HIT_FS): its normals in rows 0 to
// rows - 1, its tangents in rows rows to 2 rows - 1, `w` texels a row, RGBA32F; read from the geometry payload
// at the object's first byte `at0` (positions, normals, tangents, as uploadObject reads them).
export function frameTexture(gl, geo, at0, nv) {
  const w = Math.max(1, Math.min(nv, 4096)), rows = Math.max(1, Math.ceil(nv / w));
  const data = new Float32Array(w * rows * 2 * 4);
  for (let a = 1; a < 3; a++) {
    const src = new Float32Array(geo, at0 + a * nv * 12, nv * 3), off = (a - 1) * w * rows * 4;
    for (let v = 0; v < nv; v++) for (let c = 0; c < 3; c++) data[off + 4 * v + c] = src[3 * v + c];
  }
  const tex = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, tex);
  gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, w, 2 * rows, 0, gl.RGBA, gl.FLOAT, data);
  nearest(gl, gl.TEXTURE_2D);
  return { tex, w, rows, bytes: w * rows * 32 };
}

// A windowed object's sharp lights' visibility at its vertices (shaders.js OCC_LIGHTS_VS): texel v of four RGBA16F
// layers, four lights a layer, each layer a colour attachment of `fb`; null where that is not renderable.
export function lightsTarget(gl, nv) {
  const w = Math.max(1, Math.min(nv, 4096)), h = Math.max(1, Math.ceil(nv / w));
  const tex = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D_ARRAY, tex);
  gl.texImage3D(gl.TEXTURE_2D_ARRAY, 0, gl.RGBA16F, w, h, 4, 0, gl.RGBA, gl.HALF_FLOAT, null);
  nearest(gl, gl.TEXTURE_2D_ARRAY);
  const fb = gl.createFramebuffer();
  gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
  for (let l = 0; l < 4; l++) gl.framebufferTextureLayer(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0 + l, tex, 0, l);
  gl.drawBuffers([0, 1, 2, 3].map((l) => gl.COLOR_ATTACHMENT0 + l));
  const ok = gl.checkFramebufferStatus(gl.FRAMEBUFFER) === gl.FRAMEBUFFER_COMPLETE;
  gl.bindFramebuffer(gl.FRAMEBUFFER, null);
  if (!ok) { gl.deleteFramebuffer(fb); gl.deleteTexture(tex); return null; }
  return { fb, tex, w, h, bytes: w * h * 32 };
}
