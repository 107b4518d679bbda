// satbake_ibl.glsl: satbake's reference real-time shader for image-based lighting from a bake.
// docs/runtime-shader.md is the full description; satbake/runtime.py evaluates the same
// definitions in float64 and the render tests compare the two pixel by pixel.
//
// Include it in a GLSL 4.50 (OpenGL 4.5 or Vulkan) shader after `#version 450`.  `satbake shader`
// (and `satbake bake --outputs shader`) emit it flattened, with the bake's parameters as the
// #defines below; for HLSL and MSL they emit spirv-cross translations.
//
// Entry points (world frame of docs/conventions.md: right-handed, +Y up; directions need not be
// normalised; roughness is perceptual roughness in [0, 1], GGX alpha = r^2):
//   vec3  satbake_specular(vec3 R, float roughness)       SAT filter of the bake's radiance
//         tables; roughness clamped to [0, SATBAKE_SAT_MAX_ROUGHNESS]   (SATBAKE_HAS_SAT)
//   vec3  satbake_chain_specular(vec3 R, float roughness) the baked cube chain, textureLod at
//         satbake_chain_lod(roughness)                                  (SATBAKE_HAS_CHAIN)
//   vec3  satbake_prefiltered(vec3 R, float roughness)    the SAT filter up to its maximum
//         roughness, then blended into the chain: the whole range [0, 1]
//   vec3  satbake_diffuse(vec3 N)                         E / pi (albedo-1 radiance) from the
//         dual-paraboloid irradiance faces                              (SATBAKE_HAS_IRRADIANCE)
// All return linear radiance in the bake's working colour space (manifest `working_space`).
//
// Bindings (override the SATBAKE_BINDING_* numbers before including):
//   satbake_sat<n>      usampler2DArray (wrap tables; sampler2DArray for float tables): the order-n
//                       table, 6 layers, layer = 3 face + channel (face 0 front, 1 back; R, G, B);
//                       RG32UI (64-bit) / RGBA32UI (128-bit) texels = uint32 limbs w0.. of
//                       sat_order<n>.exr's channels <C>.w0 ..; R32F for float tables.  Texel
//                       (i, j) = table[j, i] (row 0 first, uploaded as is).  No filtering used.
//   satbake_irradiance  sampler2DArray, 2 layers (face), RGBA32F or RGB32F: irradiance_dp.exr.
//   satbake_chain       samplerCube with mips (chain_<lobe>_cube.ktx2 / .dds), trilinear filtering,
//                       GL_TEXTURE_CUBE_MAP_SEAMLESS; mip k holds roughness SATBAKE_CHAIN_ROUGHNESS[k].
//
// Cost of satbake_specular per call: per face read (1 face outside |y| < SATBAKE_SEAM_BAND, else
// 2) and per bracketing roughness level (1 or 2), per mixture component (<= 5), per width (1 or 2):
// 4 anchors x (n + 1)^2 integer reads x 3 channels.  Only integer texels are read (texelFetch).
//
// Precision (float32): satbake_specular / satbake_diffuse are within a relative ~4e-6 of the
// float64 evaluation from the same textures, plus the effect of ~16 ulp of position error on the
// interpolated value (docs/runtime-shader.md, "Tolerances").

#ifndef SATBAKE_FACE_SIZE
#error "satbake_ibl.glsl needs the bake's #defines: emit it with `satbake shader --manifest ...`"
#endif

#ifndef SATBAKE_BINDING_SAT1
#define SATBAKE_BINDING_SAT1 0
#endif
#ifndef SATBAKE_BINDING_SAT2
#define SATBAKE_BINDING_SAT2 1
#endif
#ifndef SATBAKE_BINDING_SAT3
#define SATBAKE_BINDING_SAT3 2
#endif
#ifndef SATBAKE_BINDING_IRRADIANCE
#define SATBAKE_BINDING_IRRADIANCE 3
#endif
#ifndef SATBAKE_BINDING_CHAIN
#define SATBAKE_BINDING_CHAIN 4
#endif

#include "paraboloid.glsl"
#include "sat_read.glsl"
#include "sat_width.glsl"

// ---------------------------------------------------------------------------------------------
// SAT specular.

#if SATBAKE_HAS_SAT

#if SATBAKE_ENCODING_WRAP
#define SATBAKE_SAT_SAMPLER usampler2DArray
#else
#define SATBAKE_SAT_SAMPLER sampler2DArray
#endif
#if SATBAKE_SAT_ORDER1
layout(binding = SATBAKE_BINDING_SAT1) uniform SATBAKE_SAT_SAMPLER satbake_sat1;
#endif
#if SATBAKE_SAT_ORDER2
layout(binding = SATBAKE_BINDING_SAT2) uniform SATBAKE_SAT_SAMPLER satbake_sat2;
#endif
#if SATBAKE_SAT_ORDER3
layout(binding = SATBAKE_BINDING_SAT3) uniform SATBAKE_SAT_SAMPLER satbake_sat3;
#endif

