// satbake.native.resample: footprint resampling of equirect and cube-layout probes into
// dual-paraboloid and cube texels, and the replay of recorded resampling plans (satbake.resample;
// its module docstring states the arithmetic and the plans).
#include "common.hpp"
#include "cube_sample.hpp"
#include "footprint.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <stdexcept>

namespace satbake {
namespace {

enum Kind : int { kEquirect = 0, kCube = 1 };  // satbake.resample.EQUIRECT, CUBE

constexpr double kPi = 3.141592653589793;  // math.pi

// Where a sub-sample reads the source: face, and (u, v) as fractions of that face.
struct FaceUV {
  std::int32_t face;
  double u, v;
};

// A source image table [F, H, W, 3] float32 (one equirect image, or six GL faces padded by one
// texel) read as satbake.probe.Probe.lookup reads it, K the source kind.
template <int K>
struct Source {
  const float* pixels;
  i64 height, width;
  const double* axes;  // [6, 4] float64: per cube face, the axis and sign of its s, then t
  const double* rot;   // [3, 3] float64, row-major: world to source frame

  // Where a world direction (unit length) reads the source, independent of the source's size.
  FaceUV face_uv(double dx, double dy, double dz) const {
    const double sx = rot[0] * dx + rot[1] * dy + rot[2] * dz;
    const double sy = rot[3] * dx + rot[4] * dy + rot[5] * dz;
    const double sz = rot[6] * dx + rot[7] * dy + rot[8] * dz;
    if (K == kEquirect) {
      // Unit length, so this is Probe.lookup's atan2(|(x, z)|, y) at 2/3 of the cost; acos's
      // error, 1e-16 / sin(theta) rad, stays below 1e-13 rad outside the clamped polar half rows.
      const double u = std::atan2(sx, -sz) / (2.0 * kPi) + 0.5;
      const double v = std::acos(std::min(1.0, std::max(-1.0, sy))) / kPi;
      return {0, u, v};
    }
    // The first major axis, as numpy's argmax.
    const double ax = std::fabs(sx), ay = std::fabs(sy), az = std::fabs(sz);
    const int axis = (ax >= ay && ax >= az) ? 0 : (ay >= az ? 1 : 2);
    const double d[3] = {sx, sy, sz};
    const double major = d[axis];
    const int f = 2 * axis + (major < 0.0 ? 1 : 0);
    const double* face_axes = axes + 4 * f;
    const double u =
        0.5 * (face_axes[1] * d[static_cast<int>(face_axes[0])] / std::fabs(major) + 1.0);
    const double v =
        0.5 * (face_axes[3] * d[static_cast<int>(face_axes[2])] / std::fabs(major) + 1.0);
    return {f, u, v};
  }

  // acc += weight * the bilinear read of face f at face fractions (u, v): pixel coordinates
  // (texel centres at integers) equirect (W u - 1/2, H v - 1/2), x wrapping and y clamped;
  // padded cube faces (S u + 1/2, S v + 1/2), S = W - 2, both clamped.
  void bilinear_add(std::int32_t f, double u, double v, double weight, double acc[3]) const {
    double x, y;
    if (K == kEquirect) {
      x = width * u - 0.5;
      y = height * v - 0.5;
    } else {
      const i64 size = width - 2;
      x = size * u + 0.5;
      y = size * v + 0.5;
    }
    const double x0f = std::floor(x);
    const double y0f = std::floor(y);
    const double fx = x - x0f;
    const double fy = y - y0f;
    i64 x0 = static_cast<i64>(x0f), x1;
    if (K == kEquirect) {  // azimuth wraps; u in [0, 1] puts x0 in [-1, W - 1]: no division
      if (x0 < 0) x0 += width;
      if (x0 < 0 || x0 >= width) x0 = ((x0 % width) + width) % width;  // (any other input)
      x1 = x0 + 1;
      if (x1 == width) x1 = 0;
    } else {
      x1 = std::min(std::max(x0 + 1, i64{0}), width - 1);
      x0 = std::min(std::max(x0, i64{0}), width - 1);
    }
    i64 y0 = static_cast<i64>(y0f);
    const i64 y1 = std::min(std::max(y0 + 1, i64{0}), height - 1);
    y0 = std::min(std::max(y0, i64{0}), height - 1);
    const double w00 = (1.0 - fx) * (1.0 - fy) * weight;
    const double w01 = fx * (1.0 - fy) * weight;
    const double w10 = (1.0 - fx) * fy * weight;
    const double w11 = fx * fy * weight;
    const float* face = pixels + f * height * width * 3;
    const float* p00 = face + (y0 * width + x0) * 3;
    const float* p01 = face + (y0 * width + x1) * 3;
    const float* p10 = face + (y1 * width + x0) * 3;
    const float* p11 = face + (y1 * width + x1) * 3;
    for (int c = 0; c < 3; ++c) {
      acc[c] += static_cast<double>(p00[c]) * w00 + static_cast<double>(p01[c]) * w01 +
                static_cast<double>(p10[c]) * w10 + static_cast<double>(p11[c]) * w11;
    }
  }
};

// Plan arrays a kernel records its sub-samples into (sample n: face, (u, v), weight), or empty
// ones (record nothing).
struct Plan {
  std::int32_t* face;
  double* uv;  // [N, 2]
  double* weight;
  bool record;

