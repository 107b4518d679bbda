// The bilinear read of padded dual-paraboloid faces [2, M, M, C] float64 that several stages
// share (satbake.cube, satbake.diffuse): the face a direction falls on (0: y >= 0), its pixel
// ((x / (1 + |y|) + 1) N / 2 - 1/2 + padding, likewise z) clamped to the face, N = M - 2 padding.
#pragma once

#include "common.hpp"

#include <algorithm>
#include <cmath>

namespace satbake {

struct ParaboloidRead {
  const double* t00;  // the top-left texel of the 2 x 2 footprint
  i64 right, down;    // offsets to its neighbours, in doubles
  double fx, fy;      // bilinear weights of the right and lower neighbours

  // Channel c of the read, as (t00 (1 - fx) + t01 fx) (1 - fy) + (t10 (1 - fx) + t11 fx) fy.
  double operator()(i64 c) const {
    const double top = t00[c] * (1.0 - fx) + t00[right + c] * fx;
    const double bottom = t00[down + c] * (1.0 - fx) + t00[down + right + c] * fx;
    return top * (1.0 - fy) + bottom * fy;
  }
};

inline ParaboloidRead paraboloid_read(const double* faces, i64 m, i64 channels, i64 padding,
                                      double x, double y, double z) {
  const i64 n = m - 2 * padding;
  const i64 f = y >= 0.0 ? 0 : 1;
  const double den = 1.0 + std::fabs(y);
  const double px = std::min(std::max((x / den + 1.0) * 0.5 * n - 0.5 + padding, 0.0), m - 1.0);
  const double py = std::min(std::max((z / den + 1.0) * 0.5 * n - 0.5 + padding, 0.0), m - 1.0);
  const i64 x0 = std::min(static_cast<i64>(std::floor(px)), m - 2);
  const i64 y0 = std::min(static_cast<i64>(std::floor(py)), m - 2);
  return {faces + ((f * m + y0) * m + x0) * channels, channels, m * channels, px - x0, py - y0};
}

}  // namespace satbake
