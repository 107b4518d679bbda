// Shared by every compiled stage (native/<stage>.cpp): array types, the thread limit and a
// static-chunked parallel loop.
//
// Conventions (docs/decisions.md 23):
// - arrays in, arrays out: Python allocates every output (numpy) and passes it in; kernels only
//   read their inputs and fill their outputs, C-contiguous, with the dtypes the wrapper checks;
// - every kernel releases the GIL (nb::call_guard<nb::gil_scoped_release>);
// - the arithmetic is the IEEE operations of the Python reference, in the same order (no FMA
//   contraction, no fast-math), so results do not depend on the machine or on the CPU clone;
// - parallel loops split [0, n) into equal contiguous chunks, one per thread, and every
//   iteration writes its own outputs, so results do not depend on the number of threads.
#pragma once

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <thread>
#include <vector>

namespace satbake {

namespace nb = nanobind;

// A C-contiguous CPU array of T of any shape (the Python wrapper checks shapes).
template <class T>
using Array = nb::ndarray<T, nb::c_contig, nb::device::cpu>;
template <class T>
using CArray = nb::ndarray<const T, nb::c_contig, nb::device::cpu>;

using i64 = std::int64_t;
using u64 = std::uint64_t;
using u32 = std::uint32_t;

// The instruction set is one level for the whole build (CMakeLists.txt: x86-64-v3 on x86-64), so
// every loop, lambdas included, is vectorised for it. SATBAKE_HOT marks the hot kernels.
#define SATBAKE_HOT

// Threads a parallel kernel may use; this module's copy (satbake.native.set_threads sets all).
inline std::atomic<int>& thread_limit() {
  static std::atomic<int> limit{std::max(1, static_cast<int>(std::thread::hardware_concurrency()))};
  return limit;
}

// fn(begin, end) over [0, n) in at most thread_limit() equal contiguous chunks; chunks of fewer
// than `grain` iterations are not split off (thread start-up would dominate).
template <class Fn>
void parallel_chunks(i64 n, Fn&& fn, i64 grain = 1) {
  if (n <= 0) return;
  i64 threads = std::min<i64>(thread_limit().load(), std::max<i64>(1, n / std::max<i64>(1, grain)));
  if (threads <= 1) {
    fn(i64{0}, n);
    return;
  }
  std::vector<std::thread> pool;
  pool.reserve(static_cast<size_t>(threads - 1));
  const i64 base = n / threads, extra = n % threads;
  i64 begin = 0;
  i64 first_end = 0;
  for (i64 t = 0; t < threads; ++t) {
    const i64 end = begin + base + (t < extra ? 1 : 0);
    if (t == 0) {
      first_end = end;
    } else {
      pool.emplace_back([&fn, begin, end] { fn(begin, end); });
    }
    begin = end;
  }
  fn(i64{0}, first_end);
  for (auto& thread : pool) thread.join();
}

// fn(i) for every i in [0, n), in parallel chunks (numba's prange).
template <class Fn>
void parallel_for(i64 n, Fn&& fn, i64 grain = 1) {
  parallel_chunks(
      n, [&fn](i64 begin, i64 end) {
        for (i64 i = begin; i < end; ++i) fn(i);
      },
      grain);
}

// Every module's set_threads / get_threads (satbake.native applies them to all modules).
inline void bind_threads(nb::module_& m) {
  m.def("set_threads", [](int n) { thread_limit().store(std::max(1, n)); }, nb::arg("n"),
        "Threads this module's parallel kernels may use (at least 1).");
  m.def("get_threads", [] { return thread_limit().load(); });
}

}  // namespace satbake