// Per order (index 0 unused): uint32 limbs per channel, widest kernel the table takes.
const int sb_limbs[4] = SATBAKE_SAT_LIMBS;
const int sb_max_width[4] = SATBAKE_SAT_MAX_WIDTH;
// Per table [(order - 1) * 6 + 3 face + channel]: step = 2^step_log2, integer offset m (lo, hi
// words of an int64, two's complement) and mu = m step (wrap); mu (float tables).
const int sb_step_log2[18] = SATBAKE_SAT_STEP_LOG2;
const uint sb_offset_q[36] = SATBAKE_SAT_OFFSET_Q;
const float sb_offset[18] = SATBAKE_SAT_OFFSET;
// Roughness grid and the lobe mixture of each level: components [first[k], first[k + 1]).
const float sb_rough[SATBAKE_SPEC_LEVELS] = SATBAKE_SPEC_ROUGHNESS;
const int sb_first[SATBAKE_SPEC_LEVELS + 1] = SATBAKE_SPEC_FIRST;
const int sb_order[SATBAKE_SPEC_COMPONENTS] = SATBAKE_SPEC_ORDER;
const float sb_width[SATBAKE_SPEC_COMPONENTS] = SATBAKE_SPEC_WIDTH;  // pole width, s-units
const float sb_sigma[SATBAKE_SPEC_COMPONENTS] = SATBAKE_SPEC_SIGMA;  // pole std dev, s-units
const float sb_share[SATBAKE_SPEC_COMPONENTS] = SATBAKE_SPEC_SHARE;  // energy share
const int sb_binom[12] = int[12](1, 1, 0, 0, 1, 2, 1, 0, 1, 3, 3, 1);  // C(n, k) at 4 (n - 1) + k

#if SATBAKE_ENCODING_WRAP
uvec4 sb_fetch(int order, ivec3 p) {
#if SATBAKE_SAT_ORDER1
    if (order == 1) return texelFetch(satbake_sat1, p, 0);
#endif
#if SATBAKE_SAT_ORDER2
    if (order == 2) return texelFetch(satbake_sat2, p, 0);
#endif
#if SATBAKE_SAT_ORDER3
    if (order == 3) return texelFetch(satbake_sat3, p, 0);
#endif
    return uvec4(0u);
}
#else
float sb_fetch(int order, ivec3 p) {
#if SATBAKE_SAT_ORDER1
    if (order == 1) return texelFetch(satbake_sat1, p, 0).r;
#endif
#if SATBAKE_SAT_ORDER2
    if (order == 2) return texelFetch(satbake_sat2, p, 0).r;
#endif
#if SATBAKE_SAT_ORDER3
    if (order == 3) return texelFetch(satbake_sat3, p, 0).r;
#endif
    return 0.0;
}
#endif

// One channel of the uncentred order-n filter of width w with bottom-right anchor `anchor`
// (docs/conventions.md): wrap tables: the exact integer sum c_kl S[...] + m w^(2n), as float;
// float tables: the float32 sum c_kl S[...].  Reads below index 0 are 0, beyond the far edge
// clamped (as satbake.sat does; a fitting kernel never reads either).
float sb_anchor(int order, int face, int channel, ivec2 anchor, int w, uvec4 offset_term) {
    int layer = 3 * face + channel;
    int base = 4 * (order - 1);
#if SATBAKE_ENCODING_WRAP
    uvec4 pos = uvec4(0u);
    uvec4 neg = uvec4(0u);
#else
    float acc = 0.0;
#endif
    for (int l = 0; l <= order; ++l) {
        int y = anchor.y - l * w;
        if (y < 0) continue;
        y = min(y, SATBAKE_TEXELS - 1);
        for (int k = 0; k <= order; ++k) {
            int x = anchor.x - k * w;
            if (x < 0) continue;
            x = min(x, SATBAKE_TEXELS - 1);
            int c = sb_binom[base + k] * sb_binom[base + l];
            bool negative = ((k + l) & 1) != 0;
#if SATBAKE_ENCODING_WRAP
            uvec4 v = sb_fetch(order, ivec3(x, y, layer));
            if (sb_limbs[order] == 2) v.zw = uvec2(0u);
            uvec4 p = sb_mul128_small(v, uint(c));
            if (negative) {
                neg = sb_add128(neg, p);
            } else {
                pos = sb_add128(pos, p);
            }
#else
            float v = float(c) * sb_fetch(order, ivec3(x, y, layer));
            acc += negative ? -v : v;
#endif
        }
    }
#if SATBAKE_ENCODING_WRAP
    uvec4 r = sb_sub128(pos, neg);
    if (sb_limbs[order] == 2) r = sb_sext64(r.xy);
    return sb_to_float(sb_add128(r, offset_term));
#else
    return acc;
#endif
}

