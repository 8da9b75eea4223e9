# bench_inference: inference speed of the engine's backends, the LibTorch modules and PyTorch eager
# (README "Performance").
add_executable(bench_inference ${CMAKE_CURRENT_SOURCE_DIR}/bench_inference.cpp)
target_link_libraries(bench_inference PRIVATE sage_model)
target_compile_definitions(bench_inference PRIVATE SAGE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
target_precompile_headers(bench_inference REUSE_FROM sage_pch)

# bench_ik: per-frame cost of the tracked-point lock.
add_executable(bench_ik ${CMAKE_CURRENT_SOURCE_DIR}/bench_ik.cpp)
target_link_libraries(bench_ik PRIVATE sage_geometry)
target_precompile_headers(bench_ik REUSE_FROM sage_pch)

# bench_training: training steps/s per stage, float32 against bf16 against PyTorch eager.
add_executable(bench_training ${CMAKE_CURRENT_SOURCE_DIR}/bench_training.cpp)
target_link_libraries(bench_training PRIVATE sage_train sage_render)
target_include_directories(bench_training PRIVATE ${PROJECT_SOURCE_DIR}/tests)
target_compile_definitions(bench_training PRIVATE SAGE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
target_precompile_headers(bench_training REUSE_FROM sage_pch)

# bench_contention: the engine's stream latency per thread count, quiet and beside busy threads.
add_executable(bench_contention ${CMAKE_CURRENT_SOURCE_DIR}/bench_contention.cpp)
target_link_libraries(bench_contention PRIVATE sage_model Threads::Threads)
target_precompile_headers(bench_contention REUSE_FROM sage_pch)

# knn_baseline: nearest training frames by the tracked points as a prediction, scored like sage eval.
add_executable(knn_baseline ${CMAKE_CURRENT_SOURCE_DIR}/knn_baseline.cpp)
target_link_libraries(knn_baseline PRIVATE sage_eval)
if(TARGET CLI11::CLI11)
  target_link_libraries(knn_baseline PRIVATE CLI11::CLI11)
endif()
target_precompile_headers(knn_baseline REUSE_FROM sage_pch)

# foot_lock_sweep: the foot lock's settings replayed on saved predictions, scored like sage eval.
add_executable(foot_lock_sweep ${CMAKE_CURRENT_SOURCE_DIR}/foot_lock_sweep.cpp)
target_link_libraries(foot_lock_sweep PRIVATE sage_eval)
if(TARGET CLI11::CLI11)
  target_link_libraries(foot_lock_sweep PRIVATE CLI11::CLI11)
endif()
target_precompile_headers(foot_lock_sweep REUSE_FROM sage_pch)
