# The `sage` Python module (pybind11): importable from build/python, installed into
# SAGE_PYTHON_INSTALL_DIR under the prefix; its pytest suite runs under ctest.
pybind11_add_module(sage_python MODULE NO_EXTRAS sage_python.cpp)
set_target_properties(sage_python PROPERTIES
  OUTPUT_NAME sage
  LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/python
  CXX_VISIBILITY_PRESET hidden)
target_link_libraries(sage_python PRIVATE sage_runtime sage_eval)

set(SAGE_PYTHON_INSTALL_DIR lib/python3/dist-packages CACHE STRING
    "Where `cmake --install` puts the Python module, relative to the prefix")
install(TARGETS sage_python LIBRARY DESTINATION ${SAGE_PYTHON_INSTALL_DIR})

if(SAGE_BUILD_TESTS)
  add_test(NAME python.pytest
           COMMAND ${PYTHON_EXECUTABLE} -m pytest -q -p no:cacheprovider ${CMAKE_CURRENT_SOURCE_DIR}/tests)
  # COST: ctest starts it first, beside the short tests, instead of last on its own.
  set_tests_properties(python.pytest PROPERTIES TIMEOUT 600 COST 1000 ENVIRONMENT
    "PYTHONPATH=${CMAKE_BINARY_DIR}/python;SAGE_BINARY=$<TARGET_FILE:sage>;SAGE_SOURCE_DIR=${PROJECT_SOURCE_DIR};OMP_NUM_THREADS=2;${SAGE_TEST_ENVIRONMENT}")
endif()
if(TARGET test_cli)  # its imported-model test runs the module
  add_dependencies(test_cli sage_python)
endif()