// The order-n filter of integer width w centred at the continuous texel position x (column,
// row): the anchor x + n (w - 1) / 2 is interpolated linearly between its two integer
// neighbours per axis.  At texel centres this is satbake.sat.SatTable.sample.
vec3 sb_filter(int order, int face, vec2 x, int w) {
    vec2 a = x + 0.5 * float(order * (w - 1));
    vec2 a0 = floor(a);
    vec2 g = a - a0;
    ivec2 i0 = ivec2(a0);
    int index = (order - 1) * 6 + 3 * face;
    uvec4 terms[3];
#if SATBAKE_ENCODING_WRAP
    uvec4 power = uvec4(1u, 0u, 0u, 0u);  // w^(2n), exact (< 2^53)
    for (int i = 0; i < 2 * order; ++i) power = sb_mul128_small(power, uint(w));
    for (int c = 0; c < 3; ++c) {
        uvec2 m = uvec2(sb_offset_q[2 * (index + c)], sb_offset_q[2 * (index + c) + 1]);
        terms[c] = sb_mul_s64_u64(m, power.xy);
    }
#else
    for (int c = 0; c < 3; ++c) terms[c] = uvec4(0u);
#endif
    vec3 acc = vec3(0.0);
    for (int dy = 0; dy < 2; ++dy) {
        float wy = dy == 0 ? 1.0 - g.y : g.y;
        if (wy == 0.0) continue;
        for (int dx = 0; dx < 2; ++dx) {
            float wx = dx == 0 ? 1.0 - g.x : g.x;
            if (wx == 0.0) continue;
            ivec2 anchor = i0 + ivec2(dx, dy);
            vec3 v = vec3(sb_anchor(order, face, 0, anchor, w, terms[0]),
                          sb_anchor(order, face, 1, anchor, w, terms[1]),
                          sb_anchor(order, face, 2, anchor, w, terms[2]));
            acc += (wy * wx) * v;
        }
    }
    float scale = 1.0;
    for (int i = 0; i < 2 * order; ++i) scale *= float(w);
#if SATBAKE_ENCODING_WRAP
    return vec3(ldexp(acc.x, sb_step_log2[index]), ldexp(acc.y, sb_step_log2[index + 1]),
                ldexp(acc.z, sb_step_log2[index + 2])) / scale;
#else
    return acc / scale + vec3(sb_offset[index], sb_offset[index + 1], sb_offset[index + 2]);
#endif
}

// One roughness level of the grid on one face at (s, t): sum of share x component, each
// component blended between widths w0 and w0 + 1.
vec3 sb_level(int level, int face, vec2 st) {
    float size = float(SATBAKE_FACE_SIZE);
    float r0 = length(st);
    vec2 radial = r0 > 0.0 ? st / r0 : vec2(0.0);
    vec2 x = satbake_texel_position(st, size, float(SATBAKE_PADDING));
    vec3 sum = vec3(0.0);
    for (int c = sb_first[level]; c < sb_first[level + 1]; ++c) {
        int order = sb_order[c];
        float texels = 0.0;
        float shift = 0.0;
        if (sb_width[c] > 0.0) {
            satbake_component_texels(sb_sigma[c], sb_width[c], r0, size, texels, shift);
        }
        int w0;
        float frac;
        satbake_blend_width(order, texels, sb_max_width[order], w0, frac);
        vec2 centre = x + shift * radial;
        vec3 v = (1.0 - frac) * sb_filter(order, face, centre, w0);
        if (frac > 0.0) v += frac * sb_filter(order, face, centre, w0 + 1);
        sum += sb_share[c] * v;
    }
    return sum;
}

// Prefiltered radiance along R for `roughness` from the SATs: the two bracketing grid levels
// blended linearly in roughness, the two faces blended in the seam band.
vec3 satbake_specular(vec3 R, float roughness) {
    vec3 d = normalize(R);
    float r = clamp(roughness, 0.0, sb_rough[SATBAKE_SPEC_LEVELS - 1]);
    int k = 0;
    float t = 0.0;
#if SATBAKE_SPEC_LEVELS > 1
    while (k < SATBAKE_SPEC_LEVELS - 2 && r >= sb_rough[k + 1]) ++k;
    t = clamp((r - sb_rough[k]) / (sb_rough[k + 1] - sb_rough[k]), 0.0, 1.0);
#endif
    float front = satbake_front_weight(d.y, SATBAKE_SEAM_BAND);
    vec3 acc = vec3(0.0);
    for (int face = 0; face < 2; ++face) {
        float weight = face == 0 ? front : 1.0 - front;
        if (weight == 0.0) continue;
        vec2 st = satbake_face_st(d, face);
        vec3 v = vec3(0.0);
        if (t < 1.0) v += (1.0 - t) * sb_level(k, face, st);
        if (t > 0.0) v += t * sb_level(k + 1, face, st);
        acc += weight * v;
    }
    return acc;
}