  void put(i64 n, const FaceUV& at, double w) const {
    face[n] = at.face;
    uv[2 * n] = at.u;
    uv[2 * n + 1] = at.v;
    weight[n] = w;
  }
};

// Reads one sub-sample of world direction (dx, dy, dz) and weight into acc; records it as sample
// n of the plan.
template <int K>
inline void sample(const Source<K>& source, const Plan& plan, i64 n, double dx, double dy,
                   double dz, double weight, double acc[3]) {
  const FaceUV at = source.face_uv(dx, dy, dz);
  source.bilinear_add(at.face, at.u, at.v, weight, acc);
  if (plan.record) plan.put(n, at, weight);
}

// out [2, M, M, 3] float32, M = coords.size, rows [row_begin, row_end) of the 2 M rows (face, j):
// texel (i, j) of face f (front, back) is the J-weighted mean of k x k sub-samples at
// (s, t) = (coords[i], coords[j]) + (((a, b) + 1/2) / k - 1/2) texel, J = 4 / (1 + s^2 + t^2)^2,
// direction (2 s, +-(1 - r^2), 2 t) / (1 + r^2); sub-sample n = (row M + i) k^2 + b k + a of the
// plan.
template <int K>
SATBAKE_HOT void dual_paraboloid_rows(const Source<K>& source, const Plan& plan,
                                      const double* coords, i64 m, double texel, i64 k, float* out,
                                      i64 row_begin, i64 row_end) {
  for (i64 row = row_begin; row < row_end; ++row) {
    const i64 face = row / m;
    const i64 j = row - face * m;
    const double sign = face == 0 ? 1.0 : -1.0;
    for (i64 i = 0; i < m; ++i) {
      double acc[3] = {0.0, 0.0, 0.0};
      double total = 0.0;
      i64 n = (row * m + i) * k * k;
      for (i64 b = 0; b < k; ++b) {
        const double t = coords[j] + ((b + 0.5) / k - 0.5) * texel;
        for (i64 a = 0; a < k; ++a, ++n) {
          const double s = coords[i] + ((a + 0.5) / k - 0.5) * texel;
          const double r2 = s * s + t * t;
          const double inv = 1.0 / (1.0 + r2);
          const double weight = 4.0 * inv * inv;
          sample(source, plan, n, 2.0 * s * inv, sign * (1.0 - r2) * inv, 2.0 * t * inv, weight,
                 acc);
          total += weight;
        }
      }
      float* texel_out = out + (row * m + i) * 3;
      for (int c = 0; c < 3; ++c) texel_out[c] = static_cast<float>(acc[c] / total);
    }
  }
}

// out [6, S, S, 3] float32 in GL cube-map addressing, rows [row_begin, row_end) of the 6 S rows
// (face, j): texel (i, j) of face f is the mean of its k x k sub-samples (texel_sample) weighted
// by the cube's solid angle per unit area; sub-sample n = (row S + i) k^2 + b k + a of the plan.
template <int K>
SATBAKE_HOT void cube_rows(const Source<K>& source, const Plan& plan, const double* basis,
                           i64 size, i64 k, float* out, i64 row_begin, i64 row_end) {
  for (i64 row = row_begin; row < row_end; ++row) {
    const int face = static_cast<int>(row / size);
    const i64 j = row - face * size;
    for (i64 i = 0; i < size; ++i) {
      double acc[3] = {0.0, 0.0, 0.0};
      double total = 0.0;
      i64 n = (row * size + i) * k * k;
      for (i64 b = 0; b < k; ++b) {
        for (i64 a = 0; a < k; ++a, ++n) {
          const WeightedDirection d = texel_sample(basis, face, i, j, a, b, k, size);
          sample(source, plan, n, d.x, d.y, d.z, d.weight, acc);
          total += d.weight;
        }
      }
      float* texel_out = out + (row * size + i) * 3;
      for (int c = 0; c < 3; ++c) texel_out[c] = static_cast<float>(acc[c] / total);
    }
  }
}

// out [T, 3] float32, texels [begin, end): texel t is the plan's k2 recorded sub-samples
// t k2 .. (t + 1) k2 - 1, read and weighted in the order the kernels above read them (so the
// result is bit-identical).
template <int K>
SATBAKE_HOT void apply_texels(const Source<K>& source, const std::int32_t* plan_face,
                              const double* plan_uv, const double* plan_weight, i64 k2, float* out,
                              i64 begin, i64 end) {
  for (i64 t = begin; t < end; ++t) {
    double acc[3] = {0.0, 0.0, 0.0};
    double total = 0.0;
    for (i64 n = t * k2; n < (t + 1) * k2; ++n) {
      source.bilinear_add(plan_face[n], plan_uv[2 * n], plan_uv[2 * n + 1], plan_weight[n], acc);
      total += plan_weight[n];
    }
    for (int c = 0; c < 3; ++c) out[3 * t + c] = static_cast<float>(acc[c] / total);
  }
}

// Calls fn(source) with the Source<K> of kind (kEquirect or kCube) over table [F, H, W, 3].
template <class Fn>
void with_source(int kind, const CArray<float>& table, const double* axes, const double* rot,
                 Fn&& fn) {
  const i64 height = static_cast<i64>(table.shape(1)), width = static_cast<i64>(table.shape(2));
  if (kind == kEquirect) {
    fn(Source<kEquirect>{table.data(), height, width, axes, rot});
  } else {
    fn(Source<kCube>{table.data(), height, width, axes, rot});
  }
}

// The plan arrays of a kernel call; empty ones record nothing.
Plan plan_of(Array<std::int32_t>& face, Array<double>& uv, Array<double>& weight) {
  return {face.data(), uv.data(), weight.data(), weight.size() != 0};
}

// dual_paraboloid_rows over all 2 M rows, rows in parallel.
void dual_paraboloid(int kind, CArray<float> table, CArray<double> axes, CArray<double> rot,
                     CArray<double> coords, double texel, i64 k, Array<float> out,
                     Array<std::int32_t> plan_face, Array<double> plan_uv,
                     Array<double> plan_weight) {
  const Plan plan = plan_of(plan_face, plan_uv, plan_weight);
  const i64 m = static_cast<i64>(coords.shape(0));
  with_source(kind, table, axes.data(), rot.data(), [&](const auto& source) {
    parallel_chunks(2 * m, [&](i64 begin, i64 end) {
      dual_paraboloid_rows(source, plan, coords.data(), m, texel, k, out.data(), begin, end);
    });
  });
}

// cube_rows over all 6 S rows, rows in parallel.
void cube(int kind, CArray<float> table, CArray<double> axes, CArray<double> rot,
          CArray<double> basis, i64 size, i64 k, Array<float> out, Array<std::int32_t> plan_face,
          Array<double> plan_uv, Array<double> plan_weight) {
  const Plan plan = plan_of(plan_face, plan_uv, plan_weight);
  with_source(kind, table, axes.data(), rot.data(), [&](const auto& source) {
    parallel_chunks(6 * size, [&](i64 begin, i64 end) {
      cube_rows(source, plan, basis.data(), size, k, out.data(), begin, end);
    });
  });
}

// apply_texels over all T texels of out [T, 3], texels in parallel.
void apply_plan(int kind, CArray<float> table, CArray<std::int32_t> plan_face,
                CArray<double> plan_uv, CArray<double> plan_weight, i64 k2, Array<float> out) {
  const i64 texels = static_cast<i64>(out.shape(0));
  with_source(kind, table, nullptr, nullptr, [&](const auto& source) {
    parallel_chunks(texels, [&](i64 begin, i64 end) {
      apply_texels(source, plan_face.data(), plan_uv.data(), plan_weight.data(), k2, out.data(),
                   begin, end);
    });
  });
}

// ---- Equirect sources: exact footprints (footprint.hpp) ---------------------------------------

// Dual-paraboloid grid points: s = 2 (gx - P) / N - 1 (t from gy), d = (2 s, +-(1 - r^2), 2 t) /
// (1 + r^2), + on face 0 (front).
struct ParaboloidGrid {
  i64 size, padding;
  footprint::Vec3 direction(int face, double gx, double gy) const {
    const double s = 2.0 * (gx - padding) / size - 1.0;
    const double t = 2.0 * (gy - padding) / size - 1.0;
    const double r2 = s * s + t * t;
    const double inv = 1.0 / (1.0 + r2);
    return {2.0 * s * inv, (face == 0 ? 1.0 : -1.0) * (1.0 - r2) * inv, 2.0 * t * inv};
  }
};

// GL cube grid points: the unit direction of major + sc s_axis + tc t_axis, sc = 2 gx / S - 1.
struct CubeGrid {
  const double* basis;  // [6, 3, 3]: per face major, s axis, t axis
  i64 size;
  footprint::Vec3 direction(int face, double gx, double gy) const {
    const double sc = 2.0 * gx / size - 1.0, tc = 2.0 * gy / size - 1.0;
    const double* major = basis + 9 * face;
    const double x = major[0] + sc * major[3] + tc * major[6];
    const double y = major[1] + sc * major[4] + tc * major[7];
    const double z = major[2] + sc * major[5] + tc * major[8];
    const double norm = std::sqrt(x * x + y * y + z * z);
    return {x / norm, y / norm, z / norm};
  }
};

double det3(const double* a) {
  return a[0] * (a[4] * a[8] - a[5] * a[7]) - a[1] * (a[3] * a[8] - a[5] * a[6]) +
         a[2] * (a[3] * a[7] - a[4] * a[6]);
}

// Per face, +1 where the texel loop (i, j), (i + 1, j), (i + 1, j + 1) runs counter-clockwise in
// the chart: sign(det[d, d_gx, d_gy]) at the face centre, times det(rot), times the chart's -1
// (at d = (0, 0, -1): d_phi = (1, 0, 0), d_z = (0, 1, 0), det[d, d_phi, d_z] = -1).
template <class Grid>
std::vector<int> orientation(const Grid& grid, int faces, i64 m, const double* rot) {
  std::vector<int> out(static_cast<size_t>(faces));
  const double c = 0.5 * static_cast<double>(m), h = 1e-3;
  for (int f = 0; f < faces; ++f) {
    const footprint::Vec3 d = grid.direction(f, c, c);
    const footprint::Vec3 a = grid.direction(f, c + h, c), b = grid.direction(f, c, c + h);
    const double rows[9] = {d.x, d.y, d.z, a.x - d.x, a.y - d.y, a.z - d.z,
                            b.x - d.x, b.y - d.y, b.z - d.z};
    const double sign = det3(rows) * det3(rot) * -1.0;
    out[static_cast<size_t>(f)] = sign > 0.0 ? 1 : -1;
  }
  return out;
}

// A resampling plan of an equirect source: the footprint geometry of every block of
// footprint::kBlockRows texel rows of every face, or none (then geometry is built block by block
// and dropped, which needs a block's memory only).
struct FootprintPlan {
  std::vector<footprint::Geometry> blocks;  // [faces x blocks per face]
  i64 faces = 0, m = 0;                     // the grid the geometry is of
  size_t nbytes() const {
    size_t total = 0;
    for (const auto& g : blocks) total += g.nbytes();
    return total;
  }
};

// Fills out [F, M, M, 3] (and area, when not null) block by block: from the plan's geometry when
// it has some, else from geometry built here, kept in the plan when `record`.
template <class Grid>
void integrate_grid(const Grid& grid, const double* rot, int faces, i64 m, double flatness,
                    const footprint::Equirect& src, FootprintPlan& plan, bool record, float* out,
                    double* area) {
  const bool replay = !plan.blocks.empty();
  if (replay && (plan.m != m || plan.faces != faces)) {
    throw std::invalid_argument("a footprint plan of another grid");
  }
  const std::vector<int> orient = orientation(grid, faces, m, rot);
  const i64 blocks = (m + footprint::kBlockRows - 1) / footprint::kBlockRows;
  record = record && !replay;
  if (record) {
    plan.faces = faces;
    plan.m = m;
    plan.blocks.resize(static_cast<size_t>(faces * blocks));
  }
  parallel_for(faces * blocks, [&](i64 k) {
    const int f = static_cast<int>(k / blocks);
    const i64 row0 = (k % blocks) * footprint::kBlockRows;
    const i64 row1 = std::min(m, row0 + footprint::kBlockRows);
    if (replay) {
      footprint::integrate_rows(plan.blocks[k], src, row0, row1, out, area);
      return;
    }
    footprint::Geometry g =
        footprint::build_geometry(grid, rot, f, m, row0, row1, orient[f], flatness);
    footprint::integrate_rows(g, src, row0, row1, out, area);
    if (record) plan.blocks[k] = std::move(g);
  });
}

footprint::Equirect equirect_of(const CArray<float>& pixels) {
  if (pixels.ndim() != 3 || pixels.shape(2) != 3 || pixels.shape(0) < 1 || pixels.shape(1) < 1) {
    throw std::invalid_argument("pixels must be [H, W, 3] float32");
  }
  return {pixels.data(), static_cast<i64>(pixels.shape(0)), static_cast<i64>(pixels.shape(1))};
}

// out must be [F, M, M, 3] and area empty or [F, M, M].
void check_outputs(const Array<float>& out, const Array<double>& area, i64 faces, i64 m) {
  const bool shaped = out.ndim() == 4 && static_cast<i64>(out.shape(0)) == faces &&
                      static_cast<i64>(out.shape(1)) == m && static_cast<i64>(out.shape(2)) == m &&
                      out.shape(3) == 3;
  if (!shaped) throw std::invalid_argument("out must be [F, M, M, 3] float32 for this grid");
  if (area.size() != 0 && static_cast<i64>(area.size()) != faces * m * m) {
    throw std::invalid_argument("area must be empty or [F, M, M] float64 for this grid");
  }
}

// Dual-paraboloid faces out [2, M, M, 3] of an equirect source pixels [H, W, 3] by exact
// footprints (see satbake.resample), recording the plan when `record` and it is empty.
void paraboloid_footprints(CArray<float> pixels, CArray<double> rot, i64 size, i64 padding,
                           FootprintPlan& plan, bool record, Array<float> out, Array<double> area,
                           double flatness) {
  if (size < 1 || padding < 0) throw std::invalid_argument("size >= 1 and padding >= 0");
  if (rot.size() != 9) throw std::invalid_argument("rot must be [3, 3] float64");
  const ParaboloidGrid grid{size, padding};
  check_outputs(out, area, 2, size + 2 * padding);
  integrate_grid(grid, rot.data(), 2, size + 2 * padding, flatness, equirect_of(pixels), plan,
                 record, out.data(), area.size() ? area.data() : nullptr);
}

// GL cube faces out [6, S, S, 3] of an equirect source by exact footprints.
void cube_footprints(CArray<float> pixels, CArray<double> rot, CArray<double> basis, i64 size,
                     FootprintPlan& plan, bool record, Array<float> out, Array<double> area,
                     double flatness) {
  if (size < 1) throw std::invalid_argument("size >= 1");
  if (rot.size() != 9 || basis.size() != 54) {
    throw std::invalid_argument("rot must be [3, 3] and basis [6, 3, 3] float64");
  }
  const CubeGrid grid{basis.data(), size};
  check_outputs(out, area, 6, size);
  integrate_grid(grid, rot.data(), 6, size, flatness, equirect_of(pixels), plan, record,
                 out.data(), area.size() ? area.data() : nullptr);
}

}  // namespace
}  // namespace satbake

