// satbake.native.sh: real spherical harmonics projection and evaluation (satbake.sh).
//
// The basis is satbake.sh's (real, orthonormal, no Condon-Shortley phase, index l^2 + l + m),
// evaluated by the same recurrences, in the same order, as the numba kernels it replaces. The
// basis is computed for kLanes points at once (one SIMD lane per point): every point's
// arithmetic is still its own sequence of IEEE operations, so each value is the same to the bit
// as a point-by-point evaluation; only independent points run side by side.
#include "common.hpp"

#include <cmath>
#include <stdexcept>
#include <vector>

namespace satbake {
namespace {

constexpr i64 kLanes = 8;  // points per basis evaluation, lane-interleaved ([n][kLanes])

i64 basis_size(int lmax) { return static_cast<i64>(lmax + 1) * (lmax + 1); }

// The constants of the basis recurrence up to lmax, each [lmax + 1][lmax + 1] indexed [l][m]:
// norm = K_lm (times sqrt 2 for m > 0); rec_a, rec_b = (2l - 1) / (l - m) and
// (l + m - 1) / (l - m), the factors of P_l^m = a z P_(l-1)^m - b P_(l-2)^m (m < l); and
// pmm [lmax + 1] = P_m^m / sin^m = (2m - 1)!!, each a running product.
struct BasisTables {
  explicit BasisTables(int lmax_)
      : lmax(lmax_), norm(side() * side(), 0.0), rec_a(side() * side(), 0.0),
        rec_b(side() * side(), 0.0), pmm(side(), 1.0) {
    const double pi = 3.141592653589793;
    for (int l = 0; l <= lmax; ++l) {
      for (int m = 0; m <= l; ++m) {
        double ratio = 1.0;  // (l - m)! / (l + m)!
        for (int k = l - m + 1; k < l + m + 1; ++k) ratio /= static_cast<double>(k);
        double& k_lm = norm[at(l, m)];
        k_lm = std::sqrt(static_cast<double>(2 * l + 1) / (4.0 * pi) * ratio);
        if (m > 0) k_lm *= std::sqrt(2.0);
      }
      for (int m = 0; m < l; ++m) {
        rec_a[at(l, m)] = static_cast<double>(2 * l - 1) / static_cast<double>(l - m);
        rec_b[at(l, m)] = static_cast<double>(l + m - 1) / static_cast<double>(l - m);
      }
    }
    for (int m = 1; m <= lmax; ++m) pmm[m] = pmm[m - 1] * static_cast<double>(2 * m - 1);
  }
  size_t side() const { return static_cast<size_t>(lmax + 1); }
  size_t at(int l, int m) const { return static_cast<size_t>(l) * side() + static_cast<size_t>(m); }

