// satbake.native.sat_sweep: the CPU summed-area-table sweeps (satbake.backends.cpu_fast).
//
// S_n = C_x^n A_n with A_n = C_y^n g, streamed row by row (sat-math.md 6.3):
//   column step  A_1[y] = A_1[y - 1] + g[y],  A_k[y] = A_k[y - 1] + A_(k-1)[y]   (k = 2..n)
//   row step     S_k[y] = C_x^k A_k[y]        (k chained running sums per channel along x)
// g is the offset image (paper, float32) or the quantised image (wrap, integers modulo 2^64 or
// 2^128). A_1..A_n are one row each; the tables are only written, with non-temporal stores.
//
// A band [y0, y1) first runs the column step alone over rows [0, y0) (the same additions in the
// same order as a sweep from row 0), then sweeps its rows: every table is the same whatever the
// banding. Each band is one single-threaded call; satbake.backends.cpu_fast runs bands on its
// thread pool (the GIL is released).
//
// Layouts: image [M, L] float32 with L = M * C (C channels interleaved); paper and 64-bit
// tables [M, L]; 128-bit tables [M, 2 L] (low, high uint64 word per value); the input transform
// is given per channel.
#include "common.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <initializer_list>
#include <new>
#include <stdexcept>
#include <type_traits>

#if defined(__x86_64__)
#include <immintrin.h>
#endif

#if defined(__GNUC__)
#define SATBAKE_INLINE inline __attribute__((always_inline))
#else
#define SATBAKE_INLINE inline
#endif

namespace satbake {
namespace {

// *out = value without a read-for-ownership of the line (a non-temporal store) on x86-64.
SATBAKE_INLINE void stream(float* out, float value) {
#if defined(__x86_64__)
  int bits;
  std::memcpy(&bits, &value, sizeof bits);
  _mm_stream_si32(reinterpret_cast<int*>(out), bits);
#else
  *out = value;
#endif
}

SATBAKE_INLINE void stream(u64* out, u64 value) {
#if defined(__x86_64__)
  _mm_stream_si64(reinterpret_cast<long long*>(out), static_cast<long long>(value));
#else
  *out = value;
#endif
}

// Orders this thread's streaming stores before the kernel returns.
inline void stream_fence() {
#if defined(__x86_64__)
  _mm_sfence();
#endif
}

// A value modulo 2^128 as two uint64 words.
struct U128 {
  u64 lo, hi;
};

// The carry out of the low words: sum = a + b (mod 2^64) wrapped around iff sum < a.
SATBAKE_INLINE u64 carry(u64 sum, u64 a) { return sum < a ? u64{1} : u64{0}; }

SATBAKE_INLINE U128 operator+(U128 a, U128 b) {
  const u64 lo = a.lo + b.lo;
  return {lo, a.hi + b.hi + carry(lo, a.lo)};
}

// satbake.sat.quantise of one texel, rint(F / step) - m, as uint64 (two's complement). step is
// a power of two, so F / step == F * (1 / step) exactly: the same value without a division.
SATBAKE_INLINE u64 quantise64(float value, double inv_step, i64 offset_q) {
  const i64 q = static_cast<i64>(std::rint(static_cast<double>(value) * inv_step));
  return static_cast<u64>(q) - static_cast<u64>(offset_q);
}

// -- the encodings: the input transform g and the column step ---------------------------------
// A row is swept in strips of kStrip values: the column step of a strip, then its row steps,
// which read the strip's column sums while they are still in L1. Every strip starts on channel 0
// (kStrip is a multiple of 1, 2, 3 and 4), so the per-value parameters of every strip are the
// same kStrip values, built from the per-channel ones.
//
// column<N>(row, cols, plane, count), for j < count: A_1[j] += g(row[j]), A_k[j] += A_(k-1)[j]
// (k = 2..N), element-wise (vectorised). cols is the strip's start in the first plane of the N
// column sums, which lie kPlanes planes of `plane` words apart (128 bits: a plane of low words,
// then one of high words).

constexpr i64 kStrip = 240;

// paper: g = F - offset, in float32; tables of float32.
struct Paper {
  using Word = float;  // a table word
  using Sum = float;   // a running sum
  static constexpr i64 kPlanes = 1;
  float offset[kStrip];  // per value of a strip

