// PRT exit radiance of one transfer set (docs/extensions/SUSHI_prt/README.md), vertex stage.
//
// One material per (node, transfer set); the app sums a node's sets by additive blending into
// a float render target (linear radiance), after a depth pre-pass (depth.frag) that runs this
// same position code, hence `invariant gl_Position`.
//
// Defines (set by app.js per set):
//   TARGET_VERTEX | TARGET_TEXEL   what the transfer rows are
//   CPCA                           compressed: cluster constants + weights (else plain rows)
//   GROUPS                         vec4 groups per sample: ceil(C n² / 4), or r / 4 for CPCA
//   ALBEDO_CONSTANT | ALBEDO_VERTEX | ALBEDO_TEXTURE   runtime albedo (none: in the transfer)
//   DEPTH_ONLY                     the pre-pass: position only
//   VERTEX_RADIANCE_CACHED         plain sets: L·T fetched from the vertex radiance pass
//   PRT_WEIGHTS                    CPCA per vertex: `vec4[GROUPS](prtWeights0, ...)` (r <= 32)

invariant gl_Position;

#include <common>
#include <morphtarget_pars_vertex>

#if defined(TARGET_TEXEL) || defined(ALBEDO_TEXTURE)
out vec2 vUv;  // TEXCOORD_0 as stored (v down); three declares the `uv` attribute
#endif
#if defined(TARGET_TEXEL) && defined(ALBEDO_VERTEX)
in vec3 prtAlbedo;
out vec3 vAlbedo;  // runtime albedo per vertex, interpolated to the texel's point
#endif

#if defined(TARGET_VERTEX) && !defined(DEPTH_ONLY)
out vec3 vRadiance;
uniform float uScale;  // key coefficient x subsurface exit factor
#ifdef CPCA
uniform highp sampler2D uClusterConstants;  // (1 + r) x k RGBA32F: c_k0, c_k1 .. c_kr (RGB)
in vec4 prtWeights0;  // r / 4 VEC4 attributes (the primitive's _PRT_WEIGHTS{j}), in [-1, 1]
#if GROUPS > 1
in vec4 prtWeights1;
#endif
#if GROUPS > 2
in vec4 prtWeights2;
#endif
#if GROUPS > 3
in vec4 prtWeights3;
#endif
#if GROUPS > 4
in vec4 prtWeights4;
#endif
#if GROUPS > 5
in vec4 prtWeights5;
#endif
#if GROUPS > 6
in vec4 prtWeights6;
#endif
#if GROUPS > 7
in vec4 prtWeights7;
#endif
in float prtCluster;  // _PRT_CLUSTER
#elif defined(VERTEX_RADIANCE_CACHED)
uniform highp sampler2D uVertexRadiance;  // L·T per vertex (vertex_pass.frag), p at (p mod W, p / W)
uniform int uRadianceWidth;
#else
uniform highp sampler2D uTransfer;  // RGBA32F, sample p group g at linear texel p * GROUPS + g
uniform int uTransferWidth;
uniform vec4 uLightSH[3 * GROUPS];  // lighting matrix M: R block, G block, B block
#endif
#ifdef ALBEDO_CONSTANT
uniform vec3 uAlbedo;
#endif
#ifdef ALBEDO_VERTEX
in vec3 prtAlbedo;
#endif
#ifdef ALBEDO_TEXTURE
uniform highp sampler2D uAlbedoMap;  // linear RGB, row 0 at v = 0 of TEXCOORD_0
vec3 albedoAt(vec2 st) {  // bilinear, edges clamped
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

vec3 vertexRadiance() {
  vec3 R;
#ifdef CPCA
  // D3DX: R = c_k0 + sum_j w_j c_kj, constants recomputed on the CPU when the lighting changes
  int k = int(prtCluster + 0.5);
  R = texelFetch(uClusterConstants, ivec2(0, k), 0).rgb;
  vec4 w[GROUPS] = PRT_WEIGHTS;
  for (int g = 0; g < GROUPS; ++g) {
    for (int j = 0; j < 4; ++j) {
      R += w[g][j] * texelFetch(uClusterConstants, ivec2(1 + 4 * g + j, k), 0).rgb;
    }
  }
#elif defined(VERTEX_RADIANCE_CACHED)
  R = texelFetch(uVertexRadiance, ivec2(gl_VertexID % uRadianceWidth, gl_VertexID / uRadianceWidth), 0).rgb;
#else
  R = vec3(0.0);
  int base = gl_VertexID * GROUPS;
  for (int g = 0; g < GROUPS; ++g) {
    int i = base + g;
    vec4 t = texelFetch(uTransfer, ivec2(i % uTransferWidth, i / uTransferWidth), 0);
    R += vec3(dot(t, uLightSH[g]), dot(t, uLightSH[GROUPS + g]), dot(t, uLightSH[2 * GROUPS + g]));
  }
#endif
#ifdef ALBEDO_CONSTANT
  R *= uAlbedo;
#endif
#ifdef ALBEDO_VERTEX
  R *= prtAlbedo;
#endif
#ifdef ALBEDO_TEXTURE
  R *= albedoAt(uv);
#endif
  return R * uScale;
}
#endif

void main() {
#include <begin_vertex>
#include <morphtarget_vertex>
#include <project_vertex>
#if defined(TARGET_TEXEL) || defined(ALBEDO_TEXTURE)
  vUv = uv;
#endif
#if defined(TARGET_VERTEX) && !defined(DEPTH_ONLY)
  vRadiance = vertexRadiance();
#endif
#if defined(TARGET_TEXEL) && defined(ALBEDO_VERTEX)
  vAlbedo = prtAlbedo;
#endif
}
