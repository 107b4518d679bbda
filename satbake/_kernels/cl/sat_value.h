// sat_value.h: the scalar a summed-area table is built in, and how an input texel becomes one
// (included by sat.cl; the OpenCL twin of gl/include/sat_value.glsl).
//
// Bindings / dispatch geometry: none (a header; see sat.cl).
// Defines (set by satbake/backends/cl.py from satbake/sat.py's EncodingPlan):
//   SAT_TYPE    0: float32 ("paper" encoding), 1: ulong ("wrap", 64 bits),
//               2: 128-bit ("wrap", 128 bits) as ulong2 (x = low word, y = high word).
//   CHANNELS    interleaved channels per texel (1..4).
//
// Precision:
//   float32   value = image - offset (one correctly rounded subtraction, as numpy does), then
//             float sums in whatever order the scan uses.  Never build with
//             -cl-fast-relaxed-math / -cl-unsafe-math-optimizations; contraction is switched off.
//   ulong /   q = rint(image * inv_step) - offset_q, exactly satbake.sat.quantise: step is a power
//   128-bit   of two, so the product is exact in float32 (|q| < 2^62, step >= 2^-100), rint
//             rounds ties to even (the default rounding mode, as numpy's rint), and converting an
//             integral float to long is exact.  Unsigned arithmetic wraps modulo 2^64 by
//             definition, so every summation order gives identical bits.

#ifndef SAT_VALUE_H
#define SAT_VALUE_H

#pragma OPENCL FP_CONTRACT OFF

#if SAT_TYPE == 0
typedef float value_t;
inline value_t v_zero(void) { return 0.0f; }
inline value_t v_add(value_t a, value_t b) { return a + b; }
#elif SAT_TYPE == 1
typedef ulong value_t;
inline value_t v_zero(void) { return 0UL; }
inline value_t v_add(value_t a, value_t b) { return a + b; }
#elif SAT_TYPE == 2
typedef ulong2 value_t;
inline value_t v_zero(void) { return (ulong2)(0UL, 0UL); }
inline value_t v_add(value_t a, value_t b) {
    const ulong lo = a.x + b.x;
    return (ulong2)(lo, a.y + b.y + (lo < a.x ? 1UL : 0UL));
}
#else
#error "SAT_TYPE must be 0 (float32), 1 (ulong) or 2 (128-bit)"
#endif

// Per-channel parameters: params_f[c] = float32 offset (paper), params_f[4 + c] = 1 / step
// (wrap); params_q[c] = offset_q = rint(mean / step) (wrap).
inline value_t v_from_texel(float f, int c, __constant float* params_f,
                            __constant long* params_q) {
#if SAT_TYPE == 0
    (void)params_q;
    return f - params_f[c];
#else
    const float x = rint(f * params_f[4 + c]);
    const long q = (long)x - params_q[c];
#if SAT_TYPE == 1
    return (ulong)q;
#else
    return (ulong2)((ulong)q, q < 0 ? ~0UL : 0UL);
#endif
#endif
}

#endif  // SAT_VALUE_H
