// tests/gl/background.frag: test-only; the environment behind the README spheres, from the baked
// cube chain's sharpest level, for a pinhole camera.  Its include is the bake's satbake_ibl.glsl.
#version 450
#include "satbake_ibl.glsl"  // replaced by the bake's file (tests/gl/render.py)
uniform vec2 u_size;
uniform mat3 u_camera;   // columns: right, up, backward (world space)
uniform float u_focal;   // focal length in units of the viewport height
uniform float u_exposure;
layout(location = 0) out vec4 o_color;

void main() {
    vec2 q = (gl_FragCoord.xy - 0.5 * u_size) / u_size.y;
    vec3 ray = u_camera * vec3(q, -u_focal);
    vec3 color = vec3(0.0);
#if SATBAKE_HAS_CHAIN
    color = textureLod(satbake_chain, ray, 0.0).rgb;
#endif
    o_color = vec4(color * exp2(u_exposure), 1.0);
}
