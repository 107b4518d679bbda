// tests/gl/include_only.frag: the bake's satbake_ibl.glsl alone in a trivial fragment shader, to
// compile the shipped include standalone (its include line is replaced by the file).
#version 450
#include "satbake_ibl.glsl"
layout(location = 0) out vec4 o_color;
void main() { o_color = vec4(0.0); }
