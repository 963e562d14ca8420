// The ray caster: one full-screen fragment shader (WebGL2, GLSL ES 3.00).
// Same algorithm and conventions as the offline renderer (docs/view.md):
// ray-box entry and exit, samples at t_k = t_in + (k + 1/2) * step * h, masked
// trilinear samples (value R / M where the trilinear mask M >= 1/2), the
// transfer function table, front-to-back compositing with opacity
// 1 - (1 - a)^step with a the table's one-voxel opacity, early termination, empty-space skipping
// over the occupancy blocks, clip and slice planes, the label view, the isosurface view.
// The field comes from one whole-frame texture (uVolume, on the grid coarser by
// uFieldDiv), or, with uBricks, from level-0 bricks in an atlas (bricks.js) through a
// page table, the coarse whole frame where a brick is not in the atlas.

const VERT = `#version 300 es
void main() {
  vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
  gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}`;

const FRAG = `#version 300 es
precision highp float;
precision highp int;
precision highp sampler3D;
precision highp usampler3D;
uniform sampler3D uVolume;       // RG: masked value, mask
uniform usampler3D uLabels;      // patch + 1
uniform usampler3D uOcc;         // occupancy blocks
uniform sampler2D uTF;           // 256 x 1 RGBA32F: colour, weight
uniform sampler2D uPalette;      // (n + 1) x 2 RGBA32F: row 0 label colour and opacity, row 1 visible
uniform vec2 uViewport;
uniform vec3 uEye, uFwd, uRight, uUp;
uniform float uTanHalf, uOrthoScale;
uniform int uOrtho;
uniform vec3 uOrigin;            // grid lower corner (world)
uniform float uH;                // voxel size
uniform vec3 uDims;              // voxels (X, Y, Z)
uniform float uFieldDiv;         // the field texture's voxel edge in voxels (2: a preview's coarse grid)
uniform int uBricks;             // 1: level-0 bricks through the page table first
uniform usampler3D uPages;       // per brick (x, y, z): atlas slot x, y, z and state (1 atlas, 2 empty, 0 coarse)
uniform int uBricks1;            // 1: where a level-0 brick is not in the atlas, level-1 bricks (uPages1)
uniform usampler3D uPages1;      // the page table of the level-1 bricks (B voxels of the grid coarser by 2)
uniform sampler3D uAtlas;        // the bricks' slots, uSlot texels a side (the brick and its apron)
uniform float uBrick;            // a brick's edge in voxels
uniform float uSlot;             // uBrick + 2
uniform float uOccBlock;
uniform float uStep;
uniform vec2 uGlobal;            // the field's global range (quantization)
uniform float uQScale;           // channel 0 / channel 1 * uQScale = place in the global range
uniform vec2 uRange;             // the view's range
uniform int uMode;               // 0 field, 1 labels, 2 isosurface
uniform float uIsoG;             // the iso value's place in the global range
uniform float uIsoU;             // ... and in the view's range (its colour)
uniform float uIsoOpacity;
uniform sampler3D uColor;        // the field colouring the isosurface (RG, as uVolume)
uniform int uIsoColor;           // 1: colour the surface by uColor
uniform vec2 uColorGlobal;       // its quantization range
uniform vec2 uColorRange;        // its values at the colormap's ends
uniform int uVolumeOn;
uniform int uHasVolume, uHasLabels;
uniform int uAnyHidden;          // some patch hidden: field samples need a drawn nearest label
uniform vec3 uBackground;
uniform float uTerminate;
uniform int uNPlanes;
uniform vec3 uPlaneN[3];
uniform vec3 uPlaneP[3];
uniform int uPlaneMode[3];       // 0 off, 1 clip, 2 slice
uniform float uPlaneOpacity[3];
uniform int uShading;
uniform vec4 uShade;             // ambient, diffuse, specular, shininess
out vec4 outColor;

vec4 tf(float u) {
  float f = clamp(u, 0.0, 1.0) * 255.0;
  int i0 = int(floor(f));
  int i1 = min(i0 + 1, 255);
  return mix(texelFetch(uTF, ivec2(i0, 0), 0), texelFetch(uTF, ivec2(i1, 0), 0), f - float(i0));
}

// label at a world point: the voxel containing it (nearest), 0 outside the grid
uint labelAt(vec3 x) {
  vec3 v = floor((x - uOrigin) / uH);
  if (any(lessThan(v, vec3(0.0))) || any(greaterThanEqual(v, uDims))) return 0u;
  return texelFetch(uLabels, ivec3(v), 0).r;
}

// label colour and one-voxel opacity (igavox.view.tables.label_table)
vec4 patchStyle(uint lab) {
  int n = textureSize(uPalette, 0).x - 1;
  return texelFetch(uPalette, ivec2(min(int(lab), n), 0), 0);
}

bool visible(uint lab) {
  int n = textureSize(uPalette, 0).x - 1;
  return int(lab) <= n && texelFetch(uPalette, ivec2(int(lab), 1), 0).r > 0.5;
}

bool clipped(vec3 x, float tol) {
  for (int i = 0; i < 3; i++) {
    if (i >= uNPlanes) break;
    if (uPlaneMode[i] == 1 && dot(x - uPlaneP[i], uPlaneN[i]) < -tol) return true;
  }
  return false;
}

// the brick of a page table (of the grid coarser by f) holding x: its state (0
// coarser, 1 atlas, 2 empty), the slot's first texel and x in the brick's voxel
// coordinates (0 at its first voxel)
int brickIn(usampler3D pages, float f, vec3 x, out ivec3 slot, out vec3 local) {
  vec3 v = (x - uOrigin) / (uH * f);
  vec3 b = floor(v / uBrick);
  slot = ivec3(0); local = vec3(0.0);
  if (any(lessThan(b, vec3(0.0))) || any(greaterThanEqual(b, vec3(textureSize(pages, 0))))) return 0;
  uvec4 p = texelFetch(pages, ivec3(b), 0);
  slot = ivec3(p.xyz) * int(uSlot);
  local = v - b * uBrick;
  return int(p.a);
}

// the finest brick holding x: level 0, else level 1 (state 2 only at level 0)
int brickAt(vec3 x, out ivec3 slot, out vec3 local) {
  int st = brickIn(uPages, 1.0, x, slot, local);
  if (st == 0 && uBricks1 == 1) st = brickIn(uPages1, 2.0, x, slot, local) == 1 ? 1 : 0;
  return st;
}

// masked trilinear field sample: x in [0, 1] of the global range, or -1 outside
float fieldAt(vec3 x) {
  if (uBricks == 1) {
    ivec3 slot; vec3 local;
    int st = brickAt(x, slot, local);
    if (st == 2) return -1.0;
    if (st == 1) {       // hardware filtering inside the slot: the apron gives the neighbours
      vec2 rm = texture(uAtlas, (vec3(slot) + local + 1.0) / vec3(textureSize(uAtlas, 0))).rg;
      if (rm.g < 0.5) return -1.0;
      return rm.r / rm.g * uQScale;
    }
  }
  // the texture has an empty border of one voxel: outside voxels weigh 0
  vec2 rm = texture(uVolume, ((x - uOrigin) / (uH * uFieldDiv) + 1.0) / vec3(textureSize(uVolume, 0))).rg;
  if (rm.g < 0.5) return -1.0;
  return rm.r / rm.g * uQScale;
}

float viewU(float x) {    // global-normalized value -> position in the view's range
  float v = uGlobal.x + x * (uGlobal.y - uGlobal.x);
  return (v - uRange.x) / (uRange.y - uRange.x);
}

// the shading value (docs/view.md rule 9): the field, an empty or hidden
// neighbour taking the centre's value; in the label view the trilinear mask
// of the drawn patches
float maskAt(vec3 x) {
  vec3 u = (x - uOrigin) / uH - 0.5;
  vec3 f = floor(u), a = u - f;
  float acc = 0.0;
  for (int d = 0; d < 8; d++) {
    vec3 o = vec3(float(d & 1), float((d >> 1) & 1), float((d >> 2) & 1));
    vec3 v = f + o;
    if (any(lessThan(v, vec3(0.0))) || any(greaterThanEqual(v, uDims))) continue;
    uint lab = texelFetch(uLabels, ivec3(v), 0).r;
    if (lab == 0u || !visible(lab)) continue;
    vec3 w = mix(1.0 - a, a, o);
    acc += w.x * w.y * w.z;
  }
  return acc;
}

// the same masked trilinear sample with exact weights (texelFetch): gradients
// amplify the fixed-point weights of hardware filtering
float fieldExact(vec3 x) {
  if (uBricks == 1) {
    ivec3 slot; vec3 local;
    int st = brickAt(x, slot, local);
    if (st == 2) return -1.0;
    if (st == 1) {
      vec3 u = local + 0.5;            // the slot's texel coordinates (its apron at 0)
      vec3 f = floor(u), a = u - f;
      vec2 acc = vec2(0.0);
      for (int d = 0; d < 8; d++) {
        vec3 o = vec3(float(d & 1), float((d >> 1) & 1), float((d >> 2) & 1));
        vec3 w = mix(1.0 - a, a, o);
        acc += w.x * w.y * w.z * texelFetch(uAtlas, slot + ivec3(f + o), 0).rg;
      }
      return acc.y < 0.5 ? -1.0 : acc.x / acc.y * uQScale;
    }
  }
  vec3 u = (x - uOrigin) / (uH * uFieldDiv) + 0.5;   // padded voxel coordinates
  vec3 f = floor(u), a = u - f;
  ivec3 n = textureSize(uVolume, 0) - 1;
  vec2 acc = vec2(0.0);
  for (int d = 0; d < 8; d++) {
    vec3 o = vec3(float(d & 1), float((d >> 1) & 1), float((d >> 2) & 1));
    ivec3 v = clamp(ivec3(f + o), ivec3(0), n);
    vec3 w = mix(1.0 - a, a, o);
    acc += w.x * w.y * w.z * texelFetch(uVolume, v, 0).rg;
  }
  return acc.y < 0.5 ? -1.0 : acc.x / acc.y * uQScale;
}

// the colour field at x (exact weights), in its own units; NaN-like -1e30 when empty
float colorAt(vec3 x) {
  vec3 u = (x - uOrigin) / (uH * uFieldDiv) + 0.5;
  vec3 f = floor(u), a = u - f;
  ivec3 n = textureSize(uColor, 0) - 1;
  vec2 acc = vec2(0.0);
  for (int d = 0; d < 8; d++) {
    vec3 o = vec3(float(d & 1), float((d >> 1) & 1), float((d >> 2) & 1));
    ivec3 v = clamp(ivec3(f + o), ivec3(0), n);
    vec3 w = mix(1.0 - a, a, o);
    acc += w.x * w.y * w.z * texelFetch(uColor, v, 0).rg;
  }
  if (acc.y < 0.5) return -1e30;
  return uColorGlobal.x + acc.x / acc.y * uQScale * (uColorGlobal.y - uColorGlobal.x);
}

float fieldOr(vec3 x, float c) {
  if (uMode == 1) return maskAt(x);
  float f = fieldExact(x);
  if (f < 0.0) return c;
  if (uAnyHidden == 0) return f;
  uint lab = labelAt(x);
  return (lab > 0u && !visible(lab)) ? c : f;
}

vec3 shade(vec3 rgb, vec3 x, vec3 dir, float c) {
  float e = uH;
  vec3 g = vec3(fieldOr(x + vec3(e, 0, 0), c) - fieldOr(x - vec3(e, 0, 0), c),
                fieldOr(x + vec3(0, e, 0), c) - fieldOr(x - vec3(0, e, 0), c),
                fieldOr(x + vec3(0, 0, e), c) - fieldOr(x - vec3(0, 0, e), c));
  float n = length(g);
  if (n == 0.0) return rgb;
  float d = abs(dot(g / n, -dir));
  return min(rgb * (uShade.x + uShade.y * d) + uShade.z * pow(d, uShade.w), vec3(1.0));
}

// the isosurface view's value at a sample: exact weights (a crossing is interpolated
// between two samples, as the offline renderer does), -1 when empty or hidden
float isoSample(vec3 x) {
  if (uHasVolume == 0) return -1.0;
  if (uAnyHidden == 1) { uint lab = labelAt(x); if (lab > 0u && !visible(lab)) return -1.0; }
  return fieldExact(x);
}

// one sample (volume or slice): rgb and opacity (already for its step)
vec4 sampleAt(vec3 x, float stepVox, bool slice, float sliceOpacity, vec3 dir) {
  // the label is needed by the label view and by hidden patches only
  uint lab = (uMode == 1 || uAnyHidden == 1) ? labelAt(x) : 0u;
  if (lab > 0u && !visible(lab)) return vec4(0.0);        // hidden patch
  if (uMode == 1) {
    if (lab == 0u) return vec4(0.0);
    vec4 ps = patchStyle(lab);
    if (slice) return vec4(ps.rgb, sliceOpacity);
    float a = 1.0 - pow(1.0 - ps.a, stepVox);
#if SHADING
    return vec4((uShading == 1 && a > 0.0) ? shade(ps.rgb, x, dir, 0.0) : ps.rgb, a);
#else
    return vec4(ps.rgb, a);
#endif
  }
  if (uHasVolume == 0) return vec4(0.0);
  float f = fieldAt(x);
  if (f < 0.0) return vec4(0.0);
  vec4 c = tf(viewU(f));
  if (slice) return vec4(c.rgb, sliceOpacity);
  float a = 1.0 - pow(1.0 - c.a, stepVox);
#if SHADING
  vec3 rgb = (uShading == 1 && a > 0.0) ? shade(c.rgb, x, dir, f) : c.rgb;
#else
  vec3 rgb = c.rgb;
#endif
  return vec4(rgb, a);
}

void main() {
  vec2 ndc = vec2(gl_FragCoord.x / uViewport.x * 2.0 - 1.0,
                  gl_FragCoord.y / uViewport.y * 2.0 - 1.0);
  float aspect = uViewport.x / uViewport.y;
  vec3 ro, rd;
  if (uOrtho == 1) {
    ro = uEye + uRight * (ndc.x * uOrthoScale * aspect) + uUp * (ndc.y * uOrthoScale);
    rd = uFwd;
  } else {
    ro = uEye;
    rd = normalize(uFwd + uRight * (ndc.x * uTanHalf * aspect) + uUp * (ndc.y * uTanHalf));
  }
  vec3 lo = uOrigin, hi = uOrigin + uDims * uH;
  vec3 inv = 1.0 / rd;
  vec3 ta = (lo - ro) * inv, tb = (hi - ro) * inv;
  vec3 tmn = min(ta, tb), tmx = max(ta, tb);
  float tIn = max(max(tmn.x, tmn.y), tmn.z);
  if (uOrtho == 0) tIn = max(tIn, 0.0);     // orthographic rays see the whole box
  float tOut = min(min(tmx.x, tmx.y), tmx.z);
  vec3 acc = vec3(0.0);
  float A = 0.0;
  if (tOut > tIn) {
    // slice planes crossed inside the box, in ray order
    float st[3]; int si[3]; int ns = 0;
    for (int i = 0; i < 3; i++) {
      if (i >= uNPlanes || uPlaneMode[i] != 2) continue;
      float dn = dot(rd, uPlaneN[i]);
      if (abs(dn) < 1e-12) continue;
      float t = dot(uPlaneP[i] - ro, uPlaneN[i]) / dn;
      if (t < tIn || t > tOut) continue;
      int j = ns;
      while (j > 0 && st[j - 1] > t) { st[j] = st[j - 1]; si[j] = si[j - 1]; j--; }
      st[j] = t; si[j] = i; ns++;
    }
    float dt = uStep * uH;
    int n = int(ceil((tOut - tIn) / dt - 0.5));
    int s = 0;
    int k = 0;
    int guard = 0;
    int kPrev = -2; float fPrev = 0.0;    // the isosurface view's last drawn sample
    while (A < uTerminate && guard < 100000) {
      guard++;
      float t = tIn + (float(k) + 0.5) * dt;
      bool more = uVolumeOn == 1 && k < n;
      if (s < ns && (!more || st[s] <= t)) {        // a slice before the next sample
        vec3 x = ro + rd * st[s];
        if (!clipped(x, 1e-4 * uH)) {
          vec4 c = sampleAt(x, 0.0, true, uPlaneOpacity[si[s]], rd);
          acc += (1.0 - A) * c.a * c.rgb;
          A += (1.0 - A) * c.a;
        }
        s++;
        continue;
      }
      if (!more) break;
      vec3 x = ro + rd * t;
      if (uHasLabels == 1) {
        vec3 b = floor((x - uOrigin) / (uH * uOccBlock));
        if (texelFetch(uOcc, ivec3(b), 0).r == 0u) {
          // skip to the first sample past this empty block (same sample lattice)
          vec3 blo = uOrigin + b * (uH * uOccBlock), bhi = blo + uH * uOccBlock;
          vec3 qa = (blo - ro) * inv, qb = (bhi - ro) * inv;
          vec3 qx = max(qa, qb);
          float tEx = min(min(qx.x, qx.y), qx.z);
          k = max(k + 1, int(ceil((tEx - tIn) / dt - 0.5)));
          continue;
        }
      }
      if (!clipped(x, 0.0)) {
#if SHADING
        if (uMode == 2) {
          // a crossing of the iso value between this sample and the previous, both drawn
          float f = isoSample(x);
          if (f >= 0.0) {
            if (kPrev == k - 1 && ((fPrev >= uIsoG) != (f >= uIsoG))) {
              float fr = (uIsoG - fPrev) / (f - fPrev);
              vec3 xh = ro + rd * (tIn + (float(kPrev) + 0.5 + fr) * dt);
              float cu = uIsoU;
              if (uIsoColor == 1) {
                float cv = colorAt(xh);
                if (cv > -1e29) cu = (cv - uColorRange.x) / (uColorRange.y - uColorRange.x);
              }
              vec3 rgb = shade(tf(cu).rgb, xh, rd, uIsoG);
              acc += (1.0 - A) * uIsoOpacity * rgb;
              A += (1.0 - A) * uIsoOpacity;
            }
            kPrev = k; fPrev = f;
          }
          k++;
          continue;
        }
#endif
        vec4 c = sampleAt(x, uStep, false, 0.0, rd);
        acc += (1.0 - A) * c.a * c.rgb;
        A += (1.0 - A) * c.a;
      }
      k++;
    }
  }
  outColor = vec4(acc + (1.0 - A) * uBackground, 1.0);
}`;

