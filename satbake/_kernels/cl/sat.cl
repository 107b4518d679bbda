// sat.cl: summed-area table build, the OpenCL twin of gl/sat_rows.comp + gl/sat_cols.comp.
// Host: satbake/backends/cl.py (CLBackend).  Order n = n x (sat_rows, then the column passes),
// in place in one buffer; the first sat_rows of a build converts the float32 image.
//
// Defines: SAT_TYPE, CHANNELS (sat_value.h); ROW_MODE, ROW_THREADS, ROW_ITEMS; COL_THREADS,
//   COL_LANES (see the kernels).  Work-group sizes are fixed here (reqd_work_group_size).
//
// Buffers: image  float [M, M, CHANNELS] (the face)     table  value_t [M, M, CHANNELS]
//          partial value_t [chunks, lanes]                params_f float[8], params_q long[4]
// A "lane" is one (column, channel) pair: lanes = M * CHANNELS, adjacent in memory.
//
// Kernels and dispatch geometry (global sizes; local sizes as in reqd_work_group_size):
//   sat_rows         ROW_MODE 0 (GPUs): one work group per row, global (M * ROW_THREADS): tiles
//                    of ROW_THREADS * ROW_ITEMS texels, each work item scans ROW_ITEMS texels
//                    in registers, totals are scanned in local memory (Kogge-Stone) and the row
//                    total carries from tile to tile.  ROW_MODE 1 (CPU devices): one work item
//                    per row, serial, global (round_up(M, ROW_THREADS)).  1R1W either way.
//   sat_cols_reduce  global (round_up(ceil(lanes / COL_LANES), COL_THREADS), chunks):
//                    partial[chunk][lane] = sum of the chunk's rows.
//   sat_cols_carry   global (round_up(ceil(lanes / COL_LANES), COL_THREADS)): exclusive scan of
//                    partial over chunks.
//   sat_cols_scan    as reduce: each (lane, chunk) starts from partial (zero with one chunk) and
//                    scans its rows in place.  With one chunk this alone is a 1R1W column scan.
//   Work item w of a column group owns lanes group * COL_THREADS * COL_LANES + i * COL_THREADS
//   + w (i < COL_LANES), so neighbouring work items touch neighbouring addresses.
//
// Precision: see sat_value.h.  float32 association differs from numpy's sequential cumsum
//   (within gamma_k * sum|terms|); integer tables are bit-identical to satbake.sat.

#include "sat_value.h"

inline value_t load_texel(__global const float* image, __global value_t* table, int from_image,
                          size_t at, int c, __constant float* params_f,
                          __constant long* params_q) {
    return from_image ? v_from_texel(image[at], c, params_f, params_q) : table[at];
}

__kernel __attribute__((reqd_work_group_size(ROW_THREADS, 1, 1)))
void sat_rows(__global const float* image, __global value_t* table, const uint size,
              const int from_image, __constant float* params_f, __constant long* params_q) {
#if ROW_MODE == 1
    const size_t row = get_global_id(0);
    if (row >= size) return;
    value_t run[CHANNELS];
    for (int c = 0; c < CHANNELS; ++c) run[c] = v_zero();
    const size_t base = row * size * CHANNELS;
    for (uint x = 0; x < size; ++x) {
        for (int c = 0; c < CHANNELS; ++c) {
            const size_t at = base + (size_t)x * CHANNELS + c;
            run[c] = v_add(run[c], load_texel(image, table, from_image, at, c, params_f, params_q));
            table[at] = run[c];
        }
    }
#elif ROW_MODE == 0
    __local value_t s_total[CHANNELS][ROW_THREADS];
    const uint t = get_local_id(0);
    const size_t base = get_group_id(0) * (size_t)size * CHANNELS;
    value_t carry[CHANNELS];
    for (int c = 0; c < CHANNELS; ++c) carry[c] = v_zero();
    for (uint x0 = 0; x0 < size; x0 += ROW_THREADS * ROW_ITEMS) {
        const uint xt = x0 + t * ROW_ITEMS;
        value_t v[ROW_ITEMS][CHANNELS];
        value_t run[CHANNELS];
        for (int c = 0; c < CHANNELS; ++c) run[c] = v_zero();
        for (uint i = 0; i < ROW_ITEMS; ++i) {
            const bool inside = xt + i < size;
            for (int c = 0; c < CHANNELS; ++c) {
                if (inside) {
                    const size_t at = base + (size_t)(xt + i) * CHANNELS + c;
                    run[c] = v_add(run[c],
                                   load_texel(image, table, from_image, at, c, params_f, params_q));
                }
                v[i][c] = run[c];
            }
        }
        for (int c = 0; c < CHANNELS; ++c) s_total[c][t] = run[c];
        barrier(CLK_LOCAL_MEM_FENCE);
        for (uint d = 1; d < ROW_THREADS; d <<= 1) {
            value_t add[CHANNELS];
            for (int c = 0; c < CHANNELS; ++c) add[c] = t >= d ? s_total[c][t - d] : v_zero();
            barrier(CLK_LOCAL_MEM_FENCE);
            for (int c = 0; c < CHANNELS; ++c) s_total[c][t] = v_add(s_total[c][t], add[c]);
            barrier(CLK_LOCAL_MEM_FENCE);
        }
        value_t prefix[CHANNELS];
        for (int c = 0; c < CHANNELS; ++c) {
            prefix[c] = t > 0 ? v_add(carry[c], s_total[c][t - 1]) : carry[c];
        }
        for (uint i = 0; i < ROW_ITEMS; ++i) {
            if (xt + i < size) {
                for (int c = 0; c < CHANNELS; ++c) {
                    table[base + (size_t)(xt + i) * CHANNELS + c] = v_add(prefix[c], v[i][c]);
                }
            }
        }
        for (int c = 0; c < CHANNELS; ++c) carry[c] = v_add(carry[c], s_total[c][ROW_THREADS - 1]);
        barrier(CLK_LOCAL_MEM_FENCE);
    }
#else
#error "ROW_MODE must be 0 (work-group scan) or 1 (serial rows)"
#endif
}

