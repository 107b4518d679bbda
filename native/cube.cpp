// satbake.native.cube: GL cube texel directions and cube maps resampled from dual-paraboloid
// faces (satbake.cube).
#include "common.hpp"
#include "cube_sample.hpp"
#include "paraboloid.hpp"

#include <algorithm>
#include <cmath>
#include <vector>

namespace satbake {
namespace {

// out [6, S, S, 3] float64: out[f, j, i] = normalise(major + sc s_axis + tc t_axis) at the texel
// centres, sc = 2 (i + 1/2) / S - 1 (tc from j), basis [6, 3, 3] float64 (per face: major, s axis,
// t axis): projections.cube_to_dir's operations in its order (sums left to right, one division).
void texel_directions(CArray<double> basis_array, Array<double> out_array) {
  const i64 size = static_cast<i64>(out_array.shape(1));
  const double* basis = basis_array.data();
  double* out = out_array.data();
  parallel_for(6 * size, [&](i64 row) {
    const i64 f = row / size, j = row % size;
    const double* major = basis + 9 * f;
    const double* s_axis = major + 3;
    const double* t_axis = major + 6;
    const double tc = 2.0 * (j + 0.5) / size - 1.0;
    double* texel = out + row * size * 3;
    for (i64 i = 0; i < size; ++i, texel += 3) {
      const double sc = 2.0 * (i + 0.5) / size - 1.0;
      double v[3];
      for (int c = 0; c < 3; ++c) v[c] = major[c] + sc * s_axis[c] + tc * t_axis[c];
      const double norm = std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
      for (int c = 0; c < 3; ++c) texel[c] = v[c] / norm;
    }
  });
}

// out [6, S, S, C] float64 from dual-paraboloid faces [2, M, M, C] float64 (front y >= 0, back;
// N = M - 2 padding interior texels), rows [row_begin, row_end) of the 6 S rows (face, j): each
// cube texel is the mean of its sub x sub sub-samples (texel_sample) weighted by the cube's solid
// angle per unit area, each a bilinear read of the face its direction falls on at pixel
// ((x / (1 + |y|) + 1) N / 2 - 1/2 + padding, likewise z), clamped to the face. C: kChannels
// when fixed at compile time (3, RGB: the channel loops unroll), else any_channels (kChannels 0);
// acc: C doubles of scratch.
template <int kChannels>
SATBAKE_HOT void from_dual_paraboloid_rows(const double* faces, i64 m, i64 any_channels,
                                           i64 padding, i64 size, i64 sub, const double* basis,
                                           double* out, double* acc, i64 row_begin, i64 row_end) {
  const i64 channels = kChannels > 0 ? kChannels : any_channels;
  for (i64 row = row_begin; row < row_end; ++row) {
    const int f = static_cast<int>(row / size);
    const i64 j = row % size;
    for (i64 i = 0; i < size; ++i) {
      std::fill(acc, acc + channels, 0.0);
      double total = 0.0;
      for (i64 oy = 0; oy < sub; ++oy) {
        for (i64 ox = 0; ox < sub; ++ox) {
          const WeightedDirection d = texel_sample(basis, f, i, j, ox, oy, sub, size);
          const ParaboloidRead read = paraboloid_read(faces, m, channels, padding, d.x, d.y, d.z);
          for (i64 c = 0; c < channels; ++c) acc[c] += d.weight * read(c);
          total += d.weight;
        }
      }
      double* texel = out + (row * size + i) * channels;
      for (i64 c = 0; c < channels; ++c) texel[c] = acc[c] / total;
    }
  }
}

// from_dual_paraboloid_rows over all 6 S rows, rows in parallel.
void from_dual_paraboloid(CArray<double> faces, i64 padding, i64 size, i64 sub,
                          CArray<double> basis, Array<double> out) {
  const i64 m = static_cast<i64>(faces.shape(1));
  const i64 channels = static_cast<i64>(faces.shape(3));
  parallel_chunks(6 * size, [&](i64 begin, i64 end) {
    std::vector<double> acc(static_cast<size_t>(channels));
    if (channels == 3) {
      from_dual_paraboloid_rows<3>(faces.data(), m, channels, padding, size, sub, basis.data(),
                                   out.data(), acc.data(), begin, end);
    } else {
      from_dual_paraboloid_rows<0>(faces.data(), m, channels, padding, size, sub, basis.data(),
                                   out.data(), acc.data(), begin, end);
    }
  });
}

}  // namespace
}  // namespace satbake

NB_MODULE(cube, m) {
  using namespace satbake;
  m.doc() = "GL cube texel directions and cube maps from dual-paraboloid faces (satbake.cube).";
  bind_threads(m);
  const auto release = nb::call_guard<nb::gil_scoped_release>();
  m.def("texel_directions", &texel_directions, nb::arg("basis"), nb::arg("out").noconvert(),
        release, "out [6, S, S, 3] float64: unit texel-centre directions of basis [6, 3, 3].");
  m.def("from_dual_paraboloid", &from_dual_paraboloid, nb::arg("faces"), nb::arg("padding"),
        nb::arg("size"), nb::arg("sub"), nb::arg("basis"), nb::arg("out").noconvert(), release,
        "out [6, S, S, C] float64: sub x sub solid-angle-weighted bilinear reads of faces "
        "[2, M, M, C] float64.");
}
