// sat_rows.comp: inclusive prefix sum along every row (x) of a band of a summed-area table,
// all channels at once; the first pass of an order also converts the float32 image
// (offset or quantise, include/sat_value.glsl).  Host: satbake/backends/gl.py (GLBackend, "scan").
//
// Bindings (std430 SSBOs, each bound as the byte range of one band of rows):
//   0  ipack_t image[]  input face [rows, M, CHANNELS] float32    (only with SAT_FROM_IMAGE)
//   1  pack_t table[]   table      [rows, M, CHANNELS] value_t   (read-write, in place)
//   (SAT_PACK values per element, include/sat_pack.glsl.)
// Uniforms: u_size = M (texels per row), u_rows = rows in the band; u_image_base /
//   u_table_base = offset of the band's first texel inside the bound range, in packs (ranges
//   start at an aligned byte offset).
// Defines: SAT_TYPE, CHANNELS (sat_value.glsl), SAT_PACK (sat_pack.glsl; 1 for ROW_MODE 0),
//   ROW_MODE, ROW_THREADS (work-group size), ROW_ITEMS (ROW_MODE 0 only), ROW_GROUP (ROW_MODE 1:
//   lcm(CHANNELS, SAT_PACK), the values loaded per step; it divides M * CHANNELS),
//   SAT_FROM_IMAGE (read binding 0 instead of 1).
//
// Dispatch geometry:
//   ROW_MODE 0 (GPUs): one work group of ROW_THREADS invocations per row, (rows, 1, 1).  The
//     group walks its row in tiles of ROW_THREADS * ROW_ITEMS texels: each invocation scans its
//     ROW_ITEMS consecutive texels in registers, the per-invocation totals are scanned in shared
//     memory (Kogge-Stone, log2(ROW_THREADS) steps) and the row total carries from tile to tile.
//   ROW_MODE 1 (software renderers, e.g. llvmpipe, where barriers are expensive): one
//     invocation per row scanning it serially, (ceil(rows / ROW_THREADS), 1, 1); each step
//     loads ROW_GROUP / SAT_PACK packs (whole texels), adds their values one by one in memory
//     order and stores the packs back.
//   Either way one read and one write of the row (1R1W).
//
// Precision: float32 sums are a different association than numpy's sequential cumsum in
//   ROW_MODE 0 (bounded by gamma_k * sum|terms| all the same); ROW_MODE 1 is the sequential
//   cumsum, for any SAT_PACK; integer sums are exact modulo 2^64 / 2^128 in any order.

#version 430
#if SAT_TYPE != 0
#extension GL_ARB_gpu_shader_int64 : require
#endif

#include "sat_value.glsl"
#include "sat_pack.glsl"

layout(local_size_x = ROW_THREADS) in;

#ifdef SAT_FROM_IMAGE
layout(std430, binding = 0) readonly restrict buffer Image { ipack_t image[]; };
#endif
layout(std430, binding = 1) restrict buffer Table { pack_t table[]; };

uniform uint u_size;
uniform uint u_rows;
uniform uint u_image_base;
uniform uint u_table_base;

#if ROW_MODE == 0
shared value_t s_total[CHANNELS][ROW_THREADS];
#endif

#if ROW_MODE == 1
#define ROW_PACKS (ROW_GROUP / SAT_PACK)
void main() {
    const uint row = gl_GlobalInvocationID.x;
    if (row >= u_rows) return;
    value_t run[CHANNELS];
    for (int c = 0; c < CHANNELS; ++c) run[c] = v_zero();
    const uint packs = u_size * CHANNELS / SAT_PACK;
    const uint first = row * packs;
    for (uint p0 = 0u; p0 < packs; p0 += ROW_PACKS) {
        pack_t v[ROW_PACKS];
#ifdef SAT_FROM_IMAGE
        ipack_t f[ROW_PACKS];
        for (int k = 0; k < ROW_PACKS; ++k) f[k] = image[u_image_base + first + p0 + k];
        for (int k = 0; k < ROW_PACKS; ++k) v[k] = p_zero();
#else
        for (int k = 0; k < ROW_PACKS; ++k) v[k] = table[u_table_base + first + p0 + k];
#endif
        for (int j = 0; j < ROW_GROUP; ++j) {
            const int c = j % CHANNELS;
#ifdef SAT_FROM_IMAGE
            const value_t x = v_from_texel(i_get(f[j / SAT_PACK], j % SAT_PACK), c);
#else
            const value_t x = p_get(v[j / SAT_PACK], j % SAT_PACK);
#endif
            run[c] = v_add(run[c], x);
            p_set(v[j / SAT_PACK], j % SAT_PACK, run[c]);
        }
        for (int k = 0; k < ROW_PACKS; ++k) table[u_table_base + first + p0 + k] = v[k];
    }
}
#elif ROW_MODE == 0
#if SAT_PACK != 1
#error "ROW_MODE 0 reads single values: SAT_PACK must be 1"
#endif
value_t load(uint texel, int c) {
#ifdef SAT_FROM_IMAGE
    return v_from_texel(image[u_image_base + texel * CHANNELS + c], c);
#else
    return table[u_table_base + texel * CHANNELS + c];
#endif
}

void store(uint texel, int c, value_t value) {
    table[u_table_base + texel * CHANNELS + c] = value;
}

void main() {
    const uint t = gl_LocalInvocationID.x;
    const uint row_texel = gl_WorkGroupID.x * u_size;
    value_t carry[CHANNELS];
    for (int c = 0; c < CHANNELS; ++c) carry[c] = v_zero();

    for (uint x0 = 0u; x0 < u_size; x0 += ROW_THREADS * ROW_ITEMS) {
        const uint xt = x0 + t * ROW_ITEMS;
        value_t v[ROW_ITEMS][CHANNELS];
        value_t run[CHANNELS];
        for (int c = 0; c < CHANNELS; ++c) run[c] = v_zero();
        for (uint i = 0u; i < ROW_ITEMS; ++i) {
            const bool inside = xt + i < u_size;
            for (int c = 0; c < CHANNELS; ++c) {
                if (inside) run[c] = v_add(run[c], load(row_texel + xt + i, c));
                v[i][c] = run[c];
            }
        }
        for (int c = 0; c < CHANNELS; ++c) s_total[c][t] = run[c];
        barrier();
        for (uint d = 1u; d < ROW_THREADS; d <<= 1) {
            value_t add[CHANNELS];
            for (int c = 0; c < CHANNELS; ++c) add[c] = t >= d ? s_total[c][t - d] : v_zero();
            barrier();
            for (int c = 0; c < CHANNELS; ++c) s_total[c][t] = v_add(s_total[c][t], add[c]);
            barrier();
        }
        value_t prefix[CHANNELS];
        for (int c = 0; c < CHANNELS; ++c) {
            prefix[c] = t > 0u ? v_add(carry[c], s_total[c][t - 1u]) : carry[c];
        }
        for (uint i = 0u; i < ROW_ITEMS; ++i) {
            if (xt + i < u_size) {
                for (int c = 0; c < CHANNELS; ++c) store(row_texel + xt + i, c, v_add(prefix[c], v[i][c]));
            }
        }
        for (int c = 0; c < CHANNELS; ++c) carry[c] = v_add(carry[c], s_total[c][ROW_THREADS - 1u]);
        barrier();
    }
}
#else
#error "ROW_MODE must be 0 (work-group scan) or 1 (serial rows)"
#endif
