cmake_minimum_required(VERSION 3.21)

# The version lives in pyproject.toml only; scikit-build-core passes it, plain CMake reads it.
if(DEFINED SKBUILD_PROJECT_VERSION)
  set(NGLO_RT_VERSION "${SKBUILD_PROJECT_VERSION}")
else()
  file(STRINGS "${CMAKE_CURRENT_SOURCE_DIR}/pyproject.toml" _version_line
       REGEX "^version *= *\"[0-9.]+\"")
  string(REGEX MATCH "[0-9.]+" NGLO_RT_VERSION "${_version_line}")
endif()

project(nglo_rt VERSION ${NGLO_RT_VERSION} LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release)
endif()

if(SKBUILD)
  # Fixed layout inside the wheel, so the Python side knows where lib/ and the CMake config are.
  set(CMAKE_INSTALL_LIBDIR lib CACHE PATH "" FORCE)
  set(CMAKE_INSTALL_INCLUDEDIR include CACHE PATH "" FORCE)
endif()
add_subdirectory(cpp)

if(SKBUILD)
  add_subdirectory(python/bindings)
endif()
