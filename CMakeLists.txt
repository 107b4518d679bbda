# satbake's compiled CPU kernels: one Python extension module per stage (satbake.native.<stage>),
# built ahead of time by scikit-build-core at install, so no bake compiles anything at run time.
# Sources: native/<stage>.cpp (C++17) and native/common.hpp. docs/decisions.md (23) says why.
cmake_minimum_required(VERSION 3.18...3.31)
project(satbake_native LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.10 COMPONENTS Interpreter Development.Module REQUIRED)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
find_package(nanobind CONFIG REQUIRED)
find_package(Threads REQUIRED)

# One instruction-set level for the whole build (the wheel's platform tag cannot say more):
# x86-64-v3 (AVX2, 2013 on) on x86-64, the compiler's default elsewhere; satbake.native refuses,
# with a clear message, to load a build on a CPU without it. `-C cmake.define.SATBAKE_ISA=...`
# picks another (x86-64-v2 for older CPUs, native for this machine only).
# No contraction into FMA and no fast-math: results are the IEEE operations the Python
# references specify, the same on every machine.
if(CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$")
  set(SATBAKE_ISA_DEFAULT x86-64-v3)
else()
  set(SATBAKE_ISA_DEFAULT "")
endif()
set(SATBAKE_ISA "${SATBAKE_ISA_DEFAULT}" CACHE STRING "-march level of the kernels (empty: default)")
set(SATBAKE_NATIVE_FLAGS -O3 -ffp-contract=off -fno-math-errno -fopenmp-simd)
if(SATBAKE_ISA)
  list(APPEND SATBAKE_NATIVE_FLAGS -march=${SATBAKE_ISA})
endif()
# What satbake.native checks before loading a stage: the level and the CPU flags it needs.
set(SATBAKE_ISA_FLAGS "")
if(SATBAKE_ISA STREQUAL "x86-64-v2")
  set(SATBAKE_ISA_FLAGS "sse4_2 popcnt ssse3")
elseif(SATBAKE_ISA STREQUAL "x86-64-v3")
  set(SATBAKE_ISA_FLAGS "sse4_2 popcnt avx avx2 fma bmi1 bmi2 f16c movbe")
elseif(SATBAKE_ISA STREQUAL "x86-64-v4")
  set(SATBAKE_ISA_FLAGS "sse4_2 popcnt avx avx2 fma bmi1 bmi2 f16c movbe avx512f avx512bw avx512vl")
endif()
configure_file(native/build_info.py.in "${CMAKE_CURRENT_BINARY_DIR}/build_info.py" @ONLY)
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/build_info.py" DESTINATION satbake/native)

# The stages with compiled kernels (native/<stage>.cpp -> satbake/native/<stage>.*.so).
set(SATBAKE_STAGES texels sat_plan sat_sweep resample cube sh chain diffuse groundtruth
  brdf_lut)
set(SATBAKE_ONLY "" CACHE STRING "Build only these stages (a list; empty: all)")
if(SATBAKE_ONLY)
  set(SATBAKE_STAGES ${SATBAKE_ONLY})
endif()

foreach(stage IN LISTS SATBAKE_STAGES)
  nanobind_add_module(${stage} NB_STATIC native/${stage}.cpp)
  target_compile_options(${stage} PRIVATE ${SATBAKE_NATIVE_FLAGS} -Wall -Wextra)
  target_include_directories(${stage} PRIVATE native)
  target_link_libraries(${stage} PRIVATE Threads::Threads)
  install(TARGETS ${stage} LIBRARY DESTINATION satbake/native)
endforeach()
