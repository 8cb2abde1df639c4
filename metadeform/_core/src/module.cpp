// The extension module metadeform._core._ext (private; use the metadeform package): the choice of
// kernels (kernels.h: the widest target the CPU supports, or METADEFORM_SIMD's; a refusal fails the
// import with one line), the one exception translation table, C++ exception type -> class of
// metadeform.errors, and the calls that bind the module's parts (bindings.h).
#include <nanobind/nanobind.h>

#include <nanobind/stl/string.h>

#include <cstdlib>
#include <exception>

#include "bindings.h"
#include "errors.h"
#include "kernels.h"

namespace nb = nanobind;

namespace {

// Python exception classes, installed by metadeform._core.__init__ from metadeform.errors.
nb::object py_errors[4];  // SpecError, InputError, FormatError, ResourceError

void raise_as(int i, const char* what, PyObject* fallback) {
    PyObject* type = py_errors[i].is_valid() ? py_errors[i].ptr() : fallback;
    PyErr_SetString(type, what);
}

}  // namespace

NB_MODULE(_ext, m) {
    m.doc() = "metadeform private C++ core; use the metadeform package instead.";
    // Objects still alive when the interpreter exits (a server's threads, a traceback's frames) are
    // not leaks of the bindings; nanobind's report of them would be extra lines on stderr.
    nb::set_leak_warnings(false);
    md::dispatch::select(std::getenv("METADEFORM_SIMD"));  // throws: ImportError with its message

    // The kernels' targets: {"active": name, "reason": why, "vector_bytes": n, "targets": {name:
    // supported}} (metadeform.show_config).
    m.def("_simd", [] {
        nb::dict targets;
        for (const md::dispatch::Target& t : md::dispatch::targets()) targets[t.name] = t.supported;
        nb::dict d;
        d["active"] = std::string(md::dispatch::active().name);
        d["reason"] = std::string(md::dispatch::reason());
        d["vector_bytes"] = md::dispatch::active().vector_bytes;
        d["targets"] = targets;
        return d;
    });

    m.def("_set_error_types", [](nb::object spec, nb::object input, nb::object format, nb::object resource) {
        py_errors[0] = spec;
        py_errors[1] = input;
        py_errors[2] = format;
        py_errors[3] = resource;
    });
    // The one translation table: C++ exception type -> metadeform.errors class.
    nb::register_exception_translator([](const std::exception_ptr& p, void*) {
        try {
            std::rethrow_exception(p);
        } catch (const md::SpecError& e) {
            raise_as(0, e.what(), PyExc_ValueError);
        } catch (const md::InputError& e) {
            raise_as(1, e.what(), PyExc_ValueError);
        } catch (const md::FormatError& e) {
            raise_as(2, e.what(), PyExc_ValueError);
        } catch (const md::ResourceError& e) {
            raise_as(3, e.what(), PyExc_MemoryError);
        }
    });

    bind_evaluator(m);
    bind_vdb(m);
    bind_baseline(m);
    bind_records(m);
    bind_text(m);
}
