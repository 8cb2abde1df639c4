cmake_minimum_required(VERSION 3.18...3.29)
project(metadeform_core LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.9 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(nanobind CONFIG REQUIRED)
find_package(TBB REQUIRED)
# OpenVDB: an install ships FindOpenVDB.cmake in <prefix>/<libdir>/cmake/OpenVDB (Debian's
# libopenvdb-dev in /usr/lib/<arch>/cmake/OpenVDB); it needs Boost iostreams. Looked for under
# OpenVDB_ROOT and each CMAKE_PREFIX_PATH prefix first, then the system's folders (README).
set(MD_ENV_OPENVDB_ROOT "$ENV{OpenVDB_ROOT}")
foreach(prefix IN LISTS OpenVDB_ROOT MD_ENV_OPENVDB_ROOT CMAKE_PREFIX_PATH)
  list(APPEND CMAKE_MODULE_PATH ${prefix}/lib/cmake/OpenVDB ${prefix}/lib64/cmake/OpenVDB
       ${prefix}/lib/${CMAKE_LIBRARY_ARCHITECTURE}/cmake/OpenVDB)
endforeach()
list(APPEND CMAKE_MODULE_PATH /usr/lib/${CMAKE_LIBRARY_ARCHITECTURE}/cmake/OpenVDB /usr/lib/cmake/OpenVDB
     /usr/local/lib/cmake/OpenVDB)
find_package(OpenVDB REQUIRED)

# The package is built for any CPU of its architecture (a wheel, a shared install): the module
# for x86-64-v2 (SSE4.2, POPCNT: any x86-64 CPU since 2009), the kernels also for AVX2 and AVX-512,
# chosen at import (src/kernels.h). METADEFORM_NATIVE=ON builds everything for the building
# machine's CPU instead (-march=native, one kernel target; the binary may not run elsewhere):
#   pip install . -Ccmake.define.METADEFORM_NATIVE=ON   (or make METADEFORM_NATIVE=ON)
option(METADEFORM_NATIVE "Compile for the building machine's CPU only (-march=native), no dispatch" OFF)
if(METADEFORM_NATIVE)
  set(MD_MODULE_ARCH -march=native)
  set(MD_KERNEL_TARGETS native)
  set(MD_ARCH_native -march=native)
elseif(CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$")
  set(MD_MODULE_ARCH -march=x86-64-v2)
  set(MD_KERNEL_TARGETS baseline avx2 avx512)  # narrowest first (the link order: see below)
  set(MD_ARCH_baseline -march=x86-64-v2)
  set(MD_ARCH_avx2 -march=x86-64-v3)    # AVX2, FMA, BMI1/2, F16C, LZCNT, MOVBE
  # AVX-512 F, BW, CD, DQ, VL; scheduled for Zen 3/4 (-mtune changes the choice and order of the
  # instructions, not the set: the kernels run on every AVX-512 CPU). With GCC's generic tuning the
  # kernels' small-K rows ran 5-12 % slower than -march=native on a Zen 4 machine, with it 0-2 %.
  set(MD_ARCH_avx512 -march=x86-64-v4 -mtune=znver3)
else()  # the compiler's default for the architecture (aarch64: NEON)
  set(MD_MODULE_ARCH "")
  set(MD_KERNEL_TARGETS baseline)
  set(MD_ARCH_baseline "")
endif()
# The compiler's default contraction of a * b + c into a fused multiply-add (GCC's and Clang's
# GNU mode: where the target has FMA, the AVX2 and AVX-512 kernels and a native build): without
# it the kernels ran 10-20 % slower than the native build. So the targets agree to rounding (the
# tests: 1e-12 in float64), not to the bit.
set(MD_OPTIONS -O3 -fno-math-errno -Wall -Wextra -Wno-unused-parameter
               $<$<CXX_COMPILER_ID:GNU>:-Wno-psabi>)  # simd.h passes vectors between inline functions

# The kernel objects, one per target, from one source (src/kernels.cpp, its namespace md::<target>).
# Each is partly linked into one relocatable object whose functions are all made local but its
# table (md_kernels_<target>): every inline function of the shared headers it compiled for its
# target (std::, TBB, the kinds' distances, ...) stays its own, and no other object's call can
# reach it (COMDAT folding would otherwise keep one copy, maybe a wider target's, for all). Their
# data (static locals, template statics, vtables) stay shared, the first definition in link
# order (the module's own, then the narrowest target's) kept.
set(MD_KERNEL_OBJECTS "")
foreach(t IN LISTS MD_KERNEL_TARGETS)
  add_library(md_kernels_${t} OBJECT src/kernels.cpp)
  target_include_directories(md_kernels_${t} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
  target_link_libraries(md_kernels_${t} PRIVATE TBB::tbb OpenVDB::openvdb)  # their include paths, definitions
  set_target_properties(md_kernels_${t} PROPERTIES POSITION_INDEPENDENT_CODE ON CXX_VISIBILITY_PRESET hidden
                                                   VISIBILITY_INLINES_HIDDEN ON)
  target_compile_definitions(md_kernels_${t} PRIVATE MD_TARGET=${t})
  # (-fno-gnu-unique: their static data weak, not unique, so that the module's copy is kept)
  target_compile_options(md_kernels_${t} PRIVATE ${MD_OPTIONS} ${MD_ARCH_${t}} -fno-stack-protector
                                                 -ffunction-sections -fdata-sections $<$<CXX_COMPILER_ID:GNU>:-fno-gnu-unique>)
  set(obj ${CMAKE_CURRENT_BINARY_DIR}/md_kernels_${t}.o)
  add_custom_command(
    OUTPUT ${obj}
    COMMAND ${CMAKE_COMMAND} -DLINKER=${CMAKE_LINKER} -DNM=${CMAKE_NM} -DOBJCOPY=${CMAKE_OBJCOPY} -DOUT=${obj}
            -DKEEP=md_kernels_${t} "-DOBJECTS=$<TARGET_OBJECTS:md_kernels_${t}>" -P
            ${CMAKE_CURRENT_SOURCE_DIR}/localize.cmake
    DEPENDS md_kernels_${t} $<TARGET_OBJECTS:md_kernels_${t}> ${CMAKE_CURRENT_SOURCE_DIR}/localize.cmake
    COMMENT "Kernel object for ${t}: its functions made local"
    VERBATIM COMMAND_EXPAND_LISTS)
  list(APPEND MD_KERNEL_OBJECTS ${obj})
endforeach()

set(CORE_SOURCES src/module.cpp src/bind_evaluator.cpp src/bind_vdb.cpp src/bind_baseline.cpp src/bind_records.cpp
                 src/bind_text.cpp src/dispatch.cpp src/evaluate.cpp src/spatial_index.cpp src/records.cpp
                 src/kinds/grid.cpp src/vdb_init.cpp src/vdb_bake.cpp src/vdb_files.cpp src/vdb_volume.cpp)
nanobind_add_module(_ext NB_STATIC ${CORE_SOURCES})
target_include_directories(_ext PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
# The kernel objects on the link line after the module's own objects, narrowest target first.
add_custom_target(md_kernel_objects DEPENDS ${MD_KERNEL_OBJECTS})
add_dependencies(_ext md_kernel_objects)
set_target_properties(_ext PROPERTIES LINK_DEPENDS "${MD_KERNEL_OBJECTS}")
target_link_libraries(_ext PRIVATE ${MD_KERNEL_OBJECTS} TBB::tbb OpenVDB::openvdb)
list(TRANSFORM MD_KERNEL_TARGETS TOUPPER OUTPUT_VARIABLE MD_KERNEL_MACROS)
list(TRANSFORM MD_KERNEL_MACROS PREPEND MD_KERNELS_)
set_source_files_properties(src/dispatch.cpp PROPERTIES COMPILE_DEFINITIONS "${MD_KERNEL_MACROS}")
# Export only PyInit__ext: the module's weak copies of OpenVDB template symbols must not interpose
# on libopenvdb's own (openvdb::initialize() segfaults otherwise).
target_link_options(_ext PRIVATE "-Wl,--version-script=${CMAKE_CURRENT_SOURCE_DIR}/exports.map")
target_compile_options(_ext PRIVATE ${MD_OPTIONS} ${MD_MODULE_ARCH})
# records.cpp scales LAS integer coordinates exactly as numpy does (a multiply, then an add).
set_source_files_properties(src/records.cpp PROPERTIES COMPILE_OPTIONS -ffp-contract=off)

nanobind_add_stub(_ext_stub MODULE _ext OUTPUT _ext.pyi
                  PYTHON_PATH $<TARGET_FILE_DIR:_ext> DEPENDS _ext MARKER_FILE py.typed)

install(TARGETS _ext LIBRARY DESTINATION metadeform/_core)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/_ext.pyi ${CMAKE_CURRENT_BINARY_DIR}/py.typed DESTINATION metadeform/_core)
