# The C# binding's console check (Tests/ReplayCheck.cs, run by tests/runtime/
# test_csharp_binding.cpp), compiled with Mono's mcs where Mono is installed. The binding itself is
# compiled by Unity from Runtime/.
find_program(MCS mcs)
find_program(MONO mono)
if(MCS AND MONO)
  set(replay_check ${CMAKE_BINARY_DIR}/ReplayCheck.exe)
  set(sources ${CMAKE_CURRENT_SOURCE_DIR}/Runtime/Sage.cs
              ${CMAKE_CURRENT_SOURCE_DIR}/Tests/ReplayCheck.cs)
  # C# 7.2 for `in` parameters (Unity's compiler has it too); the .config maps "sage" to
  # libsage.so beside the exe.
  add_custom_command(
    OUTPUT ${replay_check} ${replay_check}.config
    COMMAND ${MCS} -unsafe -optimize -langversion:7.2 -nologo -out:${replay_check} ${sources}
    COMMAND ${CMAKE_COMMAND} -E copy ${CMAKE_CURRENT_SOURCE_DIR}/Tests/ReplayCheck.exe.config
            ${replay_check}.config
    DEPENDS ${sources} ${CMAKE_CURRENT_SOURCE_DIR}/Tests/ReplayCheck.exe.config
    COMMENT "Compiling the C# binding's ReplayCheck.exe"
    VERBATIM)
  add_custom_target(sage_csharp DEPENDS ${replay_check} ${replay_check}.config)
  set(SAGE_CSHARP_REPLAY ${replay_check} PARENT_SCOPE)
else()
  message(STATUS "mcs or mono not found: the C# binding's test (CSharpBinding.*) is skipped")
endif()
