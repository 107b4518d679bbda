// tests/gl/harness.frag: test-only fragment shader around an emitted satbake_ibl.glsl.
// The include below is replaced by the bake's emitted satbake_ibl.glsl, as shipped.
//
// Views (u_view): 0 a unit sphere seen orthographically from +Z (outside it: alpha 0), the
// lookup direction the reflection of the view ray; 1 a full-screen equirect panorama (every
// direction, conventions.md section 2), the lookup direction the pixel's; 2 a grid of inputs for
// the width mapping (column: face radius, row: mixture component).
// Functions (u_function): 0 satbake_specular, 1 satbake_diffuse, 2 satbake_chain_specular,
// 3 component width (T, shift, w0, frac).
// Outputs: o_value = the result (alpha 1 where evaluated), o_input = the float32 direction passed
// and the roughness (the CPU reference evaluates exactly these inputs).
#version 450
#include "satbake_ibl.glsl"  // replaced by the bake's file (tests/gl/render.py)

uniform int u_view;
uniform int u_function;
uniform float u_roughness;  // >= 0: constant; < 0: -u_roughness * x across the viewport (0 .. 1)
uniform vec2 u_size;        // viewport, pixels
uniform float u_radius;     // view 2: largest face radius

layout(location = 0) out vec4 o_value;
layout(location = 1) out vec4 o_input;

const float PI = 3.14159265358979;

void main() {
    vec2 p = gl_FragCoord.xy / u_size;
    float r = u_roughness >= 0.0 ? u_roughness : -u_roughness * p.x;
    vec3 dir;
    if (u_view == 0) {
        vec2 q = 2.0 * p - 1.0;
        float rho2 = dot(q, q);
        if (rho2 >= 1.0) {
            o_value = vec4(0.0);
            o_input = vec4(0.0);
            return;
        }
        vec3 n = vec3(q, sqrt(1.0 - rho2));
        dir = u_function == 1 ? n : reflect(vec3(0.0, 0.0, -1.0), n);
    } else if (u_view == 1) {
        float theta = PI * (1.0 - p.y);  // the last row (top of the read-back image) looks up
        float phi = 2.0 * PI * (p.x - 0.5);
        dir = vec3(sin(theta) * sin(phi), cos(theta), -sin(theta) * cos(phi));
    } else {
#if SATBAKE_HAS_SAT
        int comp = int(gl_FragCoord.y);
        float r0 = u_radius * p.x;
        float texels = 0.0;
        float shift = 0.0;
        if (sb_width[comp] > 0.0) {
            satbake_component_texels(sb_sigma[comp], sb_width[comp], r0, float(SATBAKE_FACE_SIZE),
                                     texels, shift);
        }
        int w0;
        float frac;
        satbake_blend_width(sb_order[comp], texels, sb_max_width[sb_order[comp]], w0, frac);
        o_value = vec4(texels, shift, float(w0), frac);
        o_input = vec4(r0, float(comp), 0.0, 1.0);
#endif
        return;
    }
    vec3 value = vec3(0.0);
#if SATBAKE_HAS_SAT
    if (u_function == 0) value = satbake_specular(dir, r);
#endif
#if SATBAKE_HAS_IRRADIANCE
    if (u_function == 1) value = satbake_diffuse(dir);
#endif
#if SATBAKE_HAS_CHAIN
    if (u_function == 2) value = satbake_chain_specular(dir, r);
#endif
    o_value = vec4(value, 1.0);
    o_input = vec4(dir, r);
}
