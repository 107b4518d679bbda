// tests/gl/broken.frag: a type error, to show that the validation step really compiles.
#version 450
layout(location = 0) out vec4 o_color;
void main() { o_color = 1; }
