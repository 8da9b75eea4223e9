# sage_bench: inference speed of the fast, plain and PyTorch eager paths (README "Performance").
add_executable(sage_bench ${CMAKE_CURRENT_SOURCE_DIR}/bench_inference.cpp)
target_link_libraries(sage_bench PRIVATE sage_model)
target_compile_definitions(sage_bench PRIVATE SAGE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
target_precompile_headers(sage_bench REUSE_FROM sage_pch)
