# The engine, the tracker and the C API without LibTorch: built natively beside the full suite
# and for arm64 (scripts/arm64.sh), where they run under qemu. GoogleTest comes from Debian's
# sources when cross-compiling (its prebuilt libraries are the host's).
if(CMAKE_CROSSCOMPILING)
  set(INSTALL_GTEST OFF CACHE BOOL "" FORCE)
  set(BUILD_GMOCK OFF CACHE BOOL "" FORCE)
  add_subdirectory(/usr/src/googletest ${CMAKE_BINARY_DIR}/googletest EXCLUDE_FROM_ALL)
  set(gtest_target gtest_main)
else()
  find_package(GTest REQUIRED)
  set(gtest_target GTest::gtest_main)
endif()
include(GoogleTest)
file(GLOB srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_executable(test_portable ${srcs})
target_link_libraries(test_portable PRIVATE sage_runtime sage_capi ${gtest_target})
target_include_directories(test_portable PRIVATE ${PROJECT_SOURCE_DIR}/tests/support)
target_compile_definitions(test_portable PRIVATE SAGE_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  SAGE_SHARED_DIR="${PROJECT_SOURCE_DIR}/../shared")
gtest_discover_tests(test_portable DISCOVERY_TIMEOUT 120 PROPERTIES TIMEOUT 600 LABELS portable
  ENVIRONMENT ${SAGE_TEST_ENVIRONMENT})
