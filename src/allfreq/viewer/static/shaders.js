// GLSL sources of the allfreq viewer (docs/conventions.md, "The viewer"): the object program per K, with or
// without the sharp lights (per pixel, or per vertex for coarse drags), the environment background and the
// reference image. They evaluate what allfreq.render.render_prt and allfreq.sharp.shade_sharp do.
export const SRGB_GLSL = `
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
  uniform sampler2D uTab;   // BRDF tables: width N_HALF, rows (part * N_DIFF + theta_d) * N_PHI + phi_d
  uniform ivec3 uTabN;      // (N_HALF, N_DIFF, N_PHI)
  uniform vec3 uLpow[16];
  // the table's texels are filtered by the GPU (gl.js tableTexture: LINEAR, clamped): one fetch is bilinear in
  // (theta_h, phi_d) within a theta_d block, so two fetches are allfreq.brdftable's trilinear lookup
  vec3 T(float fu, int j, float fw) {
    return textureLod(uTab, vec2(fu + 0.5, float(j * uTabN.z) + fw + 0.5)
                            / vec2(uTabN.x, PARTS * uTabN.y * uTabN.z), 0.0).rgb;
  }
  // glTF's pbr itself at this point's colour, metallic and roughness (gC, gM, gR): a roughness per pixel
  // (allfreq.sharp.shade_sharp_gltf)
  float ggxG1(vec3 v, vec3 h, float a2) {
    if (dot(v, h) * v.z <= 0.0) return 0.0;
    float xy = v.x * v.x + v.y * v.y;
    return xy == 0.0 ? 1.0 : 2.0 / (1.0 + sqrt(1.0 + a2 * xy / (v.z * v.z)));
  }
  vec3 brdfGltf(vec3 wi, vec3 wo) {
    vec3 h = wi + wo;
    float hn = length(h);
    if (hn < 1e-12) return vec3(0.0);
    h /= hn;
    float a = max(gR * gR, 1e-3), a2 = a * a, q = (h.x * h.x + h.y * h.y) / a2 + h.z * h.z;
    float lobe = (h.z > 0.0 ? 1.0 / (PI * a2 * q * q) : 0.0) * ggxG1(wi, h, a2) * ggxG1(wo, h, a2)
               / (4.0 * wi.z * wo.z);
    float s = pow(1.0 - abs(dot(wo, h)), 5.0);
    vec3 f0 = 0.04 * (1.0 - gM) + gC * gM, F = f0 + (1.0 - f0) * s;
    return (1.0 - F) * gC * (1.0 - gM) / PI + F * lobe;
  }
  // a rough conductor itself at this point's colour and alpha (gC, gR): Mitsuba's textured alpha
  // (allfreq.sharp.shade_sharp_conductor); or (SHARP_MODEL 4 / 5, no colour parts) an anisotropic one, alpha_u
  // along the tangent and alpha_v along the bitangent, its colour uCondColour (allfreq.sharp.shade_sharp_anisotropic);
  // uCondEta.x <= 0: Fresnel 1
  uniform vec3 uCondEta, uCondK, uCondColour;
  uniform vec2 uCondAlpha;
  // Smith's masking with alpha projected on v's azimuth (allfreq.brdf.microfacet.smith_g1)
  float ggxG1a(vec3 v, vec3 h, vec2 a) {
    if (dot(v, h) * v.z <= 0.0) return 0.0;
    float xy = a.x * a.x * v.x * v.x + a.y * a.y * v.y * v.y;
    return xy == 0.0 ? 1.0 : 2.0 / (1.0 + sqrt(1.0 + xy / (v.z * v.z)));
  }
  float beckmannG1a(vec3 v, vec3 h, vec2 a) {
    if (dot(v, h) * v.z <= 0.0) return 0.0;
    float xy = a.x * a.x * v.x * v.x + a.y * a.y * v.y * v.y;
    if (xy == 0.0) return 1.0;
    float b = 1.0 / sqrt(xy / (v.z * v.z));
    return b >= 1.6 ? 1.0 : (3.535 * b + 2.181 * b * b) / (1.0 + 2.276 * b + 2.577 * b * b);
  }
  vec3 fresnelConductor(float ci, vec3 eta, vec3 k) {
    float c = clamp(ci, 0.0, 1.0), c2 = c * c, s2 = 1.0 - c2;
    vec3 t = eta * eta - k * k - s2;
    vec3 a2b2 = sqrt(max(t * t + 4.0 * eta * eta * k * k, 0.0));
    vec3 a = sqrt(max(0.5 * (a2b2 + t), 0.0));
    vec3 t1 = a2b2 + c2, t2 = 2.0 * a * c;
    vec3 rs = (t1 - t2) / (t1 + t2);
    vec3 t3 = a2b2 * c2 + s2 * s2, t4 = t2 * s2;
    return 0.5 * (rs + rs * (t3 - t4) / (t3 + t4));
  }
  vec3 brdfConductor(vec3 wi, vec3 wo) {
    vec3 h = wi + wo;
    float hn = length(h);
    if (hn < 1e-12 || wo.z <= 0.0 || h.z <= 0.0) return vec3(0.0);
    h /= hn;
    vec2 a = SHARP_MODEL >= 4 ? uCondAlpha : vec2(clamp(gR, 1e-3, 2.0));
    vec2 e = h.xy / a;
    float d, g;
    if (SHARP_MODEL == 2 || SHARP_MODEL == 4) {
      float q = dot(e, e) + h.z * h.z;
      d = 1.0 / (PI * a.x * a.y * q * q);
      g = ggxG1a(wi, h, a) * ggxG1a(wo, h, a);
    } else {
      float z2 = h.z * h.z;
      d = exp(-dot(e, e) / z2) / (PI * a.x * a.y * z2 * z2);
      g = beckmannG1a(wi, h, a) * beckmannG1a(wo, h, a);
    }
    vec3 F = uCondEta.x > 0.0 ? fresnelConductor(dot(wi, h), uCondEta, uCondK) : vec3(1.0);
    return (SHARP_MODEL >= 4 ? uCondColour : gC) * F * (d * g / (4.0 * wi.z * wo.z));
  }
  // the sum of the colour parts' tables with this point's weights gBeta (allfreq.brdftable._trilinear)
  vec3 brdf(vec3 wi, vec3 wo) {
    if (SHARP_MODEL == 1) return brdfGltf(wi, wo);
    if (SHARP_MODEL >= 2) return brdfConductor(wi, wo);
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
    int j0 = min(int(fv), uTabN.y - 2);
    vec3 r = vec3(0.0);
    for (int p = 0; p < PARTS; p++) {
      int j = p * uTabN.y + j0;
      r += gBeta[p] * mix(T(fu, j, fw), T(fu, j + 1, fw), fv - float(j0));
    }
    return r;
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
    int word = i >> 5, v = VID();
    uvec4 t = texelFetch(uBits, ivec2((v % uVpr) * uPer + (word >> 2), v / uVpr), 0);
    uint w = t[word & 3];
    return float((w >> uint(i & 31)) & 1u);
  }
  float lightVis(int j) {
    if (j >= uJ || dot(aNrm, uLdir[j]) <= 0.0) return 0.0;
    ivec4 k = uTap[j];
    return dot(uTapW[j], vec4(bit(k.x), bit(k.y), bit(k.z), bit(k.w)));
  }
`;
// --glossy lobe's window (allfreq.viewside.shade_lobe, step by step): uLobeN GGX half vectors of the lobe's
// roughness uAlpha on a Hammersley set (uHam: u1, cos 2π u2, sin 2π u2) turned by this pixel's own offset (the
// R2 sequence in 32-bit fixed point: render turns it per shaded point, so the two differ sample by sample but not
// on average), weighted by w f cos / pdf; V bilinear on the bits of the triangle's corners, L the smooth light on
// the bits' cube from the mip level of the sample's share of the lobe (uSmooth: smoothTexture in gl.js).
const LOBE_BITS = `
  precision highp usampler2D;
  uniform usampler2D uBits; uniform int uPer; uniform int uVpr;`;
