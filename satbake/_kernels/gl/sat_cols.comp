// sat_cols.comp: inclusive prefix sum down every column (y) of a summed-area table, in place,
// one band of rows at a time.  Host: satbake/backends/gl.py (GLBackend, "scan").
//
// A "lane" here is one pack of SAT_PACK adjacent (column, channel) values (include/sat_pack.glsl;
// one value on GPUs): lanes = M * CHANNELS / SAT_PACK, adjacent in memory.  Each
// invocation owns COL_LANES lanes strided by COL_THREADS (lane = group * COL_THREADS *
// COL_LANES + i * COL_THREADS + local id), so at every step the invocations of a group touch
// consecutive addresses (coalesced on GPUs; whole SIMD vectors on llvmpipe).  The band's rows are split into
// chunks of u_chunk_rows rows; COLS_PASS selects one of three passes (reduce-then-scan):
//   1 reduce: partial[chunk][lane] = sum of the chunk's rows               (skipped if 1 chunk)
//   2 carry:  partial[chunk][lane] = carry_in[lane] + sum of earlier chunks (exclusive scan)
//   3 scan:   table[r][lane] = partial[chunk][lane] + rows of the chunk up to r;
//             the band's last chunk also writes carry_out[lane] (the band's last row), which is
//             the next band's carry_in.  With one chunk per band the host binds carry_in as
//             `partial`, so pass 3 alone is a 1R1W column scan.
//
// Bindings (std430 SSBOs):
//   1  pack_t table[]       this band, [rows, lanes] (read-write; pass 1 and 3)
//   2  pack_t partial[]     [chunks, lanes]          (pass 1 writes, 2 read-write, 3 reads)
//   3  pack_t carry_in[]    [lanes]                  (pass 2 reads; zero for the first band)
//   4  pack_t carry_out[]   [lanes]                  (pass 3 writes)
// Uniforms: u_lanes (packs per row), u_rows (rows in this band), u_chunk_rows, u_chunks,
//   u_table_base (offset of the band inside the bound range, in packs).
// Defines: SAT_TYPE, CHANNELS (sat_value.glsl), SAT_PACK (sat_pack.glsl), COL_THREADS (work-group
//   size), COL_LANES (packs per invocation: 1 on GPUs, see satbake/backends/gl.py for llvmpipe),
//   COLS_PASS.
//
// Dispatch geometry: passes 1 and 3: (ceil(lanes / (COL_THREADS * COL_LANES)), chunks, 1), one
//   invocation per (COL_LANES lanes, chunk) walking its chunk's rows serially; pass 2:
//   (ceil(lanes / (COL_THREADS * COL_LANES)), 1, 1).
//
// Precision: as sat_rows.comp; the float32 association depends on the chunking, not on SAT_PACK.

#version 430
#if SAT_TYPE != 0
#extension GL_ARB_gpu_shader_int64 : require
#endif

#include "sat_value.glsl"
#include "sat_pack.glsl"

layout(local_size_x = COL_THREADS) in;

layout(std430, binding = 1) restrict buffer Table { pack_t table[]; };
layout(std430, binding = 2) restrict buffer Partial { pack_t partial[]; };
layout(std430, binding = 3) readonly restrict buffer CarryIn { pack_t carry_in[]; };
layout(std430, binding = 4) writeonly restrict buffer CarryOut { pack_t carry_out[]; };

uniform uint u_lanes;
uniform uint u_rows;
uniform uint u_chunk_rows;
uniform uint u_chunks;
uniform uint u_table_base;

void main() {
    const uint first = gl_WorkGroupID.x * COL_THREADS * COL_LANES + gl_LocalInvocationID.x;
#if COLS_PASS == 2
    for (uint i = 0u; i < COL_LANES; ++i) {
        const uint lane = first + i * COL_THREADS;
        if (lane >= u_lanes) break;
        pack_t run = carry_in[lane];
        for (uint j = 0u; j < u_chunks; ++j) {
            const pack_t sum = partial[j * u_lanes + lane];
            partial[j * u_lanes + lane] = run;
            run = p_add(run, sum);
        }
    }
#else
    const uint chunk = gl_WorkGroupID.y;
    const uint r0 = chunk * u_chunk_rows;
    const uint r1 = min(r0 + u_chunk_rows, u_rows);
    pack_t run[COL_LANES];
#if COLS_PASS == 1
    for (uint i = 0u; i < COL_LANES; ++i) run[i] = p_zero();
#elif COLS_PASS == 3
    for (uint i = 0u; i < COL_LANES; ++i) {
        const uint lane = min(first + i * COL_THREADS, u_lanes - 1u);
        run[i] = partial[chunk * u_lanes + lane];
    }
#else
#error "COLS_PASS must be 1 (reduce), 2 (carry) or 3 (scan)"
#endif
    for (uint r = r0; r < r1; ++r) {
        for (uint i = 0u; i < COL_LANES; ++i) {
            const uint lane = first + i * COL_THREADS;
            if (lane < u_lanes) {
                const uint at = u_table_base + r * u_lanes + lane;
                run[i] = p_add(run[i], table[at]);
#if COLS_PASS == 3
                table[at] = run[i];
#endif
            }
        }
    }
    for (uint i = 0u; i < COL_LANES; ++i) {
        const uint lane = first + i * COL_THREADS;
        if (lane < u_lanes) {
#if COLS_PASS == 1
            partial[chunk * u_lanes + lane] = run[i];
#else
            if (r1 == u_rows) carry_out[lane] = run[i];
#endif
        }
    }
#endif
}
