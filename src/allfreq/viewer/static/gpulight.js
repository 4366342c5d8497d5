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
import { program } from "./gl.js";
import { QUAD_VS } from "./shaders.js";

const GATHER_FS = `#version 300 es
  precision highp float; precision highp int; precision highp usampler2DArray; precision highp sampler2D;
  uniform usampler2DArray uTr; uniform int uTW, uTH; // packed coefficients (index << 16 | float16 or int8 bits),
                                                     // layers of uTW × uTH
  uniform sampler2D uL; uniform int uLW;      // the three dense lights, one after another (RGBA32F)
  uniform int uDirect, uBounce, uSize;        // texel offsets of the object's direct and blurred lights; 6n²
  uniform int uN, uRows, uOW;                 // coefficients per row, rows (V × K), width of the output
  uniform bool uQ8, uTinted;
  uniform sampler2D uScale, uTint;            // per row, laid out as the output: q8 scale (R), bounce tint (RGB)
  out vec4 outT;
  vec3 light(int j) { return texelFetch(uL, ivec2(j % uLW, j / uLW), 0).rgb; }
  void main() {
    ivec2 rc = ivec2(gl_FragCoord.xy);
    int r = rc.y * uOW + rc.x;
    if (r >= uRows) { outT = vec4(0.0); return; }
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
  layout(count) {
    const w = Math.min(4096, this.max), h = Math.max(1, Math.min(this.layerRows, Math.ceil(count / w)));
    const layers = Math.max(1, Math.ceil(count / (w * h)));
    return layers <= this.layers ? { w, h, layers } : null;
  }

  // Why `count` coefficients and `rows` rows do not fit here (null: they do).
  tooBig(name, count, rows) {
    if (this.layout(count) !== null && this.width(rows) !== null) return null;
    return `${name}: ${count.toLocaleString()} coefficients exceed this GPU's ${this.layers} layers of ${this.max}² texels`;
  }

  // The GPU memory the scene's transport needs here (from the scene JSON: vertices, K, N per object), and why
  // it cannot have it (fail: a texture past the device's MAX_TEXTURE_SIZE), before anything is uploaded.
  estimate(objects, keep) {
    let bytes = 3 * this.size * 16;
    for (const o of objects) {
      const rows = o.vertices * o.k, count = rows * keep;
      const fail = this.tooBig(o.name, count, rows);
      if (fail) return { bytes, fail };
      bytes += 4 * count + 16 * rows + 4 * rows + 16 * rows; // coefficients, t, the q8 scales or the tint at most
    }
    this.estimated = bytes;
    return { bytes, fail: null };
  }

  // Object `o`'s transport from its /api/transport payload; its output texture and framebuffer. Returns a
  // reason it cannot (the device's limits) or null.
  upload(o, buf) {
    const gl = this.gl, dv = new DataView(buf);
    const V = dv.getUint32(4, true), K = dv.getUint32(8, true), N = dv.getUint32(12, true);
    const flags = dv.getUint32(16, true), q8 = (flags & 1) !== 0, tinted = (flags & 2) !== 0;
    const count = V * K * N, rows = V * K;
    const fail = this.tooBig(o.name, count, rows);
    if (fail) return fail;
    const lay = this.layout(count), ow = this.width(rows);
    let off = 20;
    const idx = new Uint16Array(buf, off, count);
    off += 2 * count;
    const val = q8 ? new Uint8Array(buf, off, count) : new Uint16Array(buf, off, count);
    off += q8 ? count + ((4 - (count % 4)) % 4) : 2 * count;
    // layer by layer: one layer's packed texels in memory at a time
    const tr = { tex: gl.createTexture(), bytes: 4 * lay.w * lay.h * lay.layers };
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
    let scale = null, tint = null;
    if (q8) {
      scale = rowsTexture(gl, gl.R32F, gl.RED, gl.FLOAT, ow, rows, new Float32Array(buf, off, rows), Float32Array, 1);
      off += 4 * rows;
    }
    if (tinted) {
      const rgb = new Float32Array(buf, off, rows * 3), rgba = new Float32Array(rows * 4);
      for (let r = 0; r < rows; r++) for (let c = 0; c < 3; c++) rgba[4 * r + c] = rgb[3 * r + c];
      tint = rowsTexture(gl, gl.RGBA32F, gl.RGBA, gl.FLOAT, ow, rows, rgba, Float32Array, 4);
    }
    const out = rowsTexture(gl, gl.RGBA32F, gl.RGBA, gl.FLOAT, ow, rows, new Float32Array(0), Float32Array, 4);
    const fbo = gl.createFramebuffer();
    gl.bindFramebuffer(gl.FRAMEBUFFER, fbo);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, out.tex, 0);
    const ok = gl.checkFramebufferStatus(gl.FRAMEBUFFER) === gl.FRAMEBUFFER_COMPLETE;
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    if (!ok) return "the float texture of t cannot be rendered to";
    o.gpu = { V, K, N, q8, tinted, tw: lay.w, th: lay.h, layers: lay.layers, ow, tr, scale, tint, out, fbo };
    this.bytes += tr.bytes + out.bytes + (scale ? scale.bytes : 0) + (tint ? tint.bytes : 0);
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
  // on), the whole environment otherwise; its bounce coefficients the blurred light.
  relight(o, useSmooth) {
    const gl = this.gl, g = o.gpu, { p, u } = this.prog;
    gl.bindFramebuffer(gl.FRAMEBUFFER, g.fbo);
    gl.viewport(0, 0, g.ow, g.out.rows);
    gl.disable(gl.DEPTH_TEST);
    gl.useProgram(p);
    const bind = (unit, tex, name, target = gl.TEXTURE_2D) => {
      gl.activeTexture(gl.TEXTURE0 + unit);
      gl.bindTexture(target, tex);
      gl.uniform1i(u[name], unit);
    };
    bind(0, g.tr.tex, "uTr", gl.TEXTURE_2D_ARRAY);
    bind(1, this.light.tex, "uL");
    bind(2, g.scale ? g.scale.tex : this.light.tex, "uScale");
    bind(3, g.tint ? g.tint.tex : this.light.tex, "uTint");
    gl.activeTexture(gl.TEXTURE0);
    gl.uniform1i(u.uTW, g.tw);
    gl.uniform1i(u.uTH, g.th);
    gl.uniform1i(u.uLW, this.lw);
    gl.uniform1i(u.uDirect, (useSmooth ? 1 : 0) * this.size);
    gl.uniform1i(u.uBounce, 2 * this.size);
    gl.uniform1i(u.uSize, this.size);
    gl.uniform1i(u.uN, g.N);
    gl.uniform1i(u.uRows, g.V * g.K);
    gl.uniform1i(u.uOW, g.ow);
    gl.uniform1i(u.uQ8, g.q8 ? 1 : 0);
    gl.uniform1i(u.uTinted, g.tinted ? 1 : 0);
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
