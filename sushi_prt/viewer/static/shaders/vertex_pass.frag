// The vertex radiance pass of a plain per-vertex set: L·T of every vertex, one fragment per
// vertex (vertex p at texel (p mod W, p / W) of the target), redone when the lighting changes;
// prt.vert then fetches it by gl_VertexID (VERTEX_RADIANCE_CACHED).
precision highp float;
precision highp int;

uniform highp sampler2D uTransfer;  // RGBA32F, vertex p group g at linear texel p * GROUPS + g
uniform int uTransferWidth;
uniform vec4 uLightSH[3 * GROUPS];  // lighting matrix M: R block, G block, B block
uniform int uRadianceWidth;
uniform int uVertexCount;

layout(location = 0) out highp vec4 outRadiance;

void main() {
  int p = int(gl_FragCoord.y) * uRadianceWidth + int(gl_FragCoord.x);
  vec3 R = vec3(0.0);
  if (p < uVertexCount) {
    int base = p * GROUPS;
    for (int g = 0; g < GROUPS; ++g) {
      int i = base + g;
      vec4 t = texelFetch(uTransfer, ivec2(i % uTransferWidth, i / uTransferWidth), 0);
      R += vec3(dot(t, uLightSH[g]), dot(t, uLightSH[GROUPS + g]), dot(t, uLightSH[2 * GROUPS + g]));
    }
  }
  outRadiance = vec4(R, 1.0);
}
