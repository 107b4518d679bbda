// satbake.native.groundtruth: float64 brute-force lobe sums over a probe's source texels, the
// oracle of every chain (satbake.groundtruth).
#include "common.hpp"
#include "lobes.hpp"

#include <algorithm>
#include <vector>

namespace satbake {
namespace {

// Texels per cache tile: every query of a range runs over one tile of texels (7 doubles each,
// 224 KiB) before the next, so that the texels come from cache, not memory.
constexpr i64 kTexelTile = 4096;

// lobe_sums for the queries [begin, end), in query lanes (lobes.hpp) and texel tiles: the
// lanes' sums carry over from one tile to the next, so every query adds its texels in order.
template <i64 Kind>
SATBAKE_HOT void lobe_sums_range(const double* queries, const double* dirs,
                                 const double* omega_radiance, const double* omega,
                                 i64 texel_count, double param, double* out, i64 begin,
                                 i64 end) {
  struct Group {  // kQueryLanes queries and their sums
    QueryLanes axis;
    Lanes r, g, b, n;
  };
  std::vector<Group> groups;
  for (i64 first = begin; first < end; first += kQueryLanes) {
    groups.push_back({QueryLanes(queries, first, end), Lanes{}, Lanes{}, Lanes{}, Lanes{}});
  }
  const double a2 = param * param;
  for (i64 t0 = 0; t0 < texel_count; t0 += kTexelTile) {
    const i64 t1 = std::min(texel_count, t0 + kTexelTile);
    for (Group& group : groups) {
      Lanes r = group.r, g = group.g, b = group.b, n = group.n;
      for (i64 t = t0; t < t1; ++t) {
        const Lanes c = group.axis.dot(dirs + 3 * t);
        const LaneMask skip = c <= 0.0;
        const Lanes w = lobe_weight_lanes<Kind>(param, a2, c, skip);
        r = skip ? r : r + w * omega_radiance[3 * t];
        g = skip ? g : g + w * omega_radiance[3 * t + 1];
        b = skip ? b : b + w * omega_radiance[3 * t + 2];
        n = skip ? n : n + w * omega[t];
      }
      group.r = r, group.g = g, group.b = b, group.n = n;
    }
  }
  for (i64 q = begin; q < end; ++q) {
    const Group& group = groups[static_cast<size_t>((q - begin) / kQueryLanes)];
    const int lane = static_cast<int>((q - begin) % kQueryLanes);
    out[4 * q] = group.r[lane];
    out[4 * q + 1] = group.g[lane];
    out[4 * q + 2] = group.b[lane];
    out[4 * q + 3] = group.n[lane];
  }
}

// Per query q of queries [Q, 3] (unit lobe axes), over the texels t of dirs [T, 3] (unit),
// omega_radiance [T, 3] (L_t Omega_t) and omega [T]:
//   out[q] = [sum_t w L_t Omega_t (3 channels), sum_t w Omega_t],   w = lobe_weight(q . d_t),
// skipping the texels behind the lobe (q . d_t <= 0); out [Q, 4] float64. Each query is summed
// sequentially in texel order (bit-identical to the one-query loop), in parallel over queries.
void lobe_sums(CArray<double> queries, CArray<double> dirs, CArray<double> omega_radiance,
               CArray<double> omega, i64 kind, double param, Array<double> out) {
  with_lobe_kind(kind, [&](auto lobe) {
    parallel_chunks(static_cast<i64>(queries.shape(0)), [&](i64 begin, i64 end) {
      lobe_sums_range<decltype(lobe)::value>(queries.data(), dirs.data(), omega_radiance.data(),
                                             omega.data(), static_cast<i64>(dirs.shape(0)), param,
                                             out.data(), begin, end);
    });
  });
}

}  // namespace
}  // namespace satbake

NB_MODULE(groundtruth, m) {
  using namespace satbake;
  m.doc() = "Float64 brute-force lobe sums over source texels (satbake.groundtruth).";
  bind_threads(m);
  m.def("lobe_weight", &lobe_weight, nb::arg("kind"), nb::arg("param"), nb::arg("c"),
        "Unnormalised lobe weight per unit solid angle at cos(angle to the lobe axis) c.");
  m.def("lobe_sums", &lobe_sums, nb::arg("queries"), nb::arg("dirs"), nb::arg("omega_radiance"),
        nb::arg("omega"), nb::arg("kind"), nb::arg("param"), nb::arg("out").noconvert(),
        nb::call_guard<nb::gil_scoped_release>(),
        "out [Q, 4] = [sum w L Omega (3 channels), sum w Omega] per query (w = lobe_weight).");
}
