// The light side on the page's GPU: t_k = T_k · L for every vertex and term of an object, one gather pass into
// a float texture (one texel per vertex and term) that the object's vertex shader reads. It mirrors
// allfreq.relight._relight_rows: a coefficient with index j < 6n² meets the object's direct light (the whole
// environment, or its smooth rest where the object takes sharp lights), one with j >= 6n² the bounce's blurred
// light at j - 6n², that sum times the bounce tint; q8 rows are scaled by their scale / 127.
//
// The transport is uploaded once, as stored (/api/transport/i: uint16 indices, float16 or int8 values), packed
// one coefficient per R32UI texel: index << 16 | value bits, in the layers of a 2D array texture (so a scene is
// held to the device's layers × its MAX_TEXTURE_SIZE² texels, not to one texture's). A light change uploads three dense Haar lights
// (RGBA32F, 6n² texels each) and runs one pass per object; nothing per vertex crosses the network.
//
// A compressed object (--compress cpca, allfreq.compress) takes two passes, as allfreq.compress._relight_cpca
// does: the same gather over its clusters' B + 1 vectors (J coefficients each) into two float textures, the
// projections on the direct and the bounce halves, then one pass per vertex and term that sums the cluster's
// mean projection and B weighted ones (the bounce half times the tint) into the same t texture as the rows'.
import { program } from "./gl.js";
import { QUAD_VS } from "./shaders.js";

const GATHER_FS = `#version 300 es
  precision highp float; precision highp int; precision highp usampler2DArray; precision highp sampler2D;
  uniform usampler2DArray uTr; uniform int uTW, uTH; // packed coefficients (index << 16 | float16 or int8 bits),
                                                     // layers of uTW × uTH
  uniform sampler2D uL; uniform int uLW;      // the three dense lights, one after another (RGBA32F)
  uniform int uDirect, uBounce, uSize;        // texel offsets of the object's direct and blurred lights; 6n²
  uniform int uN, uRows, uOW;                 // coefficients per row, rows (V × K), width of the output
  uniform bool uQ8, uTinted, uSplit;           // uSplit: the direct and bounce sums apart (outT, outB)
  uniform sampler2D uScale, uTint;            // per row, laid out as the output: q8 scale (R), bounce tint (RGB)
  layout(location = 0) out vec4 outT;
  layout(location = 1) out vec4 outB;
  vec3 light(int j) { return texelFetch(uL, ivec2(j % uLW, j / uLW), 0).rgb; }
  void main() {
    ivec2 rc = ivec2(gl_FragCoord.xy);
    int r = rc.y * uOW + rc.x;
    if (r >= uRows) { outT = vec4(0.0); outB = vec4(0.0); return; }
    vec3 d = vec3(0.0), b = vec3(0.0);
    int base = r * uN, layer = uTW * uTH;
    for (int m = 0; m < uN; m++) {
      int e = base + m, w = e % layer;
      uint c = texelFetch(uTr, ivec3(w % uTW, w / uTW, e / layer), 0).r;
      int j = int(c >> 16u);
      uint bits = c & 0xffffu;
      float x;
      if (uQ8) { x = float(bits); if (x >= 128.0) x -= 256.0; }
      else x = unpackHalf2x16(bits).x;
      if (j < uSize) d += x * light(uDirect + j);
      else b += x * light(uBounce + j - uSize);
    }
    if (uQ8) { float s = texelFetch(uScale, rc, 0).r / 127.0; d *= s; b *= s; }
    if (uSplit) { outT = vec4(d, 1.0); outB = vec4(b, 1.0); return; }
    if (uTinted) b *= texelFetch(uTint, rc, 0).rgb;
    outT = vec4(d + b, 1.0);
    outB = vec4(0.0);
  }`;

