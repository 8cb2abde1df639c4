// The submodule _ext.text: tokenizing whitespace-separated text, parsing its tokens as numbers and
// splicing texts into it (text.h), for the text readers and writers of metadeform.io
// (metadeform/io/_text.py). Not part of the API.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <string>

#include "bind_arrays.h"
#include "bindings.h"
#include "errors.h"
#include "text.h"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

using Bytes = nb::ndarray<const uint8_t, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using OutBytes = nb::ndarray<uint8_t, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Offsets = nb::ndarray<const int64_t, nb::ndim<1>, nb::c_contig, nb::device::cpu>;

nb::tuple tokens(Bytes buf) {
    md::TextTokens t;
    {
        nb::gil_scoped_release release;
        t = md::tokenize(buf.data(), int64_t(buf.shape(0)));
    }
    const size_t k = t.starts.size(), lines = t.per_line.size();
    return nb::make_tuple(owned_array(std::move(t.starts), {k}), owned_array(std::move(t.ends), {k}),
                          owned_array(std::move(t.line), {k}), owned_array(std::move(t.per_line), {lines}), t.n_lines);
}

void splice_into(OutBytes out, Bytes buf, Offsets starts, Offsets ends, Bytes data, Offsets lens) {
    const int64_t k = int64_t(starts.shape(0));
    if (int64_t(ends.shape(0)) != k || int64_t(lens.shape(0)) != k)
        throw md::InputError("splice: starts, ends and lens must have the same length");
    try {
        nb::gil_scoped_release release;
        md::splice_into(out.data(), int64_t(out.shape(0)), buf.data(), int64_t(buf.shape(0)), starts.data(),
                        ends.data(), k, data.data(), int64_t(data.shape(0)), lens.data());
    } catch (const std::invalid_argument& e) {
        throw md::InputError(e.what());
    }
}

template <class T>
int64_t parse_numbers(Bytes buf, Offsets starts, Offsets ends,
                      nb::ndarray<T, nb::ndim<1>, nb::c_contig, nb::device::cpu> out) {
    const int64_t k = int64_t(starts.shape(0));
    if (int64_t(ends.shape(0)) != k || int64_t(out.shape(0)) != k)
        throw md::InputError("parse_numbers: starts, ends and out must have the same length");
    nb::gil_scoped_release release;
    return md::parse_numbers(buf.data(), int64_t(buf.shape(0)), starts.data(), ends.data(), k, out.data());
}

template <class T>
nb::bytes format_repr(nb::ndarray<const T, nb::ndim<1>, nb::c_contig, nb::device::cpu> values) {
    const int64_t n = int64_t(values.shape(0));
    std::string out(size_t(n) * md::kReprWidth, '\0');
    {
        nb::gil_scoped_release release;
        md::format_repr(values.data(), n, out.data());
    }
    return nb::bytes(out.data(), out.size());
}

}  // namespace

void bind_text(nb::module_& m) {
    nb::module_ t = m.def_submodule("text", "Tokens of whitespace-separated text, and splicing (private).");
    t.def("tokens", &tokens, "buf"_a,
          "(starts, ends, line, per_line, n_lines) of the tokens of a uint8 buffer: int64 arrays of byte offsets, "
          "0-based line indices and token counts per line.");
    t.def("parse_numbers", &parse_numbers<double>, "buf"_a, "starts"_a, "ends"_a, "out"_a,
          "Parse the tokens [starts, ends) of buf into out (float64, int64 or uint64), as strtod reads numbers; the "
          "index of the first token that is not one, or -1.");
    t.def("parse_numbers", &parse_numbers<int64_t>, "buf"_a, "starts"_a, "ends"_a, "out"_a);
    t.def("parse_numbers", &parse_numbers<uint64_t>, "buf"_a, "starts"_a, "ends"_a, "out"_a);
    t.def("format_repr", &format_repr<double>, "values"_a,
          "The shortest text of every value that reads back to it, laid out as Python's repr (for float64: repr), "
          "as n fields of kReprWidth bytes, NUL-padded (an S24 array's buffer).");
    t.def("format_repr", &format_repr<float>, "values"_a);
    t.def("splice_into", &splice_into, "out"_a, "buf"_a, "starts"_a, "ends"_a, "data"_a, "lens"_a,
          "Fill out with buf, the sorted disjoint spans [starts, ends) replaced by consecutive pieces of data of "
          "lengths lens.");
}
