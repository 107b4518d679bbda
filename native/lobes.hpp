// The lobe weights of satbake.groundtruth (KIND_* there, Lobe.kind_code in satbake.lobes) and
// the query lanes their point sums run in; shared by the groundtruth and diffuse stages (one
// definition of every lobe's function).
//
// Query lanes: a point sum sum_k w(q . d_k) x_k that skips the points behind the lobe runs for
// kQueryLanes queries side by side, one per SIMD lane (GCC / Clang vector extensions). Each lane
// is the sequential sum of its own query in point order, a skipped point selecting the old sum
// (`skip ? sum : sum + w x`), so every lane is bit-identical to the one-query loop.
#pragma once

#include "common.hpp"

#include <algorithm>
#include <cmath>
#include <type_traits>

namespace satbake {

// Lobe kinds (satbake.groundtruth.KIND_*): weights per unit solid angle, unnormalised.
enum LobeKind : i64 {
  kLobeGgx = 0,     // D_GGX(h; alpha) max(c, 0) with n.h = sqrt((1 + c) / 2)   (param = alpha)
  kLobePhong = 1,   // max(c, 0)^n                                              (param = n)
  kLobeCosine = 2,  // max(c, 0): irradiance (numerator only)
};

// The GGX weight for c > 0 (a2 = alpha^2): c / (0.5 (1 + c) (a2 - 1) + 1)^2.
template <class Real>
inline Real ggx_weight(double a2, Real c) {
  const Real den = 0.5 * (1.0 + c) * (a2 - 1.0) + 1.0;
  return c / (den * den);
}

// Unnormalised lobe weight per unit solid angle at cos(angle to the lobe axis) c; any kind
// other than GGX and Phong is the cosine.
inline double lobe_weight(i64 kind, double param, double c) {
  if (c <= 0.0) return 0.0;
  if (kind == kLobeGgx) return ggx_weight(param * param, c);
  if (kind == kLobePhong) return std::pow(c, param);
  return c;
}

// SIMD width: 4 doubles where the build has AVX (x86-64-v3), else 2 (SSE2, NEON). No result
// depends on it.
#if defined(__AVX__)
constexpr int kQueryLanes = 4;
#else
constexpr int kQueryLanes = 2;
#endif
using Lanes = double __attribute__((vector_size(kQueryLanes * sizeof(double))));
using LaneMask = i64 __attribute__((vector_size(kQueryLanes * sizeof(i64))));

// Lanes of kQueryLanes queries from queries [Q, 3] starting at `first`: x, y, z; the lanes past
// `end` repeat the last query (their sums are not written).
struct QueryLanes {
  Lanes x, y, z;
  QueryLanes(const double* queries, i64 first, i64 end) {
    for (int lane = 0; lane < kQueryLanes; ++lane) {
      const i64 q = std::min(first + lane, end - 1);
      x[lane] = queries[3 * q];
      y[lane] = queries[3 * q + 1];
      z[lane] = queries[3 * q + 2];
    }
  }
  // q . d per lane, in the scalar order (x dx + y dy) + z dz.
  Lanes dot(const double* d) const { return x * d[0] + y * d[1] + z * d[2]; }
};

// lobe_weight of kind Kind per lane at c, for the lanes that are not skipped (c > 0 or NaN);
// the skipped lanes hold values the caller does not use.
template <i64 Kind>
inline Lanes lobe_weight_lanes(double param, double a2, Lanes c, LaneMask skip) {
  if constexpr (Kind == kLobeGgx) {
    return ggx_weight(a2, c);
  } else if constexpr (Kind == kLobePhong) {
    Lanes w = c;
    for (int lane = 0; lane < kQueryLanes; ++lane) {
      if (!skip[lane]) w[lane] = std::pow(c[lane], param);
    }
    return w;
  } else {
    return c;
  }
}

// fn(std::integral_constant<i64, Kind>{}) for the lobe kind `kind` (cosine for unknown kinds).
template <class Fn>
void with_lobe_kind(i64 kind, Fn&& fn) {
  if (kind == kLobeGgx) {
    fn(std::integral_constant<i64, kLobeGgx>{});
  } else if (kind == kLobePhong) {
    fn(std::integral_constant<i64, kLobePhong>{});
  } else {
    fn(std::integral_constant<i64, kLobeCosine>{});
  }
}

}  // namespace satbake
