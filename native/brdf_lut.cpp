// satbake.native.brdf_lut: the split-sum GGX BRDF LUT's sample sums (satbake.brdf_lut).
#include "common.hpp"

#include <cmath>

namespace satbake {
namespace {

// sqrt(alpha^2 + (1 - alpha^2) cos^2) = cos sqrt(1 + alpha^2 tan^2) (Smith GGX).
inline double lambda_term(double cos_theta, double alpha2) {
  return std::sqrt(alpha2 + (1.0 - alpha2) * cos_theta * cos_theta);
}

// Sums over the Hammersley points (u1, u2) [S, 2] of the (A, B) estimators, out [H, W, 2]
// float64 (not yet divided by S): row j is roughness (j + 1/2) / H, column i the view cosine
// mu = (i + 1/2) / W. Visible-normal sampling (Heitz 2018) in the frame n = +z,
// v = (sqrt(1 - mu^2), 0, mu); each sample weighs G2 / G1(v), times the Schlick weight
// (1 - v.h)^5 for B. The same estimator as satbake.brdf_lut.reference_sample_sums.
SATBAKE_HOT void sample_sums(CArray<double> points, Array<double> out) {
  const i64 samples = static_cast<i64>(points.shape(0));
  const i64 height = static_cast<i64>(out.shape(0)), width = static_cast<i64>(out.shape(1));
  const double* uv = points.data();
  // Per-sample terms shared by every texel: sqrt(u1), cos and sin of 2 pi u2.
  std::vector<double> radius(samples), cos_phi(samples), sin_phi(samples);
  for (i64 k = 0; k < samples; ++k) {
    radius[k] = std::sqrt(uv[2 * k]);
    const double phi = 2.0 * M_PI * uv[2 * k + 1];
    cos_phi[k] = std::cos(phi);
    sin_phi[k] = std::sin(phi);
  }
  double* ab = out.data();
  parallel_for(height * width, [&](i64 texel) {
    const i64 j = texel / width, i = texel % width;
    const double roughness = (static_cast<double>(j) + 0.5) / static_cast<double>(height);
    const double mu = (static_cast<double>(i) + 0.5) / static_cast<double>(width);
    const double alpha = roughness * roughness, alpha2 = alpha * alpha;
    const double vx = std::sqrt(1.0 - mu * mu), vz = mu;
    const double norm = std::sqrt(alpha2 * vx * vx + vz * vz);
    const double hx = alpha * vx / norm, hz = vz / norm;  // V_h, y = 0
    const double s = 0.5 * (1.0 + hz);
    const double s_v = lambda_term(vz, alpha2) / vz;
    double sum_all = 0.0, sum_b = 0.0;
#pragma omp simd reduction(+ : sum_all, sum_b)
    for (i64 k = 0; k < samples; ++k) {
      const double t1 = radius[k] * cos_phi[k];
      const double t2 = (1.0 - s) * std::sqrt(1.0 - t1 * t1) + s * radius[k] * sin_phi[k];
      const double t3 = std::sqrt(std::fmax(0.0, 1.0 - t1 * t1 - t2 * t2));
      const double nx = t3 * hx - t2 * hz, ny = t1, nz = t3 * hz + t2 * hx;
      const double mx = alpha * nx, my = alpha * ny, mz = std::fmax(nz, 0.0);  // unstretch
      const double length = std::sqrt(mx * mx + my * my + mz * mz);
      const double hxn = mx / length, hzn = mz / length;
      const double v_dot_h = std::fmin(std::fmax(vx * hxn + vz * hzn, 0.0), 1.0);
      const double n_dot_l = 2.0 * v_dot_h * hzn - vz;  // l = reflect(-v, h)
      const bool lit = n_dot_l > 0.0;
      const double nl = lit ? n_dot_l : 0.0;
      const double weight = lit ? (1.0 + s_v) * nl / (s_v * nl + lambda_term(nl, alpha2)) : 0.0;
      const double fc1 = 1.0 - v_dot_h, fc2 = fc1 * fc1;
      sum_all += weight;
      sum_b += weight * (fc2 * fc2 * fc1);
    }
    ab[2 * texel] = sum_all - sum_b;
    ab[2 * texel + 1] = sum_b;
  });
}

}  // namespace
}  // namespace satbake

NB_MODULE(brdf_lut, m) {
  using namespace satbake;
  m.doc() = "The split-sum GGX BRDF LUT's sample sums (satbake.brdf_lut).";
  bind_threads(m);
  m.def("sample_sums", &sample_sums, nb::arg("points"), nb::arg("out").noconvert(),
        nb::call_guard<nb::gil_scoped_release>(),
        "out [H, W, 2] = sums over points [S, 2] of the (A, B) estimators (row: roughness, "
        "column: view cosine).");
}
