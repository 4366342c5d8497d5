// The light change in the page: rotation, the cube resample, the Haar transform and the top-M selection of every
// cube a relight meets, and the sharp lights turned, from the fine base cubes the server sends once per
// environment (/api/lightbase/i). Nothing crosses the network on a light change.
//
// It mirrors the CPU path step by step (docs/conventions.md):
// - allfreq.envmap.rotate_cubes / allfreq._resample._rotate_gather: each target texel of the 6×n×n cube is the
//   solid-angle weighted mean of its s×s sub-texel centres d, each reading the fine cube (4n a side) at the texel
//   holding R^T d (the OpenGL major-axis rule); the blurred cube of the bounce is read at the same directions,
//   at the coarse texel holding the fine one. float64 sums, float32 results.
// - allfreq.wavelet._haar_cube: the orthonormal non-standard Haar transform per face and channel in the in-place
//   Mallat layout, every operation rounded to float32 (Math.fround) as numba's float32 arithmetic is.
// - allfreq.wavelet.select: importance = luminance of |c| × the solid angle of the coefficient's support, the M
//   largest kept (ties at the cut toward the lower index), indices ascending.
// - allfreq.viewer.server.light_rotation: R = R_x(pitch) · R_y(yaw) (Rodrigues, as allfreq.envmap.rotation_matrix).

export const LUMA = [0.2126, 0.7152, 0.0722];

// Right-handed rotation by `degrees` about the unit axis `a` (row-major 3×3, float64), numpy's arithmetic.
export function rotationMatrix(a, degrees) {
  const t = (degrees * Math.PI) / 180, s = Math.sin(t), c1 = 1 - Math.cos(t);
  const k = [0, -a[2], a[1], a[2], 0, -a[0], -a[1], a[0], 0];
  const kk = matmul(k, k), out = new Array(9);
  for (let i = 0; i < 9; i++) out[i] = (i % 4 === 0 ? 1 : 0) + s * k[i] + c1 * kk[i];
  return out;
}

