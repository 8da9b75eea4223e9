# Unity builds for the main and the hardening build alike: a folder's files compile as one
# (batches of 8), so LibTorch's and GoogleTest's templates are instantiated once per batch
# instead of once per file (halves a cold build). -DCMAKE_UNITY_BUILD=OFF compiles file by file.
# The kernels compile alone: each defines its own instruction-set attributes and helpers.
if(NOT DEFINED CMAKE_UNITY_BUILD)
  set(CMAKE_UNITY_BUILD ON)
endif()
set(CMAKE_UNITY_BUILD_BATCH_SIZE 8)
set_source_files_properties(${CMAKE_CURRENT_LIST_DIR}/../src/engine/cpu_kernels.cpp
  ${CMAKE_CURRENT_LIST_DIR}/../src/engine/cpu_kernels_avx2.cpp PROPERTIES SKIP_UNITY_BUILD_INCLUSION ON)