NB_MODULE(resample, m) {
  using namespace satbake;
  m.doc() = "Footprint resampling of equirect and cube probes, and plan replay (satbake.resample).";
  bind_threads(m);
  const auto release = nb::call_guard<nb::gil_scoped_release>();
  m.def("dual_paraboloid", &dual_paraboloid, nb::arg("kind"), nb::arg("table"), nb::arg("axes"),
        nb::arg("rot"), nb::arg("coords"), nb::arg("texel"), nb::arg("k"),
        nb::arg("out").noconvert(), nb::arg("plan_face").noconvert(),
        nb::arg("plan_uv").noconvert(), nb::arg("plan_weight").noconvert(), release,
        "out [2, M, M, 3] float32: dual-paraboloid texels of the source table, recording the "
        "plan unless its arrays are empty.");
  m.def("cube", &cube, nb::arg("kind"), nb::arg("table"), nb::arg("axes"), nb::arg("rot"),
        nb::arg("basis"), nb::arg("size"), nb::arg("k"), nb::arg("out").noconvert(),
        nb::arg("plan_face").noconvert(), nb::arg("plan_uv").noconvert(),
        nb::arg("plan_weight").noconvert(), release,
        "out [6, S, S, 3] float32: GL cube texels of the source table, recording the plan "
        "unless its arrays are empty.");
  m.attr("FOOTPRINT_FLATNESS") = footprint::kFlatness;
  nb::class_<FootprintPlan>(m, "FootprintPlan",
                            "Every texel's boundary in the equirect chart: a resampling plan.")
      .def(nb::init<>())
      .def_prop_ro("nbytes", &FootprintPlan::nbytes)
      .def_prop_ro("empty", [](const FootprintPlan& p) { return p.blocks.empty(); });
  m.def("paraboloid_footprints", &paraboloid_footprints, nb::arg("pixels"), nb::arg("rot"),
        nb::arg("size"), nb::arg("padding"), nb::arg("plan"), nb::arg("record"),
        nb::arg("out").noconvert(), nb::arg("area").noconvert(),
        nb::arg("flatness") = footprint::kFlatness, release,
        "out [2, M, M, 3] float32: dual-paraboloid texels, each the exact mean of the equirect "
        "pixels [H, W, 3] over its footprint; area [2, M, M] float64 (or empty): each texel "
        "polygon's solid angle.  Uses the plan's geometry, or records it when `record`.");
  m.def("cube_footprints", &cube_footprints, nb::arg("pixels"), nb::arg("rot"), nb::arg("basis"),
        nb::arg("size"), nb::arg("plan"), nb::arg("record"), nb::arg("out").noconvert(),
        nb::arg("area").noconvert(), nb::arg("flatness") = footprint::kFlatness, release,
        "out [6, S, S, 3] float32: GL cube texels by exact footprints (as paraboloid_footprints).");
  m.def("apply_plan", &apply_plan, nb::arg("kind"), nb::arg("table"), nb::arg("plan_face"),
        nb::arg("plan_uv"), nb::arg("plan_weight"), nb::arg("k2"), nb::arg("out").noconvert(),
        release, "out [T, 3] float32: the plan's k2 recorded sub-samples per texel, replayed.");
}
