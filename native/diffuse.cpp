// satbake.native.diffuse: the decomposition's texel passes, face downsampling and lookup, and
// the point sums of the lights and of the brute-force residual (satbake.diffuse).
#include "common.hpp"
#include "lobes.hpp"
#include "paraboloid.hpp"

#include <algorithm>
#include <cmath>
#include <type_traits>
#include <vector>

namespace satbake {
namespace {

// fn(channels) with the channel count as a compile-time constant for RGB (std::integral_constant,
// so that the compiler unrolls the channel loops), as an i64 otherwise.
template <class Fn>
void with_channels(i64 channels, Fn&& fn) {
  if (channels == 3) {
    fn(std::integral_constant<i64, 3>{});
  } else {
    fn(channels);
  }
}

// downsample for the output rows [begin, end) (row = f n + J): the block's solid angle, then
// each channel's weighted sum over the block (each sum in the block's row-major order).
template <class T, class Channels>
SATBAKE_HOT void downsample_rows(const T* data, i64 m, Channels channels, const double* omega,
                                 i64 omega_side, i64 padding, i64 b, i64 n, double* out,
                                 i64 begin, i64 end) {
  for (i64 row = begin; row < end; ++row) {
    const i64 f = row / n;
    const i64 jj = row - f * n;
    for (i64 ii = 0; ii < n; ++ii) {
      const double* block_omega = omega + jj * b * omega_side + ii * b;
      const T* block = data + ((f * m + padding + jj * b) * m + padding + ii * b) * channels;
      double total = 0.0;
      for (i64 dj = 0; dj < b; ++dj) {
        for (i64 di = 0; di < b; ++di) total += block_omega[dj * omega_side + di];
      }
      double* cell = out + ((f * n + jj) * n + ii) * channels;
      for (i64 c = 0; c < channels; ++c) {
        double acc = 0.0;
        for (i64 dj = 0; dj < b; ++dj) {
          for (i64 di = 0; di < b; ++di) {
            acc += static_cast<double>(block[(dj * m + di) * channels + c]) *
                   block_omega[dj * omega_side + di];
          }
        }
        cell[c] = acc / total;
      }
    }
  }
}

// out[f, J, I, c] = sum_(b x b block) F omega / sum omega, float64 accumulation, over the
// b x b texels (j, i) = (J b + dj, I b + di) of the unpadded faces: data [F, M, M, C] padded by
// `padding`, omega [n b, n b] the texel solid angles, out [F, n, n, C]. Parallel over (f, J).
template <class T>
void downsample(CArray<T> data, CArray<double> omega, i64 padding, i64 b, Array<double> out) {
  const i64 n = static_cast<i64>(out.shape(1));
  with_channels(static_cast<i64>(out.shape(3)), [&](auto channels) {
    parallel_chunks(static_cast<i64>(out.shape(0)) * n, [&](i64 begin, i64 end) {
      downsample_rows(data.data(), static_cast<i64>(data.shape(1)), channels, omega.data(),
                      static_cast<i64>(omega.shape(1)), padding, b, n, out.data(), begin, end);
    });
  });
}

// lookup for the queries [begin, end).
SATBAKE_HOT void lookup_range(const double* faces, i64 m, i64 channels, i64 padding,
                              const double* dirs, double* out, i64 begin, i64 end) {
  for (i64 q = begin; q < end; ++q) {
    const ParaboloidRead read =
        paraboloid_read(faces, m, channels, padding, dirs[3 * q], dirs[3 * q + 1], dirs[3 * q + 2]);
    for (i64 c = 0; c < channels; ++c) out[q * channels + c] = read(c);
  }
}

// out[q, c]: bilinear read of dual-paraboloid images faces [2, M, M, C] (padded by `padding`)
// at the unit directions dirs [Q, 3]; the face is the sign of y (front for y >= 0), read at
// r <= 1, reads clamped at the image edge. out [Q, C]. Parallel over queries.
void lookup(CArray<double> faces, i64 padding, CArray<double> dirs, Array<double> out) {
  parallel_chunks(static_cast<i64>(dirs.shape(0)), [&](i64 begin, i64 end) {
    lookup_range(faces.data(), static_cast<i64>(faces.shape(1)), static_cast<i64>(faces.shape(3)),
                 padding, dirs.data(), out.data(), begin, end);
  });
}

// luminance_and_mean over texels (f, j, i) of faces data [F, M, M, C] (M^2 = texels).
template <class T, class Channels>
SATBAKE_HOT void luminance_and_mean_texels(const T* data, i64 faces, i64 texels, Channels channels,
                                           const double* disc, const double* luma, double* lum,
                                           double* total) {
  for (i64 c = 0; c < channels; ++c) total[c] = 0.0;
  for (i64 f = 0; f < faces; ++f) {
    for (i64 t = 0; t < texels; ++t) {
      const double w = disc[t];
      const T* texel = data + (f * texels + t) * channels;
      double acc = 0.0;
      for (i64 c = 0; c < channels; ++c) {
        const double v = static_cast<double>(texel[c]);
        acc += v * luma[c];
        total[c] += v * w;
      }
      lum[f * texels + t] = acc;
    }
  }
}

// lum[f, j, i] = luma . F[f, j, i] (float64) for faces data [F, M, M, C] and luma [C]; total [C]
// = sum_(f, j, i) F disc[j, i] (disc [M, M]), summed sequentially in texel order.
template <class T>
void luminance_and_mean(CArray<T> data, CArray<double> disc, CArray<double> luma,
                        Array<double> lum, Array<double> total) {
  with_channels(static_cast<i64>(data.shape(3)), [&](auto channels) {
    luminance_and_mean_texels(data.data(), static_cast<i64>(data.shape(0)),
                              static_cast<i64>(data.shape(1) * data.shape(2)), channels,
                              disc.data(), luma.data(), lum.data(), total.data());
  });
}

// cap_residual over the texels of faces data [F, M, M, C] (`texels` = F M^2).
template <class T, class Channels>
SATBAKE_HOT void cap_residual_texels(const T* data, i64 texels, Channels channels,
                                     const double* lum, double cap, double* residual) {
  for (i64 t = 0; t < texels; ++t) {
    const double scale = lum[t] > cap ? cap / std::max(lum[t], 1e-300) : 1.0;
    for (i64 c = 0; c < channels; ++c) {
      residual[t * channels + c] = static_cast<double>(data[t * channels + c]) * scale;
    }
  }
}

// residual = F min(1, cap / lum) (float64) for faces data [F, M, M, C] and their luminance lum
// [F, M, M]: a texel above the cap is scaled down to it and keeps its chroma.
template <class T>
void cap_residual(CArray<T> data, CArray<double> lum, double cap, Array<double> residual) {
  with_channels(static_cast<i64>(data.shape(3)), [&](auto channels) {
    cap_residual_texels(data.data(), static_cast<i64>(lum.size()), channels, lum.data(), cap,
                        residual.data());
  });
}

// The GGX light sums run in kGgxLanes independent partial sums (kGgxVectors SIMD vectors per
// channel): lane l takes the lights k = l mod kGgxLanes, whatever the SIMD width.
constexpr i64 kGgxLanes = 8;
constexpr i64 kGgxVectors = kGgxLanes / kQueryLanes;

// Lights as structure-of-arrays in aligned SIMD vectors: column a (directions x, y, z, energies
// r, g, b) holds the lights kQueryLanes v + lane in its vector v (columns[a * vectors + v]),
// zero-padded to whole blocks of kGgxLanes lights (a zero direction has weight 0 and a zero
// energy, so the padding adds +0 to every lane).
struct LightLanes {
  i64 vectors;
  std::vector<Lanes> columns;
  const Lanes* column(int a) const { return columns.data() + a * vectors; }
};

LightLanes light_lanes(const double* dirs, const double* energy, i64 count) {
  LightLanes lanes;
  lanes.vectors = (count + kGgxLanes - 1) / kGgxLanes * kGgxVectors;
  lanes.columns.assign(static_cast<size_t>(6 * lanes.vectors), Lanes{});
  for (i64 k = 0; k < count; ++k) {
    Lanes* vector = lanes.columns.data() + k / kQueryLanes;
    const int lane = static_cast<int>(k % kQueryLanes);
    for (int a = 0; a < 3; ++a) {
      vector[a * lanes.vectors][lane] = dirs[3 * k + a];
      vector[(3 + a) * lanes.vectors][lane] = energy[3 * k + a];
    }
  }
  return lanes;
}

// The sum of the kGgxLanes partial sums held in `vectors` (lane l of vector j is partial sum
// j kQueryLanes + l), added pairwise: lane l += lane l + width for width = kGgxLanes / 2, ..., 1.
inline double pairwise_sum(const Lanes (&vectors)[kGgxVectors]) {
  double partial[kGgxLanes];
  for (i64 j = 0; j < kGgxVectors; ++j) {
    for (int lane = 0; lane < kQueryLanes; ++lane) partial[j * kQueryLanes + lane] = vectors[j][lane];
  }
  for (i64 width = kGgxLanes / 2; width > 0; width /= 2) {
    for (i64 lane = 0; lane < width; ++lane) partial[lane] += partial[lane + width];
  }
  return partial[0];
}

// ggx_light_sums for the queries [begin, end): per query the kGgxLanes partial sums over the
// light blocks, then their pairwise sum.
SATBAKE_HOT void ggx_light_sums_range(const double* queries, const LightLanes& lights,
                                      double a2, double* out, i64 begin, i64 end) {
  const Lanes *dx = lights.column(0), *dy = lights.column(1), *dz = lights.column(2);
  const Lanes *er = lights.column(3), *eg = lights.column(4), *eb = lights.column(5);
  for (i64 q = begin; q < end; ++q) {
    const double qx = queries[3 * q], qy = queries[3 * q + 1], qz = queries[3 * q + 2];
    Lanes r[kGgxVectors] = {}, g[kGgxVectors] = {}, b[kGgxVectors] = {};
    for (i64 block = 0; block < lights.vectors; block += kGgxVectors) {
      for (i64 j = 0; j < kGgxVectors; ++j) {
        const i64 v = block + j;
        const Lanes c = qx * dx[v] + qy * dy[v] + qz * dz[v];
        const Lanes w = c <= 0.0 ? Lanes{} : ggx_weight(a2, c);  // lobe_weight (GGX)
        r[j] += w * er[v];
        g[j] += w * eg[v];
        b[j] += w * eb[v];
      }
    }
    out[3 * q] = pairwise_sum(r);
    out[3 * q + 1] = pairwise_sum(g);
    out[3 * q + 2] = pairwise_sum(b);
  }
}

// out[q] = sum_k w_GGX(q . d_k) E_k for queries [Q, 3], light directions dirs [K, 3] and
// energies energy [K, 3]; out [Q, 3]. The light loop has no branch (the weight is 0 behind the
// lobe) and runs in kGgxLanes SIMD partial sums: the sums are reassociated (numba's fastmath
// reassoc), within K eps of the sequential ones (every term >= 0), and the same on every
// machine and for any thread count. Parallel over queries.
void ggx_light_sums(CArray<double> queries, CArray<double> dirs, CArray<double> energy,
                    double alpha, Array<double> out) {
  const LightLanes lights =
      light_lanes(dirs.data(), energy.data(), static_cast<i64>(dirs.shape(0)));
  const double a2 = alpha * alpha;
  parallel_chunks(static_cast<i64>(queries.shape(0)), [&](i64 begin, i64 end) {
    ggx_light_sums_range(queries.data(), lights, a2, out.data(), begin, end);
  });
}

// point_ratio for the queries [begin, end), in query lanes (lobes.hpp).
template <i64 Kind>
SATBAKE_HOT void point_ratio_range(const double* queries, const double* dirs,
                                   const double* values, const double* omega, i64 point_count,
                                   double param, double* out, i64 begin, i64 end) {
  const double a2 = param * param;
  for (i64 first = begin; first < end; first += kQueryLanes) {
    const QueryLanes axis(queries, first, end);
    Lanes r{}, g{}, b{}, n{};
    for (i64 k = 0; k < point_count; ++k) {
      const Lanes c = axis.dot(dirs + 3 * k);
      const LaneMask skip = c <= 0.0;
      const Lanes w = lobe_weight_lanes<Kind>(param, a2, c, skip) * omega[k];
      r = skip ? r : r + w * values[3 * k];
      g = skip ? g : g + w * values[3 * k + 1];
      b = skip ? b : b + w * values[3 * k + 2];
      n = skip ? n : n + w;
    }
    for (i64 q = first; q < std::min(end, first + kQueryLanes); ++q) {
      const int lane = static_cast<int>(q - first);
      if (n[lane] > 0.0) {
        out[3 * q] = r[lane] / n[lane];
        out[3 * q + 1] = g[lane] / n[lane];
        out[3 * q + 2] = b[lane] / n[lane];
      }
    }
  }
}

// out[q] = sum_k w v_k Omega_k / sum_k w Omega_k (w = lobe_weight(q . d_k)) for queries [Q, 3]
// over the points d_k of dirs [K, 3] with values [K, 3] and solid angles omega [K], skipping
// the points behind the lobe, summed sequentially in point order (bit-identical to the
// one-query loop); out [Q, 3] (where no point has weight, the caller's zeros are left).
// Parallel over queries.
void point_ratio(CArray<double> queries, CArray<double> dirs, CArray<double> values,
                 CArray<double> omega, i64 kind, double param, Array<double> out) {
  with_lobe_kind(kind, [&](auto lobe) {
    parallel_chunks(static_cast<i64>(queries.shape(0)), [&](i64 begin, i64 end) {
      point_ratio_range<decltype(lobe)::value>(queries.data(), dirs.data(), values.data(),
                                               omega.data(), static_cast<i64>(dirs.shape(0)),
                                               param, out.data(), begin, end);
    });
  });
}

}  // namespace
}  // namespace satbake

