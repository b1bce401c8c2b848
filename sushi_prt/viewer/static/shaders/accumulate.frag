// renderLinear's supersampling: one sub-pixel pass added (blending One, One) into the
// accumulation target with weight 1 / passes: radiance where an object is drawn, and the
// covered fraction in alpha.
precision highp float;
uniform highp sampler2D uRadiance;  // one pass: linear radiance, alpha = sets drawn
uniform float uWeight;
in vec2 vUv;
layout(location = 0) out highp vec4 outColor;

void main() {
  vec4 radiance = texture(uRadiance, vUv);
  float covered = radiance.a > 0.0 ? 1.0 : 0.0;
  outColor = vec4(radiance.rgb * covered, covered) * uWeight;
}