const LOBE_GLSL = `
  uniform sampler2D uSmooth; uniform vec2 uSmoothSize; uniform int uMipRow[8]; uniform int uLevels; uniform int uVc;
  uniform float uWindow; uniform float uAlpha; uniform float uLodBias; uniform int uLobeN; uniform vec3 uHam[32];
  // this frame's share of the uLobeN samples: s = uLobeFirst, uLobeFirst + uLobeStep, ... (a still view of a
  // slow GPU accumulates its frames, each an estimate of its own: viewer.js draw, "accumulation")
  uniform int uLobeFirst; uniform int uLobeStep;
  // the bits of a vertex start at texel p (gl.js bitsTexture: 128 bits a texel, texel j at bit j)
  ivec2 bitsAt(uint v) { int vi = int(v); return ivec2((vi % uVpr) * uPer, vi / uVpr); }
  uvec4 bitsBlock(ivec2 p, int j) { return texelFetch(uBits, ivec2(p.x + (j >> 7), p.y), 0); }
  float bitIn(uvec4 q, int j) { return float((q[(j >> 5) & 3] >> uint(j & 31)) & 1u); }
  // texels (x0, y0), (x1, y0), (x0, y1), (x1, y1) of one corner, bilinear (allfreq.viewside._corner_bit): one
  // fetch where the two rows share a 128-bit texel (3 in 4 at 6 × 32², where a row is one 32-bit word), two else
  float cornerVis(ivec2 p, int base, ivec4 q, vec2 w) {
    int a = base + q.y * uVc + q.x, c = base + q.w * uVc + q.x, dx = q.z - q.x;
    uvec4 A = bitsBlock(p, a), C = A, B, D;
    if ((c >> 7) != (a >> 7)) C = bitsBlock(p, c);
    B = A; D = C;
    if (uVc > 128) { B = bitsBlock(p, a + dx); D = bitsBlock(p, c + dx); }  // a face row over several texels
    return mix(mix(bitIn(A, a), bitIn(B, a + dx), w.x), mix(bitIn(C, c), bitIn(D, c + dx), w.x), w.y);
  }
  // face, and (s, t) in [0, 1], of a direction (conventions.md; allfreq._resample.face_st)
  int faceSt(vec3 d, out vec2 st) {
    vec3 a = abs(d);
    int f; float sc, tc, ma;
    if (a.x >= a.y && a.x >= a.z) { f = d.x >= 0.0 ? 0 : 1; sc = d.x >= 0.0 ? -d.z : d.z; tc = -d.y; ma = a.x; }
    else if (a.y >= a.z) { f = d.y >= 0.0 ? 2 : 3; sc = d.x; tc = d.y >= 0.0 ? d.z : -d.z; ma = a.y; }
    else { f = d.z >= 0.0 ? 4 : 5; sc = d.z >= 0.0 ? d.x : -d.x; tc = -d.y; ma = a.z; }
    st = 0.5 * (vec2(sc, tc) / ma + 1.0);
    return f;
  }
  // bilinear taps within face f at (s, t), clamped at its edges (allfreq.viewside._face_bilinear)
  void taps(vec2 st, int n, out ivec4 xy, out vec2 w) {
    vec2 p = clamp(st * float(n) - 0.5, 0.0, float(n) - 1.0);
    ivec2 p0 = min(ivec2(p), ivec2(n - 1));
    xy = ivec4(p0, min(p0 + 1, ivec2(n - 1)));
    w = p - vec2(p0);
  }
  // level lev of the pyramid (gl.js smoothTexture, filtered by the GPU) at (s, t) of face f: bilinear within the
  // face, clamped at its edges (allfreq.viewside._mip_bilinear)
  vec3 smoothAt(int lev, int f, vec2 st) {
    int n = uVc >> lev;
    vec2 p = clamp(st * float(n) - 0.5, 0.0, float(n) - 1.0);
    return textureLod(uSmooth, (p + vec2(0.5, 0.5 + float(uMipRow[lev] + f * n))) / uSmoothSize, 0.0).rgb;
  }
#ifdef LOBE_OCC
  // The bounce inside the window (allfreq.viewside._occluder): where a sample's bits say blocked, what the
  // corners' rays along the texel centres of a 6 × uOn × uOn cube hit, bilinear over the cube's texels and the
  // corners' barycentrics. uOccC holds, made at each light change (OCC_CUBE_FS), each vertex's cube of the hits'
  // radiance times the hit (its alpha: 1 where the ray hit, 0 where not), a block of 6 faces side by side, uOn
  // rows, uOccVpr blocks a row: one filtered fetch a corner is the CPU's sum over its four taps, and the ratio of
  // the corners' sums is its mean over the hits
  uniform highp sampler2D uOccC; uniform int uOccVpr; uniform int uOn; uniform vec2 uOccSize;
  vec4 occCorner(uint v, int f, vec2 st) {
    int vi = int(v);
    vec2 p = clamp(st * float(uOn), 0.5, float(uOn) - 0.5);  // within the face (allfreq.viewside._st_bilinear)
    vec2 at = vec2(float((vi % uOccVpr) * 6 * uOn + f * uOn), float((vi / uOccVpr) * uOn)) + p;
    return textureLod(uOccC, at / uOccSize, 0.0);
  }
  vec3 occluderAt(int f, vec2 st, uvec3 cv, vec3 bary) {
#ifdef LOBE_ONE_CORNER
    vec4 a = occCorner(cv.x, f, st);
#else
    vec4 a = bary.x * occCorner(cv.x, f, st) + bary.y * occCorner(cv.y, f, st) + bary.z * occCorner(cv.z, f, st);
#endif
    return a.a > 0.0 ? a.rgb / a.a : vec3(0.0);
  }
#endif
  // the window at a point of the triangle whose corners' bits start at p0, p1, p2 (vertices cv), with
  // barycentrics bary; i picks the point's offset of the sample set
  vec3 lobeSumAt(vec3 n, vec3 t, vec3 b, vec3 o, ivec2 p0, ivec2 p1, ivec2 p2, uvec3 cv, vec3 bary, uint i) {
    vec3 wo = vec3(dot(o, t), dot(o, b), dot(o, n));
    const float HZ = 1e-3;
    if (wo.z < HZ) {
      float l = length(wo.xy);
      wo = vec3(l > 0.0 ? wo.xy * (sqrt(1.0 - HZ * HZ) / l) : vec2(1.0, 0.0), HZ);
    }
    float cw = cos(uWindow), chalf = cos(0.5 * uWindow), a2 = uAlpha * uAlpha;
    float texel0 = 4.0 * PI / (6.0 * float(uVc * uVc));
    float r1 = float((i * 3242174889u) >> 8) / 16777216.0;
    float r2 = 2.0 * PI * float((i * 2447445414u) >> 8) / 16777216.0;
    float cr = cos(r2), sr = sin(r2);
    vec3 acc = vec3(0.0);
    float count = float((uLobeN - uLobeFirst + uLobeStep - 1) / uLobeStep);  // this frame's samples
    for (int s = uLobeFirst; s < uLobeN; s += uLobeStep) {
      float u1 = uHam[s].x + r1;
      if (u1 >= 1.0) u1 -= 1.0;
      float t2 = a2 * u1 / (1.0 - u1);
      float ch = 1.0 / sqrt(1.0 + t2), sh = sqrt(max(0.0, 1.0 - ch * ch));
      vec3 h = vec3(sh * (uHam[s].y * cr - uHam[s].z * sr), sh * (uHam[s].z * cr + uHam[s].y * sr), ch);
      float oh = dot(wo, h);
      if (oh <= 0.0) continue;
      vec3 wi = 2.0 * oh * h - wo;
      if (wi.z <= 0.0) continue;
      float x = clamp((-wi.x * wo.x - wi.y * wo.y + wi.z * wo.z - cw) / (chalf - cw), 0.0, 1.0);
      float wt = x * x * (3.0 - 2.0 * x);
      if (wt <= 0.0) continue;
      float e = ch * ch * (a2 - 1.0) + 1.0, pdf = a2 / (PI * e * e) * ch / (4.0 * oh);
      vec3 d = wi.x * t + wi.y * b + wi.z * n;
      vec2 st;
      int f = faceSt(d, st);
      ivec4 q; vec2 w;
      taps(st, uVc, q, w);
      int base = f * uVc * uVc;
#ifdef LOBE_ONE_CORNER
      float vis = cornerVis(p0, base, q, w);  // per vertex: the vertex's own bits, read once
#else
      float vis = bary.x * cornerVis(p0, base, q, w) + bary.y * cornerVis(p1, base, q, w)
                + bary.z * cornerVis(p2, base, q, w);
#endif
      vec3 L = vec3(0.0);
      if (vis > 0.0) {
        float lod = clamp(0.5 * log2(1.0 / (float(uLobeN) * pdf * texel0)) + uLodBias, 0.0, float(uLevels - 1));
        int l0 = min(int(lod), uLevels - 1);
        float fl = lod - float(l0);
        L = smoothAt(l0, f, st);
        if (fl > 0.0) L = mix(L, smoothAt(min(l0 + 1, uLevels - 1), f, st), fl);
        L *= vis;
      }
#ifdef LOBE_OCC
      if (vis < 1.0) L += (1.0 - vis) * occluderAt(f, st, cv, bary);  // blocked: what the rays hit there
#endif
      if (L.r <= 0.0 && L.g <= 0.0 && L.b <= 0.0) continue;
      acc += (wt * wi.z / (pdf * count)) * L * brdf(wi, wo);
    }
    return acc;
  }`;
