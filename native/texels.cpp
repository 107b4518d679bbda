// satbake.native.texels: texel packing for the engine formats (satbake.engine_formats).
#include "common.hpp"

#include <cmath>

namespace satbake {
namespace {

// out[i] = (rgb[i], 1) for rgb [K, 3] float32 into out [K, 4] float32; false if any value is
// NaN or infinite (every texel is still written).
bool rgba32(CArray<float> rgb, Array<float> out) {
  const i64 count = static_cast<i64>(rgb.shape(0));
  const float* src = rgb.data();
  float* dst = out.data();
  bool finite = true;
  for (i64 i = 0; i < count; ++i) {
    for (int c = 0; c < 3; ++c) {
      const float value = src[3 * i + c];
      finite &= std::isfinite(value);
      dst[4 * i + c] = value;
    }
    dst[4 * i + 3] = 1.0f;
  }
  return finite;
}

}  // namespace
}  // namespace satbake

NB_MODULE(texels, m) {
  using namespace satbake;
  m.doc() = "Texel packing for the engine formats (satbake.engine_formats).";
  bind_threads(m);
  m.def("rgba32", &rgba32, nb::arg("rgb"), nb::arg("out").noconvert(),
        nb::call_guard<nb::gil_scoped_release>(),
        "out[i] = (rgb[i], 1), rgb [K, 3] and out [K, 4] float32; False if some value is not "
        "finite.");
}