  SATBAKE_INLINE static Sum load(const float* col, i64, i64 i) { return col[i]; }
  SATBAKE_INLINE static void store(float* out, i64 i, Sum value) { stream(out + i, value); }

  template <int N>
  SATBAKE_INLINE void column(const float* row, float* cols, i64 plane, i64 count) const {
    float* a1 = cols;
    float* a2 = N >= 2 ? a1 + plane : a1;  // (no pointer past the sums of order N)
    float* a3 = N >= 3 ? a2 + plane : a2;
#pragma omp simd
    for (i64 j = 0; j < count; ++j) {
      const float a = a1[j] + (row[j] - offset[j]);
      a1[j] = a;
      if constexpr (N >= 2) {
        const float b = a2[j] + a;
        a2[j] = b;
        if constexpr (N >= 3) a3[j] += b;
      }
    }
  }
};

// wrap: g = quantise(F) = rint(F * inv_step) - offset_q, as uint64 (two's complement). AVX2 has
// no float64 to int64 conversion, so a strip is converted exactly with float64 arithmetic
// (vectorised) where its values allow, else by scalar conversion (quantise64).
class Quantiser {
 public:
  double inv_step[kStrip];  // per value of a strip
  i64 offset_q[kStrip];

  // g[j] = quantise(row[j]) for j < count. The cheapest exact conversion first; once a strip
  // needed the wide one, the next strips start with it.
  SATBAKE_INLINE void strip(const float* row, i64 count, u64* g) const {
    if (!wide_) {
      if (narrow(row, count, g)) return;
      wide_ = true;
    }
    if (wide(row, count, g)) return;
    for (i64 j = 0; j < count; ++j) g[j] = quantise64(row[j], inv_step[j], offset_q[j]);
  }

 private:
  // Which conversion strips start with: only ever a matter of speed. Mutable state, but each call
  // of the kernel builds its own encoding (bands on several threads share none).
  mutable bool wide_ = false;

  // An integer-valued double of magnitude below 2^51 as uint64 (two's complement): the low bits
  // of value + 1.5 * 2^52 less those of 1.5 * 2^52. No memory round trip, so loops vectorise.
  SATBAKE_INLINE static u64 small_integer(double value) {
    constexpr double kMagic = 0x1.8p52;
    constexpr u64 kMagicBits = 0x4338000000000000;
    return __builtin_bit_cast(u64, value + kMagic) - kMagicBits;
  }

  // The strip if every rint(F * inv_step) is below 2^51 in magnitude (false otherwise).
  SATBAKE_INLINE bool narrow(const float* row, i64 count, u64* g) const {
    int out_of_range = 0;
#pragma omp simd reduction(| : out_of_range)
    for (i64 j = 0; j < count; ++j) {
      const double rounded = std::rint(static_cast<double>(row[j]) * inv_step[j]);
      out_of_range |= !(std::fabs(rounded) < 0x1p51);
      g[j] = small_integer(rounded) - static_cast<u64>(offset_q[j]);
    }
    return !out_of_range;
  }

  // The strip if every r = rint(F * inv_step) is below 2^63 in magnitude (false otherwise, NaN
  // included): r = high 2^32 + low exactly, with high = rint(r / 2^32) and low = r - high 2^32
  // both at most 2^31 in magnitude.
  SATBAKE_INLINE bool wide(const float* row, i64 count, u64* g) const {
    int out_of_range = 0;
#pragma omp simd reduction(| : out_of_range)
    for (i64 j = 0; j < count; ++j) {
      const double rounded = std::rint(static_cast<double>(row[j]) * inv_step[j]);
      out_of_range |= !(std::fabs(rounded) < 0x1p63);
      const double high = std::rint(rounded * 0x1p-32);
      const double low = rounded - high * 0x1p32;
      g[j] = (small_integer(high) << 32) + small_integer(low) - static_cast<u64>(offset_q[j]);
    }
    return !out_of_range;
  }
};

// wrap, 64 bits: tables of uint64 (exact modulo 2^64).
struct Wrap64 {
  using Word = u64;
  using Sum = u64;
  static constexpr i64 kPlanes = 1;
  Quantiser quantiser;