function compile(gl, type, src) {
  const s = gl.createShader(type);
  gl.shaderSource(s, src);
  gl.compileShader(s);
  if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) {
    throw new Error("shader: " + gl.getShaderInfoLog(s));
  }
  return s;
}

// One program per variant: SHADING 0 leaves the gradient code (six more masked
// samples per sample, most of the shader) out, so a view without shading gets a
// shader that SwiftShader compiles in a fraction of the time (it builds its
// pipeline at the first draw); a variant is made when a view first needs it.
function program(gl, shading) {
  const prog = gl.createProgram();
  const frag = FRAG.replace("#version 300 es\n", `#version 300 es\n#define SHADING ${shading}\n`);
  gl.attachShader(prog, compile(gl, gl.VERTEX_SHADER, VERT));
  gl.attachShader(prog, compile(gl, gl.FRAGMENT_SHADER, frag));
  gl.linkProgram(prog);
  if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) {
    throw new Error("program: " + gl.getProgramInfoLog(prog));
  }
  const loc = {};
  const n = gl.getProgramParameter(prog, gl.ACTIVE_UNIFORMS);
  for (let i = 0; i < n; i++) {
    const info = gl.getActiveUniform(prog, i);
    const name = info.name.replace(/\[0\]$/, "");
    loc[name] = { at: gl.getUniformLocation(prog, info.name), type: info.type };
  }
  return { prog, loc };
}

