# A client of the installed package: examples/replay.c built with find_package(sage).
cmake_minimum_required(VERSION 3.18)
project(sage_client LANGUAGES C)
find_package(sage 0.1 REQUIRED)
add_executable(replay ${SAGE_EXAMPLE})
target_link_libraries(replay PRIVATE sage::sage m)