  SATBAKE_INLINE static Sum load(const u64* col, i64, i64 i) { return col[i]; }
  SATBAKE_INLINE static void store(u64* out, i64 i, Sum value) { stream(out + i, value); }

  template <int N>
  SATBAKE_INLINE void column(const float* row, u64* cols, i64 plane, i64 count) const {
    u64 g[kStrip];
    quantiser.strip(row, count, g);
    u64* a1 = cols;
    u64* a2 = N >= 2 ? a1 + plane : a1;
    u64* a3 = N >= 3 ? a2 + plane : a2;
#pragma omp simd
    for (i64 j = 0; j < count; ++j) {
      const u64 a = a1[j] + g[j];
      a1[j] = a;
      if constexpr (N >= 2) {
        const u64 b = a2[j] + a;
        a2[j] = b;
        if constexpr (N >= 3) a3[j] += b;
      }
    }
  }
};

// wrap, 128 bits: g sign-extended to 128 bits; tables of (low, high) uint64 words per value.
struct Wrap128 {
  using Word = u64;
  using Sum = U128;
  static constexpr i64 kPlanes = 2;
  Quantiser quantiser;

  SATBAKE_INLINE static Sum load(const u64* col, i64 plane, i64 i) {
    return {col[i], col[plane + i]};
  }
  SATBAKE_INLINE static void store(u64* out, i64 i, Sum value) {
    stream(out + 2 * i, value.lo);
    stream(out + 2 * i + 1, value.hi);
  }

  template <int N>
  SATBAKE_INLINE void column(const float* row, u64* cols, i64 plane, i64 count) const {
    u64 g[kStrip];
    quantiser.strip(row, count, g);
    u64* a1 = cols;  // low words; the high words are a plane further
    u64* a2 = N >= 2 ? a1 + 2 * plane : a1;
    u64* a3 = N >= 3 ? a2 + 2 * plane : a2;
    // Plain words, not U128 values: GCC does not vectorise the loop over U128 temporaries.
#pragma omp simd
    for (i64 j = 0; j < count; ++j) {
      const u64 g_hi = u64{0} - (g[j] >> 63);  // sign extension: all ones if g < 0
      const u64 lo1 = a1[j] + g[j];
      const u64 hi1 = a1[plane + j] + g_hi + carry(lo1, a1[j]);
      a1[j] = lo1;
      a1[plane + j] = hi1;
      if constexpr (N >= 2) {
        const u64 lo2 = a2[j] + lo1;
        const u64 hi2 = a2[plane + j] + hi1 + carry(lo2, a2[j]);
        a2[j] = lo2;
        a2[plane + j] = hi2;
        if constexpr (N >= 3) {
          const u64 lo3 = a3[j] + lo2;
          const u64 hi3 = a3[plane + j] + hi2 + carry(lo3, a3[j]);
          a3[j] = lo3;
          a3[plane + j] = hi3;
        }
      }
    }
  }
};

// -- the row step: S_K[y] = C_x^K A_K[y], K chained running sums per channel ---------------------

// K chained running sums (float32, uint64 or U128): push(a) adds a to the first, each sum to
// the next, and returns the K-th.
template <int K, class T>
struct RunningSums {
  T s1{}, s2{}, s3{};
  SATBAKE_INLINE T push(T value) {
    s1 = s1 + value;
    if constexpr (K == 1) return s1;
    s2 = s2 + s1;
    if constexpr (K == 2) return s2;
    s3 = s3 + s2;
    return s3;
  }
};

// The row step of order K along one row, strip by strip: strip(col, plane, out, count) writes
// out[i] = C_x^K of the column sums col per channel for i < count (CH channels interleaved) and
// carries each channel's running sums on to the next strip. The order and the channel count are
// compile-time (a runtime loop over them costs 2-7x); the sums are locals of the loop, so they
// stay in registers.
template <class Encoding, int K, int CH, class Enable = void>
class RowScan {
 public:
  using Word = typename Encoding::Word;
  using Sum = typename Encoding::Sum;

