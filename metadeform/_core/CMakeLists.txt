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
# OpenVDB (Debian's libopenvdb-dev ships FindOpenVDB.cmake in <libdir>/cmake/OpenVDB; it needs
# Boost iostreams).
list(APPEND CMAKE_MODULE_PATH /usr/lib/${CMAKE_LIBRARY_ARCHITECTURE}/cmake/OpenVDB /usr/lib/cmake/OpenVDB
     /usr/local/lib/cmake/OpenVDB)
find_package(OpenVDB REQUIRED)

set(CORE_SOURCES src/module.cpp src/bind_evaluator.cpp src/bind_vdb.cpp src/bind_baseline.cpp src/bind_records.cpp src/bind_text.cpp src/evaluate.cpp src/records.cpp src/kinds/grid.cpp
                 src/vdb_init.cpp src/vdb_bake.cpp src/vdb_files.cpp src/vdb_volume.cpp)
nanobind_add_module(_ext NB_STATIC ${CORE_SOURCES})
target_include_directories(_ext PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(_ext PRIVATE TBB::tbb OpenVDB::openvdb)
# Export only PyInit__ext: the module's weak copies of OpenVDB template symbols must not interpose
# on libopenvdb's own (openvdb::initialize() segfaults otherwise).
target_link_options(_ext PRIVATE "-Wl,--version-script=${CMAKE_CURRENT_SOURCE_DIR}/exports.map")
# records.cpp scales LAS integer coordinates exactly as numpy does (a multiply, then an add).
set_source_files_properties(src/records.cpp PROPERTIES COMPILE_OPTIONS -ffp-contract=off)
target_compile_options(_ext PRIVATE -O3 -fno-math-errno -Wall -Wextra -Wno-unused-parameter)
# simd.h passes 64-byte vectors between inline functions: no ABI is involved where AVX-512 is off.
target_compile_options(_ext PRIVATE $<$<CXX_COMPILER_ID:GNU>:-Wno-psabi>)
# The package is built from source on the machine that runs it (make, pip install .): use its
# vector units. Turn off for portable binaries: pip install . -Ccmake.define.METADEFORM_NATIVE=OFF
option(METADEFORM_NATIVE "Optimize for the building machine's CPU (-march=native)" ON)
if(METADEFORM_NATIVE)
  target_compile_options(_ext PRIVATE -march=native)
endif()

nanobind_add_stub(_ext_stub MODULE _ext OUTPUT _ext.pyi
                  PYTHON_PATH $<TARGET_FILE_DIR:_ext> DEPENDS _ext MARKER_FILE py.typed)

install(TARGETS _ext LIBRARY DESTINATION metadeform/_core)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/_ext.pyi ${CMAKE_CURRENT_BINARY_DIR}/py.typed DESTINATION metadeform/_core)