  int lmax;
  std::vector<double> norm, rec_a, rec_b, pmm;
};

// Directions [kLanes] per axis of the points [first, first + kLanes) of dirs [K, 3]; lanes past
// the last point repeat it (their results are computed and dropped).
struct LaneDirs {
  LaneDirs(const double* dirs, i64 count, i64 first) {
    for (i64 lane = 0; lane < kLanes; ++lane) {
      const double* d = dirs + 3 * std::min(first + lane, count - 1);
      x[lane] = d[0];
      y[lane] = d[1];
      z[lane] = d[2];
    }
  }
  double x[kLanes], y[kLanes], z[kLanes];
};

// One thread's working state of basis_at, [lmax + 1][kLanes] each: per m, cos / sin (m phi)
// sin^m(theta) and P_l^m, P_(l-1)^m (divided by sin^m) at the band l being evaluated.
struct BasisScratch {
  explicit BasisScratch(int lmax)
      : cm(size(lmax)), sm(size(lmax)), p(size(lmax)), p_prev(size(lmax)) {}
  static size_t size(int lmax) { return static_cast<size_t>((lmax + 1) * kLanes); }
  std::vector<double> cm, sm, p, p_prev;
};

// basis[(l^2 + l + m) * kLanes + lane] = Y_lm(point `lane`) for l <= lmax: cos / sin (m phi)
// sin^m(theta) by the angle-addition recurrence (c_m + i s_m = (x + i y)^m), P_l^m / sin^m by
// BasisTables' recurrence from P_m^m. Band by band: the orders m of one band are independent
// steps (one recurrence per m), so they overlap; every value is still computed by the
// operations of the order-by-order recurrence of satbake.sh, in the same order.
SATBAKE_HOT void basis_at(const LaneDirs& d, const BasisTables& tables, BasisScratch& scratch,
                          double* basis) {
  const int lmax = tables.lmax;
  double* cm = scratch.cm.data();
  double* sm = scratch.sm.data();
  double* p = scratch.p.data();
  double* p_prev = scratch.p_prev.data();
  for (i64 lane = 0; lane < kLanes; ++lane) {
    cm[lane] = 1.0;
    sm[lane] = 0.0;
  }
  for (int m = 1; m <= lmax; ++m) {
    const double* c0 = cm + (m - 1) * kLanes;
    const double* s0 = sm + (m - 1) * kLanes;
    double* c1 = cm + m * kLanes;
    double* s1 = sm + m * kLanes;
#pragma omp simd
    for (i64 lane = 0; lane < kLanes; ++lane) {
      c1[lane] = c0[lane] * d.x[lane] - s0[lane] * d.y[lane];
      s1[lane] = c0[lane] * d.y[lane] + s0[lane] * d.x[lane];
    }
  }
  for (int l = 0; l <= lmax; ++l) {
    for (int m = 0; m + 1 < l; ++m) {  // P_l^m = a z P_(l-1)^m - b P_(l-2)^m
      const double a = tables.rec_a[tables.at(l, m)], b = tables.rec_b[tables.at(l, m)];
      double* pm = p + m * kLanes;
      double* pm_prev = p_prev + m * kLanes;
#pragma omp simd
      for (i64 lane = 0; lane < kLanes; ++lane) {
        const double next = a * d.z[lane] * pm[lane] - b * pm_prev[lane];
        pm_prev[lane] = pm[lane];
        pm[lane] = next;
      }
    }
    if (l > 0) {  // P_(m+1)^m = (2m + 1) z P_m^m, m = l - 1
      const int m = l - 1;
      const double factor = static_cast<double>(2 * m + 1);
      double* pm = p + m * kLanes;
      double* pm_prev = p_prev + m * kLanes;
#pragma omp simd
      for (i64 lane = 0; lane < kLanes; ++lane) {
        pm_prev[lane] = pm[lane];
        pm[lane] = factor * d.z[lane] * tables.pmm[m];
      }
    }
    for (i64 lane = 0; lane < kLanes; ++lane) p[l * kLanes + lane] = tables.pmm[l];  // P_l^l
    const i64 base = static_cast<i64>(l) * l + l;
    const double k_l0 = tables.norm[tables.at(l, 0)];
    for (i64 lane = 0; lane < kLanes; ++lane) basis[base * kLanes + lane] = k_l0 * p[lane];
    for (int m = 1; m <= l; ++m) {
      const double k_lm = tables.norm[tables.at(l, m)];
      const double* pm = p + m * kLanes;
      const double* cos_m = cm + m * kLanes;
      const double* sin_m = sm + m * kLanes;
      double* cos_out = basis + (base + m) * kLanes;
      double* sin_out = basis + (base - m) * kLanes;
#pragma omp simd
      for (i64 lane = 0; lane < kLanes; ++lane) {
        cos_out[lane] = k_lm * cos_m[lane] * pm[lane];
        sin_out[lane] = k_lm * sin_m[lane] * pm[lane];
      }
    }
  }
}

// out [K, C] = sum_k by_channel[c, k] Y_k(dirs[q]) for dirs [K, 3] and by_channel [C, n]
// (coefficients transposed: each channel's dot product runs in index order k = 0..n-1), for
// the points of lane batches [begin, end).
SATBAKE_HOT void evaluate_batches(const CArray<double>& dirs, const CArray<double>& by_channel,
                                  const BasisTables& tables, Array<double>& out, i64 begin,
                                  i64 end) {
  const i64 count = static_cast<i64>(dirs.shape(0));
  const i64 channels = static_cast<i64>(by_channel.shape(0));
  const i64 size = basis_size(tables.lmax);
  const double* coeffs = by_channel.data();
  double* o = out.data();
  BasisScratch scratch(tables.lmax);
  std::vector<double> basis(static_cast<size_t>(size * kLanes));
  for (i64 batch = begin; batch < end; ++batch) {
    const i64 first = batch * kLanes;
    basis_at(LaneDirs(dirs.data(), count, first), tables, scratch, basis.data());
    const i64 valid = std::min(kLanes, count - first);
    for (i64 c = 0; c < channels; ++c) {
      const double* row = coeffs + c * size;
      double acc[kLanes] = {};
      for (i64 k = 0; k < size; ++k) {
        const double* v = basis.data() + k * kLanes;
#pragma omp simd
        for (i64 lane = 0; lane < kLanes; ++lane) acc[lane] += row[k] * v[lane];
      }
      for (i64 lane = 0; lane < valid; ++lane) o[(first + lane) * channels + c] = acc[lane];
    }
  }
}

void evaluate(CArray<double> dirs, CArray<double> by_channel, int lmax, Array<double> out) {
  const BasisTables tables(lmax);
  const i64 batches = (static_cast<i64>(dirs.shape(0)) + kLanes - 1) / kLanes;
  parallel_chunks(batches, [&](i64 begin, i64 end) {
    evaluate_batches(dirs, by_channel, tables, out, begin, end);
  });
}

// The lanes of a basis batch, point-major and in class order: sorted[lane * n + j] =
// basis[order[j] * kLanes + lane] (order null: index order).
void transpose_lanes(const double* basis, const i64* order, i64 size, double* sorted) {
  for (i64 j = 0; j < size; ++j) {
    const double* v = basis + (order ? order[j] : j) * kLanes;
    for (i64 lane = 0; lane < kLanes; ++lane) sorted[lane * size + j] = v[lane];
  }
}

// The points [b K / B, (b + 1) K / B) of block b of B (the projections' blocks).
struct Block {
  Block(i64 count, i64 blocks, i64 b) : begin(b * count / blocks), end((b + 1) * count / blocks) {}
  i64 begin, end;
};

// partial[b, j, c] = sums[c * n + j] for the block's sums [C][n] and partial [B, n, C].
void store_block(const std::vector<double>& sums, i64 size, i64 channels, i64 b,
                 Array<double>& partial) {
  double* block = partial.data() + b * size * channels;
  for (i64 j = 0; j < size; ++j) {
    for (i64 c = 0; c < channels; ++c) block[j * channels + c] = sums[c * size + j];
  }
}

// sum[j] += y[lane * n + j] x weight[lane] for j in [begin, end) and the lanes (points)
// 0..valid-1, one point after the other for every sum (the order of a point-by-point loop); a
// full batch adds its kLanes points in one pass over the sums.
inline void add_points(const double* y, i64 size, const double* weight, i64 valid, i64 begin,
                       i64 end, double* sum) {
  if (valid == kLanes) {
#pragma omp simd
    for (i64 j = begin; j < end; ++j) {
      double total = sum[j];
      for (i64 lane = 0; lane < kLanes; ++lane) total += y[lane * size + j] * weight[lane];
      sum[j] = total;
    }
    return;
  }
  for (i64 lane = 0; lane < valid; ++lane) {
#pragma omp simd
    for (i64 j = begin; j < end; ++j) sum[j] += y[lane * size + j] * weight[lane];
  }
}

// partial [B, n, C]: partial[b, k, c] = sum over block b's points q (in order) of
// Y_k(dirs[q]) values[q, c], for dirs [K, 3] and values [K, C] (the caller sums the blocks).
SATBAKE_HOT void project_block(const CArray<double>& dirs, const CArray<double>& values,
                               const BasisTables& tables, Array<double>& partial, i64 b) {
  const i64 count = static_cast<i64>(dirs.shape(0));
  const i64 channels = static_cast<i64>(values.shape(1));
  const i64 size = basis_size(tables.lmax);
  const double* v = values.data();
  BasisScratch scratch(tables.lmax);
  std::vector<double> basis(static_cast<size_t>(size * kLanes));
  std::vector<double> by_point(static_cast<size_t>(size * kLanes));
  std::vector<double> sums(static_cast<size_t>(channels * size), 0.0);  // [c][k]
  const Block block(count, static_cast<i64>(partial.shape(0)), b);
  for (i64 first = block.begin; first < block.end; first += kLanes) {
    basis_at(LaneDirs(dirs.data(), count, first), tables, scratch, basis.data());
    transpose_lanes(basis.data(), nullptr, size, by_point.data());
    const i64 valid = std::min(kLanes, block.end - first);
    for (i64 c = 0; c < channels; ++c) {
      double value[kLanes];
      for (i64 lane = 0; lane < valid; ++lane) value[lane] = v[(first + lane) * channels + c];
      add_points(by_point.data(), size, value, valid, 0, size, sums.data() + c * size);
    }
  }
  store_block(sums, size, channels, b, partial);
}

void project(CArray<double> dirs, CArray<double> values, int lmax, Array<double> partial) {
  const BasisTables tables(lmax);
  parallel_for(static_cast<i64>(partial.shape(0)),
               [&](i64 b) { project_block(dirs, values, tables, partial, b); });
}

// out [8, K, C]: out[p, q, c] = sum_lm coeffs[lm] Y_lm(reflection p of dirs[q]), from
// by_class [C', n] (coefficients in class order `order`, C' = C rounded up to a multiple of 3,
// zero rows) and class bounds starts [G + 1], signs [P, G]: one partial sum per class (its
// members in order, three channels per pass over the basis), then sum_g signs[p, g]
// partial[g, c] in class order; for the points of lane batches [begin, end).
SATBAKE_HOT void evaluate_reflected_batches(const CArray<double>& dirs,
                                            const CArray<double>& by_class,
                                            const CArray<i64>& order, const CArray<i64>& starts,
                                            const CArray<double>& signs, const BasisTables& tables,
                                            Array<double>& out, i64 begin, i64 end) {
  const i64 count = static_cast<i64>(dirs.shape(0));
  const i64 padded = static_cast<i64>(by_class.shape(0));
  const i64 size = basis_size(tables.lmax);
  const i64 groups = static_cast<i64>(starts.shape(0)) - 1;
  const i64 patterns = static_cast<i64>(signs.shape(0));
  const i64 channels = static_cast<i64>(out.shape(2));
  const double* coeffs = by_class.data();
  const i64* index = order.data();
  const i64* start = starts.data();
  const double* sign = signs.data();
  double* o = out.data();
  BasisScratch scratch(tables.lmax);
  std::vector<double> basis(static_cast<size_t>(size * kLanes));
  std::vector<double> partial(static_cast<size_t>(groups * padded * kLanes));  // [g][c][lane]
  for (i64 batch = begin; batch < end; ++batch) {
    const i64 first = batch * kLanes;
    basis_at(LaneDirs(dirs.data(), count, first), tables, scratch, basis.data());
    for (i64 c = 0; c < padded; c += 3) {
      const double* row0 = coeffs + c * size;
      const double* row1 = row0 + size;
      const double* row2 = row1 + size;
      for (i64 g = 0; g < groups; ++g) {
        double a0[kLanes] = {}, a1[kLanes] = {}, a2[kLanes] = {};
        for (i64 j = start[g]; j < start[g + 1]; ++j) {
          const double* v = basis.data() + index[j] * kLanes;
#pragma omp simd
          for (i64 lane = 0; lane < kLanes; ++lane) {
            a0[lane] += row0[j] * v[lane];
            a1[lane] += row1[j] * v[lane];
            a2[lane] += row2[j] * v[lane];
          }
        }
        double* part = partial.data() + (g * padded + c) * kLanes;
        for (i64 lane = 0; lane < kLanes; ++lane) {
          part[lane] = a0[lane];
          part[kLanes + lane] = a1[lane];
          part[2 * kLanes + lane] = a2[lane];
        }
      }
    }
    const i64 valid = std::min(kLanes, count - first);
    for (i64 p = 0; p < patterns; ++p) {
      for (i64 c = 0; c < channels; ++c) {
        double value[kLanes] = {};
        for (i64 g = 0; g < groups; ++g) {
          const double s = sign[p * groups + g];
          const double* part = partial.data() + (g * padded + c) * kLanes;
#pragma omp simd
          for (i64 lane = 0; lane < kLanes; ++lane) value[lane] += s * part[lane];
        }
        for (i64 lane = 0; lane < valid; ++lane) {
          o[(p * count + first + lane) * channels + c] = value[lane];
        }
      }
    }
  }
}

void evaluate_reflected(CArray<double> dirs, CArray<double> by_class, CArray<i64> order,
                        CArray<i64> starts, CArray<double> signs, int lmax, Array<double> out) {
  if (by_class.shape(0) % 3 != 0 || by_class.shape(0) < out.shape(2)) {
    throw std::invalid_argument("by_class needs the channels padded to a multiple of 3");
  }
  const BasisTables tables(lmax);
  const i64 batches = (static_cast<i64>(dirs.shape(0)) + kLanes - 1) / kLanes;
  parallel_chunks(batches, [&](i64 begin, i64 end) {
    evaluate_reflected_batches(dirs, by_class, order, starts, signs, tables, out, begin, end);
  });
}

// partial [B, n, C] (class order): partial[b, j, c] = sum over block b's points q (in order) of
// Y_order[j](dirs[q]) x signed[g, c], where j is in class g and signed[g, c] =
// sum_p signs[p, g] values[p, q, c] (values [P, K, C]: the P reflections' values at point q).
// The caller sums the blocks and puts the coefficients back in index order.
SATBAKE_HOT void project_reflected_block(const CArray<double>& dirs, const CArray<double>& values,
                                         const CArray<i64>& order, const CArray<i64>& starts,
                                         const CArray<double>& signs, const BasisTables& tables,
                                         Array<double>& partial, i64 b) {
  const i64 count = static_cast<i64>(dirs.shape(0));
  const i64 channels = static_cast<i64>(values.shape(2));
  const i64 size = basis_size(tables.lmax);
  const i64 groups = static_cast<i64>(starts.shape(0)) - 1;
  const i64 patterns = static_cast<i64>(signs.shape(0));
  const double* v = values.data();
  const i64* start = starts.data();
  const double* sign = signs.data();
  BasisScratch scratch(tables.lmax);
  std::vector<double> basis(static_cast<size_t>(size * kLanes));
  std::vector<double> by_point(static_cast<size_t>(size * kLanes));  // class order
  std::vector<double> sums(static_cast<size_t>(channels * size), 0.0);  // [c][j]
  const Block block(count, static_cast<i64>(partial.shape(0)), b);
  for (i64 first = block.begin; first < block.end; first += kLanes) {
    basis_at(LaneDirs(dirs.data(), count, first), tables, scratch, basis.data());
    transpose_lanes(basis.data(), order.data(), size, by_point.data());
    const i64 valid = std::min(kLanes, block.end - first);
    for (i64 g = 0; g < groups; ++g) {
      for (i64 c = 0; c < channels; ++c) {
        double signed_value[kLanes];
        for (i64 lane = 0; lane < valid; ++lane) {
          const i64 q = first + lane;
          double total = 0.0;
          for (i64 p = 0; p < patterns; ++p) {
            total += sign[p * groups + g] * v[(p * count + q) * channels + c];
          }
          signed_value[lane] = total;
        }
        add_points(by_point.data(), size, signed_value, valid, start[g], start[g + 1],
                   sums.data() + c * size);
      }
    }
  }
  store_block(sums, size, channels, b, partial);
}

void project_reflected(CArray<double> dirs, CArray<double> values, CArray<i64> order,
                       CArray<i64> starts, CArray<double> signs, int lmax,
                       Array<double> partial) {
  const BasisTables tables(lmax);
  parallel_for(static_cast<i64>(partial.shape(0)), [&](i64 b) {
    project_reflected_block(dirs, values, order, starts, signs, tables, partial, b);
  });
}

}  // namespace
}  // namespace satbake