  SATBAKE_INLINE void strip(const Word* col, i64 plane, Word* out, i64 count) {
    RunningSums<K, Sum> run0 = sums_[0], run1 = sums_[1], run2 = sums_[2], run3 = sums_[3];
    for (i64 i = 0; i < count; i += CH) {
      step(run0, col, plane, out, i);
      if constexpr (CH > 1) step(run1, col, plane, out, i + 1);
      if constexpr (CH > 2) step(run2, col, plane, out, i + 2);
      if constexpr (CH > 3) step(run3, col, plane, out, i + 3);
    }
    sums_[0] = run0;
    sums_[1] = run1;
    sums_[2] = run2;
    sums_[3] = run3;
  }

 private:
  // out value i = the next running sum of column sum i (one channel's).
  SATBAKE_INLINE static void step(RunningSums<K, Sum>& run, const Word* col, i64 plane, Word* out,
                                  i64 i) {
    Encoding::store(out, i, run.push(Encoding::load(col, plane, i)));
  }

  RunningSums<K, Sum> sums_[4];
};

#if defined(__AVX2__)
// The row step in vector lanes (x86-64 with AVX2; the generic form elsewhere), for orders 2-3 and
// 2-4 channels: channel c in lane c, the same operations per channel, K vector additions per
// pixel instead of K CH scalar ones.

// paper: SSE vectors of 4 float32. Loads read up to 3 floats past the strip (lanes beyond CH,
// never stored; the planes are padded). 16-byte streaming stores where 4 channels are aligned.
template <int K, int CH>
class RowScan<Paper, K, CH, std::enable_if_t<(K >= 2 && CH >= 2)>> {
 public:
  SATBAKE_INLINE void strip(const float* col, i64, float* out, i64 count) {
    if (CH == 4 && reinterpret_cast<std::uintptr_t>(out) % 16 == 0)
      strip<true>(col, out, count);
    else
      strip<false>(col, out, count);
  }

 private:
  template <bool kAligned>
  SATBAKE_INLINE void strip(const float* col, float* out, i64 count) {
    __m128 s1 = sums_[0], s2 = sums_[1], s3 = sums_[2];
    for (i64 i = 0; i < count; i += CH) {
      s1 = _mm_add_ps(s1, _mm_loadu_ps(col + i));
      s2 = _mm_add_ps(s2, s1);
      if constexpr (K == 3) s3 = _mm_add_ps(s3, s2);
      const __m128i value = _mm_castps_si128(K == 2 ? s2 : s3);
      if constexpr (kAligned) {
        _mm_stream_si128(reinterpret_cast<__m128i*>(out + i), value);
      } else {
        _mm_stream_si32(reinterpret_cast<int*>(out + i), _mm_cvtsi128_si32(value));
        _mm_stream_si32(reinterpret_cast<int*>(out + i + 1), _mm_extract_epi32(value, 1));
        if constexpr (CH > 2)
          _mm_stream_si32(reinterpret_cast<int*>(out + i + 2), _mm_extract_epi32(value, 2));
        if constexpr (CH > 3)
          _mm_stream_si32(reinterpret_cast<int*>(out + i + 3), _mm_extract_epi32(value, 3));
      }
    }
    sums_[0] = s1, sums_[1] = s2, sums_[2] = s3;
  }

  __m128 sums_[3] = {_mm_setzero_ps(), _mm_setzero_ps(), _mm_setzero_ps()};
};

// wrap 128 bits: AVX2 vectors of 4 uint64, one of low words and one of high words per running
// sum (the 2 K CH words of the scalar form do not fit in registers). The low words are kept
// biased by 2^63 (lo ^ sign) so that a signed compare orders them as unsigned: lo + b wrapped
// around iff lo > lo + b, the carry of the scalar form. Loads read up to 3 words past the strip
// (lanes beyond CH, never stored; the planes are padded). One 16-byte streaming store per value
// where the table is aligned.
template <int K, int CH>
class RowScan<Wrap128, K, CH, std::enable_if_t<(K >= 2 && CH >= 2)>> {
 public:
  SATBAKE_INLINE void strip(const u64* col, i64 plane, u64* out, i64 count) {
    if (reinterpret_cast<std::uintptr_t>(out) % 16 == 0)
      strip<true>(col, plane, out, count);
    else
      strip<false>(col, plane, out, count);
  }

