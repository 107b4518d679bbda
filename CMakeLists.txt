# satbake's compiled CPU kernels: one Python extension module per stage (satbake.native.<stage>),
# built ahead of time by scikit-build-core at install, so no bake compiles anything at run time.
# Sources: native/<stage>.cpp (C++17) and native/common.hpp. docs/decisions.md (22) says why.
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

# Portable code (a wheel runs on any x86-64 / aarch64 machine); hot loops get an AVX2 clone
# chosen at load time (SATBAKE_HOT in common.hpp). No contraction into FMA and no fast-math:
# results are the IEEE operations the Python references specify, the same on every clone.
set(SATBAKE_NATIVE_FLAGS -O3 -ffp-contract=off -fno-math-errno -fopenmp-simd)
option(SATBAKE_NATIVE_MARCH "Tune for this machine's CPU (-march=native); not for wheels" OFF)
if(SATBAKE_NATIVE_MARCH)
  list(APPEND SATBAKE_NATIVE_FLAGS -march=native)
endif()

# The stages with compiled kernels (native/<stage>.cpp -> satbake/native/<stage>.*.so).
set(SATBAKE_STAGES texels sat_plan sat_sweep resample cube sh chain diffuse groundtruth)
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

# The GPU backends' kernel sources travel in the wheel beside the package (satbake.kernels).
install(DIRECTORY gl/ DESTINATION satbake/_src/gl)
install(DIRECTORY cl/ DESTINATION satbake/_src/cl)