inline size_t first_lane(void) {
    return get_group_id(0) * (size_t)COL_THREADS * COL_LANES + get_local_id(0);
}

__kernel __attribute__((reqd_work_group_size(COL_THREADS, 1, 1)))
void sat_cols_reduce(__global const value_t* table, __global value_t* partial, const uint lanes,
                     const uint rows, const uint chunk_rows) {
    const size_t first = first_lane();
    const uint chunk = get_global_id(1);
    const uint r0 = chunk * chunk_rows;
    const uint r1 = min(r0 + chunk_rows, rows);
    value_t run[COL_LANES];
    for (uint i = 0; i < COL_LANES; ++i) run[i] = v_zero();
    for (uint r = r0; r < r1; ++r) {
        for (uint i = 0; i < COL_LANES; ++i) {
            const size_t lane = first + i * COL_THREADS;
            if (lane < lanes) run[i] = v_add(run[i], table[(size_t)r * lanes + lane]);
        }
    }
    for (uint i = 0; i < COL_LANES; ++i) {
        const size_t lane = first + i * COL_THREADS;
        if (lane < lanes) partial[(size_t)chunk * lanes + lane] = run[i];
    }
}

__kernel __attribute__((reqd_work_group_size(COL_THREADS, 1, 1)))
void sat_cols_carry(__global value_t* partial, const uint lanes, const uint chunks) {
    const size_t first = first_lane();
    for (uint i = 0; i < COL_LANES; ++i) {
        const size_t lane = first + i * COL_THREADS;
        if (lane >= lanes) break;
        value_t run = v_zero();
        for (uint j = 0; j < chunks; ++j) {
            const value_t sum = partial[(size_t)j * lanes + lane];
            partial[(size_t)j * lanes + lane] = run;
            run = v_add(run, sum);
        }
    }
}

__kernel __attribute__((reqd_work_group_size(COL_THREADS, 1, 1)))
void sat_cols_scan(__global value_t* table, __global const value_t* partial, const uint lanes,
                   const uint rows, const uint chunk_rows, const uint chunks) {
    const size_t first = first_lane();
    const uint chunk = get_global_id(1);
    const uint r0 = chunk * chunk_rows;
    const uint r1 = min(r0 + chunk_rows, rows);
    value_t run[COL_LANES];
    for (uint i = 0; i < COL_LANES; ++i) {
        const size_t lane = min(first + i * COL_THREADS, (size_t)lanes - 1);
        run[i] = chunks > 1 ? partial[(size_t)chunk * lanes + lane] : v_zero();
    }
    for (uint r = r0; r < r1; ++r) {
        for (uint i = 0; i < COL_LANES; ++i) {
            const size_t lane = first + i * COL_THREADS;
            if (lane < lanes) {
                const size_t at = (size_t)r * lanes + lane;
                run[i] = v_add(run[i], table[at]);
                table[at] = run[i];
            }
        }
    }
}
