// The texel radiance pass: a full-screen triangle over the set's W x H render target.
out vec2 vUv;
void main() {
  vUv = position.xy * 0.5 + 0.5;
  gl_Position = vec4(position.xy, 0.0, 1.0);
}