// A compressed object's second pass: row r = v K + k of t from its cluster's projections (the gather pass with
// uSplit over the vectors, row (c K + k)(B + 1) + b) and the vertex's B weights.
const COMBINE_FS = `#version 300 es
  precision highp float; precision highp int; precision highp usampler2D; precision highp sampler2D;
  uniform sampler2D uPd, uPb; uniform int uPW;     // projections on the direct and bounce halves, uPW a row
  uniform highp usampler2D uLab; uniform int uLW;  // each vertex's cluster
  uniform sampler2D uW; uniform int uWW;           // the weights (V, K, B), uWW a row
  uniform int uK, uB, uRows, uOW;
  uniform bool uTinted; uniform sampler2D uTint;
  out vec4 outT;
  vec3 fetch(sampler2D s, int i) { return texelFetch(s, ivec2(i % uPW, i / uPW), 0).rgb; }
  void main() {
    ivec2 rc = ivec2(gl_FragCoord.xy);
    int r = rc.y * uOW + rc.x;
    if (r >= uRows) { outT = vec4(0.0); return; }
    int v = r / uK, k = r - v * uK;
    int c = int(texelFetch(uLab, ivec2(v % uLW, v / uLW), 0).r);
    int base = (c * uK + k) * (uB + 1);
    vec3 d = fetch(uPd, base), b = fetch(uPb, base);
    for (int m = 0; m < uB; m++) {
      int e = r * uB + m;
      float w = texelFetch(uW, ivec2(e % uWW, e / uWW), 0).r;
      d += w * fetch(uPd, base + 1 + m);
      b += w * fetch(uPb, base + 1 + m);
    }
    if (uTinted) b *= texelFetch(uTint, rc, 0).rgb;
    outT = vec4(d + b, 1.0);
  }`;

// Why the page cannot relight itself here (null when it can).
export function gpuUnavailable(gl) {
  if (!gl.getExtension("EXT_color_buffer_float")) return "no float render targets (EXT_color_buffer_float)";
  return null;
}

// A texture of `texels` texels laid out `width` a row, the data padded to whole rows.
function rowsTexture(gl, internal, format, type, width, texels, data, Ctor, channels) {
  const rows = Math.max(1, Math.ceil(texels / width));
  const full = new Ctor(width * rows * channels);
  full.set(data);
  const tex = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, tex);
  gl.texImage2D(gl.TEXTURE_2D, 0, internal, width, rows, 0, format, type, full);
  if (gl.getError() === gl.OUT_OF_MEMORY) {
    gl.deleteTexture(tex);
    throw new Error(`out of GPU memory for a ${width}×${rows} texture (${(full.byteLength / 2 ** 20).toFixed(0)} MiB)`);
  }
  for (const p of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER]) gl.texParameteri(gl.TEXTURE_2D, p, gl.NEAREST);
  return { tex, rows, bytes: full.byteLength };
}

export class GpuLight {
  constructor(gl, n) {
    this.gl = gl;
    this.size = 6 * n * n;
    this.max = gl.getParameter(gl.MAX_TEXTURE_SIZE);
    this.layers = gl.getParameter(gl.MAX_ARRAY_TEXTURE_LAYERS);
    // the transport's rows a layer at most: the device's limit, or fewer where ?layerrows= asks (tests: several
    // layers on a small scene)
    const asked = Number(new URLSearchParams(typeof location === "undefined" ? "" : location.search).get("layerrows"));
    this.layerRows = asked > 0 ? Math.min(asked, this.max) : this.max;
    this.prog = program(gl, QUAD_VS, GATHER_FS);
    this.combine = null; // COMBINE_FS, made for the first compressed object
    this.vao = gl.createVertexArray();
    this.lw = 1024;
    this.light = null;
    this.bytes = 0;
  }

  // The width a texture of `texels` texels needs to stay within the device's limit (null: it cannot).
  width(texels) {
    for (const w of [4096, 8192, 16384]) if (w <= this.max && Math.ceil(texels / w) <= this.max) return w;
    return null;
  }

