// satbake.native.chain: the roughness chains' fast SAT evaluation (satbake.chain.sat_filter):
// centred order-n box filters of per-texel integer widths, read from a summed-area table of
// one of three kinds (64-bit wrap words, 128-bit wrap words, float). The reference is
// satbake.sat.SatTable.sample; every sum here is taken in its corner order.
#include "common.hpp"

#include <vector>

namespace satbake {
namespace {

// What every table kind's filter reads: texel centres rows, cols [K] (int64), widths [K],
// lattice weights coef [n + 1] (int64, (-1)^k C(n, k)) and their products
// corner_weight[l (n + 1) + k] = coef[l] coef[k], and per channel the decode scale and offset
// [C]; out [K, C] float64.
struct FilterInputs {
  FilterInputs(const CArray<i64>& rows_, const CArray<i64>& cols_, const CArray<i64>& widths_,
               const CArray<i64>& coef_, const CArray<double>& scale_,
               const CArray<double>& offset_, Array<double>& out_)
      : rows(rows_.data()), cols(cols_.data()), widths(widths_.data()), scale(scale_.data()),
        offset(offset_.data()), out(out_.data()),
        count(static_cast<i64>(rows_.shape(0))), taps(static_cast<i64>(coef_.shape(0))),
        channels(static_cast<i64>(out_.shape(1))) {
    const i64* coef = coef_.data();
    for (i64 l = 0; l < taps; ++l) {
      for (i64 k = 0; k < taps; ++k) corner_weight.push_back(coef[l] * coef[k]);
    }
  }
  const i64 *rows, *cols, *widths;
  const double *scale, *offset;
  double* out;
  i64 count, taps, channels;
  std::vector<i64> corner_weight;
};

// The centred kernel's anchors along one axis at integer centre c: the first anchor, how many
// (1, or 2 averaged when n (w - 1) is odd) and the weight of each (w >= 1, so h >= 0).
struct Anchors {
  Anchors(i64 c, i64 order, i64 w) {
    const i64 h = order * (w - 1);
    if (h % 2 == 0) {
      first = c + h / 2;
      count = 1;
      weight = 1.0;
    } else {
      first = c + (h - 1) / 2;
      count = 2;
      weight = 0.5;
    }
  }
  i64 first, count;
  double weight;
};

// base^exponent (exponent >= 0) by binary powering, as the numba reference evaluated float ** int:
// result *= base on the exponent's set bits, base *= base.
double int_power(double base, i64 exponent) {
  double result = 1.0;
  while (exponent != 0) {
    if (exponent & 1) result *= base;
    exponent >>= 1;
    base *= base;
  }
  return result;
}

// The channel groups: each texel's channels are combined in groups of at most kGroup
// consecutive channels [c0, c0 + G), whose running sums stay in registers (every channel's
// sums are still its own, in corner order, so the grouping does not change any result).
constexpr i64 kGroup = 4;

// acc[i] += the signed corner combination of channel c0 + i of a 64-bit wrap table [M, M, C]
// (uint64) at anchor (ay, ax): the sum over the corners (ay - l w, ax - k w) inside the table of
// coef[l] coef[k] t, exact mod 2^64 (the weight's two's complement times the word), then read
// as int64.
struct Combine64 {
  const u64* table;
  i64 row_stride;  // M C
  template <int G>
  void add(const FilterInputs& in, i64 ay, i64 ax, i64 w, i64 c0, double* acc) const {
    const i64 taps = in.taps, stride = in.channels;
    const i64* weights = in.corner_weight.data();
    u64 sums[G] = {};
    for (i64 l = 0; l < taps; ++l) {
      const i64 y = ay - l * w;
      if (y < 0) continue;
      const u64* row = table + y * row_stride + c0;
      for (i64 k = 0; k < taps; ++k) {
        const i64 x = ax - k * w;
        if (x < 0) continue;
        const u64 weight = static_cast<u64>(weights[l * taps + k]);
        const u64* t = row + x * stride;
        for (int i = 0; i < G; ++i) sums[i] += weight * t[i];
      }
    }
    for (int i = 0; i < G; ++i) acc[i] += static_cast<double>(static_cast<i64>(sums[i]));
  }
};

// The 128-bit value |weight| t of a 128-bit word t (uint32 limbs, least significant first) and
// a weight |weight| < 2^8, as (lo, hi) words.
inline void scaled_word(const u32* limbs, u64 weight, u64& lo, u64& hi) {
  const u64 mask = 0xFFFFFFFFu;
  const u64 p0 = static_cast<u64>(limbs[0]) * weight;  // < 2^40
  const u64 p1 = static_cast<u64>(limbs[1]) * weight;  // < 2^40
  lo = p0 + ((p1 & mask) << 32);
  const u64 carry = (p1 >> 32) + (lo < p0 ? 1u : 0u);
  hi = (static_cast<u64>(limbs[2]) | (static_cast<u64>(limbs[3]) << 32)) * weight + carry;
}

// acc[i] += the signed corner combination of channel c0 + i of a 128-bit wrap table (uint32
// limbs [M, M, C, 4], least significant first) at anchor (ay, ax): the positive and the negative
// terms |coef[l] coef[k]| t summed apart as 128-bit (lo, hi) words, their difference decoded to
// float64 (hi 2^64 + lo, negated when the difference is negative).
struct Combine128 {
  const u32* table;
  i64 row_stride;  // M C 4
  template <int G>
  void add(const FilterInputs& in, i64 ay, i64 ax, i64 w, i64 c0, double* acc) const {
    u64 pos_lo[G] = {}, pos_hi[G] = {}, neg_lo[G] = {}, neg_hi[G] = {};
    const i64 taps = in.taps, stride = 4 * in.channels;
    const i64* weights = in.corner_weight.data();
    for (i64 l = 0; l < taps; ++l) {
      const i64 y = ay - l * w;
      if (y < 0) continue;
      const u32* row = table + y * row_stride + 4 * c0;
      for (i64 k = 0; k < taps; ++k) {
        const i64 x = ax - k * w;
        if (x < 0) continue;
        const i64 c = weights[l * taps + k];
        const u32* t = row + x * stride;
        u64* sum_lo = c > 0 ? pos_lo : neg_lo;
        u64* sum_hi = c > 0 ? pos_hi : neg_hi;
        const u64 m = static_cast<u64>(c < 0 ? -c : c);
        for (int i = 0; i < G; ++i) {
          u64 lo, hi;
          scaled_word(t + 4 * i, m, lo, hi);
          const u64 new_lo = sum_lo[i] + lo;
          sum_hi[i] += hi + (new_lo < sum_lo[i] ? 1u : 0u);
          sum_lo[i] = new_lo;
        }
      }
    }
    for (int i = 0; i < G; ++i) {
      u64 lo = pos_lo[i] - neg_lo[i];
      u64 hi = pos_hi[i] - neg_hi[i] - (pos_lo[i] < neg_lo[i] ? 1u : 0u);
      if (hi >> 63) {
        lo = ~lo + 1;
        hi = ~hi + (lo == 0 ? 1u : 0u);
        acc[i] += -(static_cast<double>(hi) * 18446744073709551616.0 + static_cast<double>(lo));
      } else {
        acc[i] += static_cast<double>(hi) * 18446744073709551616.0 + static_cast<double>(lo);
      }
    }
  }
};

// acc[i] += the signed corner combination of channel c0 + i of a float table [M, M, C]
// (float32 or float64) at anchor (ay, ax): the float64 terms coef[l] coef[k] t summed in corner
// order, then added.
template <class T>
struct CombineFloat {
  const T* table;
  i64 row_stride;  // M C
  template <int G>
  void add(const FilterInputs& in, i64 ay, i64 ax, i64 w, i64 c0, double* acc) const {
    const i64 taps = in.taps, stride = in.channels;
    const i64* weights = in.corner_weight.data();
    double sums[G] = {};
    for (i64 l = 0; l < taps; ++l) {
      const i64 y = ay - l * w;
      if (y < 0) continue;
      const T* row = table + y * row_stride + c0;
      for (i64 k = 0; k < taps; ++k) {
        const i64 x = ax - k * w;
        if (x < 0) continue;
        const double weight = static_cast<double>(weights[l * taps + k]);
        const T* t = row + x * stride;
        for (int i = 0; i < G; ++i) sums[i] += weight * static_cast<double>(t[i]);
      }
    }
    for (int i = 0; i < G; ++i) acc[i] += sums[i];
  }
};

// out[q, c0 + i] for the G channels from c0 of texel q: the mean of the combinations at the
// kernel's 1, 2 or 4 anchors, times w^-2n, decoded (acc fy fx w^-2n scale + offset).
template <int G, class Combine>
void filter_channels(const FilterInputs& in, const Combine& combine, i64 q, i64 c0,
                     const Anchors& ay, const Anchors& ax, double norm) {
  const i64 w = in.widths[q];
  double acc[G] = {};
  for (i64 dy = 0; dy < ay.count; ++dy) {
    for (i64 dx = 0; dx < ax.count; ++dx) {
      combine.template add<G>(in, ay.first + dy, ax.first + dx, w, c0, acc);
    }
  }
  double* o = in.out + q * in.channels + c0;
  for (int i = 0; i < G; ++i) {
    o[i] = acc[i] * ay.weight * ax.weight * norm * in.scale[c0 + i] + in.offset[c0 + i];
  }
}

// out[q] for the texels q in [begin, end): the centred order-n filter of width widths[q] at
// (rows[q], cols[q]), channel group by channel group.
template <class Combine>
void filter_texels(const FilterInputs& in, const Combine& combine, i64 begin, i64 end) {
  const i64 order = in.taps - 1;
  for (i64 q = begin; q < end; ++q) {
    const i64 w = in.widths[q];
    const Anchors ay(in.rows[q], order, w), ax(in.cols[q], order, w);
    const double norm = 1.0 / int_power(static_cast<double>(w), 2 * order);
    for (i64 c0 = 0; c0 < in.channels; c0 += kGroup) {
      switch (std::min(kGroup, in.channels - c0)) {
        case 1: filter_channels<1>(in, combine, q, c0, ay, ax, norm); break;
        case 2: filter_channels<2>(in, combine, q, c0, ay, ax, norm); break;
        case 3: filter_channels<3>(in, combine, q, c0, ay, ax, norm); break;
        default: filter_channels<4>(in, combine, q, c0, ay, ax, norm); break;
      }
    }
  }
}

// The texels in parallel chunks (numba's prange): every texel writes its own out[q].
template <class Combine>
void filter(const FilterInputs& in, const Combine& combine) {
  parallel_chunks(
      in.count, [&](i64 begin, i64 end) { filter_texels(in, combine, begin, end); }, 64);
}

void filter_u64(CArray<u64> table, CArray<i64> rows, CArray<i64> cols, CArray<i64> widths,
                CArray<i64> coef, CArray<double> scale, CArray<double> offset,
                Array<double> out) {
  const FilterInputs in(rows, cols, widths, coef, scale, offset, out);
  filter(in, Combine64{table.data(), static_cast<i64>(table.shape(1) * table.shape(2))});
}

void filter_u128(CArray<u32> table, CArray<i64> rows, CArray<i64> cols, CArray<i64> widths,
                 CArray<i64> coef, CArray<double> scale, CArray<double> offset,
                 Array<double> out) {
  const FilterInputs in(rows, cols, widths, coef, scale, offset, out);
  const i64 row_stride = static_cast<i64>(table.shape(1) * table.shape(2) * table.shape(3));
  filter(in, Combine128{table.data(), row_stride});
}

template <class T>
void filter_float(CArray<T> table, CArray<i64> rows, CArray<i64> cols, CArray<i64> widths,
                  CArray<i64> coef, CArray<double> scale, CArray<double> offset,
                  Array<double> out) {
  const FilterInputs in(rows, cols, widths, coef, scale, offset, out);
  filter(in, CombineFloat<T>{table.data(), static_cast<i64>(table.shape(1) * table.shape(2))});
}

}  // namespace
}  // namespace satbake