NB_MODULE(diffuse, m) {
  using namespace satbake;
  m.doc() = "Decomposition, downsampling, lookup and point sums (satbake.diffuse).";
  bind_threads(m);
  const auto release = nb::call_guard<nb::gil_scoped_release>();
  m.def("downsample", &downsample<float>, nb::arg("data"), nb::arg("omega"), nb::arg("padding"),
        nb::arg("b"), nb::arg("out").noconvert(), release);
  m.def("downsample", &downsample<double>, nb::arg("data"), nb::arg("omega"), nb::arg("padding"),
        nb::arg("b"), nb::arg("out").noconvert(), release,
        "out [F, n, n, C] = solid-angle-weighted means of the b x b blocks of the unpadded faces.");
  m.def("lookup", &lookup, nb::arg("faces"), nb::arg("padding"), nb::arg("dirs"),
        nb::arg("out").noconvert(), release,
        "out [Q, C] = bilinear reads of faces [2, M, M, C] at directions dirs [Q, 3].");
  m.def("luminance_and_mean", &luminance_and_mean<float>, nb::arg("data"), nb::arg("disc"),
        nb::arg("luma"), nb::arg("lum").noconvert(), nb::arg("total").noconvert(), release);
  m.def("luminance_and_mean", &luminance_and_mean<double>, nb::arg("data"), nb::arg("disc"),
        nb::arg("luma"), nb::arg("lum").noconvert(), nb::arg("total").noconvert(), release,
        "lum [F, M, M] = luma . F; total [C] = sum F disc.");
  m.def("cap_residual", &cap_residual<float>, nb::arg("data"), nb::arg("lum"), nb::arg("cap"),
        nb::arg("residual").noconvert(), release);
  m.def("cap_residual", &cap_residual<double>, nb::arg("data"), nb::arg("lum"), nb::arg("cap"),
        nb::arg("residual").noconvert(), release, "residual = F min(1, cap / lum), float64.");
  m.def("ggx_light_sums", &ggx_light_sums, nb::arg("queries"), nb::arg("dirs"),
        nb::arg("energy"), nb::arg("alpha"), nb::arg("out").noconvert(), release,
        "out [Q, 3] = sum_k w_GGX(q . d_k) E_k, reassociated (SIMD partial sums).");
  m.def("point_ratio", &point_ratio, nb::arg("queries"), nb::arg("dirs"), nb::arg("values"),
        nb::arg("omega"), nb::arg("kind"), nb::arg("param"), nb::arg("out").noconvert(), release,
        "out [Q, 3] = sum w v Omega / sum w Omega per query (0 where the sum of w is 0).");
}