// per pixel (the full frames): the triangle's corners, the pixel's own offset
const LOBE_PIXEL = `flat in uvec3 vCorners; in vec3 vBary;
  vec3 lobeSum(vec3 n, vec3 t, vec3 b, vec3 o) {
    return lobeSumAt(n, t, b, o, bitsAt(vCorners.x), bitsAt(vCorners.y), bitsAt(vCorners.z), vCorners, vBary,
                     uint(gl_FragCoord.y) * 8192u + uint(gl_FragCoord.x));
  }`;
// per vertex (a slow frame's drag, on the coarse triangles, as allfreq.viewside.shade_vertices): the vertex's
// own bits, its index the offset
const LOBE_VERTEX = `
  vec3 lobeSumVertex(vec3 n, vec3 t, vec3 b, vec3 o) {
    ivec2 p = bitsAt(uint(gl_VertexID));
    return lobeSumAt(n, t, b, o, p, p, p, uvec3(uint(gl_VertexID)), vec3(1.0, 0.0, 0.0), uint(gl_VertexID));
  }`;
// A material of colour parts (allfreq.brdf.parts: tex.parts > 1): f = sum_p beta_p f_p, each beta_p a weight of
// the pixel's colour uPartColour * r (r: the texture's texel / mean and the vertex colours' factors), computed as
// allfreq.brdf.parts.evaluate does; without parts PARTS is 1 and gBeta[0] is 1. The tables and (tail split) the
// view maps come stacked by part.
const PARTS_GLSL = (parts, model) => `
  const int PARTS = ${Math.max(parts || 0, 1)};
  // the sharp lights from the model itself: 0 the tables; a roughness per pixel: 1 glTF's pbr, 2 a GGX rough
  // conductor, 3 a Beckmann one; 4 / 5 an anisotropic GGX / Beckmann rough conductor (no colour parts)
  const int SHARP_MODEL = ${model | 0};
  vec3 gBeta[PARTS];
  vec3 gC; float gM; float gR;  // the colour, metallic and roughness (or alpha) at this point (SHARP_MODEL > 0)
  ${parts > 1 ? `uniform vec3 uPartColour; uniform vec3 uPartKappa[PARTS]; uniform ivec2 uPartCode[PARTS];
  uniform float uPartFbar[PARTS]; uniform vec3 uPartNominal[PARTS]; uniform int uKall; uniform float uPartMix;
  uniform vec3 uPartRough[PARTS]; uniform float uPartRoughness;
  vec3 partWeight(int p, vec3 c, float w, float r) {
    ivec2 k = uPartCode[p];
    float f = uPartFbar[p];
    vec3 b = k.x == 0 ? vec3(1.0) : k.x == 1 ? c : k.x == 2 ? c / (1.0 - f * c) : k.x == 3 ? c * (1.0 - c)
           : k.x == 4 ? f * (1.0 - w) + c * w : c * (1.0 - w) * (1.0 - f + f * w - c * w);  // glTF's f0 terms
    vec3 h = uPartRough[p];  // a roughness level's hat (lo, at, hi); at < 0: none
    float hat = h.y < 0.0 ? 1.0 : r <= h.y ? (h.y <= h.x ? 1.0 : clamp((r - h.x) / (h.y - h.x), 0.0, 1.0))
                                            : (h.z <= h.y ? 1.0 : clamp((h.z - r) / (h.z - h.y), 0.0, 1.0));
    return uPartKappa[p] * b * (k.y == 0 ? 1.0 : k.y == 1 ? w : 1.0 - w) * hat;
  }` : ""}`;
