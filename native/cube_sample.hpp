// GL cube texel sub-samples (satbake.cube), shared by the cube and resample stages.
#pragma once

#include "common.hpp"

#include <cmath>

namespace satbake {

// A unit direction and its weight.
struct WeightedDirection {
  double x, y, z, weight;
};

// Sub-sample (a, b) of sub x sub in texel (column i, row j) of GL face f of an S-texel cube:
// the unit direction of major + sc s_axis + tc t_axis, sc = 2 (i + (a + 1/2) / sub) / S - 1
// (tc from j, b), and its weight, the solid angle per unit face area (1 + sc^2 + tc^2)^(-3/2).
// basis: satbake.cube.gl_basis(), [6, 3, 3] float64 (per face: major, s axis, t axis).
inline WeightedDirection texel_sample(const double* basis, int f, i64 i, i64 j, i64 a, i64 b,
                                      i64 sub, i64 size) {
  const double tc = 2.0 * (j + (b + 0.5) / sub) / size - 1.0;
  const double sc = 2.0 * (i + (a + 0.5) / sub) / size - 1.0;
  const double* major = basis + 9 * f;
  const double* s_axis = major + 3;
  const double* t_axis = major + 6;
  const double x = major[0] + sc * s_axis[0] + tc * t_axis[0];
  const double y = major[1] + sc * s_axis[1] + tc * t_axis[1];
  const double z = major[2] + sc * s_axis[2] + tc * t_axis[2];
  const double norm = std::sqrt(x * x + y * y + z * z);
  return {x / norm, y / norm, z / norm, 1.0 / (norm * norm * norm)};
}

}  // namespace satbake
