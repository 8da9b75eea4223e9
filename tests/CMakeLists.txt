find_package(GTest REQUIRED)
include(GoogleTest)

# One test executable per folder tests/<concern>/, linked against that concern's library.
# Tests find fixtures through SAGE_SOURCE_DIR and ../shared through SAGE_SHARED_DIR.
function(sage_test_suite concern)
  cmake_parse_arguments(ARG "" "" "LIBS" ${ARGN})
  if(NOT ARG_LIBS)
    set(ARG_LIBS sage_${concern})
  endif()
  file(GLOB srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${concern}/*.cpp)
  if(NOT srcs)
    return()
  endif()
  add_executable(test_${concern} ${srcs} ${CMAKE_CURRENT_SOURCE_DIR}/support/test_main.cpp)
  target_link_libraries(test_${concern} PRIVATE ${ARG_LIBS} GTest::gtest)
  target_include_directories(test_${concern} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/support)
  target_compile_definitions(test_${concern} PRIVATE
    SAGE_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
    SAGE_SHARED_DIR="${PROJECT_SOURCE_DIR}/../shared"
    SAGE_BINARY="$<TARGET_FILE:sage>")
  target_precompile_headers(test_${concern} REUSE_FROM sage_pch)
  # Unity batches include the files, so GCC takes their fixtures in anonymous namespaces for
  # types of a header.
  target_compile_options(test_${concern} PRIVATE -Wno-subobject-linkage)
  gtest_discover_tests(test_${concern} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600
    ENVIRONMENT ${SAGE_TEST_ENVIRONMENT})
endfunction()

foreach(concern geometry io data model eval dist train render)
  sage_test_suite(${concern})
endforeach()
# Libraries without LibTorch; their tests share the suites' precompiled torch header all the same.
foreach(concern core format)
  sage_test_suite(${concern} LIBS sage_${concern} sage_common)
endforeach()
# The engine against the LibTorch modules (its reference), on the model tests' tiny model.
sage_test_suite(engine LIBS sage_engine sage_model)
target_include_directories(test_engine PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/model)

# The tracker (no LibTorch) against whole-sequence inference through the LibTorch modules; the
# suite also covers the C API.
sage_test_suite(runtime LIBS sage_runtime sage_eval)
if(TARGET test_runtime)
  target_link_libraries(test_runtime PRIVATE sage_capi)
  add_dependencies(test_runtime sage_replay)  # the replay example's output is read back
  if(SAGE_CSHARP_REPLAY)  # the C# binding's replay is compared with the C example's
    target_compile_definitions(test_runtime PRIVATE SAGE_CSHARP_REPLAY="${SAGE_CSHARP_REPLAY}")
    add_dependencies(test_runtime sage_csharp)
  endif()
endif()

# End-to-end tests of the `sage` command itself (tests/cli/): they run the built binary.
sage_test_suite(cli LIBS sage_train sage_runtime sage_render)
if(TARGET test_cli)
  # The imported-model test runs every runtime path: the replay example, C# and Python
  # (python/CMakeLists.txt adds the module).
  add_dependencies(test_cli sage sage_replay)
  if(SAGE_CSHARP_REPLAY)
    target_compile_definitions(test_cli PRIVATE SAGE_CSHARP_REPLAY="${SAGE_CSHARP_REPLAY}")
    add_dependencies(test_cli sage_csharp)
  endif()
endif()

# glTF as engines and the web read it: the Khronos validator and three.js's GLTFLoader in
# headless Chromium (tests/web; skipped without node, its npm packages or Chromium).
add_test(NAME web.gltf COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/web/gltf_test.sh $<TARGET_FILE:sage>
         ${PROJECT_SOURCE_DIR} ${CMAKE_CURRENT_BINARY_DIR}/web)
set_tests_properties(web.gltf PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 300 ENVIRONMENT
  "OMP_NUM_THREADS=2;${SAGE_TEST_ENVIRONMENT}")

# The installed package (cmake --install): libsage.so, include/sage/, sage.pc and sageConfig.cmake
# used by out-of-tree clients of examples/replay.c.
add_test(NAME install.package
         COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/install/install_check.sh ${PROJECT_BINARY_DIR}
                 ${PROJECT_SOURCE_DIR}/models/sage-small.sage ${PROJECT_SOURCE_DIR}/examples/walk-elderly.csv)
set_tests_properties(install.package PROPERTIES TIMEOUT 600 COST 500 ENVIRONMENT ${SAGE_TEST_ENVIRONMENT})

# Every C and C++ file in the style of the root .clang-format (scripts/format.sh fixes them).
find_program(SAGE_CLANG_FORMAT NAMES clang-format clang-format-14)
if(SAGE_CLANG_FORMAT AND EXISTS ${PROJECT_SOURCE_DIR}/.git)
  add_test(NAME format.check COMMAND ${PROJECT_SOURCE_DIR}/scripts/format.sh --check)
  set_tests_properties(format.check PROPERTIES TIMEOUT 120 ENVIRONMENT CLANG_FORMAT=${SAGE_CLANG_FORMAT})
endif()