// The sharp lights at a vertex (a vertex shader's): the material's nominal colour parts (no texture per vertex),
// each light's visibility from the vertex's bits, and its frame `n, t`, for sharpSum
const VERTEX_SHARP = (tex) => `${tex.parts > 1 ? "for (int p = 0; p < PARTS; p++) gBeta[p] = uPartNominal[p];" : "gBeta[0] = vec3(1.0);"}
    ${tex.model && tex.model < 4 ? "gC = uPartColour; gM = uPartMix; gR = uPartRoughness;" : ""}
    float v[16];
    for (int j = 0; j < 16; j++) v[j] = lightVis(j);
    vec3 n = normalize(aNrm), t = normalize(aTng - dot(aTng, n) * n);`;
// `tex.gpu`: t_k read from the page's own gather pass (gpulight.js: one texel per vertex and term) instead of the
// streamed attributes. `tex`: the object's textures, { base, emit, col } (allfreq.texture.apply: the reflected radiance times the
// interpolated vertex colours' factors and the base colour, plus the emission), read at the interpolated texture
// coordinates, filtered by the GPU from each pixel's own footprint (trilinear on the uploaded pyramid).
export const OBJECT_VS = (tVaryings, sharp, perVertex, tex = {}) => `#version 300 es
  precision highp float; precision highp int; precision highp sampler2D;
  layout(location = 0) in vec3 aPos;
  layout(location = 1) in vec3 aNrm;
  layout(location = 2) in vec3 aTng;
  ${tex.base || tex.emit || tex.mix || tex.cut || tex.nrm || tex.occ || tex.rgh ? "layout(location = 15) in vec2 aUV; out vec2 vUV;" : ""}
  ${tex.col ? "layout(location = 14) in vec3 aCol; out vec3 vCol;" : ""}
  ${tex.hand ? "layout(location = 12) in float aHand; out float vHand;" : ""}
  ${tex.gpu ? "uniform highp sampler2D uTk; uniform int uTkW; uniform int uK;"
    : tVaryings.map((k) => `layout(location = ${3 + k}) in vec3 aT${k};`).join("\n")}
  ${tex.lobe && !perVertex ? `layout(location = 13) in uvec3 aCorners; flat out uvec3 vCorners; out vec3 vBary;
  int VID() { return int(aCorners[gl_VertexID % 3]); }  // drawn unindexed: the corner's own vertex`
    : "int VID() { return gl_VertexID; }"}
  ${PARTS_GLSL(tex.parts, tex.model)}
  ${sharp ? SHARP_UNIFORMS + BITS_GLSL : ""}
  ${sharp && !perVertex ? VIS_SLOTS.map((i) => `out vec4 vV${i};`).join(" ") : ""}
  ${perVertex ? "const float PI = 3.14159265358979;\nuniform vec3 uEye;\nout vec3 vSharp;\n" + SHARP_BRDF : ""}
  ${perVertex && tex.lobe ? "\n#define LOBE_ONE_CORNER 1\n" + (tex.occl ? "#define LOBE_OCC 1\n" : "") + LOBE_GLSL
    + LOBE_VERTEX : ""}
  uniform mat4 uViewProj;
  out vec3 vPos; out vec3 vNrm; out vec3 vTng;
  ${tVaryings.map((k) => `out vec3 vT${k};`).join("\n")}
  void main() {
    vPos = aPos; vNrm = aNrm; vTng = aTng;
    ${tex.base || tex.emit || tex.mix || tex.cut || tex.nrm || tex.occ || tex.rgh ? "vUV = aUV;" : ""}
    ${tex.col ? "vCol = aCol;" : ""}
    ${tex.hand ? "vHand = aHand;" : ""}
    ${tex.lobe && !perVertex ? "vCorners = aCorners; vBary = vec3(equal(ivec3(gl_VertexID % 3), ivec3(0, 1, 2)));" : ""}
    ${tex.gpu ? tVaryings.map((k) => `{ int r = VID() * uK + ${k};
      vT${k} = texelFetch(uTk, ivec2(r % uTkW, r / uTkW), 0).rgb; }`).join("\n")
      : tVaryings.map((k) => `vT${k} = aT${k};`).join("\n")}
    ${sharp && !perVertex ? VIS_SLOTS.map((i) => `vV${i} = vec4(lightVis(${4 * i}), lightVis(${4 * i + 1}), lightVis(${4 * i + 2}), lightVis(${4 * i + 3}));`).join("\n") : ""}
    ${perVertex ? `${VERTEX_SHARP(tex)}
    vSharp = sharpSum(n, t, cross(n, t), normalize(uEye - aPos), v);
    ${tex.lobe ? "vSharp += lobeSumVertex(n, t, cross(n, t), normalize(uEye - aPos));" : ""}` : ""}
    gl_Position = uViewProj * vec4(aPos, 1.0);
  }`;
// A normal or bump map (allfreq.normalmap; mode 1 glTF's normal map, 2 Mitsuba's, 3 Mitsuba's bump map): the
// perturbed frame of the per-pixel terms, the tail's view maps read at the equivalent view in the unperturbed
// frame, its diffuse-like parts scaled by the irradiance ratio from the light's moments (uMom) and, in Mitsuba's
// convention, both parts by the mean shadowing (uTailF: allfreq.normalmap.tail_factor) and each sharp light by the
// terminator term. The faces' dp/du, dp/dv come from the pixel's derivatives (exact within a triangle); a bump
// map's gradient is the bilinear derivative at the level of the pixel's footprint (blended between two).
const RELIEF_GLSL = (mode, hand, parts) => `
  uniform sampler2D uNrm; uniform mat3 uNrmXf; uniform vec3 uNrmMul; uniform vec3 uNrmAdd;
  uniform ivec2 uNrmWrap; uniform bool uNrmNearest; uniform int uNrmLevels;
  uniform vec3 uMom[10]; uniform bool uHasMom; uniform float uTailF[65]; uniform int uDiffuse[${Math.max(parts || 0, 1)}];
  ${hand ? "in float vHand;" : ""}
  const bool MITSUBA = ${mode >= 2 ? "true" : "false"};
  vec3 irr(vec3 n) {  // allfreq.normalmap.irradiance
    vec3 q = n.x * n.x * uMom[4] + n.y * n.y * uMom[5] + n.z * n.z * uMom[6]
           + 2.0 * (n.x * n.y * uMom[7] + n.x * n.z * uMom[8] + n.y * n.z * uMom[9]);
    return (3.0 / 32.0) * uMom[0] + 0.5 * (n.x * uMom[1] + n.y * uMom[2] + n.z * uMom[3]) + (15.0 / 32.0) * q;
  }
  float tailF(float c) {
    float x = clamp(c, 0.0, 1.0) * 64.0;
    int i = min(int(x), 63);
    return mix(uTailF[i], uTailF[i + 1], x - float(i));
  }
  float terminatorG(float cl, float cd) {  // allfreq.normalmap.terminator
    cd = min(abs(cd), 1.0);
    float a2 = clamp(0.125 * (1.0 - cd * cd) / max(cd * cd, 1e-30), 0.0, 1.0), ci = max(abs(cl), 1e-6);
    return 2.0 / (1.0 + sqrt(1.0 + a2 * (1.0 - ci * ci) / (ci * ci)));
  }
  int wrap1(int i, int n, int m) {  // allfreq.texture._wrap1
    if (i >= 0 && i < n) return i;
    if (m == 0) return ((i % n) + n) % n;
    if (m == 1) { int p = ((i % (2 * n)) + 2 * n) % (2 * n); return p < n ? p : 2 * n - 1 - p; }
    return clamp(i, 0, n - 1);
  }
  float lumAt(int lev, ivec2 size, int x, int y) {
    vec3 c = texelFetch(uNrm, ivec2(wrap1(x, size.x, uNrmWrap.x), wrap1(y, size.y, uNrmWrap.y)), lev).rgb;
    return dot(c * uNrmMul, vec3(0.2126, 0.7152, 0.0722));
  }
  vec2 gradAt(int lev, vec2 st) {  // allfreq.normalmap._level_gradient
    ivec2 size = textureSize(uNrm, lev);
    vec2 p = st * vec2(size) - 0.5, p0 = floor(p), f = p - p0;
    int i0 = int(p0.x), j0 = int(p0.y);
    float f00 = lumAt(lev, size, i0, j0), f10 = lumAt(lev, size, i0 + 1, j0);
    float f01 = lumAt(lev, size, i0, j0 + 1), f11 = lumAt(lev, size, i0 + 1, j0 + 1);
    return vec2(((1.0 - f.y) * (f10 - f00) + f.y * (f11 - f01)) * float(size.x),
                ((1.0 - f.x) * (f01 - f00) + f.x * (f11 - f10)) * float(size.y));
  }
  // the perturbed normal (allfreq.normalmap.perturb) and its tangent tp
  vec3 reliefNormal(vec3 n, vec3 t, vec3 o, out vec3 tp) {
    vec3 dp1 = dFdx(vPos), dp2 = dFdy(vPos);
    vec2 d1 = dFdx(vUV), d2 = dFdy(vUV);
    float det = d1.x * d2.y - d1.y * d2.x;
    bool ok = abs(det) > 1e-30;
    vec3 dpdu = ok ? (dp1 * d2.y - dp2 * d1.y) / det : t, dpdv = ok ? (dp2 * d1.x - dp1 * d2.x) / det : cross(n, t);
    vec3 s = ${mode === 1 ? "t" : "dpdu - dot(dpdu, n) * n"};
    s = length(s) > 1e-9 ? normalize(s) : t;
    vec3 p;
    ${mode === 3 ? `vec2 st = (uNrmXf * vec3(vUV, 1.0)).xy;
    vec2 g = vec2(0.0);
    if (!uNrmNearest) {
      vec2 sz = vec2(textureSize(uNrm, 0));
      float lam = uNrmLevels > 1 ? log2(max(max(length(dFdx(st) * sz), length(dFdy(st) * sz)), 1e-30)) : 0.0;
      float lv = clamp(lam, 0.0, float(uNrmLevels - 1));
      int lo = int(lv);
      g = gradAt(lo, st);
      if (lv > float(lo) && lo + 1 < uNrmLevels) g = mix(g, gradAt(lo + 1, st), lv - float(lo));
      g = vec2(dot(uNrmXf[0].xy, g), dot(uNrmXf[1].xy, g));  // through the transform (its transpose)
    }
    vec3 du = dpdu + n * (g.x - dot(n, dpdu)), dv = dpdv + n * (g.y - dot(n, dpdv));
    p = cross(du, dv);
    p = length(p) > 1e-30 ? normalize(p) : n;
    vec3 geo = normalize(cross(dp1, dp2));
    if (dot(geo, n) < 0.0) geo = -geo;
    if (dot(p, geo) < 0.0) p = -p;`
    : `vec3 b = ${hand ? "(vHand < 0.0 ? -1.0 : 1.0) * " : ""}cross(n, s);
    vec3 l = (2.0 * texture(uNrm, (uNrmXf * vec3(vUV, 1.0)).xy).rgb - 1.0) * uNrmMul;
    p = l.x * s + l.y * b + l.z * n;
    p = length(p) > 1e-12 ? normalize(p) : n;`}
    if (MITSUBA && dot(p, o) <= 0.0) p = 2.0 * dot(n, p) * n - p;  // facing away: mirrored about n
    vec3 t2 = s - dot(s, p) * p;
    tp = length(t2) > 1e-9 ? normalize(t2) : normalize(cross(p, cross(n, s)));
    return p;
  }`;
const TEXTURE_GLSL = (name) => `uniform sampler2D u${name}; uniform mat3 u${name}Xf; uniform vec3 u${name}Mul;
  uniform vec3 u${name}Add;
  vec3 tex${name}() { return texture(u${name}, (u${name}Xf * vec3(vUV, 1.0)).xy).rgb * u${name}Mul + u${name}Add; }`;
export const OBJECT_FS = (tVaryings, sharp, perVertex, tex = {}) => `#version 300 es
  precision highp float; precision highp int; precision highp sampler2D;
  in vec3 vPos; in vec3 vNrm; in vec3 vTng;
  ${tex.base || tex.emit || tex.mix || tex.cut || tex.nrm || tex.occ || tex.rgh ? "in vec2 vUV;" : ""}
  ${tex.col ? "in vec3 vCol;" : ""}
  ${tex.base ? TEXTURE_GLSL("Base") : ""}
  ${tex.emit ? TEXTURE_GLSL("Emit") : ""}
  ${tex.mix ? TEXTURE_GLSL("Mix") : ""}
  ${tex.cut ? TEXTURE_GLSL("Cut") : ""}
  ${tex.occ ? TEXTURE_GLSL("Occ") : ""}
  ${tex.rgh ? TEXTURE_GLSL("Rgh") : ""}
  ${tVaryings.map((k) => `in vec3 vT${k};`).join("\n")}
  ${PARTS_GLSL(tex.parts, tex.model)}
  ${tex.nrm ? RELIEF_GLSL(tex.nrm, tex.hand, tex.parts) : ""}
  uniform sampler2D uG;     // view maps: K maps of R x R texels stacked vertically (map k at rows kR..kR+R-1)
  uniform int uRes;         // R
  uniform float uScale;     // float16 scale of the transfer frame
  uniform float uExposure;  // stops
  uniform bool uLinear;     // linear radiance out (an accumulated frame), else sRGB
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
  ${tex.lobe && !perVertex ? LOBE_BITS + (tex.occl ? "\n#define LOBE_OCC 1\n" : "") + LOBE_GLSL + LOBE_PIXEL : ""}
  ${perVertex ? "in vec3 vSharp;" : ""}
  vec3 G(int k, int x, int y) { return texelFetch(uG, ivec2(x, y + k * uRes), 0).rgb; }
  void main() {
    // a cut-out's hole (allfreq.visibility.cutout): nothing here, what is behind shows
    ${tex.cut ? "if (dot(texCut(), vec3(0.2126, 0.7152, 0.0722)) < 0.5) discard;" : ""}
    vec3 n = normalize(vNrm);
    vec3 t = normalize(vTng - dot(vTng, n) * n);
    vec3 b = cross(n, t);
    vec3 o = normalize(uEye - vPos);
    ${tex.nrm ? `vec3 tq, q = reliefNormal(n, t, o, tq), bq = cross(q, tq);
    vec3 mr = 2.0 * dot(q, o) * q - o, oe = 2.0 * dot(n, mr) * n - mr;  // the equivalent view
    float cd = dot(q, n), glo = MITSUBA ? tailF(cd) : 1.0;
    vec3 dif = vec3(glo);
    if (uHasMom) {  // allfreq.normalmap.tail_scales
      vec3 e0 = irr(n), e1 = irr(q), fl = 0.01 * abs(uMom[0]) / 4.0;
      dif *= mix(vec3(1.0), clamp(e1 / max(e0, vec3(1e-30)), 0.0, 4.0), vec3(greaterThan(e0, fl)));
    }` : "vec3 oe = o;"}
    vec2 pq = concentric(vec3(dot(oe, t), dot(oe, b), dot(oe, n)));
    float fx = (pq.x + 1.0) * 0.5 * float(uRes) - 0.5;
    float fy = (pq.y + 1.0) * 0.5 * float(uRes) - 0.5;
    int x0 = clamp(int(fx), 0, uRes - 1), y0 = clamp(int(fy), 0, uRes - 1);
    int x1 = min(x0 + 1, uRes - 1), y1 = min(y0 + 1, uRes - 1);
    float wx = clamp(fx - float(x0), 0.0, 1.0), wy = clamp(fy - float(y0), 0.0, 1.0);
    float w00 = (1.0 - wx) * (1.0 - wy), w01 = wx * (1.0 - wy), w10 = (1.0 - wx) * wy, w11 = wx * wy;
    vec3 c = vec3(0.0);
    ${tex.parts > 1 ? `vec3 r = vec3(1.0);  // the pixel's colour over the material's own (allfreq.viewside.colour_ratio)
    ${tex.col ? "r *= vCol;" : ""}
    ${tex.base ? "r *= texBase();" : ""}
    // a blend's weight: the luminance of its texture (allfreq.viewside.blend_weight), else its own
    float w = ${tex.mix ? "clamp(dot(texMix(), vec3(0.2126, 0.7152, 0.0722)), 0.0, 1.0)" : "uPartMix"};
    // glTF's roughness per pixel (its texture), else the material's
    float rg = ${tex.rgh ? "clamp(dot(texRgh(), vec3(0.2126, 0.7152, 0.0722)), 0.0, 1.0)" : "uPartRoughness"};
    ${tex.model ? "gC = uPartColour * r; gM = w; gR = rg;" : ""}
    for (int p = 0; p < PARTS; p++) gBeta[p] = partWeight(p, uPartColour * r, w, rg);` : "gBeta[0] = vec3(1.0);"}
    ${tex.parts > 1 && tex.split ? `for (int p = 0; p < PARTS; p++) {  // each part's own view maps (tail split)
      vec3 cp = vec3(0.0);
      ${tVaryings.map((k) => `cp += (w00 * G(p * uKall + ${k}, x0, y0) + w01 * G(p * uKall + ${k}, x1, y0)
                                     + w10 * G(p * uKall + ${k}, x0, y1) + w11 * G(p * uKall + ${k}, x1, y1)) * vT${k};`).join("\n")}
      c += gBeta[p] * cp${tex.nrm ? " * (uDiffuse[p] != 0 ? dif : vec3(glo))" : ""};
    }` : tVaryings.map((k) => `c += (w00 * G(${k}, x0, y0) + w01 * G(${k}, x1, y0)
                                   + w10 * G(${k}, x0, y1) + w11 * G(${k}, x1, y1)) * vT${k};`).join("\n")
      + (tex.nrm ? "\n    c *= uDiffuse[0] != 0 ? dif : vec3(glo);" : "")}
    ${tex.parts > 1 && !tex.split ? "c *= r;  // tail ratio: the material's own view maps times r" : ""}
    ${tex.occ ? "c *= texOcc().r;  // glTF occlusion: the environment's light (the tail, the window), not the sharp lights" : ""}
    c *= uScale;  // t arrives divided by the frame's scale
    ${sharp && !perVertex ? `float vv[16] = float[16](vV0.x, vV0.y, vV0.z, vV0.w, vV1.x, vV1.y, vV1.z,
                              vV1.w, vV2.x, vV2.y, vV2.z, vV2.w, vV3.x, vV3.y, vV3.z, vV3.w);
    ${tex.nrm ? `if (MITSUBA) for (int j = 0; j < 16; j++) {  // the horizon cut and the terminator term
      float cl = dot(n, uLdir[j]);
      vv[j] *= cl > 0.0 ? terminatorG(cl, cd) : 0.0;
    }
    c += sharpSum(q, tq, bq, o, vv);` : "c += sharpSum(n, t, b, o, vv);"}` : ""}
    ${perVertex ? (tex.parts > 1 ? "c += vSharp * r;  // a drag's preview: at the material's own colour, times r"
                                 : "c += vSharp;") : ""}
    ${tex.lobe && !perVertex ? `c += ${tex.occ ? "texOcc().r * " : ""}lobeSum(${tex.nrm ? "q, tq, bq" : "n, t, b"}, o);` : ""}
    ${tex.col && !(tex.parts > 1) ? "c *= vCol;" : ""}
    ${tex.base && !(tex.parts > 1) ? "c *= texBase();" : ""}
    ${tex.emit ? "c += texEmit();" : ""}
    // into the accumulation target: linear radiance, clamped and tone-mapped by RESOLVE_FS
    outColor = uLinear ? vec4(c, 1.0) : vec4(srgb(max(c, 0.0) * exp2(uExposure)), 1.0);
  }`;
// The bounce inside a window, its first half (allfreq.relight.PRTScene.occluders): every vertex's outgoing radiance
// seen along its own normal, sum_k G_k(n) t_k (uGn: the view maps there, the server's "g_normal") and, for
// objects with sharp lights and no window of their own, the sharp lights through the BRDF toward the normal (exact
// for a Lambertian floor under a sun); one point a vertex, into texel uStart + v of the radiance texture that the
// windows' occluderAt reads. t as the object program reads it (uTk: the page's own t or the streamed t's texture).
export const OCC_RADIANCE_VS = (sharp, tex = {}) => `#version 300 es
  precision highp float; precision highp int; precision highp sampler2D;
  layout(location = 0) in vec3 aPos;
  layout(location = 1) in vec3 aNrm;
  layout(location = 2) in vec3 aTng;
  uniform highp sampler2D uTk; uniform int uTkW; uniform int uK; uniform int uKn; uniform float uScale;
  uniform vec3 uGn[8];
  uniform int uStart; uniform int uOW; uniform vec2 uOSize;
  int VID() { return gl_VertexID; }
  const float PI = 3.14159265358979;
  ${PARTS_GLSL(tex.parts, tex.model)}
  ${sharp ? SHARP_UNIFORMS + BITS_GLSL + SHARP_BRDF : ""}
  out vec3 vRad;
  void main() {
    vec3 c = vec3(0.0);
    for (int k = 0; k < 8; k++) {
      if (k >= uKn) break;
      int r = gl_VertexID * uK + k;
      c += uGn[k] * texelFetch(uTk, ivec2(r % uTkW, r / uTkW), 0).rgb;
    }
    c *= uScale;  // t arrives divided by the frame's scale
    ${sharp ? `${VERTEX_SHARP(tex)}
    c += sharpSum(n, t, cross(n, t), n, v);` : ""}
    vRad = c;
    int p = uStart + gl_VertexID;
    gl_Position = vec4((vec2(float(p % uOW), float(p / uOW)) + 0.5) / uOSize * 2.0 - 1.0, 0.0, 1.0);
    gl_PointSize = 1.0;
  }`;
// ... its second half: each windowed vertex's cube of what its rays hit, premultiplied by the hit (gl.js
// occluderTextures: uOccT the rays, (triangle + 1, u | v << 16), in the cube's own layout), each hit's radiance
// interpolated over its triangle (uFaces, the scene's) from the vertices' (uOrad, OCC_RADIANCE_VS)
// With `hit` (OCC_CUBE_HIT_FS below) it adds, where a ray meets the windowed object itself, what render's
// HitWindows add there.
const OCC_CUBE = (hit, sharp, tex = {}) => `#version 300 es
  precision highp float; precision highp int;
  uniform highp usampler2D uOccT; uniform highp usampler2D uFaces; uniform int uFW;
  uniform highp sampler2D uOrad; uniform int uORW;${hit ? `
  uniform int uOn; uniform int uStart; uniform int uCount;
  uniform highp sampler2D uFrame; uniform int uFrW; uniform int uFrRows;
  uniform vec3 uAlb[32]; uniform float uHitLod;
  uniform highp sampler2DArray uLv; uniform int uLvW;  // OCC_LIGHTS_VS's layers
  const float PI = 3.14159265358979;
  ${PARTS_GLSL(tex.parts, 0)}
  ${SHARP_UNIFORMS}
  ${SHARP_BRDF}
  ${LOBE_BITS}
  ${LOBE_GLSL}` : ""}
  out vec4 outColor;
  vec3 orad(uint v) { int i = int(v); return texelFetch(uOrad, ivec2(i % uORW, i / uORW), 0).rgb; }
  ${hit ? `vec3 frameAt(int v, int row0) { return texelFetch(uFrame, ivec2(v % uFrW, row0 + v / uFrW), 0).xyz; }
  // the unit direction of (s, t) on face f (conventions.md; faceSt's inverse)
  vec3 faceDir(int f, vec2 st) {
    vec2 c = 2.0 * st - 1.0;
    vec3 d = f == 0 ? vec3(1.0, -c.y, -c.x) : f == 1 ? vec3(-1.0, -c.y, c.x) : f == 2 ? vec3(c.x, 1.0, c.y)
           : f == 3 ? vec3(c.x, -1.0, -c.y) : f == 4 ? vec3(c.x, -c.y, 1.0) : vec3(-c.x, -c.y, -1.0);
    return normalize(d);
  }
  vec4 lightsAt(int v, int l) { return texelFetch(uLv, ivec3(v % uLvW, v / uLvW, l), 0); }` : ""}
  void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    uvec2 e = texelFetch(uOccT, px, 0).rg;
    if (e.x == 0u) { outColor = vec4(0.0); return; }
    int h = int(e.x) - 1;
    float b1 = float(e.y & 0xffffu) / 65535.0, b2 = float(e.y >> 16u) / 65535.0, b0 = 1.0 - b1 - b2;
    uvec3 tv = texelFetch(uFaces, ivec2(h % uFW, h / uFW), 0).rgb;
    vec3 c = b0 * orad(tv.x) + b1 * orad(tv.y) + b2 * orad(tv.z);
