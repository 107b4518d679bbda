// loader fixture: includes b.glsl, which main.comp includes again
#include "b.glsl"
float a() { return B; }
