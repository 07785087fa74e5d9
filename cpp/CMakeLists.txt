# libnglo_rt: the plain C++17 core (no Python), shared, with a C API and a CMake package config.
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

# nanoflann from the system package manager (Debian: libnanoflann-dev). The code uses the 1.4 API
# (bookworm's package); 1.5 renamed the search-parameter types, so newer versions are refused here.
find_package(nanoflann 1.4 CONFIG QUIET)
if(NOT nanoflann_FOUND)
  message(FATAL_ERROR
    "nanoflann 1.4.x not found. Install it from the system package manager, e.g. on Debian "
    "bookworm: apt-get install libnanoflann-dev (or point nanoflann_DIR at its CMake config).")
endif()
if(nanoflann_VERSION VERSION_GREATER_EQUAL 1.5)
  message(FATAL_ERROR
    "nanoflann ${nanoflann_VERSION} found at ${nanoflann_DIR}, but nglo_rt needs the 1.4 API "
    "(Debian bookworm's libnanoflann-dev 1.4.3).")
endif()
find_package(Threads REQUIRED)

# onnxruntime's C API headers, compile time only (the library is loaded at run time with dlopen,
# see src/ort_runtime.hpp). Debian trixie's libonnxruntime-dev ships them; .ci/get-onnxruntime-headers
# unpacks that package into build/deps/ on machines whose release lacks it.
find_path(NGLO_RT_ORT_INCLUDE_DIR onnxruntime_c_api.h
  HINTS ${PROJECT_SOURCE_DIR}/build/deps/onnxruntime/usr/include/onnxruntime
  PATH_SUFFIXES onnxruntime)
if(NOT NGLO_RT_ORT_INCLUDE_DIR)
  message(FATAL_ERROR
    "onnxruntime_c_api.h not found. Install Debian's libonnxruntime-dev (trixie and later), or run "
    ".ci/get-onnxruntime-headers (unpacks it into build/deps/), or set NGLO_RT_ORT_INCLUDE_DIR.")
endif()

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
  src/gvo.cpp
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

# The package is built where it runs (pip install from source), so by default the core uses the
# build machine's vector units (AVX2/FMA roughly halve NGL's fitting time). Turn off for wheels
# meant for other machines: pip install . -C cmake.define.NGLO_RT_NATIVE=OFF
option(NGLO_RT_NATIVE "Optimise the core for the build machine's CPU (-march=native)" ON)
if(NGLO_RT_NATIVE AND CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  include(CheckCXXCompilerFlag)
  check_cxx_compiler_flag(-march=native NGLO_RT_HAS_MARCH_NATIVE)
  if(NGLO_RT_HAS_MARCH_NATIVE)
    target_compile_options(nglo_rt PRIVATE -march=native)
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
              include/nglo_rt/cancel.hpp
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
