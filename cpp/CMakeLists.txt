# libnglo_rt: the plain C++17 core (no Python), shared, with a C API and a CMake package config.
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

# nanoflann (header only) from the system package manager: Debian bookworm's libnanoflann-dev is
# 1.4, trixie's 1.7; src/knn.cpp uses the public API of 1.4 and later (.ci/nanoflann-matrix
# builds and tests against both).
find_package(nanoflann 1.4 CONFIG QUIET)
if(NOT nanoflann_FOUND)
  message(FATAL_ERROR
    "nanoflann 1.4 or later not found. Install it from the system package manager (Debian, "
    "Ubuntu: apt-get install libnanoflann-dev), or set nanoflann_DIR to the directory holding "
    "its nanoflannConfig.cmake.")
endif()
message(STATUS "nanoflann ${nanoflann_VERSION} (${nanoflann_DIR})")
find_package(Threads REQUIRED)

# onnxruntime's C API headers, compile time only (the library is loaded at run time with dlopen,
# see src/ort_runtime.hpp). ONNXRUNTIME_INCLUDE_DIR (a CMake or environment variable) names
# their directory; without it they are looked for on the system (Debian trixie's
# libonnxruntime-dev) and in build/deps/, where .ci/get-onnxruntime-headers unpacks that package.
if(DEFINED ONNXRUNTIME_INCLUDE_DIR)
  set(_ort_dir "${ONNXRUNTIME_INCLUDE_DIR}")
elseif(DEFINED ENV{ONNXRUNTIME_INCLUDE_DIR})
  set(_ort_dir "$ENV{ONNXRUNTIME_INCLUDE_DIR}")
endif()
if(_ort_dir)
  if(EXISTS "${_ort_dir}/onnxruntime_c_api.h")
    set(NGLO_RT_ORT_INCLUDE_DIR "${_ort_dir}" CACHE PATH "onnxruntime's C API headers" FORCE)
  elseif(EXISTS "${_ort_dir}/onnxruntime/onnxruntime_c_api.h")
    set(NGLO_RT_ORT_INCLUDE_DIR "${_ort_dir}/onnxruntime" CACHE PATH "onnxruntime's C API headers"
        FORCE)
  else()
    message(FATAL_ERROR "ONNXRUNTIME_INCLUDE_DIR is ${_ort_dir}, which holds no "
                        "onnxruntime_c_api.h (nor onnxruntime/onnxruntime_c_api.h).")
  endif()
else()
  find_path(NGLO_RT_ORT_INCLUDE_DIR onnxruntime_c_api.h
    HINTS ${PROJECT_SOURCE_DIR}/build/deps/onnxruntime/usr/include/onnxruntime
    PATH_SUFFIXES onnxruntime)
endif()
if(NOT NGLO_RT_ORT_INCLUDE_DIR)
  message(FATAL_ERROR
    "onnxruntime_c_api.h not found (onnxruntime's C API header, needed to build only). Either:\n"
    "  - Debian trixie or later: apt-get install libonnxruntime-dev\n"
    "  - Debian bookworm: run ${PROJECT_SOURCE_DIR}/.ci/get-onnxruntime-headers (unpacks trixie's "
    "package into build/deps/, changes nothing on the system)\n"
    "  - anywhere: unpack an onnxruntime release archive "
    "(https://github.com/microsoft/onnxruntime/releases) and set ONNXRUNTIME_INCLUDE_DIR to its "
    "include/ directory, e.g. ONNXRUNTIME_INCLUDE_DIR=/opt/onnxruntime/include pip install .")
endif()
message(STATUS "onnxruntime headers: ${NGLO_RT_ORT_INCLUDE_DIR}")

configure_file(include/nglo_rt/version.hpp.in
               ${CMAKE_CURRENT_BINARY_DIR}/generated/nglo_rt/version.hpp @ONLY)