NB_MODULE(chain, m) {
  using namespace satbake;
  m.doc() = "The roughness chains' fast SAT evaluation (satbake.chain.sat_filter).";
  bind_threads(m);
  const auto release = nb::call_guard<nb::gil_scoped_release>();
  m.def("filter_u64", &filter_u64, nb::arg("table"), nb::arg("rows"), nb::arg("cols"),
        nb::arg("widths"), nb::arg("coef"), nb::arg("scale"), nb::arg("offset"),
        nb::arg("out").noconvert(), release,
        "out [K, C] = centred filters at (rows, cols) of a 64-bit wrap table [M, M, C] uint64.");
  m.def("filter_u128", &filter_u128, nb::arg("table"), nb::arg("rows"), nb::arg("cols"),
        nb::arg("widths"), nb::arg("coef"), nb::arg("scale"), nb::arg("offset"),
        nb::arg("out").noconvert(), release,
        "out [K, C] = centred filters at (rows, cols) of a 128-bit wrap table [M, M, C, 4] "
        "uint32.");
  m.def("filter_float", &filter_float<float>, nb::arg("table").noconvert(), nb::arg("rows"),
        nb::arg("cols"), nb::arg("widths"), nb::arg("coef"), nb::arg("scale"), nb::arg("offset"),
        nb::arg("out").noconvert(), release);
  m.def("filter_float", &filter_float<double>, nb::arg("table").noconvert(), nb::arg("rows"),
        nb::arg("cols"), nb::arg("widths"), nb::arg("coef"), nb::arg("scale"), nb::arg("offset"),
        nb::arg("out").noconvert(), release,
        "out [K, C] = centred filters at (rows, cols) of a float table [M, M, C] (float32 or "
        "float64).");
}
