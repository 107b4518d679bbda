// sat_read.glsl: wide integer arithmetic for reading satbake's `wrap` summed-area tables at
// runtime (docs/encodings.md), portable to HLSL and MSL through SPIR-V: 32-bit words only, carries
// by comparison (no uint64_t, no uaddCarry / umulExtended, which spirv-cross cannot express in
// HLSL).  Included by gl/runtime/satbake_ibl.glsl.
//
// A 128-bit two's-complement integer is a uvec4, x the least significant word.  A table entry of
// a 64-bit table is zero-extended (its .zw = 0); sums are taken modulo 2^128, and a 64-bit
// table's combination is reduced to its low 64 bits and sign-extended (sb_sext64): reduction
// modulo 2^bits commutes with the sums, so the signed result is exact whenever it fits (the bake
// sizes the quantisation step for that).  Exact: no rounding anywhere before sb_to_float.

uint sb_addc(uint a, uint b, inout uint carry) {
    uint t = a + b;
    uint c = t < a ? 1u : 0u;
    uint u = t + carry;
    c += u < t ? 1u : 0u;
    carry = c;
    return u;
}

uvec4 sb_add128(uvec4 a, uvec4 b) {
    uint carry = 0u;
    uvec4 r;
    r.x = sb_addc(a.x, b.x, carry);
    r.y = sb_addc(a.y, b.y, carry);
    r.z = sb_addc(a.z, b.z, carry);
    r.w = sb_addc(a.w, b.w, carry);
    return r;
}

uvec4 sb_neg128(uvec4 a) {
    return sb_add128(~a, uvec4(1u, 0u, 0u, 0u));
}

uvec4 sb_sub128(uvec4 a, uvec4 b) {
    return sb_add128(a, sb_neg128(b));
}

// Sign-extend a 64-bit two's-complement value (lo, hi) to 128 bits.
uvec4 sb_sext64(uvec2 v) {
    uint fill = (v.y >> 31) != 0u ? 0xFFFFFFFFu : 0u;
    return uvec4(v, fill, fill);
}

// Full 32 x 32 -> 64-bit product (lo, hi) from 16-bit halves.
uvec2 sb_mul32(uint a, uint b) {
    uint a0 = a & 0xFFFFu, a1 = a >> 16;
    uint b0 = b & 0xFFFFu, b1 = b >> 16;
    uint p00 = a0 * b0, p01 = a0 * b1, p10 = a1 * b0, p11 = a1 * b1;
    uint mid = (p00 >> 16) + (p01 & 0xFFFFu) + (p10 & 0xFFFFu);  // < 3 * 2^16
    uint lo = (p00 & 0xFFFFu) | (mid << 16);
    uint hi = p11 + (p01 >> 16) + (p10 >> 16) + (mid >> 16);
    return uvec2(lo, hi);
}

// a * m modulo 2^128 for a 32-bit unsigned m.
uvec4 sb_mul128_small(uvec4 a, uint m) {
    uvec2 p0 = sb_mul32(a.x, m), p1 = sb_mul32(a.y, m), p2 = sb_mul32(a.z, m);
    uvec4 r = uvec4(p0, p2.x, p2.y + a.w * m);
    return sb_add128(r, uvec4(0u, p1, 0u));
}

// Signed 64-bit m (lo, hi) times unsigned 64-bit w (lo, hi), exact in 128 bits.
uvec4 sb_mul_s64_u64(uvec2 m, uvec2 w) {
    bool negative = (m.y >> 31) != 0u;
    if (negative) {
        uint carry = 0u;
        uint lo = sb_addc(~m.x, 1u, carry);
        m = uvec2(lo, ~m.y + carry);
    }
    uvec2 p00 = sb_mul32(m.x, w.x), p01 = sb_mul32(m.x, w.y);
    uvec2 p10 = sb_mul32(m.y, w.x), p11 = sb_mul32(m.y, w.y);
    uvec4 r = sb_add128(uvec4(p00, p11), uvec4(0u, p01, 0u));
    r = sb_add128(r, uvec4(0u, p10, 0u));
    return negative ? sb_neg128(r) : r;
}

// A signed 128-bit integer as float32: magnitude by Horner over the words (relative error
// <= 7 ulp: 4 conversions and 3 additions of non-negative terms; the scalings by 2^32 are exact).
float sb_to_float(uvec4 v) {
    bool negative = (v.w >> 31) != 0u;
    if (negative) v = sb_neg128(v);
    float f = ((float(v.w) * 4294967296.0 + float(v.z)) * 4294967296.0 + float(v.y)) * 4294967296.0
              + float(v.x);
    return negative ? -f : f;
}
