// Display: the Python preview's tone mapping (sushi_prt.runtime.relight / base.imageio):
// linear radiance times the exposure, clipped to [0, 1], then the sRGB encoding (IEC 61966-2-1).
precision highp float;
uniform highp sampler2D uRadiance;  // linear radiance, alpha = sets drawn (0: no object)
uniform float uExposure;
in vec2 vUv;
layout(location = 0) out highp vec4 outColor;

vec3 srgbEncode(vec3 x) {
  vec3 lo = 12.92 * x;
  vec3 hi = 1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055;
  return mix(hi, lo, vec3(lessThanEqual(x, vec3(0.0031308))));
}

void main() {
  vec4 radiance = texture(uRadiance, vUv);
  vec3 linear = clamp(radiance.rgb * uExposure, 0.0, 1.0);
  outColor = vec4(srgbEncode(linear), 1.0);
}