#endif  // SATBAKE_HAS_SAT

// ---------------------------------------------------------------------------------------------
// Cube chain.

#if SATBAKE_HAS_CHAIN
layout(binding = SATBAKE_BINDING_CHAIN) uniform samplerCube satbake_chain;
const float sb_chain_rough[SATBAKE_CHAIN_LEVELS] = SATBAKE_CHAIN_ROUGHNESS;

// Mip level of the chain for a roughness: piecewise linear through (r_k, k), clamped.
float satbake_chain_lod(float roughness) {
    float r = clamp(roughness, sb_chain_rough[0], sb_chain_rough[SATBAKE_CHAIN_LEVELS - 1]);
    for (int k = 0; k < SATBAKE_CHAIN_LEVELS - 1; ++k) {
        if (r <= sb_chain_rough[k + 1]) {
            return float(k) + (r - sb_chain_rough[k]) / (sb_chain_rough[k + 1] - sb_chain_rough[k]);
        }
    }
    return float(SATBAKE_CHAIN_LEVELS - 1);
}

vec3 satbake_chain_specular(vec3 R, float roughness) {
    return textureLod(satbake_chain, R, satbake_chain_lod(roughness)).rgb;
}
#endif  // SATBAKE_HAS_CHAIN

#if SATBAKE_HAS_SAT || SATBAKE_HAS_CHAIN
// The SAT filter up to SATBAKE_SAT_MAX_ROUGHNESS, then linearly into the first chain level above
// it, then the chain: prefiltered radiance for every roughness in [0, 1].
vec3 satbake_prefiltered(vec3 R, float roughness) {
#if SATBAKE_HAS_SAT && SATBAKE_HAS_CHAIN
    float top = SATBAKE_SAT_MAX_ROUGHNESS;
    if (roughness <= top) return satbake_specular(R, roughness);
    int k = 0;
    while (k < SATBAKE_CHAIN_LEVELS - 1 && sb_chain_rough[k] <= top) ++k;
    float next = sb_chain_rough[k];
    if (next <= top || roughness >= next) return satbake_chain_specular(R, roughness);
    float t = (roughness - top) / (next - top);
    return mix(satbake_specular(R, top), satbake_chain_specular(R, next), t);
#elif SATBAKE_HAS_SAT
    return satbake_specular(R, roughness);
#else
    return satbake_chain_specular(R, roughness);
#endif
}
#endif

// ---------------------------------------------------------------------------------------------
// Diffuse.

#if SATBAKE_HAS_IRRADIANCE
layout(binding = SATBAKE_BINDING_IRRADIANCE) uniform sampler2DArray satbake_irradiance;

// Bilinear read of one irradiance face at (s, t), clamped at the image edge (satbake.diffuse.bilinear).
vec3 sb_irradiance_face(int face, vec2 st) {
    float last = float(SATBAKE_IRR_TEXELS - 1);
    vec2 x = clamp(satbake_texel_position(st, float(SATBAKE_IRR_SIZE), float(SATBAKE_IRR_PADDING)),
                   0.0, last);
    ivec2 i0 = min(ivec2(floor(x)), ivec2(SATBAKE_IRR_TEXELS - 2));
    vec2 f = x - vec2(i0);
    vec3 a = texelFetch(satbake_irradiance, ivec3(i0, face), 0).rgb;
    vec3 b = texelFetch(satbake_irradiance, ivec3(i0 + ivec2(1, 0), face), 0).rgb;
    vec3 c = texelFetch(satbake_irradiance, ivec3(i0 + ivec2(0, 1), face), 0).rgb;
    vec3 e = texelFetch(satbake_irradiance, ivec3(i0 + ivec2(1, 1), face), 0).rgb;
    vec3 top = a * (1.0 - f.x) + b * f.x;
    vec3 bottom = c * (1.0 - f.x) + e * f.x;
    return top * (1.0 - f.y) + bottom * f.y;
}

// E(N) / pi: the radiance an albedo-1 Lambertian surface with normal N reflects.
vec3 satbake_diffuse(vec3 N) {
    vec3 d = normalize(N);
    float front = satbake_front_weight(d.y, SATBAKE_IRR_SEAM_BAND);
    vec3 acc = vec3(0.0);
    if (front > 0.0) acc += front * sb_irradiance_face(0, satbake_face_st(d, 0));
    if (front < 1.0) acc += (1.0 - front) * sb_irradiance_face(1, satbake_face_st(d, 1));
    return acc;
}
#endif  // SATBAKE_HAS_IRRADIANCE