 private:
  template <bool kAligned>
  SATBAKE_INLINE void strip(const u64* col, i64 plane, u64* out, i64 count) {
    const __m256i sign = _mm256_set1_epi64x(INT64_MIN);
    __m256i lo1 = lo_[0], hi1 = hi_[0], lo2 = lo_[1], hi2 = hi_[1], lo3 = lo_[2], hi3 = hi_[2];
    for (i64 i = 0; i < count; i += CH) {
      add(lo1, hi1, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(col + i)),
          _mm256_loadu_si256(reinterpret_cast<const __m256i*>(col + plane + i)));
      add(lo2, hi2, _mm256_xor_si256(lo1, sign), hi1);
      if constexpr (K == 3) add(lo3, hi3, _mm256_xor_si256(lo2, sign), hi2);
      const __m256i lo = _mm256_xor_si256(K == 2 ? lo2 : lo3, sign);
      const __m256i hi = K == 2 ? hi2 : hi3;
      const __m256i values02 = _mm256_unpacklo_epi64(lo, hi);  // (lo0, hi0 | lo2, hi2)
      const __m256i values13 = _mm256_unpackhi_epi64(lo, hi);  // (lo1, hi1 | lo3, hi3)
      store<kAligned>(out + 2 * i, _mm256_castsi256_si128(values02));
      store<kAligned>(out + 2 * i + 2, _mm256_castsi256_si128(values13));
      if constexpr (CH > 2) store<kAligned>(out + 2 * i + 4, _mm256_extracti128_si256(values02, 1));
      if constexpr (CH > 3) store<kAligned>(out + 2 * i + 6, _mm256_extracti128_si256(values13, 1));
    }
    lo_[0] = lo1, hi_[0] = hi1, lo_[1] = lo2, hi_[1] = hi2, lo_[2] = lo3, hi_[2] = hi3;
  }

  // (lo, hi) += (b_lo, b_hi) modulo 2^128, lo biased, b_lo not.
  SATBAKE_INLINE static void add(__m256i& lo, __m256i& hi, __m256i b_lo, __m256i b_hi) {
    const __m256i sum = _mm256_add_epi64(lo, b_lo);
    const __m256i wrapped = _mm256_cmpgt_epi64(lo, sum);  // -1 where the low words wrapped
    hi = _mm256_sub_epi64(_mm256_add_epi64(hi, b_hi), wrapped);
    lo = sum;
  }

  // One value (low, high words) with non-temporal stores: one of 16 bytes where out is aligned.
  template <bool kAligned>
  SATBAKE_INLINE static void store(u64* out, __m128i value) {
    if constexpr (kAligned) {
      _mm_stream_si128(reinterpret_cast<__m128i*>(out), value);
    } else {
      stream(out, static_cast<u64>(_mm_cvtsi128_si64(value)));
      stream(out + 1, static_cast<u64>(_mm_extract_epi64(value, 1)));
    }
  }

  __m256i lo_[3] = {_mm256_set1_epi64x(INT64_MIN), _mm256_set1_epi64x(INT64_MIN),
                    _mm256_set1_epi64x(INT64_MIN)};  // zeros, biased
  __m256i hi_[3] = {_mm256_setzero_si256(), _mm256_setzero_si256(), _mm256_setzero_si256()};
};
#endif

// -- one band: reduce rows [0, y0), then sweep rows [y0, y1) ------------------------------------

// n zeroed words aligned to a cache line (AVX2 accesses would otherwise straddle lines).
template <class T>
class ZeroedLines {
 public:
  explicit ZeroedLines(i64 n) {
    constexpr size_t line = 64;
    const size_t bytes = (static_cast<size_t>(n) * sizeof(T) + line - 1) / line * line;
    words_ = static_cast<T*>(std::aligned_alloc(line, std::max(bytes, line)));
    if (words_ == nullptr) throw std::bad_alloc();
    std::fill(words_, words_ + n, T{0});
  }
  ZeroedLines(const ZeroedLines&) = delete;
  ZeroedLines& operator=(const ZeroedLines&) = delete;
  ~ZeroedLines() { std::free(words_); }
  T* data() const { return words_; }