  // The transport's array texture for `count` coefficients: { w, h, layers } (null: past the device's layers).
  // The layers are cut evenly (a last layer as tall as the others would pad up to a layer's worth of texels:
  // 40% of a 1M-vertex compressed knot's 288 MB).
  layout(count) {
    const w = Math.min(4096, this.max), need = Math.max(1, Math.ceil(count / w));
    const layers = Math.ceil(need / Math.min(this.layerRows, need)), h = Math.ceil(need / layers);
    return layers <= this.layers ? { w, h, layers } : null;
  }

  // Why `count` coefficients and `rows` rows do not fit here (null: they do).
  tooBig(name, count, rows) {
    if (this.layout(count) !== null && this.width(rows) !== null) return null;
    return `${name}: ${count.toLocaleString()} coefficients exceed this GPU's ${this.layers} layers of ${this.max}² texels`;
  }

  // The same for a compressed object: its vectors' coefficients in the array texture, and its weights (rows × B
  // texels) in one 2D texture.
  tooBigCompressed(name, count, vecs, rows, B) {
    const fail = this.tooBig(name, count, vecs) || this.tooBig(name, rows, rows);
    if (fail || this.width(rows * B) !== null) return fail;
    return `${name}: ${(rows * B).toLocaleString()} cluster weights exceed this GPU's ${this.max}² texels`;
  }

  // The GPU memory the scene's transport needs here (from the scene JSON: vertices, K, N per object), and why
  // it cannot have it (fail: a texture past the device's MAX_TEXTURE_SIZE), before anything is uploaded.
  estimate(objects, keep) {
    let bytes = 3 * this.size * 16;
    for (const o of objects) {
      const rows = o.vertices * o.k;
      if (o.cpca) { // the vectors' coefficients, two projections a vector, the weights, labels, tint and t
        const vecs = o.cpca.clusters * o.k * (o.cpca.basis + 1), count = vecs * o.cpca.keep;
        const fail = this.tooBigCompressed(o.name, count, vecs, rows, o.cpca.basis);
        if (fail) return { bytes, fail };
        bytes += 4 * count + 32 * vecs + 2 * rows * o.cpca.basis + 4 * o.vertices + 8 * rows + 16 * rows;
        continue;
      }
      const count = rows * keep;
      const fail = this.tooBig(o.name, count, rows);
      if (fail) return { bytes, fail };
      bytes += 4 * count + 16 * rows + 12 * rows; // coefficients, t, the q8 scales and the tint (RGBA16F) at most
    }
    this.estimated = bytes;
    return { bytes, fail: null };
  }

