// The viewer's camera (docs/conventions.md, "Camera"): a look-at camera with a horizontal field of view,
// orbiting its target; and the sharp lights' taps on the visibility cube.
export const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
export const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
export const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
export const norm = (a) => { const l = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / l, a[1] / l, a[2] / l]; };
export const rad = (d) => (d * Math.PI) / 180;

// The orbit (target, radius, azimuth, elevation) of a look-at camera at `origin`
export function orbit(origin, target, fov) {
  const d = sub(origin, target), r = Math.hypot(d[0], d[1], d[2]);
  return { target: [...target], radius: r, azimuth: Math.atan2(d[0], d[2]),
           elevation: Math.asin(Math.max(-1, Math.min(1, d[1] / r))), fov };
}

export function eye(c) {
  const ce = Math.cos(c.elevation);
  return [c.target[0] + c.radius * ce * Math.sin(c.azimuth), c.target[1] + c.radius * Math.sin(c.elevation),
          c.target[2] + c.radius * ce * Math.cos(c.azimuth)];
}

export function basis(c) {
  const e = eye(c), f = norm(sub(c.target, e)), r = norm(cross(f, [0, 1, 0])), u = cross(r, f);
  return { e, f, r, u };
}

// The view-projection matrix (column-major) for a w x h frame, near and far planes from the scene's bounds
export function viewProj(c, bounds, w, h) {
  const { e, f, r, u } = basis(c);
  const tx = Math.tan(rad(c.fov) / 2), ty = (tx * h) / w;
  const diag = Math.hypot(...sub(bounds[1], bounds[0]));
  const near = Math.max(1e-4 * diag, c.radius - 2 * diag), far = c.radius + 2 * diag;
  const view = [r[0], u[0], -f[0], 0, r[1], u[1], -f[1], 0, r[2], u[2], -f[2], 0,
                -dot(r, e), -dot(u, e), dot(f, e), 1];
  const proj = [1 / tx, 0, 0, 0, 0, 1 / ty, 0, 0, 0, 0, (far + near) / (near - far), -1,
                0, 0, (2 * far * near) / (near - far), 0];
  const out = new Float32Array(16);
  for (let col = 0; col < 4; col++)
    for (let row = 0; row < 4; row++) {
      let s = 0;
      for (let k = 0; k < 4; k++) s += proj[k * 4 + row] * view[col * 4 + k];
      out[col * 4 + row] = s;
    }
  return { m: out, e, f, r, u, tx, ty };
}

// The lights' bilinear taps on a c x c visibility cube: allfreq.sharp._taps (face and (s, t) by
// cubemap.dir_to_face_st: OpenGL's major axis, ties x before y before z; texel centres at (i + 0.5) / c).
export function taps(c, dirs, count) {
  const idx = new Int32Array(64), w = new Float32Array(64);
  for (let j = 0; j < count; j++) {
    const x = dirs[3 * j], y = dirs[3 * j + 1], z = dirs[3 * j + 2];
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