 private:
  T* words_;
};

// Rows [y0, y1) of the tables of image [M, L] float32 (L = size): tables[k - 1] is the order-k
// table (row 0) or null, N the highest order wanted. The column step alone runs over rows
// [0, y0) first: the same additions in the same order as a sweep from row 0.
template <class Encoding, int N, int CH>
SATBAKE_HOT void sweep_band(const Encoding& encoding, const float* image,
                            typename Encoding::Word* const tables[3], i64 size, i64 y0, i64 y1) {
  using Word = typename Encoding::Word;
  constexpr i64 planes = Encoding::kPlanes;
  // Planes of whole cache lines plus one: room for RowScan's loads past the row, and no two
  // planes a multiple of 4 KiB apart (loads from one would wait on stores to another).
  constexpr i64 line = 64 / sizeof(Word);
  const i64 plane = (size + line - 1) / line * line + line;
  const ZeroedLines<Word> sums(N * planes * plane);
  Word* const cols = sums.data();
  for (i64 y = 0; y < y1; ++y) {
    const float* row = image + y * size;
    RowScan<Encoding, 1, CH> order1;
    RowScan<Encoding, 2, CH> order2;
    RowScan<Encoding, 3, CH> order3;
    for (i64 begin = 0; begin < size; begin += kStrip) {
      const i64 count = std::min(kStrip, size - begin);
      encoding.template column<N>(row + begin, cols + begin, plane, count);
      if (y < y0) continue;
      const i64 out = (y * size + begin) * planes;  // a table's first word of the strip
      if (tables[0]) order1.strip(cols + begin, plane, tables[0] + out, count);
      if constexpr (N >= 2)
        if (tables[1])
          order2.strip(cols + planes * plane + begin, plane, tables[1] + out, count);
      if constexpr (N >= 3)
        if (tables[2])
          order3.strip(cols + 2 * planes * plane + begin, plane, tables[2] + out, count);
    }
  }
  stream_fence();
}

// body(std::integral_constant N, std::integral_constant CH) for runtime n (1-3) and ch (1-4).
template <class Body>
void dispatch(int n, int ch, Body&& body) {
  using std::integral_constant;
  auto by_channels = [&](auto order) {
    switch (ch) {
      case 1: return body(order, integral_constant<int, 1>{});
      case 2: return body(order, integral_constant<int, 2>{});
      case 3: return body(order, integral_constant<int, 3>{});
      default: return body(order, integral_constant<int, 4>{});
    }
  };
  switch (n) {
    case 1: return by_channels(integral_constant<int, 1>{});
    case 2: return by_channels(integral_constant<int, 2>{});
    default: return by_channels(integral_constant<int, 3>{});
  }
}

// -- bindings: shapes checked here too (a wrong call must not write out of bounds) --------------

template <class T>
using OptionalTable = Array<T>;  // an invalid (None) array: that order is not wanted

// The highest order wanted (1-3) and the tables' first words; checks image [M, L], the
// per-channel parameters [C] (1 <= C <= 4, dividing L), each table [M, words_per_value * L]
// and 0 <= y0 <= y1 <= M.
template <class T>
int prepare(const CArray<float>& image, std::initializer_list<size_t> param_sizes,
            const OptionalTable<T>& table1, const OptionalTable<T>& table2,
            const OptionalTable<T>& table3, size_t words_per_value, i64 y0, i64 y1,
            T* tables[3]) {
  if (image.ndim() != 2) throw std::invalid_argument("image must be [M, M * C]");
  const size_t rows = image.shape(0), size = image.shape(1);
  const size_t channels = *param_sizes.begin();
  if (channels < 1 || channels > 4 || size % channels != 0)
    throw std::invalid_argument("1-4 channels, dividing the row");
  for (size_t param_size : param_sizes)
    if (param_size != channels) throw std::invalid_argument("one parameter per channel");
  if (y0 < 0 || y1 < y0 || static_cast<size_t>(y1) > rows)
    throw std::invalid_argument("rows [y0, y1) must lie in the image");
  int n = 0;
  const OptionalTable<T>* given[3] = {&table1, &table2, &table3};
  for (int k = 0; k < 3; ++k) {
    tables[k] = nullptr;
    if (!given[k]->is_valid()) continue;
    if (given[k]->ndim() != 2 || given[k]->shape(0) != rows ||
        given[k]->shape(1) != words_per_value * size)
      throw std::invalid_argument("table storage must be [M, words per value * M * C]");
    tables[k] = given[k]->data();
    n = k + 1;
  }
  if (n == 0) throw std::invalid_argument("no table wanted");
  return n;
}

// The per-value pattern of a strip from per-channel values.
template <class T>
void fill_strip(T (&strip)[kStrip], const T* per_channel, i64 channels) {
  for (i64 j = 0; j < kStrip; ++j) strip[j] = per_channel[j % channels];
}

void sweep_paper(CArray<float> image, CArray<float> offset, OptionalTable<float> table1,
                 OptionalTable<float> table2, OptionalTable<float> table3, i64 y0, i64 y1) {
  float* tables[3];
  const int n = prepare(image, {offset.size()}, table1, table2, table3, 1, y0, y1, tables);
  const int ch = static_cast<int>(offset.size());
  Paper encoding;
  fill_strip(encoding.offset, offset.data(), ch);
  const i64 size = static_cast<i64>(image.shape(1));
  dispatch(n, ch, [&](auto order, auto channels) {
    sweep_band<Paper, order.value, channels.value>(encoding, image.data(), tables, size, y0, y1);
  });
}

template <class Encoding>
void sweep_wrap(CArray<float> image, CArray<double> inv_step, CArray<i64> offset_q,
                OptionalTable<u64> table1, OptionalTable<u64> table2, OptionalTable<u64> table3,
                i64 y0, i64 y1) {
  u64* tables[3];
  const int n = prepare(image, {inv_step.size(), offset_q.size()}, table1, table2, table3,
                        Encoding::kPlanes, y0, y1, tables);
  const int ch = static_cast<int>(inv_step.size());
  Encoding encoding;
  fill_strip(encoding.quantiser.inv_step, inv_step.data(), ch);
  fill_strip(encoding.quantiser.offset_q, offset_q.data(), ch);
  const i64 size = static_cast<i64>(image.shape(1));
  dispatch(n, ch, [&](auto order, auto channels) {
    sweep_band<Encoding, order.value, channels.value>(encoding, image.data(), tables, size, y0,
                                                      y1);
  });
}

}  // namespace
}  // namespace satbake

