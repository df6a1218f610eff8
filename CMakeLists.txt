# The one build of the project's C, run by the Python build backend (scikit-build-core) at
# `pip install` / `pip wheel`: the FMU binaries (RotaryPendulum, IHMPCController) for this machine
# and, when MinGW-w64 is installed, for win64 (a sub-build with cmake/mingw-w64.cmake); the step
# loop of the co-simulation master and the controller runtime that Python loads with ctypes.
# Everything is installed into the package ihmpc_pendulum_native (fmukit/installed.py finds it).
#
# Adding a C file: ihmpc_fmu/native/c/*.c is globbed (a file of the controller runtime, compiled with
# its flags into the FMU and the ctypes library); only an FMI-side file of the controller joins
# IHMPC_MODEL_SOURCES here and MODEL_SOURCES in ihmpc_fmu/native/build.py.  The flags below are the
# ones the FMUs' buildDescription.xml states (fmukit/build.py CFLAGS, ihmpc_fmu/native/build.py
# RUNTIME_FLAGS, DAQP_FLAGS; tests/test_native_build.py checks they agree).
cmake_minimum_required(VERSION 3.15)
project(ihmpc_pendulum_native LANGUAGES C)

option(FMU_BINARIES_ONLY "build the FMU binaries only (the win64 sub-build)" OFF)
option(NATIVE_WIN64 "cross-build the win64 FMU binaries when MinGW-w64 is found" ON)
set(NATIVE_PACKAGE ihmpc_pendulum_native)
set(CMAKE_C_FLAGS_RELEASE "")  # every target states its own optimization (bit for bit with Python)
set(CMAKE_C_FLAGS_DEBUG "")

if(WIN32)
  set(PLATFORM win64)
elseif(APPLE)
  set(PLATFORM darwin64)
else()
  set(PLATFORM linux64)
endif()
if(FMU_BINARIES_ONLY)
  set(FMU_DEST ${PLATFORM})
else()
  set(FMU_DEST ${NATIVE_PACKAGE}/${PLATFORM})
endif()

set(S ${CMAKE_CURRENT_SOURCE_DIR})
set(GLUE_FLAGS -std=c99 -O2 -ffp-contract=off -Wall -Wextra)
set(RUNTIME_FLAGS -O3 -std=c99 -ffp-contract=off -fno-builtin)
set(DAQP_FLAGS -O3 -DPROFILING -fassociative-math -fno-signed-zeros -fno-trapping-math)
if(WIN32)
  list(APPEND GLUE_FLAGS -D__USE_MINGW_ANSI_STDIO=1)
endif()