export function createRaycaster(gl, { shading = false } = {}) {
  const variants = {};
  const variant = (sh) => (variants[sh] = variants[sh] || program(gl, sh));
  variant(shading ? 1 : 0);
  const vao = gl.createVertexArray();
  const units = { uVolume: 0, uLabels: 1, uOcc: 2, uTF: 3, uPalette: 4, uColor: 5, uPages: 6, uAtlas: 7, uPages1: 8 };
  function set(loc, name, v) {
    const u = loc[name];
    if (!u) return;
    const T = u.type;
    const arr = Array.isArray(v) || ArrayBuffer.isView(v) ? v : [v];
    if (T === gl.FLOAT) gl.uniform1fv(u.at, arr);
    else if (T === gl.FLOAT_VEC2) gl.uniform2fv(u.at, arr);
    else if (T === gl.FLOAT_VEC3) gl.uniform3fv(u.at, arr.flat ? arr.flat() : arr);
    else if (T === gl.FLOAT_VEC4) gl.uniform4fv(u.at, arr);
    else gl.uniform1iv(u.at, arr);
  }
  // draw(uniforms, textures): textures {uVolume, uLabels, uOcc, uTF, uPalette, uColor,
  // uPages, uAtlas, uPages1} (WebGLTexture; a sampler the shader reads must have one)
  function draw(uniforms, textures) {
    // the isosurface view is always shaded
    const { prog, loc } = variant(uniforms.uShading || uniforms.uMode === 2 ? 1 : 0);
    gl.useProgram(prog);
    gl.bindVertexArray(vao);
    for (const [name, unit] of Object.entries(units)) {
      const tex = textures[name];
      gl.activeTexture(gl.TEXTURE0 + unit);
      const target = name === "uTF" || name === "uPalette" ? gl.TEXTURE_2D : gl.TEXTURE_3D;
      gl.bindTexture(target, tex || (name === "uColor" ? textures.uVolume : null) || null);
      set(loc, name, unit);
    }
    for (const [k, v] of Object.entries(uniforms)) set(loc, k, v);
    gl.drawArrays(gl.TRIANGLES, 0, 3);
  }
  return { draw };
}
