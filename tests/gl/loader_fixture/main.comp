// header
#version 430
#include "a.glsl"
#include "b.glsl"  // again: skipped
X
