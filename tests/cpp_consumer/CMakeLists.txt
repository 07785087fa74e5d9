# A stand-alone program that embeds nglo_rt through its installed CMake package.
# Configure with -Dnglo_rt_DIR="$(python -m nglo_rt --cmake-dir)".
cmake_minimum_required(VERSION 3.21)
project(nglo_rt_consumer LANGUAGES C CXX)

find_package(nglo_rt CONFIG REQUIRED)

add_executable(knn_consumer knn_consumer.c)
target_link_libraries(knn_consumer PRIVATE nglo_rt::nglo_rt m)  # m: sqrt in the check

add_executable(estimate_consumer estimate_consumer.cpp)
target_compile_features(estimate_consumer PRIVATE cxx_std_17)
target_link_libraries(estimate_consumer PRIVATE nglo_rt::nglo_rt)