set(IHMPC_C ${S}/ihmpc_fmu/native/c)
set(IHMPC_MODEL_SOURCES ihmpc_fmu_model.c ihmpc_state_check.c)
file(GLOB IHMPC_ALL_SOURCES RELATIVE ${IHMPC_C} ${IHMPC_C}/*.c)
list(SORT IHMPC_ALL_SOURCES)
set(IHMPC_RUNTIME_SOURCES ${IHMPC_ALL_SOURCES})
list(REMOVE_ITEM IHMPC_RUNTIME_SOURCES ${IHMPC_MODEL_SOURCES})
list(TRANSFORM IHMPC_RUNTIME_SOURCES PREPEND ${IHMPC_C}/)
list(TRANSFORM IHMPC_MODEL_SOURCES PREPEND ${IHMPC_C}/)
file(GLOB DAQP_SOURCES ${IHMPC_C}/daqp/src/*.c)
list(SORT DAQP_SOURCES)

# ---------------------------------------------------------------- the FMU binaries
function(fmu_binary name)
  cmake_parse_arguments(F "" "" "SOURCES;INCLUDES" ${ARGN})
  add_library(${name} SHARED ${S}/fmukit/c/fmi2_glue.c ${F_SOURCES})
  set_target_properties(${name} PROPERTIES PREFIX "" POSITION_INDEPENDENT_CODE ON)
  target_compile_options(${name} PRIVATE ${GLUE_FLAGS})
  target_compile_definitions(${name} PRIVATE FK_MODEL=${name}_model)
  target_include_directories(${name} PRIVATE ${S}/fmukit/c ${S}/fmukit/c/fmi2 ${F_INCLUDES})
  if(WIN32)
    target_link_options(${name} PRIVATE -static -static-libgcc -static-libstdc++)
    target_link_libraries(${name} PRIVATE m winpthread)
  elseif(NOT APPLE)
    target_link_libraries(${name} PRIVATE m)
  endif()
  install(TARGETS ${name} RUNTIME DESTINATION ${FMU_DEST} LIBRARY DESTINATION ${FMU_DEST})
endfunction()

fmu_binary(RotaryPendulum SOURCES ${S}/plant_fmu/c/pendulum.c ${S}/plant_fmu/c/generated/rp_variables.c
           INCLUDES ${S}/plant_fmu/c ${S}/plant_fmu/c/generated)
fmu_binary(IHMPCController
           SOURCES ${IHMPC_MODEL_SOURCES} ${IHMPC_RUNTIME_SOURCES} ${DAQP_SOURCES}
                   ${IHMPC_C}/generated/ihmpc_variables.c
           INCLUDES ${IHMPC_C} ${IHMPC_C}/generated ${IHMPC_C}/daqp/include)
set_source_files_properties(${DAQP_SOURCES} PROPERTIES
                            COMPILE_OPTIONS "${DAQP_FLAGS};-D_POSIX_C_SOURCE=200809L")
set_source_files_properties(${IHMPC_RUNTIME_SOURCES} PROPERTIES
                            COMPILE_OPTIONS "${RUNTIME_FLAGS}")

if(FMU_BINARIES_ONLY)
  return()
endif()

# ---------------------------------------------------------------- what Python loads with ctypes
# the controller runtime (ihmpc_fmu/native/runtime.py), and the same timing daqp_solve alone (benchmarks);
# object libraries of their own: the FMU's objects are compiled with the FMU's flags
foreach(variant runtime runtime_timed)
  add_library(ihmpc_${variant}_daqp OBJECT ${DAQP_SOURCES})
  set_target_properties(ihmpc_${variant}_daqp PROPERTIES POSITION_INDEPENDENT_CODE ON)
  target_compile_options(ihmpc_${variant}_daqp PRIVATE ${DAQP_FLAGS})
  target_include_directories(ihmpc_${variant}_daqp PRIVATE ${IHMPC_C}/daqp/include ${IHMPC_C})
  add_library(ihmpc_${variant} SHARED ${IHMPC_RUNTIME_SOURCES} $<TARGET_OBJECTS:ihmpc_${variant}_daqp>)
  set_target_properties(ihmpc_${variant} PROPERTIES POSITION_INDEPENDENT_CODE ON)
  target_compile_options(ihmpc_${variant} PRIVATE ${RUNTIME_FLAGS} -Wall -Wextra)
  target_include_directories(ihmpc_${variant} PRIVATE ${IHMPC_C}/daqp/include ${IHMPC_C})
  target_link_libraries(ihmpc_${variant} PRIVATE m)
  install(TARGETS ihmpc_${variant} LIBRARY DESTINATION ${NATIVE_PACKAGE})
endforeach()
target_compile_definitions(ihmpc_runtime_timed PRIVATE IHMPC_TIME_DAQP)

# the master's step loop (cosim/fastloop.py)
add_library(master_loop SHARED ${S}/cosim/c/master_loop.c)
set_target_properties(master_loop PROPERTIES PREFIX "" POSITION_INDEPENDENT_CODE ON)
target_compile_options(master_loop PRIVATE -O2 -std=c99 -ffp-contract=off)
target_link_libraries(master_loop PRIVATE m)
install(TARGETS master_loop LIBRARY DESTINATION ${NATIVE_PACKAGE})

# the C shim in front of pythonfmu's binary in IHMPCControllerPy.fmu (ihmpc_fmu/fmu/build.py; Linux only)
if(NOT WIN32 AND NOT APPLE)
  add_library(IHMPCControllerPy_shim SHARED ${S}/ihmpc_fmu/fmu/shim.c)
  set_target_properties(IHMPCControllerPy_shim PROPERTIES PREFIX "" POSITION_INDEPENDENT_CODE ON)
  target_compile_options(IHMPCControllerPy_shim PRIVATE -O2 -pthread)
  target_include_directories(IHMPCControllerPy_shim PRIVATE ${S}/fmukit/c/fmi2)
  target_link_libraries(IHMPCControllerPy_shim PRIVATE ${CMAKE_DL_LIBS} pthread)
  install(TARGETS IHMPCControllerPy_shim LIBRARY DESTINATION ${NATIVE_PACKAGE})
endif()

# the floor of cosim bench: a minimal C host stepping two FMUs (cosim/bench/floor.py)
add_executable(floor_host ${S}/cosim/bench/c/floor_host.c)
target_compile_options(floor_host PRIVATE -O2 -std=c99)
target_include_directories(floor_host PRIVATE ${S}/fmukit/c/fmi2)
target_link_libraries(floor_host PRIVATE ${CMAKE_DL_LIBS} m)
install(TARGETS floor_host RUNTIME DESTINATION ${NATIVE_PACKAGE})

# ---------------------------------------------------------------- win64, with MinGW-w64 when present
set(BUILT_PLATFORMS ${PLATFORM})
find_program(MINGW_CC x86_64-w64-mingw32-gcc)
if(NATIVE_WIN64 AND MINGW_CC AND NOT WIN32)
  include(ExternalProject)
  ExternalProject_Add(win64
    SOURCE_DIR ${S}
    BINARY_DIR ${CMAKE_BINARY_DIR}/win64
    INSTALL_DIR ${CMAKE_BINARY_DIR}/win64-install
    CMAKE_ARGS -DCMAKE_TOOLCHAIN_FILE=${S}/cmake/mingw-w64.cmake -DFMU_BINARIES_ONLY=ON
               -DCMAKE_BUILD_TYPE=Release -DCMAKE_INSTALL_PREFIX=<INSTALL_DIR>
    BUILD_ALWAYS ON)
  install(DIRECTORY ${CMAKE_BINARY_DIR}/win64-install/win64 DESTINATION ${NATIVE_PACKAGE}
          FILES_MATCHING PATTERN "*.dll")
  list(APPEND BUILT_PLATFORMS win64)
  message(STATUS "win64 FMU binaries: cross-built with ${MINGW_CC}")
else()
  message(STATUS "win64 FMU binaries: not built (no x86_64-w64-mingw32-gcc; Debian: gcc-mingw-w64-x86-64)")
endif()

# ---------------------------------------------------------------- the manifest (fmukit/installed.py)
# the hash of the C sources built, so that a run after an edited source says to reinstall
set(SOURCE_TEXT "")
set(NATIVE_INPUTS "")
foreach(dir fmukit/c plant_fmu/c ihmpc_fmu/native/c ihmpc_fmu/fmu cosim/c cosim/bench/c)
  file(GLOB_RECURSE found RELATIVE ${S} ${S}/${dir}/*.c ${S}/${dir}/*.h)
  list(APPEND NATIVE_INPUTS ${found})
endforeach()
list(REMOVE_DUPLICATES NATIVE_INPUTS)
list(SORT NATIVE_INPUTS)
foreach(f ${NATIVE_INPUTS})
  file(SHA256 ${S}/${f} h)
  string(APPEND SOURCE_TEXT "${f}=${h}\n")
endforeach()
string(SHA256 SOURCE_HASH "${SOURCE_TEXT}")
list(JOIN BUILT_PLATFORMS ";" PLATFORM_TEXT)
file(WRITE ${CMAKE_BINARY_DIR}/manifest.txt
     "hash=${SOURCE_HASH}\nplatforms=${PLATFORM_TEXT}\ncompiler=${CMAKE_C_COMPILER}\n")
file(WRITE ${CMAKE_BINARY_DIR}/__init__.py
     "\"\"\"The project's compiled parts, built at install by CMakeLists.txt (see fmukit.installed).\"\"\"\n")
install(FILES ${CMAKE_BINARY_DIR}/manifest.txt ${CMAKE_BINARY_DIR}/__init__.py DESTINATION ${NATIVE_PACKAGE})
