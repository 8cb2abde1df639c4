// Hook for optional parts of the core bound into the same module (the OpenVDB tools).
#include <nanobind/nanobind.h>

namespace md {
void bind_extra(nanobind::module_&) {}
}
