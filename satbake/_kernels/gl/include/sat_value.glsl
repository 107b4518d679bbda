// sat_value.glsl: the scalar type a summed-area table is built in, and how an input texel
// becomes one (included by sat_rows.comp and sat_cols.comp).
//
// Bindings: the uniforms below (SAT_FROM_IMAGE only); dispatch geometry: that of the includer.
// Defines (set by satbake/backends/gl.py from satbake/sat.py's EncodingPlan):
//   SAT_TYPE    0: float32 ("paper" encoding), 1: uint64 ("wrap", 64 bits),
//               2: 128-bit ("wrap", 128 bits) as u64vec2(lo, hi), little-endian words.
//   CHANNELS    interleaved channels per texel (1..4).
// The including file must enable GL_ARB_gpu_shader_int64 when SAT_TYPE != 0 (an #extension
// line has to precede all declarations, so it cannot live in an include).
//
// Precision:
//   float32   value = image - offset (one correctly rounded subtraction, as numpy does), then
//             float sums in whatever order the scan uses; `precise` forbids reassociation.
//   uint64 /  q = roundEven(image * inv_step) - offset_q, exactly satbake.sat.quantise: step is a
//   128-bit   power of two, so image * inv_step is exact in float32 (the plan keeps |q| < 2^62
//             and step >= 2^-100, so the product is a normal float), roundEven is numpy's rint
//             (ties to even) and the float -> int64 conversion of an integral value is exact.
//             Sums wrap modulo 2^64 / 2^128, so every summation order gives identical bits.

#if SAT_TYPE == 0
#define value_t float
value_t v_zero() { return 0.0; }
value_t v_add(value_t a, value_t b) { precise float s = a + b; return s; }
#elif SAT_TYPE == 1
#define value_t uint64_t
value_t v_zero() { return 0ul; }
value_t v_add(value_t a, value_t b) { return a + b; }
#elif SAT_TYPE == 2
#define value_t u64vec2
value_t v_zero() { return u64vec2(0ul); }
value_t v_add(value_t a, value_t b) {
    uint64_t lo = a.x + b.x;
    return u64vec2(lo, a.y + b.y + (lo < a.x ? 1ul : 0ul));
}
#else
#error "SAT_TYPE must be 0 (float32), 1 (uint64) or 2 (128-bit)"
#endif

#ifdef SAT_FROM_IMAGE
// Per-channel encoding parameters (index = channel).
uniform float u_offset[4];     // float32: the face mean, rounded to float32
uniform float u_inv_step[4];   // wrap: 1 / step, a power of two
uniform ivec2 u_offset_q[4];   // wrap: m = rint(mean / step) as int64 (low word, high word)

value_t v_from_texel(float f, int c) {
#if SAT_TYPE == 0
    precise float g = f - u_offset[c];
    return g;
#else
    precise float x = roundEven(f * u_inv_step[c]);
    int64_t q = int64_t(x) - packInt2x32(u_offset_q[c]);
#if SAT_TYPE == 1
    return uint64_t(q);
#else
    return u64vec2(uint64_t(q), q < 0l ? ~0ul : 0ul);
#endif
#endif
}
#endif
