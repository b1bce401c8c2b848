// PRT exit radiance of one transfer set, fragment stage (see prt.vert for the defines).
//
// Texel sets follow the extension's filtering rule: the four nearest texels are fetched
// unfiltered, each shaded with its own data (CPCA: its own cluster's constants), and the four
// radiances blended bilinearly; so plain and compressed sets filter alike. The per-texel
// radiance is computed once per lighting change by a pass over the W x H grid
// (TEXEL_RADIANCE_PASS, into a float target) and fetched here (TEXEL_RADIANCE_CACHED). Texel (x, y) has its
// centre at ((x + 1/2) / W, (y + 1/2) / H) of TEXCOORD_0 (y down); an albedo map is applied
// as relight applies it (shadedAt). Back faces are drawn black,
// as the Python preview's one-sided emitters show them.
//
// Output: linear radiance in RGB and 1 in alpha (the coverage count of the sets drawn there).

precision highp float;
precision highp int;
precision highp sampler2DArray;

layout(location = 0) out highp vec4 outRadiance;

#ifdef TARGET_VERTEX
in vec3 vRadiance;
#endif
#if defined(TARGET_TEXEL) || defined(ALBEDO_TEXTURE)
in vec2 vUv;
#endif

#ifdef TARGET_TEXEL
uniform float uScale;  // key coefficient x subsurface exit factor
#ifdef TEXEL_RADIANCE_CACHED
uniform highp sampler2D uTexelRadiance;  // L·T per texel, shaded once per lighting change
uniform ivec2 uTexelResolution;
#else
uniform highp sampler2DArray uTransfer;  // W x H x layers RGBA32F: group g in layer g
uniform ivec2 uTexelResolution;
#ifdef BC3_LAYERS
uniform highp sampler2DArray uBc3;  // BC3 (DXT5) targets, decoded by the GPU to code / 255
uniform int uBc3Layer[GROUPS];       // group g's layer in uBc3, -1: in uTransfer
uniform vec4 uBc3Scale[GROUPS];
uniform vec4 uBc3Bias[GROUPS];
#endif
#ifdef CPCA
uniform highp sampler2D uClusterConstants;  // (1 + r) x k RGBA32F
#else
uniform vec4 uLightSH[3 * GROUPS];
#endif
#endif
#ifdef ALBEDO_CONSTANT
uniform vec3 uAlbedo;
#endif
#ifdef ALBEDO_VERTEX
in vec3 vAlbedo;
#endif
#ifdef ALBEDO_TEXTURE
uniform highp sampler2D uAlbedoMap;
vec3 albedoAt(vec2 st) {
  ivec2 size = textureSize(uAlbedoMap, 0);
  vec2 p = st * vec2(size) - 0.5;
  vec2 p0 = floor(p);
  vec2 f = p - p0;
  ivec2 q = ivec2(p0);
  ivec2 hi = size - 1;
  vec3 a = texelFetch(uAlbedoMap, clamp(q, ivec2(0), hi), 0).rgb;
  vec3 b = texelFetch(uAlbedoMap, clamp(q + ivec2(1, 0), ivec2(0), hi), 0).rgb;
  vec3 c = texelFetch(uAlbedoMap, clamp(q + ivec2(0, 1), ivec2(0), hi), 0).rgb;
  vec3 d = texelFetch(uAlbedoMap, clamp(q + ivec2(1, 1), ivec2(0), hi), 0).rgb;
  return mix(mix(a, b, f.x), mix(c, d, f.x), f.y);
}
#endif

#ifdef TEXEL_RADIANCE_CACHED
vec3 texelRadiance(ivec2 q) { return texelFetch(uTexelRadiance, q, 0).rgb; }
#else
vec4 fetchGroup(ivec2 q, int g) {
#ifdef BC3_LAYERS
  int layer = uBc3Layer[g];
  if (layer >= 0) return texelFetch(uBc3, ivec3(q, layer), 0) * uBc3Scale[g] + uBc3Bias[g];
#endif
  return texelFetch(uTransfer, ivec3(q, g), 0);
}

