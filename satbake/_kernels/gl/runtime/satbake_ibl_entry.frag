#version 450
// satbake_ibl_entry.frag: a minimal fragment entry point around satbake_ibl.glsl, so the runtime
// can be compiled to SPIR-V (Vulkan) and translated to HLSL / MSL by spirv-cross (`satbake shader
// --lang hlsl|msl`); the translations keep the satbake_* functions as named functions.
//
// Inputs: the lookup direction (reflection vector), the surface normal and the roughness.
// Outputs: the SAT specular, the diffuse E / pi and the combined prefiltered radiance.
#include "runtime/satbake_ibl.glsl"

layout(location = 0) in vec3 v_reflect;
layout(location = 1) in vec3 v_normal;
layout(location = 2) in float v_roughness;

layout(location = 0) out vec4 o_specular;
layout(location = 1) out vec4 o_diffuse;
layout(location = 2) out vec4 o_prefiltered;

void main() {
    o_specular = vec4(0.0, 0.0, 0.0, 1.0);
    o_diffuse = vec4(0.0, 0.0, 0.0, 1.0);
    o_prefiltered = vec4(0.0, 0.0, 0.0, 1.0);
#if SATBAKE_HAS_SAT
    o_specular.rgb = satbake_specular(v_reflect, v_roughness);
#endif
#if SATBAKE_HAS_IRRADIANCE
    o_diffuse.rgb = satbake_diffuse(v_normal);
#endif
#if SATBAKE_HAS_SAT || SATBAKE_HAS_CHAIN
    o_prefiltered.rgb = satbake_prefiltered(v_reflect, v_roughness);
#endif
}