NB_MODULE(sat_sweep, m) {
  using namespace satbake;
  m.doc() = "The CPU summed-area-table sweeps, one row band per call (satbake.backends.cpu_fast).";
  bind_threads(m);
  const auto release = nb::call_guard<nb::gil_scoped_release>();
  auto table = [](const char* name) { return nb::arg(name).noconvert().none(); };
  m.def("sweep_paper", &sweep_paper, nb::arg("image"), nb::arg("offset"), table("table1"),
        table("table2"), table("table3"), nb::arg("y0"), nb::arg("y1"), release,
        "Rows [y0, y1) of the paper tables of orders 1-3 (float32 [M, L], None: not wanted) of "
        "image float32 [M, L] (L = M * C) minus offset (float32 [C]).");
  m.def("sweep_wrap64", &sweep_wrap<Wrap64>, nb::arg("image"), nb::arg("inv_step"),
        nb::arg("offset_q"), table("table1"), table("table2"), table("table3"), nb::arg("y0"),
        nb::arg("y1"), release,
        "Rows [y0, y1) of the 64-bit wrap tables of orders 1-3 (uint64 [M, L], None: not "
        "wanted) of rint(image * inv_step) - offset_q (float64 [C], int64 [C]).");
  m.def("sweep_wrap128", &sweep_wrap<Wrap128>, nb::arg("image"), nb::arg("inv_step"),
        nb::arg("offset_q"), table("table1"), table("table2"), table("table3"), nb::arg("y0"),
        nb::arg("y1"), release,
        "Rows [y0, y1) of the 128-bit wrap tables of orders 1-3 (uint64 [M, 2 L]: low, high "
        "word per value; None: not wanted) of rint(image * inv_step) - offset_q.");
}
