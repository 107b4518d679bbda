// sat_pack.glsl: SAT_PACK adjacent table values per SSBO access (included by sat_rows.comp and
// sat_cols.comp, after sat_value.glsl).
//
// Bindings: none; dispatch geometry: that of the includer.
// Defines (set by satbake/backends/gl.py):
//   SAT_PACK   values per pack_t: 1, 2 or 4 (float32, uint64); 1 or 2 (128-bit).  The host picks
//              the largest that divides lanes = M * CHANNELS (so every row and every band starts
//              on a pack); 1 on GPUs.
// Why: llvmpipe (Mesa 22.x) turns every SSBO access of non-uniform address into a loop over the
//   SIMD lanes with a branch per lane; one vec4 access shares that loop between 4 values, which
//   halves the cost of the scan passes there.  Pure data movement: the values, the additions
//   and their order are those of SAT_PACK 1.
//
//   pack_t      SAT_PACK values of value_t      ipack_t   SAT_PACK float32 image values
//   p_zero(), p_add(a, b) (value by value), p_get(p, k), p_set(p, k, v), i_get(f, k)
// Precision: p_add is v_add per value (float32: `precise`, one rounding each).

#if SAT_TYPE == 0
#if SAT_PACK == 4
#define pack_t vec4
#elif SAT_PACK == 2
#define pack_t vec2
#elif SAT_PACK == 1
#define pack_t float
#endif
#elif SAT_TYPE == 1
#if SAT_PACK == 4
#define pack_t u64vec4
#elif SAT_PACK == 2
#define pack_t u64vec2
#elif SAT_PACK == 1
#define pack_t uint64_t
#endif
#else
#if SAT_PACK == 2
#define pack_t u64vec4
#elif SAT_PACK == 1
#define pack_t u64vec2
#endif
#endif
#ifndef pack_t
#error "SAT_PACK must be 1, 2 or 4 (float32, uint64) or 1, 2 (128-bit)"
#endif

#if SAT_PACK == 4
#define ipack_t vec4
#elif SAT_PACK == 2
#define ipack_t vec2
#else
#define ipack_t float
#endif

#if SAT_PACK == 1
pack_t p_zero() { return v_zero(); }
pack_t p_add(pack_t a, pack_t b) { return v_add(a, b); }
value_t p_get(pack_t p, int k) { return p; }
void p_set(inout pack_t p, int k, value_t v) { p = v; }
float i_get(ipack_t f, int k) { return f; }
#elif SAT_TYPE == 2
pack_t p_zero() { return u64vec4(0ul); }
pack_t p_add(pack_t a, pack_t b) { return u64vec4(v_add(a.xy, b.xy), v_add(a.zw, b.zw)); }
value_t p_get(pack_t p, int k) { return k == 0 ? p.xy : p.zw; }
void p_set(inout pack_t p, int k, value_t v) {
    if (k == 0) p.xy = v; else p.zw = v;
}
float i_get(ipack_t f, int k) { return f[k]; }
#else
pack_t p_zero() { return pack_t(v_zero()); }
pack_t p_add(pack_t a, pack_t b) {
#if SAT_TYPE == 0
    precise pack_t s = a + b;
    return s;
#else
    return a + b;
#endif
}
value_t p_get(pack_t p, int k) { return p[k]; }
void p_set(inout pack_t p, int k, value_t v) { p[k] = v; }
float i_get(ipack_t f, int k) { return f[k]; }
#endif
