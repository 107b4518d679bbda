// satbake.native.sat_plan: the statistics a wrap encoding plan is sized from (satbake.sat).
#include "common.hpp"

#include <nanobind/stl/pair.h>

#include <cmath>
#include <limits>
#include <utility>

namespace satbake {
namespace {

// out [4, C] float64 over data [K, C] (read as float64): min x, max |x|, max |x - mean|,
// sum |x - mean|, in data order (the sum is sequential, as in the reference).
template <class T>
void extents(CArray<T> data, CArray<double> mean, Array<double> out) {
  const i64 count = static_cast<i64>(data.shape(0));
  const i64 channels = static_cast<i64>(data.shape(1));
  const T* x = data.data();
  const double* mu = mean.data();
  double* o = out.data();
  for (i64 c = 0; c < channels; ++c) {
    o[c] = std::numeric_limits<double>::infinity();
    o[channels + c] = o[2 * channels + c] = o[3 * channels + c] = 0.0;
  }
  for (i64 k = 0; k < count; ++k) {
    for (i64 c = 0; c < channels; ++c) {
      const double value = static_cast<double>(x[k * channels + c]);
      const double deviation = std::fabs(value - mu[c]);
      o[c] = std::min(o[c], value);
      o[channels + c] = std::max(o[channels + c], std::fabs(value));
      o[2 * channels + c] = std::max(o[2 * channels + c], deviation);
      o[3 * channels + c] += deviation;
    }
  }
}

// max and sum of |rint(x / step) - m_q| over channel c of data [K, C] (sequential sum).
template <class T>
std::pair<double, double> quantised_extent(CArray<T> data, i64 c, double step, double m_q) {
  const i64 count = static_cast<i64>(data.shape(0));
  const i64 channels = static_cast<i64>(data.shape(1));
  const T* x = data.data();
  double q_max = 0.0, q_sum = 0.0;
  for (i64 k = 0; k < count; ++k) {
    const double q = std::fabs(std::nearbyint(static_cast<double>(x[k * channels + c]) / step) - m_q);
    q_max = std::max(q_max, q);
    q_sum += q;
  }
  return {q_max, q_sum};
}

}  // namespace
}  // namespace satbake

NB_MODULE(sat_plan, m) {
  using namespace satbake;
  m.doc() = "Statistics that size a wrap encoding plan (satbake.sat).";
  bind_threads(m);
  const auto release = nb::call_guard<nb::gil_scoped_release>();
  m.def("extents", &extents<float>, nb::arg("data"), nb::arg("mean"), nb::arg("out").noconvert(),
        release);
  m.def("extents", &extents<double>, nb::arg("data"), nb::arg("mean"), nb::arg("out").noconvert(),
        release, "out [4, C] = min x, max |x|, max |x - mean|, sum |x - mean| per channel.");
  m.def("quantised_extent", &quantised_extent<float>, nb::arg("data"), nb::arg("c"),
        nb::arg("step"), nb::arg("m_q"), release);
  m.def("quantised_extent", &quantised_extent<double>, nb::arg("data"), nb::arg("c"),
        nb::arg("step"), nb::arg("m_q"), release,
        "(max, sum) of |rint(x / step) - m_q| over channel c.");
}