vec3 texelRadiance(ivec2 q) {
  vec3 R;
#ifdef CPCA
  int k = int(texelFetch(uTransfer, ivec3(q, GROUPS), 0).x + 0.5);  // cluster id layer
  R = texelFetch(uClusterConstants, ivec2(0, k), 0).rgb;
  for (int g = 0; g < GROUPS; ++g) {
    vec4 w = fetchGroup(q, g);
    for (int j = 0; j < 4; ++j) {
      R += w[j] * texelFetch(uClusterConstants, ivec2(1 + 4 * g + j, k), 0).rgb;
    }
  }
#else
  R = vec3(0.0);
  for (int g = 0; g < GROUPS; ++g) {
    vec4 t = fetchGroup(q, g);
    R += vec3(dot(t, uLightSH[g]), dot(t, uLightSH[GROUPS + g]), dot(t, uLightSH[2 * GROUPS + g]));
  }
#endif
  return R;
}
#endif  // TEXEL_RADIANCE_CACHED
#endif  // TARGET_TEXEL

#ifdef TARGET_TEXEL
// The extension's filtering rule at `st`: the four nearest texels shaded, then blended.
vec3 lightAt(vec2 st) {
  vec2 p = st * vec2(uTexelResolution) - 0.5;
  vec2 p0 = floor(p);
  vec2 f = p - p0;
  ivec2 q = ivec2(p0);
  ivec2 hi = uTexelResolution - 1;
  vec3 a = texelRadiance(clamp(q, ivec2(0), hi));
  vec3 b = texelRadiance(clamp(q + ivec2(1, 0), ivec2(0), hi));
  vec3 c = texelRadiance(clamp(q + ivec2(0, 1), ivec2(0), hi));
  vec3 d = texelRadiance(clamp(q + ivec2(1, 1), ivec2(0), hi));
  return mix(mix(a, b, f.x), mix(c, d, f.x), f.y);
}
#endif

#if defined(TARGET_TEXEL) && defined(ALBEDO_TEXTURE)
// An albedo map on a texel set, as relight applies it: L·T and the map multiplied at the texel
// centres of the finer of the two grids (uShadeResolution), that product blended bilinearly.
uniform ivec2 uShadeResolution;
vec3 shadedAt(ivec2 q) {
  vec2 st = (vec2(q) + 0.5) / vec2(uShadeResolution);
  return lightAt(st) * albedoAt(st);
}
#endif

#ifdef TEXEL_RADIANCE_PASS
// The texel radiance pass: one fragment per texel of the set's W x H grid.
void main() { outRadiance = vec4(texelRadiance(ivec2(gl_FragCoord.xy)), 1.0); }
#else
void main() {
  if (!gl_FrontFacing) {
    outRadiance = vec4(0.0, 0.0, 0.0, 1.0);
    return;
  }
#ifdef TARGET_VERTEX
  vec3 R = vRadiance;
#elif defined(ALBEDO_TEXTURE)
  vec2 p = vUv * vec2(uShadeResolution) - 0.5;
  vec2 p0 = floor(p);
  vec2 f = p - p0;
  ivec2 q = ivec2(p0);
  ivec2 hi = uShadeResolution - 1;
  vec3 a = shadedAt(clamp(q, ivec2(0), hi));
  vec3 b = shadedAt(clamp(q + ivec2(1, 0), ivec2(0), hi));
  vec3 c = shadedAt(clamp(q + ivec2(0, 1), ivec2(0), hi));
  vec3 d = shadedAt(clamp(q + ivec2(1, 1), ivec2(0), hi));
  vec3 R = mix(mix(a, b, f.x), mix(c, d, f.x), f.y) * uScale;
#else
  vec3 R = lightAt(vUv);
#ifdef ALBEDO_CONSTANT
  R *= uAlbedo;
#endif
#ifdef ALBEDO_VERTEX
  R *= vAlbedo;
#endif
  R *= uScale;
#endif
  outRadiance = vec4(R, 1.0);
}
#endif  // TEXEL_RADIANCE_PASS
