// Depth pre-pass: no colour (the material has colorWrite off).
layout(location = 0) out highp vec4 outRadiance;
void main() { outRadiance = vec4(0.0); }
