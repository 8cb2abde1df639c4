// The parts of the extension module metadeform._core._ext, each bound by its own file and called
// in this order by NB_MODULE in module.cpp. Declared outside namespace md: inside it, unqualified
// helper names of the binding files (deform_grid, ...) would resolve to md's functions.
#pragma once
#include <nanobind/nanobind.h>

// The class Evaluator (bind_evaluator.cpp).
void bind_evaluator(nanobind::module_& m);

// The submodule _ext.vdb: OpenVDB grids, baking, sampling, files and deform-volume (bind_vdb.cpp).
void bind_vdb(nanobind::module_& m);

// The submodule _ext.baseline: the benchmark's plain C++ loops (bind_baseline.cpp).
void bind_baseline(nanobind::module_& m);

// The submodule _ext.records: the deformer on a file's point records in place (bind_records.cpp).
void bind_records(nanobind::module_& m);

// The submodule _ext.text: tokens of whitespace-separated text, and splicing (bind_text.cpp).
void bind_text(nanobind::module_& m);