export function matmul(a, b) {
  const out = new Array(9);
  for (let i = 0; i < 3; i++)
    for (let j = 0; j < 3; j++) out[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
  return out;
}

export const lightRotation = (yaw, pitch) => matmul(rotationMatrix([1, 0, 0], pitch), rotationMatrix([0, 1, 0], yaw));

const rect = (x, y) => Math.atan2(x * y, Math.sqrt(x * x + y * y + 1));

// Exact solid angles of one face's n×n texels (the same on every face), Float64Array(n²).
export function texelSolidAngles(n) {
  const w = new Float64Array(n * n), e = (i) => -1 + (2 * i) / n;
  for (let j = 0; j < n; j++)
    for (let i = 0; i < n; i++) {
      const x0 = e(i), x1 = e(i + 1), y0 = e(j), y1 = e(j + 1);
      w[j * n + i] = rect(x1, y1) - rect(x0, y1) - rect(x1, y0) + rect(x0, y0);
    }
  return w;
}

// allfreq.envmap.rotation_weights: (n², s²) weights of each texel's s×s sub-texels, normalised per texel.
export function rotationWeights(n, s) {
  const fine = texelSolidAngles(n * s), w = new Float64Array(n * n * s * s);
  for (let j = 0; j < n; j++)
    for (let i = 0; i < n; i++) {
      const t = j * n + i;
      let sum = 0;
      for (let a = 0; a < s; a++) for (let b = 0; b < s; b++) sum += fine[(j * s + a) * n * s + i * s + b];
      for (let a = 0; a < s; a++)
        for (let b = 0; b < s; b++) w[t * s * s + a * s + b] = fine[(j * s + a) * n * s + i * s + b] / sum;
    }
  return w;
}

// The point (a, b) in [-1, 1]² of face f on the unit cube (conventions.md).
function facePoint(f, a, b, out) {
  if (f === 0) { out[0] = 1; out[1] = -b; out[2] = -a; }
  else if (f === 1) { out[0] = -1; out[1] = -b; out[2] = a; }
  else if (f === 2) { out[0] = a; out[1] = 1; out[2] = b; }
  else if (f === 3) { out[0] = a; out[1] = -1; out[2] = -b; }
  else if (f === 4) { out[0] = a; out[1] = -b; out[2] = 1; }
  else { out[0] = -a; out[1] = -b; out[2] = -1; }
}

// allfreq.normalmap.sparse_moments: the moments 1, x, y, z, xx, yy, zz, xy, xz, yz (each RGB, Float32Array(30)) of
// an M-term light ({ idx, val }) over the sphere, from the Haar coefficients of the moments' functions times the
// texels' solid angles (made once per n: haarCube of them, three functions a cube), float64 sums.
const momentHaar = new Map();
function momentBasis(n) {
  if (!momentHaar.has(n)) {
    const w = texelSolidAngles(n), total = 6 * n * n, p = [0, 0, 0];
    const cubes = [0, 1, 2, 3].map(() => new Float32Array(total * 3));
    for (let f = 0; f < 6; f++)
      for (let j = 0; j < n; j++)
        for (let i = 0; i < n; i++) {
          facePoint(f, (2 * (i + 0.5)) / n - 1, (2 * (j + 0.5)) / n - 1, p);
          const l = Math.hypot(p[0], p[1], p[2]), x = p[0] / l, y = p[1] / l, z = p[2] / l, wt = w[j * n + i];
          const fn = [1, x, y, z, x * x, y * y, z * z, x * y, x * z, y * z], t = (f * n + j) * n + i;
          for (let k = 0; k < 10; k++) cubes[Math.floor(k / 3)][3 * t + (k % 3)] = fn[k] * wt;
        }
    const b = new Float64Array(10 * total);
    cubes.forEach((c, q) => {
      haarCube(c, n);
      for (let ch = 0; ch < 3 && 3 * q + ch < 10; ch++)
        for (let t = 0; t < total; t++) b[(3 * q + ch) * total + t] = c[3 * t + ch];
    });
    momentHaar.set(n, b);
  }
  return momentHaar.get(n);
}
export function sparseMoments(sel, n) {
  const b = momentBasis(n), total = 6 * n * n, acc = new Float64Array(30);
  for (let e = 0; e < sel.idx.length; e++) {
    const j = sel.idx[e];
    for (let k = 0; k < 10; k++) {
      const wk = b[k * total + j];
      for (let ch = 0; ch < 3; ch++) acc[3 * k + ch] += wk * sel.val[3 * e + ch];
    }
  }
  return Float32Array.from(acc);
}

// Flat texel index f n² + j n + i holding the direction (x, y, z) on a 6×n×n cube (OpenGL's major-axis rule).
export function texelOf(x, y, z, n) {
  const ax = Math.abs(x), ay = Math.abs(y), az = Math.abs(z);
  let f, sc, tc, ma;
  if (ax >= ay && ax >= az) { ma = ax; if (x >= 0) { f = 0; sc = -z; tc = -y; } else { f = 1; sc = z; tc = -y; } }
  else if (ay >= az) { ma = ay; if (y >= 0) { f = 2; sc = x; tc = z; } else { f = 3; sc = x; tc = -z; } }
  else { ma = az; if (z >= 0) { f = 4; sc = x; tc = -y; } else { f = 5; sc = -x; tc = -y; } }
  let i = Math.trunc(0.5 * (sc / ma + 1) * n), j = Math.trunc(0.5 * (tc / ma + 1) * n);
  i = Math.min(Math.max(i, 0), n - 1);
  j = Math.min(Math.max(j, 0), n - 1);
  return (f * n + j) * n + i;
}

// Rotated resampling (allfreq._resample._rotate_gather): `fine` holds (6, F, F, 3) Float32Arrays (one or two),
// `coarse` (6, c, c, 3) or null, read at the fine texel's coarse parent; `rot` row-major R (the lookup uses R^T).
// Returns Float32Array(6 n² 3) cubes: the fine ones', then the coarse one's.
export function rotateGather(fine, F, coarse, c, rot, n, s, weights) {
  const total = 6 * n * n, outs = fine.map(() => new Float32Array(total * 3));
  const cout = coarse ? new Float32Array(total * 3) : null;
  const ratio = coarse ? F / c : 1, inv = 1 / (n * s), p = [0, 0, 0];
  const acc = new Float64Array(3 * (fine.length + 1));
  for (let t = 0; t < total; t++) {
    const f = Math.floor(t / (n * n)), rem = t - f * n * n, j = Math.floor(rem / n), i = rem - j * n;
    acc.fill(0);
    for (let a = 0; a < s; a++) {
      const bb = 2 * ((j * s + a + 0.5) * inv) - 1;
      for (let b = 0; b < s; b++) {
        const aa = 2 * ((i * s + b + 0.5) * inv) - 1;
        facePoint(f, aa, bb, p);
        const qx = rot[0] * p[0] + rot[3] * p[1] + rot[6] * p[2];
        const qy = rot[1] * p[0] + rot[4] * p[1] + rot[7] * p[2];
        const qz = rot[2] * p[0] + rot[5] * p[1] + rot[8] * p[2];
        const k = texelOf(qx, qy, qz, F), wk = weights[rem * s * s + a * s + b];
        for (let q = 0; q < fine.length; q++) {
          const src = fine[q];
          acc[3 * q] += wk * src[3 * k];
          acc[3 * q + 1] += wk * src[3 * k + 1];
          acc[3 * q + 2] += wk * src[3 * k + 2];
        }
        if (coarse) {
          const g = Math.floor(k / (F * F)), r = k - g * F * F, jj = Math.floor(r / F), ii = r - jj * F;
          const kc = (g * c + Math.floor(jj / ratio)) * c + Math.floor(ii / ratio), o = 3 * fine.length;
          acc[o] += wk * coarse[3 * kc];
          acc[o + 1] += wk * coarse[3 * kc + 1];
          acc[o + 2] += wk * coarse[3 * kc + 2];
        }
      }
    }
    for (let q = 0; q < fine.length; q++)
      for (let ch = 0; ch < 3; ch++) outs[q][3 * t + ch] = acc[3 * q + ch];
    if (coarse) for (let ch = 0; ch < 3; ch++) cout[3 * t + ch] = acc[3 * fine.length + ch];
  }
  return coarse ? [...outs, cout] : outs;
}

// allfreq.wavelet._haar_cube in place on an RGB cube (6, n, n, 3) Float32Array, float32 arithmetic.
export function haarCube(c, n) {
  const r = Math.fround, half = 0.5, tmp = new Float32Array(Math.max(1, (n / 2) * (n / 2)) * 4);
  const at = (f, y, x, ch) => ((f * n + y) * n + x) * 3 + ch;
  for (let h = n; h > 1; h /= 2) {
    const k = h / 2;
    for (let f = 0; f < 6; f++)
      for (let ch = 0; ch < 3; ch++) {
        for (let y = 0; y < k; y++)
          for (let x = 0; x < k; x++) {
            const p = c[at(f, 2 * y, 2 * x, ch)], q = c[at(f, 2 * y, 2 * x + 1, ch)];
            const s = c[at(f, 2 * y + 1, 2 * x, ch)], w = c[at(f, 2 * y + 1, 2 * x + 1, ch)];
            const pq = r(p + q), rw = r(s + w), dpq = r(p - q), drw = r(s - w), o = 4 * (y * k + x);
            tmp[o] = r(half * r(pq + rw));
            tmp[o + 1] = r(half * r(dpq + drw));
            tmp[o + 2] = r(half * r(pq - rw));
            tmp[o + 3] = r(half * r(dpq - drw));
          }
        for (let y = 0; y < k; y++)
          for (let x = 0; x < k; x++) {
            const o = 4 * (y * k + x);
            c[at(f, y, x, ch)] = tmp[o];
            c[at(f, y, k + x, ch)] = tmp[o + 1];
            c[at(f, k + y, x, ch)] = tmp[o + 2];
            c[at(f, k + y, k + x, ch)] = tmp[o + 3];
          }
      }
  }
  return c;
}

// Inverse of haarCube (allfreq.wavelet.ihaar2d), for the inset's picture of the M-term light.
export function ihaarCube(c, n) {
  const x = Float32Array.from(c), at = (f, y, xx, ch) => ((f * n + y) * n + xx) * 3 + ch;
  for (let h = 1; h < n; h *= 2)
    for (let f = 0; f < 6; f++)
      for (let ch = 0; ch < 3; ch++) {
        const blk = new Float32Array(4 * h * h);
        for (let y = 0; y < h; y++)
          for (let xx = 0; xx < h; xx++) {
            const a = x[at(f, y, xx, ch)], hor = x[at(f, y, h + xx, ch)];
            const ver = x[at(f, h + y, xx, ch)], dia = x[at(f, h + y, h + xx, ch)];
            blk[(2 * y) * 2 * h + 2 * xx] = 0.5 * (a + hor + ver + dia);
            blk[(2 * y) * 2 * h + 2 * xx + 1] = 0.5 * (a - hor + ver - dia);
            blk[(2 * y + 1) * 2 * h + 2 * xx] = 0.5 * (a + hor - ver - dia);
            blk[(2 * y + 1) * 2 * h + 2 * xx + 1] = 0.5 * (a - hor - ver + dia);
          }
        for (let y = 0; y < 2 * h; y++) for (let xx = 0; xx < 2 * h; xx++) x[at(f, y, xx, ch)] = blk[y * 2 * h + xx];
      }
  return x;
}

// Solid angle of each Haar coefficient's support on one face (the same on every face), Float64Array(n²).
export function supportSolidAngles(n) {
  const omega = texelSolidAngles(n), out = new Float64Array(n * n);
  let total = 0;
  for (let q = 0; q < n * n; q++) total += omega[q];
  out[0] = total;
  for (let h = 1; h < n; h *= 2) {
    const side = n / h;
    for (let by = 0; by < h; by++)
      for (let bx = 0; bx < h; bx++) {
        let sum = 0;
        for (let y = 0; y < side; y++) for (let x = 0; x < side; x++) sum += omega[(by * side + y) * n + bx * side + x];
        out[by * n + h + bx] = sum;
        out[(h + by) * n + bx] = sum;
        out[(h + by) * n + h + bx] = sum;
      }
  }
  return out;
}

// allfreq.wavelet.select on coefficients (6, n, n, 3): the m most important, { idx: Uint32Array (ascending),
// val: Float32Array (m, 3) }.
export function select(coef, n, m, support) {
  const total = 6 * n * n, imp = new Float64Array(total), order = new Uint32Array(total);
  for (let q = 0; q < total; q++) {
    imp[q] = (Math.abs(coef[3 * q]) * LUMA[0] + Math.abs(coef[3 * q + 1]) * LUMA[1]
              + Math.abs(coef[3 * q + 2]) * LUMA[2]) * support[q % (n * n)];
    order[q] = q;
  }
  m = Math.max(0, Math.min(m, total));
  order.sort((a, b) => imp[b] - imp[a] || a - b);
  const idx = order.slice(0, m).sort(), val = new Float32Array(3 * m);
  for (let q = 0; q < m; q++) for (let ch = 0; ch < 3; ch++) val[3 * q + ch] = coef[3 * idx[q] + ch];
  return { idx, val };
}

// One environment's base cubes, from an /api/lightbase payload (allfreq.viewer.server.Viewer.light_base):
// a 32-byte header (b"AFB1", n, F, s, flags u32: 1 smooth rest, 2 blurred; J, bounce terms, pad) then the pre-rotation (3×3 float64, row-major), the fine cube (6, F, F, 3) float32, with flag 1 the smooth
// rest's fine cube, with flag 2 the blurred cube (6, n, n, 3), then the sharp lights' directions and powers
// (J, 3) float32 each, in the environment's frame.
export class LightBase {
  constructor(buf) {
    const dv = new DataView(buf);
    if (dv.getUint32(0, true) !== 0x31424641) throw new Error("not an allfreq light base (AFB1)");
    const u = (i) => dv.getUint32(4 * i, true);
    this.n = u(1); this.F = u(2); this.s = u(3);
    const flags = u(4);
    this.J = u(5); this.bounceTerms = u(6);
    let off = 32;
    this.pre = Array.from(new Float64Array(buf, off, 9));
    off += 72;
    const fineLen = 6 * this.F * this.F * 3, cubeLen = 6 * this.n * this.n * 3;
    this.fine = new Float32Array(buf, off, fineLen); off += 4 * fineLen;
    this.smooth = null; this.blurred = null;
    if (flags & 1) { this.smooth = new Float32Array(buf, off, fineLen); off += 4 * fineLen; }
    if (flags & 2) { this.blurred = new Float32Array(buf, off, cubeLen); off += 4 * cubeLen; }
    this.dirs = new Float32Array(buf, off, 3 * this.J); off += 12 * this.J;
    this.power = new Float32Array(buf, off, 3 * this.J);
    this.weights = rotationWeights(this.n, this.s);
    this.support = supportSolidAngles(this.n);
  }

  // The lights of a light change as the server's kind-4 frame carries them (allfreq.viewer.server.light_frame):
  // { lights: [whole, smooth rest, blurred] ({idx, val}, null where no object meets it), rotation (row-major R,
  // float64), J sharp lights' dirs and power (J, 3) turned, terms, moments: [whole, smooth rest] (normal maps) }.
  // `scene`: { sharp, plain, bounce, relief }: whether some object takes sharp lights, some does not, some has
  // bounce coefficients, some a normal or bump map.
  lights(yaw, pitch, terms, scene) {
    const { n, F, s } = this, rot = lightRotation(yaw, pitch), turn = matmul(rot, this.pre);
    const J = scene.sharp ? this.J : 0; // allfreq.relight.PRTScene.prepare: no sharp lights without such objects
    const wantSmooth = J > 0, wantWhole = scene.plain || !wantSmooth;
    const blurred = scene.bounce && this.blurred ? this.blurred : null;
    const wantFine = wantWhole || (scene.bounce && !blurred);
    // the environment and its blurred copy turn by R and the scene's own rotation, in one pass (rotate_cubes)
    const cubes = wantFine || blurred ? rotateGather(wantFine ? [this.fine] : [], F, blurred, n, turn, n, s,
                                                     this.weights) : [];
    const m = Math.min(terms, 6 * n * n), bt = Math.min(this.bounceTerms, m);
    const haar = wantFine ? haarCube(cubes[0], n) : null;
    const lights = [wantWhole ? select(haar, n, m, this.support) : null, null, null];
    let lobe = null; // --glossy lobe: the smooth light on the bits' cube (c a side; Lighting.smooth_cube)
    if (wantSmooth) { // the smooth rest turns by R alone: it is the rest of the environment as the scene placed it
      const rest = rotateGather([this.smooth], F, null, n, rot, n, s, this.weights)[0], c = scene.lobe;
      if (c) lobe = c === n ? rest.slice()
        : rotateGather([this.smooth], F, null, c, rot, c, s, this.lobeWeights(c))[0];
      lights[1] = select(haarCube(rest, n), n, m, this.support); // (the Haar transform is in place)
    } else if (scene.lobe) { // no sharp lights: the smooth rest is the whole environment
      const c = scene.lobe;
      lobe = rotateGather([this.fine], F, null, c, turn, c, s, c === n ? this.weights : this.lobeWeights(c))[0];
    }
    if (scene.bounce)
      lights[2] = blurred ? select(haarCube(cubes[cubes.length - 1], n), n, bt, this.support)
        : select(haar, n, bt, this.support);
    const dirs = new Float32Array(3 * J), power = new Float32Array(3 * J);
    for (let j = 0; j < J; j++) {
      const d = [this.dirs[3 * j], this.dirs[3 * j + 1], this.dirs[3 * j + 2]];
      for (let r = 0; r < 3; r++) dirs[3 * j + r] = d[0] * rot[3 * r] + d[1] * rot[3 * r + 1] + d[2] * rot[3 * r + 2];
      for (let ch = 0; ch < 3; ch++) power[3 * j + ch] = this.power[3 * j + ch];
    }
    // normal maps: the moments of the M-term lights the tails meet (allfreq.relight.PRTScene.tail_moments)
    let moments = null;
    if (scene.relief) {
      moments = [lights[0] && sparseMoments(lights[0], n), lights[1] && sparseMoments(lights[1], n)];
      moments[0] = moments[0] || moments[1]; // every object meets the smooth rest
      moments[1] = moments[1] || moments[0]; // no sharp lights: the rest is the whole light
    }
    return { lights, rotation: rot, dirs, power, J, terms: m, lobe, moments };
  }

  // rotationWeights at the bits' cube size c (made once)
  lobeWeights(c) {
    if (!this._lobeW || this._lobeW.c !== c) this._lobeW = { c, w: rotationWeights(c, this.s) };
    return this._lobeW.w;
  }
}