NB_MODULE(sh, m) {
  using namespace satbake;
  m.doc() = "Real spherical harmonics projection and evaluation (satbake.sh).";
  bind_threads(m);
  const auto release = nb::call_guard<nb::gil_scoped_release>();
  m.def("evaluate", &evaluate, nb::arg("dirs"), nb::arg("by_channel"), nb::arg("lmax"),
        nb::arg("out").noconvert(), release,
        "out [K, C] = sum_k by_channel[c, k] Y_k(dirs[q]); dirs [K, 3], by_channel [C, n].");
  m.def("project", &project, nb::arg("dirs"), nb::arg("values"), nb::arg("lmax"),
        nb::arg("partial").noconvert(), release,
        "partial [B, n, C] = per block of points, sum Y_k(dirs[q]) values[q, c].");
  m.def("evaluate_reflected", &evaluate_reflected, nb::arg("dirs"), nb::arg("by_class"),
        nb::arg("order"), nb::arg("starts"), nb::arg("signs"), nb::arg("lmax"),
        nb::arg("out").noconvert(), release,
        "out [8, K, C]: the SH of by_class [C', n] (class order) at the 8 reflections of dirs.");
  m.def("project_reflected", &project_reflected, nb::arg("dirs"), nb::arg("values"),
        nb::arg("order"), nb::arg("starts"), nb::arg("signs"), nb::arg("lmax"),
        nb::arg("partial").noconvert(), release,
        "partial [B, n, C] (class order) = per block, sum Y_order[j](d) x the class-signed sum "
        "of the reflections' values [8, K, C].");
}
