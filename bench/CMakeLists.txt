# bench_inference: inference speed of the fast, plain and PyTorch eager paths (README "Performance").
add_executable(bench_inference ${CMAKE_CURRENT_SOURCE_DIR}/bench_inference.cpp)
target_link_libraries(bench_inference PRIVATE sage_model)
target_compile_definitions(bench_inference PRIVATE SAGE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
target_precompile_headers(bench_inference REUSE_FROM sage_pch)

# bench_ik: per-frame cost of the tracked-point lock.
add_executable(bench_ik ${CMAKE_CURRENT_SOURCE_DIR}/bench_ik.cpp)
target_link_libraries(bench_ik PRIVATE sage_geometry)
target_precompile_headers(bench_ik REUSE_FROM sage_pch)
