# Hardening builds of the parsers, with clang, apart from the main build (another compiler and
# other flags). Everything here is under AddressSanitizer and UndefinedBehaviorSanitizer:
#   fuzz_<parser>     libFuzzer targets: BVH, npy, zip/npz, tracker CSV/JSON, torch checkpoints,
#                     model configurations, whole model files as the engine loads them, and
#                     training configurations
#   make_fuzz_seeds   writes the seeds no editor makes (a complete tiny model file)
#   sanitized_tests   the io, geometry and recording unit tests
# scripts/hardening.sh builds and runs both (.ci/run calls it):
#   cmake -S fuzz -B build-fuzz -G Ninja -DCMAKE_CXX_COMPILER=clang++
cmake_minimum_required(VERSION 3.18)
project(sage_hardening LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "the hardening build needs clang (libFuzzer): -DCMAKE_CXX_COMPILER=clang++")
endif()

find_package(Torch REQUIRED)
find_package(ZLIB REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(GTest REQUIRED)
find_package(Threads REQUIRED)

set(SAGE_ROOT ${CMAKE_CURRENT_SOURCE_DIR}/..)
include(${SAGE_ROOT}/cmake/unity_build.cmake)
set(SANITIZERS -fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer)

# The parsing concerns only: core, format, io, geometry and the engine they stand on.
file(GLOB parser_srcs CONFIGURE_DEPENDS ${SAGE_ROOT}/src/core/*.cpp ${SAGE_ROOT}/src/engine/*.cpp ${SAGE_ROOT}/src/geometry/*.cpp
     ${SAGE_ROOT}/src/io/*.cpp ${SAGE_ROOT}/src/format/*.cpp)
add_library(sage_parsers STATIC ${parser_srcs})
target_include_directories(sage_parsers PUBLIC ${SAGE_ROOT}/include ${SAGE_ROOT}/src)
target_link_libraries(sage_parsers PUBLIC ${TORCH_LIBRARIES} ZLIB::ZLIB
                      nlohmann_json::nlohmann_json Threads::Threads)
target_compile_options(sage_parsers PUBLIC ${SANITIZERS} -O1 -g -fsanitize=fuzzer-no-link)
target_link_options(sage_parsers PUBLIC ${SANITIZERS})
target_precompile_headers(sage_parsers PRIVATE <ATen/ATen.h> <string> <vector> <map>)

foreach(parser bvh npy zip recording checkpoint model_config model_file train_config)
  add_executable(fuzz_${parser} fuzz_${parser}.cpp)
  target_link_libraries(fuzz_${parser} PRIVATE sage_parsers)
  target_link_options(fuzz_${parser} PRIVATE -fsanitize=fuzzer)
endforeach()
# The training configuration's reader stands alone (JSON and errors only).
target_sources(fuzz_train_config PRIVATE ${SAGE_ROOT}/src/train/train_config.cpp)
add_executable(make_fuzz_seeds make_fuzz_seeds.cpp)
target_link_libraries(make_fuzz_seeds PRIVATE sage_parsers)

file(GLOB test_srcs CONFIGURE_DEPENDS ${SAGE_ROOT}/tests/io/*.cpp ${SAGE_ROOT}/tests/format/*.cpp
     ${SAGE_ROOT}/tests/geometry/*.cpp)
add_executable(sanitized_tests ${test_srcs} ${SAGE_ROOT}/tests/eval/test_recording.cpp
               ${SAGE_ROOT}/tests/support/test_main.cpp)
target_link_libraries(sanitized_tests PRIVATE sage_parsers GTest::gtest)
target_include_directories(sanitized_tests PRIVATE ${SAGE_ROOT}/tests/support)
target_compile_definitions(sanitized_tests PRIVATE SAGE_SOURCE_DIR="${SAGE_ROOT}"
                           SAGE_SHARED_DIR="${SAGE_ROOT}/../shared")
target_precompile_headers(sanitized_tests PRIVATE <torch/torch.h> <string> <vector>)
