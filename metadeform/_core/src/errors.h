// Exceptions thrown by the core. bindings.cpp maps each onto the Python class of the same name in
// metadeform.errors (the one translation table).
#pragma once
#include <stdexcept>
#include <string>

namespace md {
struct SpecError : std::runtime_error { using std::runtime_error::runtime_error; };
struct InputError : std::runtime_error { using std::runtime_error::runtime_error; };
struct FormatError : std::runtime_error { using std::runtime_error::runtime_error; };
struct ResourceError : std::runtime_error { using std::runtime_error::runtime_error; };
}  // namespace md
