#version 450
// satbake_example.frag: a complete metallic-roughness material (glTF 2.0) lit by a satbake bake:
// the split-sum specular (prefiltered radiance x the BRDF LUT, Karis 2013) and Lambertian diffuse
// E / pi, in linear radiance (the engine tone-maps).
//
//   specular = satbake_prefiltered(R, roughness) * (F0 * lut.r + F90 * lut.g)    (LUT "gltf")
//   diffuse  = satbake_diffuse(N) * base_color * (1 - metallic)
//   F0 = mix(0.04, base_color, metallic), F90 = 1, R = reflect(-V, N)
//
// Bindings: those of satbake_ibl.glsl, plus the BRDF LUT (brdf_lut.exr, RG, linear filtering,
// clamp to edge; sampled at (n.v, roughness), no vertical flip) and the `Material` block.
#include "runtime/satbake_ibl.glsl"

#ifndef SATBAKE_BINDING_BRDF_LUT
#define SATBAKE_BINDING_BRDF_LUT 5
#endif
layout(binding = SATBAKE_BINDING_BRDF_LUT) uniform sampler2D satbake_brdf_lut;

layout(std140, binding = 0) uniform Material {
    vec4 base_color;       // linear RGB, alpha unused
    vec4 camera_position;  // world space, w unused
    float metallic;
    float roughness;
    float exposure;        // the result is multiplied by 2^exposure
};

layout(location = 0) in vec3 v_position;
layout(location = 1) in vec3 v_normal;
layout(location = 0) out vec4 o_color;

void main() {
    vec3 n = normalize(v_normal);
    vec3 v = normalize(camera_position.xyz - v_position);
    float n_dot_v = clamp(dot(n, v), 1e-4, 1.0);
    vec3 r = reflect(-v, n);
    vec2 lut = texture(satbake_brdf_lut, vec2(n_dot_v, roughness)).rg;
    vec3 f0 = mix(vec3(0.04), base_color.rgb, metallic);
    vec3 color = vec3(0.0);
#if SATBAKE_HAS_SAT || SATBAKE_HAS_CHAIN
    color += satbake_prefiltered(r, roughness) * (f0 * lut.r + lut.g);
#endif
#if SATBAKE_HAS_IRRADIANCE
    color += satbake_diffuse(n) * base_color.rgb * (1.0 - metallic);
#endif
    o_color = vec4(color * exp2(exposure), 1.0);
}