add_library(nglo_rt SHARED
  src/c_api.cpp
  src/estimator.cpp
  src/knn.cpp
  src/normalise.cpp
  src/orient.cpp
  src/thread_pool.cpp
  src/pca.cpp
  src/mlp.cpp
  src/ngl.cpp
  src/ray_parity.cpp
  src/scales.cpp
  src/sheets.cpp
  src/tiles.cpp
  src/tiled.cpp
  src/gvo.cpp
  src/ngl_gvo.cpp
  src/ort_runtime.cpp
)
add_library(nglo_rt::nglo_rt ALIAS nglo_rt)
target_include_directories(nglo_rt
  PUBLIC
    $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
    $<BUILD_INTERFACE:${CMAKE_CURRENT_BINARY_DIR}/generated>
    $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>
  PRIVATE src)
target_include_directories(nglo_rt SYSTEM PRIVATE ${NGLO_RT_ORT_INCLUDE_DIR})
target_link_libraries(nglo_rt PRIVATE nanoflann::nanoflann Threads::Threads ${CMAKE_DL_LIBS})
target_compile_definitions(nglo_rt PRIVATE NGLO_RT_BUILDING)
set_target_properties(nglo_rt PROPERTIES
  CXX_VISIBILITY_PRESET hidden
  VISIBILITY_INLINES_HIDDEN ON
  POSITION_INDEPENDENT_CODE ON)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(nglo_rt PRIVATE -Wall -Wextra)
endif()

# Portable by default: the core is compiled for the baseline of the target architecture, and its
# dominant cost, NGL's MLP kernels, carries AVX2/FMA and AVX-512 versions picked at run time from
# the CPU (src/mlp.cpp), so wheels run everywhere at native speed. NGLO_RT_NATIVE=ON compiles
# everything for the build machine's CPU (-march=native) for builds that only run there:
# pip install . -C cmake.define.NGLO_RT_NATIVE=ON
option(NGLO_RT_NATIVE "Optimise the core for the build machine's CPU (-march=native)" OFF)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  # No implicit fused multiply-adds (GCC fuses by default in C++ wherever the target has FMA):
  # the kernels fuse explicitly, so portable and native builds give the same bits on a CPU.
  target_compile_options(nglo_rt PRIVATE -ffp-contract=off)
endif()
if(NGLO_RT_NATIVE AND CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  include(CheckCXXCompilerFlag)
  check_cxx_compiler_flag(-march=native NGLO_RT_HAS_MARCH_NATIVE)
  if(NGLO_RT_HAS_MARCH_NATIVE)
    target_compile_options(nglo_rt PRIVATE -march=native)
  else()
    message(WARNING "NGLO_RT_NATIVE: the compiler does not take -march=native; building portable")
  endif()
endif()

# Installed layout (inside the wheel: site-packages/nglo_rt/): lib/, include/, lib/cmake/nglo_rt/.
set(NGLO_RT_CMAKE_DIR ${CMAKE_INSTALL_LIBDIR}/cmake/nglo_rt)
install(TARGETS nglo_rt EXPORT nglo_rtTargets
  LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
  RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(FILES include/nglo_rt/nglo_rt.h include/nglo_rt/export.h include/nglo_rt/knn.hpp include/nglo_rt/pca.hpp
              include/nglo_rt/ngl.hpp include/nglo_rt/scales.hpp include/nglo_rt/estimator.hpp
              include/nglo_rt/cancel.hpp include/nglo_rt/tiled.hpp
              ${CMAKE_CURRENT_BINARY_DIR}/generated/nglo_rt/version.hpp
        DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/nglo_rt)
install(EXPORT nglo_rtTargets NAMESPACE nglo_rt:: DESTINATION ${NGLO_RT_CMAKE_DIR})
configure_package_config_file(cmake/nglo_rtConfig.cmake.in
  ${CMAKE_CURRENT_BINARY_DIR}/nglo_rtConfig.cmake INSTALL_DESTINATION ${NGLO_RT_CMAKE_DIR})
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/nglo_rtConfigVersion.cmake
  COMPATIBILITY SameMinorVersion)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/nglo_rtConfig.cmake
              ${CMAKE_CURRENT_BINARY_DIR}/nglo_rtConfigVersion.cmake
        DESTINATION ${NGLO_RT_CMAKE_DIR})
