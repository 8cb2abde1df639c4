// The submodule _ext.records: the deformer applied in place to a block of a file's point records
// (records.h), for the streaming readers and writers of metadeform.io. Not part of the API.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include "bindings.h"
#include "errors.h"
#include "records.h"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

using Bytes = nb::ndarray<uint8_t, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Weights = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;

char field_type(const std::string& t, const char* what) {
    if (t == "f4") return 'f';
    if (t == "f8") return 'd';
    if (t == "i4") return 'i';
    throw md::InputError(std::string(what) + ": field type must be f4, f8 or i4, got " + t);
}

nb::tuple deform(const md::Evaluator& ev, Bytes data, int64_t itemsize, const std::vector<int64_t>& pos,
                 const std::string& pos_type, const std::vector<double>& scale, const std::vector<double>& offset,
                 const std::vector<int64_t>& nrm, const std::string& nrm_type, const std::optional<Weights>& weights,
                 int threads, bool f32) {
    md::RecordLayout rl;
    if (itemsize <= 0 || int64_t(data.shape(0)) % itemsize) throw md::InputError("records: not whole records");
    rl.data = data.data();
    rl.itemsize = itemsize;
    rl.n = int64_t(data.shape(0)) / itemsize;
    if (pos.size() != 3 || scale.size() != 3 || offset.size() != 3)
        throw md::InputError("records: three position fields, scales and offsets expected");
    rl.pos_type = field_type(pos_type, "position");
    const int64_t pw = rl.pos_type == 'd' ? 8 : 4;
    for (int a = 0; a < 3; ++a) {
        if (pos[a] < 0 || pos[a] + pw > itemsize) throw md::InputError("records: position field outside the record");
        rl.pos[a] = pos[a];
        rl.scale[a] = scale[a];
        rl.offset[a] = offset[a];
    }
    if (!nrm.empty()) {
        if (nrm.size() != 3) throw md::InputError("records: three normal fields expected");
        rl.has_normals = true;
        rl.nrm_type = field_type(nrm_type, "normals");
        if (rl.nrm_type == 'i') throw md::InputError("normals: field type must be f4 or f8");
        const int64_t nw = rl.nrm_type == 'd' ? 8 : 4;
        for (int a = 0; a < 3; ++a) {
            if (nrm[a] < 0 || nrm[a] + nw > itemsize) throw md::InputError("records: normal field outside the record");
            rl.nrm[a] = nrm[a];
        }
    }
    const double* w = nullptr;
    if (weights) {
        if (int64_t(weights->shape(0)) != rl.n) throw md::InputError("weights: expected one per record");
        w = weights->data();
    }
    md::RecordResult r;
    {
        nb::gil_scoped_release release;
        r = md::deform_records(ev, rl, w, threads, f32);
    }
    return nb::make_tuple(r.moved, r.nonfinite, r.bad, r.bad_axis, r.bad_normal, r.bad_value);
}

}  // namespace

void bind_records(nb::module_& m) {
    nb::module_ r = m.def_submodule("records", "The deformer applied in place to a file's point records.");
    r.def("deform", &deform, "evaluator"_a, "data"_a, "itemsize"_a, "position"_a, "position_type"_a, "scale"_a,
          "offset"_a, "normals"_a, "normals_type"_a, "weights"_a = nb::none(), "threads"_a = 0, "f32"_a = false,
          "Deform the records of `data` in place; returns (moved, nonfinite, bad, bad_axis, bad_normal, bad_value).");
}