  // Object `o`'s transport from its /api/transport payload; its output texture and framebuffer. Returns a
  // reason it cannot (the device's limits) or null.
  // `count` coefficients (uint16 indices, 8- or 16-bit values) packed into the layers of an R32UI array texture:
  // { tex, bytes, lay }, or a string (out of memory).
  packed(idx, val, count) {
    const gl = this.gl, lay = this.layout(count);
    // layer by layer: one layer's packed texels in memory at a time
    const tr = { tex: gl.createTexture(), bytes: 4 * lay.w * lay.h * lay.layers, lay };
    gl.bindTexture(gl.TEXTURE_2D_ARRAY, tr.tex);
    gl.texStorage3D(gl.TEXTURE_2D_ARRAY, 1, gl.R32UI, lay.w, lay.h, lay.layers);
    if (gl.getError() === gl.OUT_OF_MEMORY) {
      gl.deleteTexture(tr.tex);
      return `out of GPU memory for the transport (${(tr.bytes / 2 ** 20).toFixed(0)} MiB)`;
    }
    for (const p of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER]) gl.texParameteri(gl.TEXTURE_2D_ARRAY, p, gl.NEAREST);
    const per = lay.w * lay.h, packed = new Uint32Array(per);
    for (let l = 0; l < lay.layers; l++) {
      const a = l * per, b = Math.min(count, a + per);
      packed.fill(0);
      for (let i = a; i < b; i++) packed[i - a] = ((idx[i] << 16) | val[i]) >>> 0;
      gl.texSubImage3D(gl.TEXTURE_2D_ARRAY, 0, 0, 0, l, lay.w, lay.h, 1, gl.RED_INTEGER, gl.UNSIGNED_INT, packed);
    }
    gl.bindTexture(gl.TEXTURE_2D_ARRAY, null);
    return tr;
  }

  // A float render target of `rows` texels (RGBA32F) and its framebuffer; with `second`, a second attachment.
  target(rows, second = false) {
    const gl = this.gl, ow = this.width(rows);
    const out = rowsTexture(gl, gl.RGBA32F, gl.RGBA, gl.FLOAT, ow, rows, new Float32Array(0), Float32Array, 4);
    const out2 = second ? rowsTexture(gl, gl.RGBA32F, gl.RGBA, gl.FLOAT, ow, rows, new Float32Array(0), Float32Array, 4) : null;
    const fbo = gl.createFramebuffer();
    gl.bindFramebuffer(gl.FRAMEBUFFER, fbo);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, out.tex, 0);
    if (out2) {
      gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT1, gl.TEXTURE_2D, out2.tex, 0);
      gl.drawBuffers([gl.COLOR_ATTACHMENT0, gl.COLOR_ATTACHMENT1]);
    }
    const ok = gl.checkFramebufferStatus(gl.FRAMEBUFFER) === gl.FRAMEBUFFER_COMPLETE;
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    return ok ? { ow, out, out2, fbo, bytes: out.bytes + (out2 ? out2.bytes : 0) } : null;
  }

  // The bounce tint (V K, 3) float16 at `off` (as the file holds it) as an RGBA16F texture laid out as the output.
  tintTexture(buf, off, rows, ow) {
    const gl = this.gl, rgb = new Uint16Array(buf, off, rows * 3), rgba = new Uint16Array(rows * 4);
    for (let r = 0; r < rows; r++) for (let c = 0; c < 3; c++) rgba[4 * r + c] = rgb[3 * r + c];
    return rowsTexture(gl, gl.RGBA16F, gl.RGBA, gl.HALF_FLOAT, ow, rows, rgba, Uint16Array, 4);
  }

  upload(o, buf) {
    const dv = new DataView(buf);
    if (dv.getUint32(0, true) === 0x32584641) return this.uploadCompressed(o, buf); // "AFX2"
    const gl = this.gl;
    const V = dv.getUint32(4, true), K = dv.getUint32(8, true), N = dv.getUint32(12, true);
    const flags = dv.getUint32(16, true), q8 = (flags & 1) !== 0, tinted = (flags & 2) !== 0;
    const count = V * K * N, rows = V * K;
    const fail = this.tooBig(o.name, count, rows);
    if (fail) return fail;
    const ow = this.width(rows);
    let off = 20;
    const idx = new Uint16Array(buf, off, count);
    off += 2 * count;
    const val = q8 ? new Uint8Array(buf, off, count) : new Uint16Array(buf, off, count);
    off += q8 ? count + ((4 - (count % 4)) % 4) : 2 * count;
    const tr = this.packed(idx, val, count);
    if (typeof tr === "string") return tr;
    const lay = tr.lay;
    let scale = null, tint = null;
    if (q8) {
      scale = rowsTexture(gl, gl.R32F, gl.RED, gl.FLOAT, ow, rows, new Float32Array(buf, off, rows), Float32Array, 1);
      off += 4 * rows;
    }
    if (tinted) tint = this.tintTexture(buf, off, rows, ow);
    const t = this.target(rows);
    if (!t) return "the float texture of t cannot be rendered to";
    o.gpu = { V, K, N, q8, tinted, tw: lay.w, th: lay.h, layers: lay.layers, ow, tr, scale, tint, out: t.out,
              fbo: t.fbo, cpca: null };
    this.bytes += tr.bytes + t.bytes + (scale ? scale.bytes : 0) + (tint ? tint.bytes : 0);
    return null;
  }

  // A compressed object's payload (AFX2: server.py's docstring): its vectors packed as the rows are, their two
  // projection targets, the labels, weights and tint, and its t target.
  uploadCompressed(o, buf) {
    const gl = this.gl, dv = new DataView(buf);
    const V = dv.getUint32(4, true), K = dv.getUint32(8, true), C = dv.getUint32(12, true);
    const B1 = dv.getUint32(16, true), J = dv.getUint32(20, true), tinted = (dv.getUint32(24, true) & 2) !== 0;
    const B = B1 - 1, rows = V * K, vecs = C * K * B1, count = vecs * J;
    const fail = this.tooBigCompressed(o.name, count, vecs, rows, B);
    if (fail) return fail;
    const pad4 = (n) => n + ((4 - (n % 4)) % 4);
    let off = 28;
    const labels = new Uint32Array(buf, off, V);
    off += 4 * V;
    const weights = new Uint16Array(buf, off, rows * B);
    off += pad4(2 * rows * B);
    const idx = new Uint16Array(buf, off, count);
    off += 2 * count;
    const val = new Uint16Array(buf, off, count);
    off += pad4(2 * count);
    const tr = this.packed(idx, val, count);
    if (typeof tr === "string") return tr;
    const ow = this.width(rows), lw = this.width(V), ww = this.width(rows * B);
    const lab = rowsTexture(gl, gl.R32UI, gl.RED_INTEGER, gl.UNSIGNED_INT, lw, V, labels, Uint32Array, 1);
    const w = B > 0 ? rowsTexture(gl, gl.R16F, gl.RED, gl.HALF_FLOAT, ww, rows * B, weights, Uint16Array, 1) : null;
    const tint = tinted ? this.tintTexture(buf, off, rows, ow) : null;
    const proj = this.target(vecs, true), t = this.target(rows);
    if (!proj || !t) return "the float textures of the projections and t cannot be rendered to";
    if (!this.combine) this.combine = program(gl, QUAD_VS, COMBINE_FS);
    // out, ow and fbo are t's, as for rows (what the object's draw reads); the gather pass fills cpca.proj
    o.gpu = { V, K, N: J, q8: false, tinted: false, tw: tr.lay.w, th: tr.lay.h, layers: tr.lay.layers,
              ow: t.ow, tr, scale: null, tint: null, out: t.out, fbo: t.fbo,
              cpca: { B, vecs, lab, lw, w, ww, tint, proj } };
    this.bytes += tr.bytes + proj.bytes + t.bytes + lab.bytes + (w ? w.bytes : 0) + (tint ? tint.bytes : 0);
    return null;
  }

  // The three lights of a kind-4 frame (whole, smooth rest, blurred; null where absent) as one dense texture.
  setLights(lights) {
    const gl = this.gl, s = this.size, dense = new Float32Array(3 * s * 4);
    lights.forEach((li, c) => {
      if (!li) return;
      for (let m = 0; m < li.idx.length; m++)
        for (let ch = 0; ch < 3; ch++) dense[4 * (c * s + li.idx[m]) + ch] = li.val[3 * m + ch];
    });
    if (this.light) gl.deleteTexture(this.light.tex);
    else this.bytes += 3 * s * 16;
    this.light = rowsTexture(gl, gl.RGBA32F, gl.RGBA, gl.FLOAT, this.lw, 3 * s, dense, Float32Array, 4);
    this.present = lights.map((li) => !!li);
  }

  // Relight object `o`: its direct coefficients meet the smooth rest where it takes sharp lights (and they are
  // on), the whole environment otherwise; its bounce coefficients the blurred light. A compressed object: the
  // gather over its vectors, then the combine pass.
  relight(o, useSmooth) {
    const g = o.gpu, cp = g.cpca;
    if (!cp) {
      this.gather(g, g.fbo, g.ow, g.out.rows, g.V * g.K, false, useSmooth);
      return;
    }
    this.gather(g, cp.proj.fbo, cp.proj.ow, cp.proj.out.rows, cp.vecs, true, useSmooth);
    const unused = cp.proj.out.tex; // bound where a sampler has nothing to read
    this.pass(this.combine, g.fbo, g.ow, g.out.rows,
              [["uPd", cp.proj.out.tex], ["uPb", cp.proj.out2.tex], ["uLab", cp.lab.tex],
               ["uW", cp.w ? cp.w.tex : unused], ["uTint", cp.tint ? cp.tint.tex : unused]],
              { uPW: cp.proj.ow, uLW: cp.lw, uWW: cp.ww, uK: g.K, uB: cp.B, uRows: g.V * g.K, uOW: g.ow,
                uTinted: cp.tint ? 1 : 0 });
  }

  // The gather pass of `g`'s packed coefficients, `rows` rows of g.N, into framebuffer `fbo` (`ow` × `oh`);
  // `split`: the direct and bounce sums into its two attachments, untinted.
  gather(g, fbo, ow, oh, rows, split, useSmooth) {
    const gl = this.gl, unused = this.light.tex;
    this.pass(this.prog, fbo, ow, oh,
              [["uTr", g.tr.tex, gl.TEXTURE_2D_ARRAY], ["uL", this.light.tex],
               ["uScale", g.scale ? g.scale.tex : unused], ["uTint", g.tint ? g.tint.tex : unused]],
              { uTW: g.tw, uTH: g.th, uLW: this.lw, uDirect: (useSmooth ? 1 : 0) * this.size,
                uBounce: 2 * this.size, uSize: this.size, uN: g.N, uRows: rows, uOW: ow, uQ8: g.q8 ? 1 : 0,
                uTinted: g.tinted ? 1 : 0, uSplit: split ? 1 : 0 });
  }

  // One full-screen pass of program `prog` into framebuffer `fbo` (`ow` × `oh`): `textures` [uniform, texture,
  // target (default TEXTURE_2D)] on units 0, 1, ...; `ints` the integer (and boolean) uniforms.
  pass(prog, fbo, ow, oh, textures, ints) {
    const gl = this.gl, { p, u } = prog;
    gl.bindFramebuffer(gl.FRAMEBUFFER, fbo);
    gl.viewport(0, 0, ow, oh);
    gl.disable(gl.DEPTH_TEST);
    gl.useProgram(p);
    textures.forEach(([name, tex, target = gl.TEXTURE_2D], unit) => {
      gl.activeTexture(gl.TEXTURE0 + unit);
      gl.bindTexture(target, tex);
      gl.uniform1i(u[name], unit);
    });
    gl.activeTexture(gl.TEXTURE0);
    for (const [name, value] of Object.entries(ints)) gl.uniform1i(u[name], value);
    gl.bindVertexArray(this.vao);
    gl.drawArrays(gl.TRIANGLES, 0, 3);
    gl.bindVertexArray(null);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
  }

  // Object `o`'s t as computed, (V, K, 3) float32 (tests: held to the CPU relight).
  readback(o) {
    const gl = this.gl, g = o.gpu, px = new Float32Array(g.ow * g.out.rows * 4);
    gl.bindFramebuffer(gl.FRAMEBUFFER, g.fbo);
    gl.readPixels(0, 0, g.ow, g.out.rows, gl.RGBA, gl.FLOAT, px);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    const t = new Float32Array(g.V * g.K * 3);
    for (let r = 0; r < g.V * g.K; r++) for (let c = 0; c < 3; c++) t[3 * r + c] = px[4 * r + c];
    return t;
  }
}