${hit ? `    ivec3 lv = ivec3(tv) - uStart;  // the hit's corners in this object (a hit elsewhere: its tail alone)
    if (all(greaterThanEqual(lv, ivec3(0))) && all(lessThan(lv, ivec3(uCount)))) {
      vec3 d = faceDir((px.x % (6 * uOn)) / uOn, (vec2(px % uOn) + 0.5) / float(uOn));
      vec3 n0 = frameAt(lv.x, 0), n1 = frameAt(lv.y, 0), n2 = frameAt(lv.z, 0);
      vec3 m = b0 * n0 + b1 * n1 + b2 * n2;
      float nl = length(m), cs = -dot(d, m) / max(nl, 1e-30);  // the hit seen from the ray's start
      if (cs > 0.0 && nl > 0.0) {
        m /= nl;
        ivec2 p0 = bitsAt(uint(lv.x)), p1 = bitsAt(uint(lv.y)), p2 = bitsAt(uint(lv.z));
        vec2 rst;
        int rf = faceSt(d + 2.0 * cs * m, rst);
        ivec4 q; vec2 w;
        taps(rst, uVc, q, w);
        int base = rf * uVc * uVc;
        float vis = b0 * cornerVis(p0, base, q, w) + b1 * cornerVis(p1, base, q, w) + b2 * cornerVis(p2, base, q, w);
        if (vis > 0.0) {
          float fx = clamp(cs * 32.0 - 0.5, 0.0, 31.0);
          int i0 = min(int(fx), 31);
          vec3 alb = mix(uAlb[i0], uAlb[min(i0 + 1, 31)], fx - float(i0));
          float lod = clamp(uHitLod, 0.0, float(uLevels - 1));
          int l0 = min(int(lod), uLevels - 1);
          vec3 L = smoothAt(l0, rf, rst);
          if (lod > float(l0)) L = mix(L, smoothAt(min(l0 + 1, uLevels - 1), rf, rst), lod - float(l0));
          c += vis * alb * L;
        }${sharp ? `
        if (uJ > 0) {  // its sharp lights, its frame's tangent the nearest corner's
          ${tex.parts > 1 ? "for (int p = 0; p < PARTS; p++) gBeta[p] = uPartNominal[p];" : "gBeta[0] = vec3(1.0);"}
          vec3 tq = frameAt(b0 >= b1 && b0 >= b2 ? lv.x : b1 >= b2 ? lv.y : lv.z, uFrRows);
          tq -= dot(tq, m) * m;
          if (dot(tq, tq) < 1e-12) tq = abs(m.x) < 0.9 ? vec3(1.0, 0.0, 0.0) - m.x * m : vec3(0.0, 1.0, 0.0) - m.y * m;
          vec3 t = normalize(tq);
          float v[16];
          for (int l = 0; l < 4; l++) {
            vec4 a = b0 * lightsAt(lv.x, l) + b1 * lightsAt(lv.y, l) + b2 * lightsAt(lv.z, l);
            v[4 * l] = a.x; v[4 * l + 1] = a.y; v[4 * l + 2] = a.z; v[4 * l + 3] = a.w;
          }
          c += sharpSum(m, t, cross(m, t), -d, v);
        }` : ""}
      }
    }` : ""}
    outColor = vec4(c, 1.0);
  }`;
export const OCC_CUBE_FS = OCC_CUBE(false);
// ... and, for a windowed object's hits on itself (OCC_CUBE_HIT_FS), each of its vertices' 16 sharp lights'
// visibility (BITS_GLSL lightVis), one point a vertex into texel v of four layers (MRT), four lights a layer
export const OCC_LIGHTS_VS = `#version 300 es
  precision highp float; precision highp int;
  layout(location = 1) in vec3 aNrm;
  int VID() { return gl_VertexID; }
  ${SHARP_UNIFORMS}
  ${BITS_GLSL}
  uniform int uOW; uniform vec2 uOSize;
  out vec4 vVis[4];
  void main() {
    for (int l = 0; l < 4; l++)
      vVis[l] = vec4(lightVis(4 * l), lightVis(4 * l + 1), lightVis(4 * l + 2), lightVis(4 * l + 3));
    int p = gl_VertexID;
    gl_Position = vec4((vec2(float(p % uOW), float(p / uOW)) + 0.5) / uOSize * 2.0 - 1.0, 0.0, 1.0);
    gl_PointSize = 1.0;
  }`;
export const OCC_LIGHTS_FS = `#version 300 es
  precision highp float;
  in vec4 vVis[4];
  layout(location = 0) out vec4 o0; layout(location = 1) out vec4 o1;
  layout(location = 2) out vec4 o2; layout(location = 3) out vec4 o3;
  void main() { o0 = vVis[0]; o1 = vVis[1]; o2 = vVis[2]; o3 = vVis[3]; }`;
// ... and, for a windowed object whose rays meet itself (a near-mirror that sees itself), what render's
// HitWindows add there (allfreq.viewside._hit_window): the hit's own window toward the texel's ray d, seen from
// where it started, rho_w(cos) V(r) L(r) (r: -d mirrored about the hit's normal; V the hit corners' bits, L the
// smooth light at the hit's lobe's mip level uHitLod, rho_w the window's albedo by cos, uAlb), and its sharp
// lights through its BRDF toward -d (its table, as render's: an anisotropic conductor's isotropic stand-in), the
// lights' visibility at its corners from OCC_LIGHTS_VS.
// Per texel of the cube (its direction the texel centre's), where render takes each sample's own direction: the
// frame's bilinear fetch of the cube then averages them as render averages its hits. uFrame: the object's
// normals (rows from 0) and tangents (rows from uFrRows), uFrW texels a row.
export const OCC_CUBE_HIT_FS = (sharp, tex = {}) => OCC_CUBE(true, sharp, tex);
export const OCC_RADIANCE_FS = `#version 300 es
  precision highp float;
  in vec3 vRad;
  out vec4 outColor;
  void main() { outColor = vec4(vRad, 1.0); }`;
// a triangle covering the viewport, at the far plane (depth 1): drawn after the objects with LEQUAL, the
// background shader runs only where no object is (early depth test)
export const QUAD_VS = `#version 300 es
  void main() {
    vec2 p = vec2(float((gl_VertexID & 1) * 4 - 1), float((gl_VertexID & 2) * 2 - 1));
    gl_Position = vec4(p, 1.0, 1.0);
  }`;
export const BACKGROUND_FS = `#version 300 es
  precision highp float;
  uniform samplerCube uEnv;
  uniform mat3 uRt;          // R^T: the environment seen along d is L(R^T d)
  uniform vec3 uF, uR, uU;   // camera basis: forward, right, up
  uniform vec2 uTan;         // tan of the half field of view, horizontal and vertical
  uniform vec2 uSize;
  uniform float uScale, uExposure;
  uniform bool uLinear;
  out vec4 outColor;
  ${SRGB_GLSL}
  void main() {
    vec2 ndc = 2.0 * gl_FragCoord.xy / uSize - 1.0;
    vec3 d = normalize(uF + ndc.x * uTan.x * uR + ndc.y * uTan.y * uU);
    vec3 c = texture(uEnv, uRt * d).rgb * uScale;
    outColor = uLinear ? vec4(c, 1.0) : vec4(srgb(c * exp2(uExposure)), 1.0);
  }`;
// An accumulated frame (linear radiance, the running mean of its frames' estimates) onto the canvas: clamped
// at zero, exposed and encoded as the object program does in one frame
export const RESOLVE_FS = `#version 300 es
  precision highp float;
  uniform sampler2D uAcc;
  uniform float uExposure;
  out vec4 outColor;
  ${SRGB_GLSL}
  void main() {
    vec3 c = texelFetch(uAcc, ivec2(gl_FragCoord.xy), 0).rgb;
    outColor = vec4(srgb(max(c, 0.0) * exp2(uExposure)), 1.0);
  }`;
export const IMAGE_FS = `#version 300 es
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
