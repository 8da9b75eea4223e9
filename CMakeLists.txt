cmake_minimum_required(VERSION 3.18)
# The release and the ABI are include/sage/sage.h's SAGE_VERSION_MAJOR/MINOR/PATCH and
# SAGE_ABI_VERSION: one place for the numbers a program sees at compile time and at run time.
file(STRINGS include/sage/sage.h sage_h_versions REGEX "^#define SAGE_(VERSION_[A-Z]+|ABI_VERSION) [0-9]+$")
foreach(line IN LISTS sage_h_versions)
  string(REGEX MATCH "^#define (SAGE_[A-Z_]+) ([0-9]+)$" matched "${line}")
  set(${CMAKE_MATCH_1} ${CMAKE_MATCH_2})
endforeach()
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS include/sage/sage.h)
project(sage VERSION ${SAGE_VERSION_MAJOR}.${SAGE_VERSION_MINOR}.${SAGE_VERSION_PATCH} LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
include(GNUInstallDirs)
# -fPIC everywhere (not CMake's PIC property, which adds -fPIE to executables and so
# invalidates the shared precompiled header): the C API shared library links the static ones.
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

include(cmake/unity_build.cmake)

option(SAGE_BUILD_TESTS "Build the test suite" ON)
option(SAGE_BUILD_BENCH "Build the benchmarks" ON)
option(SAGE_BUILD_PYTHON "Build the Python module (needs pybind11)" ON)
# OFF: only what needs no LibTorch (the engine, the tracker, libsage.so, the replay example and
# the portable tests), as for arm64 (cmake/aarch64-linux-gnu.cmake).
option(SAGE_LIBTORCH "Build training, evaluation, the CLI and the tests that need LibTorch" ON)

# LibTorch: Debian's libtorch-dev by default; on a CUDA machine pass
# -DCMAKE_PREFIX_PATH=$(python3 -c 'import torch; print(torch.utils.cmake_prefix_path)').
if(SAGE_LIBTORCH)
  find_package(Torch REQUIRED)
endif()
find_package(ZLIB REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(CLI11 QUIET CONFIG)
find_package(Threads REQUIRED)

# Every library links sage_base: common flags, include paths, zlib and JSON. The libraries that
# use LibTorch link sage_common instead, which adds it and the shared precompiled torch header
# (torch/torch.h costs ~20 s per file without it). core, format and engine need no LibTorch.
add_library(sage_base INTERFACE)
target_include_directories(sage_base INTERFACE
  ${PROJECT_SOURCE_DIR}/include ${PROJECT_SOURCE_DIR}/src)
target_link_libraries(sage_base INTERFACE ZLIB::ZLIB nlohmann_json::nlohmann_json Threads::Threads)
target_compile_definitions(sage_base INTERFACE SAGE_VERSION="${PROJECT_VERSION}")
target_compile_options(sage_base INTERFACE -fPIC -Wall -Wextra -Wno-unused-parameter)
if(SAGE_LIBTORCH)
  add_library(sage_common INTERFACE)
  target_link_libraries(sage_common INTERFACE sage_base ${TORCH_LIBRARIES})
  add_library(sage_pch OBJECT cmake/pch_anchor.cpp)
  target_link_libraries(sage_pch PUBLIC sage_common)
  target_precompile_headers(sage_pch PUBLIC <torch/torch.h> <string> <vector> <map> <memory>)
endif()

# One static library per concern; a file in src/<concern>/ joins its library automatically.
# NO_TORCH: the library must build without LibTorch (the engine and what it reads files with).
function(sage_concern_library name)
  cmake_parse_arguments(ARG "NO_TORCH" "" "DEPS" ${ARGN})
  file(GLOB_RECURSE srcs CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/src/${name}/*.cpp)
  if(NOT srcs)
    set(srcs ${PROJECT_SOURCE_DIR}/cmake/pch_anchor.cpp)
  endif()
  add_library(sage_${name} STATIC ${srcs})
  if(ARG_NO_TORCH)
    target_link_libraries(sage_${name} PUBLIC sage_base ${ARG_DEPS})
  else()
    target_link_libraries(sage_${name} PUBLIC sage_common ${ARG_DEPS})
    target_precompile_headers(sage_${name} REUSE_FROM sage_pch)
  endif()
endfunction()

find_package(OpenMP REQUIRED COMPONENTS CXX)
sage_concern_library(core     NO_TORCH)
sage_concern_library(format   NO_TORCH DEPS sage_core)
# The inference engine: C++17 and OpenMP only (src/engine/model.h, stream.h).
sage_concern_library(engine   NO_TORCH DEPS sage_format)
# PRIVATE: -fopenmp stays in the engine's files (a static library still passes libgomp on to
# whatever links it); elsewhere it would not match the precompiled torch header.
target_link_libraries(sage_engine PRIVATE OpenMP::OpenMP_CXX)
target_compile_options(sage_engine PRIVATE -O3)
# The streaming tracker (include/sage/tracker.h) on the engine alone.
sage_concern_library(runtime  NO_TORCH DEPS sage_engine)

# libsage.so: the C API (include/sage/sage.h) for engines, on the tracker and the engine only
# (no LibTorch): it exports the sage_* functions and nothing else (cmake/libsage.map).
add_library(sage_capi OBJECT ${PROJECT_SOURCE_DIR}/src/capi/c_api.cpp)
target_link_libraries(sage_capi PUBLIC sage_runtime)
target_compile_definitions(sage_capi PRIVATE SAGE_BUILDING_LIBRARY)
add_library(sage_shared SHARED $<TARGET_OBJECTS:sage_capi>)
# The soname is libsage.so.<SAGE_ABI_VERSION>. The rule: SAGE_ABI_VERSION goes up by one with any
# incompatible ABI change (a function removed or its parameters or meaning changed, a struct's
# layout changed other than fields appended to sage_options with their size added to the sizes
# c_api.cpp takes), so that a program built against the old header never loads the new library.
# Compatible changes (new functions, appended options) keep it; c_api.cpp's static_asserts catch
# a layout change.
set_target_properties(sage_shared PROPERTIES OUTPUT_NAME sage VERSION ${PROJECT_VERSION}
  SOVERSION ${SAGE_ABI_VERSION})
target_link_libraries(sage_shared PRIVATE sage_runtime OpenMP::OpenMP_CXX)
target_link_options(sage_shared PRIVATE -Wl,--version-script=${PROJECT_SOURCE_DIR}/cmake/libsage.map
  -Wl,--as-needed -Wl,--gc-sections)
set_target_properties(sage_shared PROPERTIES LINK_DEPENDS ${PROJECT_SOURCE_DIR}/cmake/libsage.map)
target_include_directories(sage_shared INTERFACE $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
set_target_properties(sage_shared PROPERTIES EXPORT_NAME sage)
add_executable(sage_replay ${PROJECT_SOURCE_DIR}/examples/replay.c)
target_include_directories(sage_replay PRIVATE ${PROJECT_SOURCE_DIR}/include)
target_link_libraries(sage_replay PRIVATE sage_shared m)

if(SAGE_LIBTORCH)
  sage_concern_library(geometry DEPS sage_engine)
  sage_concern_library(io       DEPS sage_geometry sage_format)
  sage_concern_library(data     DEPS sage_io)
  sage_concern_library(model    DEPS sage_io sage_engine sage_data)
  sage_concern_library(eval     DEPS sage_data sage_model)
  # Data-parallel training on c10d (LibTorch's TCPStore, Gloo and, in a CUDA build, NCCL).
  sage_concern_library(dist     DEPS sage_core)
  if(TARGET torch_cuda)
    target_compile_definitions(sage_dist PRIVATE SAGE_WITH_NCCL USE_C10D_NCCL)
  endif()
  sage_concern_library(train    DEPS sage_eval sage_render sage_dist)
  sage_concern_library(render   DEPS sage_data)
  # The viewer's page template and three.js travel inside the binary (no network at build or run).
  include(cmake/embed_assets.cmake)
  sage_embed_asset(sage_render three_js ${PROJECT_SOURCE_DIR}/third_party/three/three.min.js)
  sage_embed_asset(sage_render viewer_html ${PROJECT_SOURCE_DIR}/web/viewer.html)

  # The `sage` command: every tools/sage/*.cpp registers its own subcommand.
  file(GLOB sage_cli_srcs CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/tools/sage/*.cpp)
  add_executable(sage ${sage_cli_srcs})
  target_link_libraries(sage PRIVATE sage_train sage_runtime sage_render)
  target_precompile_headers(sage REUSE_FROM sage_pch)
  if(TARGET CLI11::CLI11)
    target_link_libraries(sage PRIVATE CLI11::CLI11)
  endif()
endif()

# `cmake --install`: libsage.so with include/sage/, sage.pc and sageConfig.cmake (sage::sage),
# the `sage` command and its presets (find_preset looks in <prefix>/share/sage/configs).
include(CMakePackageConfigHelpers)
install(TARGETS sage_shared EXPORT sageTargets LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(DIRECTORY include/sage DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(EXPORT sageTargets NAMESPACE sage:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/sage)
configure_package_config_file(cmake/sageConfig.cmake.in ${PROJECT_BINARY_DIR}/sageConfig.cmake
  INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/sage)
write_basic_package_version_file(${PROJECT_BINARY_DIR}/sageConfigVersion.cmake
  COMPATIBILITY SameMinorVersion)
install(FILES ${PROJECT_BINARY_DIR}/sageConfig.cmake ${PROJECT_BINARY_DIR}/sageConfigVersion.cmake
  DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/sage)
configure_file(cmake/sage.pc.in ${PROJECT_BINARY_DIR}/sage.pc @ONLY)
install(FILES ${PROJECT_BINARY_DIR}/sage.pc DESTINATION ${CMAKE_INSTALL_LIBDIR}/pkgconfig)
if(SAGE_LIBTORCH)
  install(TARGETS sage RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
  install(DIRECTORY configs/ DESTINATION ${CMAKE_INSTALL_DATADIR}/sage/configs FILES_MATCHING PATTERN "*.json")
endif()

# Every test's environment. ctest runs tests side by side (-j), each with its own OpenMP team:
# threads that spin while they wait take the cores the other tests' threads need (a training
# test took 7x longer), so waiting threads sleep.
set(SAGE_TEST_ENVIRONMENT OMP_WAIT_POLICY=passive)
# The engine's tests that need no LibTorch, on every platform the engine builds for.
if(SAGE_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests/portable)
endif()
if(NOT SAGE_LIBTORCH)
  return()
endif()

# The C# (Unity) binding's Mono check; before tests/, which reads SAGE_CSHARP_REPLAY.
add_subdirectory(bindings/unity)
if(SAGE_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(SAGE_BUILD_PYTHON)
  if(NOT DEFINED PYTHON_EXECUTABLE AND EXISTS /usr/bin/python3)
    set(PYTHON_EXECUTABLE /usr/bin/python3)  # Debian's, with its numpy and pytest
  endif()
  find_package(pybind11 CONFIG QUIET)
  if(pybind11_FOUND)
    add_subdirectory(python)
  else()
    message(STATUS "pybind11 not found: the Python module is not built (scripts/setup.sh installs it)")
  endif()
endif()
if(SAGE_BUILD_BENCH AND EXISTS ${PROJECT_SOURCE_DIR}/bench/CMakeLists.txt)
  add_subdirectory(bench)
endif()
