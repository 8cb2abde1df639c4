// Hook for optional parts of the core bound into the same module: the OpenVDB tools
// (bindings_vdb.cpp), as the submodule metadeform._core._ext.vdb.
#include <nanobind/nanobind.h>

void bind_vdb(nanobind::module_& m);  // bindings_vdb.cpp

namespace md {
void bind_extra(nanobind::module_& m) { ::bind_vdb(m); }
}
