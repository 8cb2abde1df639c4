// Python bindings of the deformer: the class metadeform._core._ext.Evaluator (constraints in, then
// displacements, normals, det J and Jacobians of (N, 3) float32/float64 points, and grid resampling). Array work
// runs with the GIL released; errors are md:: exceptions, translated in module.cpp.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include "bindings.h"
#include "evaluate.h"
#include "vdb_volume.h"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

template <class T>
using Points = nb::ndarray<const T, nb::ndim<2>, nb::device::cpu>;
template <class T>
using Out = nb::ndarray<T, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using JacOut = nb::ndarray<double, nb::ndim<3>, nb::c_contig, nb::device::cpu>;
using Weights = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using DetOut = nb::ndarray<double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;

template <class T>
md::PointsView<T> view(const Points<T>& a) {
    if (a.shape(1) != 3) throw md::InputError("points: expected shape (N, 3)");
    return {a.data(), int64_t(a.shape(0)), int64_t(a.stride(0)), int64_t(a.stride(1))};
}

const double* weights_of(const std::optional<Weights>& w, size_t n) {
    if (!w) return nullptr;
    if (w->shape(0) != n) throw md::InputError("weights: expected one per point");
    return w->data();
}

template <class T>
void displace(const md::Evaluator& ev, const Points<T>& pts, Out<T> out, bool deformed, int threads,
              const std::optional<Weights>& weights, bool f32) {
    if (out.shape(0) != pts.shape(0) || out.shape(1) != 3) throw md::InputError("out: shape must match points");
    ev.prepare();
    md::Pass<T> pass{view(pts)};
    pass.out = out.data();
    pass.deformed = deformed;
    pass.weights = weights_of(weights, pts.shape(0));
    pass.f32 = f32;
    nb::gil_scoped_release release;
    ev.run(pass, threads);
}

template <class T>
void deform_normals(const md::Evaluator& ev, const Points<T>& pts, const Points<T>& normals, Out<T> out,
                    Out<T> normals_out, const std::optional<Weights>& weights, int threads) {
    const size_t n = pts.shape(0);
    if (normals.shape(0) != n || normals.shape(1) != 3) throw md::InputError("normals: shape must match points");
    if (out.shape(0) != n || out.shape(1) != 3) throw md::InputError("out: shape must match points");
    if (normals_out.shape(0) != n || normals_out.shape(1) != 3)
        throw md::InputError("out_normals: shape must match points");
    ev.prepare();
    const md::PointsView<T> nv = view(normals);
    md::Pass<T> pass{view(pts)};
    pass.out = out.data();
    pass.normals = &nv;
    pass.normals_out = normals_out.data();
    pass.weights = weights_of(weights, n);
    nb::gil_scoped_release release;
    ev.run(pass, threads);
}

// det J at every point into det (of I + w (J - I) with weights), without the (N, 3, 3) Jacobian.
template <class T>
void det(const md::Evaluator& ev, const Points<T>& pts, DetOut out, const std::optional<Weights>& weights,
         int threads) {
    if (out.shape(0) != pts.shape(0)) throw md::InputError("out: shape must be (N,)");
    ev.prepare();
    md::Pass<T> pass{view(pts)};
    pass.det = out.data();
    pass.weights = weights_of(weights, pts.shape(0));
    nb::gil_scoped_release release;
    ev.run(pass, threads);
}

template <class T>
void jacobian(const md::Evaluator& ev, const Points<T>& pts, JacOut out, int threads) {
    if (out.shape(0) != pts.shape(0) || out.shape(1) != 3 || out.shape(2) != 3)
        throw md::InputError("out: shape must be (N, 3, 3)");
    ev.prepare();
    auto v = view(pts);
    nb::gil_scoped_release release;
    ev.jacobian(v, out.data(), threads);
}

// The common part of every constraint: profile (radius, plateau, potential), metric, offset.
void add_constraint(md::Evaluator& ev, md::Kind kind, double radius, double plateau, const std::vector<double>& offset,
                    int potential, const std::vector<double>& bezier, int metric, double metric_param) {
    md::Constraint c{std::move(kind), {}, {}, {}, {}};
    if (!(radius > 0)) throw md::SpecError("radius: must be > 0");
    if (!(plateau >= 0 && plateau < radius)) throw md::SpecError("plateau: must be in [0, radius)");
    if (offset.size() != 3) throw md::SpecError("offset: expected 3 numbers");
    if (potential < 0 || potential > md::Potential::BEZIER) throw md::SpecError("potential: unknown");
    if (metric < 0 || metric > md::Metric::BLEND) throw md::SpecError("metric: unknown");
    c.profile.set(radius, plateau);
    c.profile.potential.type = md::Potential::Type(potential);
    if (potential == md::Potential::BEZIER) {
        if (bezier.size() < 2 || bezier.size() > 64) throw md::SpecError("potential.bezier: needs 2 to 64 values");
        c.profile.potential.set_bezier(bezier);
    }
    c.metric.type = md::Metric::Type(metric);
    c.metric.param = metric_param;
    c.offset = {offset[0], offset[1], offset[2]};
    c.box = std::visit([&](const auto& k) { return k.influence_bounds(radius); }, c.kind);
    ev.add(std::move(c));
}

void add(md::Evaluator& ev, const std::string& kind, const std::vector<double>& params, double radius, double plateau,
         const std::vector<double>& offset, int potential, const std::vector<double>& bezier, int metric,
         double metric_param) {
    add_constraint(ev, md::make_kind(kind, params), radius, plateau, offset, potential, bezier, metric, metric_param);
}

void add_grid(md::Evaluator& ev, std::shared_ptr<md::GridShape> grid, double radius, double plateau,
              const std::vector<double>& offset, int potential, const std::vector<double>& bezier) {
    if (!grid) throw md::SpecError("grid: missing");
    add_constraint(ev, md::Kind{md::GridKind{std::move(grid)}}, radius, plateau, offset, potential, bezier,
                   md::Metric::L2, 2.0);
}

// Resamples a grid through the inverse of the deformation (see vdb_volume.h).
nb::tuple deform_grid(const md::Evaluator& ev, const md::GridShape& g, double tol, int max_iter, int threads) {
    ev.prepare();
    md::DeformFn fn = [&ev, threads](const double* pts, size_t n, double* disp, double* jac) {
        md::Pass<double> pass{md::PointsView<double>{pts, int64_t(n), 3, 1}};  // both in one pass
        pass.out = disp;
        pass.deformed = false;
        pass.jac = jac;
        ev.run(pass, threads);
    };
    md::DeformGridResult r;
    {
        nb::gil_scoped_release release;
        r = md::deform_grid(g, fn, tol, max_iter);
    }
    return nb::make_tuple(r.grid, r.voxels, r.folded, r.max_iterations);
}

}  // namespace

void bind_evaluator(nb::module_& m) {
    nb::class_<md::Evaluator>(m, "Evaluator")
        .def(nb::init<>())
        .def("add", &add, "kind"_a, "params"_a, "radius"_a, "plateau"_a, "offset"_a, "potential"_a, "bezier"_a,
             "metric"_a, "metric_param"_a)
        .def("add_grid", &add_grid, "grid"_a, "radius"_a, "plateau"_a, "offset"_a, "potential"_a, "bezier"_a)
        .def("deform_grid", &deform_grid, "grid"_a, "tol_voxels"_a, "max_iter"_a, "threads"_a)
        .def("__len__", &md::Evaluator::size)
        .def("displace", &displace<double>, "points"_a, "out"_a, "deformed"_a, "threads"_a, "weights"_a = nb::none(),
             "f32"_a = false)
        .def("displace", &displace<float>, "points"_a, "out"_a, "deformed"_a, "threads"_a, "weights"_a = nb::none(),
             "f32"_a = false)
        .def("deform_normals", &deform_normals<double>, "points"_a, "normals"_a, "out"_a, "out_normals"_a, "weights"_a,
             "threads"_a)
        .def("deform_normals", &deform_normals<float>, "points"_a, "normals"_a, "out"_a, "out_normals"_a, "weights"_a,
             "threads"_a)
        .def("det", &det<double>, "points"_a, "out"_a, "weights"_a, "threads"_a)
        .def("det", &det<float>, "points"_a, "out"_a, "weights"_a, "threads"_a)
        .def("jacobian", &jacobian<double>, "points"_a, "out"_a, "threads"_a)
        .def("jacobian", &jacobian<float>, "points"_a, "out"_a, "threads"_a)
        .def(
            "bounds",
            [](const md::Evaluator& ev) {
                std::vector<double> b;
                for (auto& c : ev.constraints())
                    for (double v : {c.box.lo.x, c.box.lo.y, c.box.lo.z, c.box.hi.x, c.box.hi.y, c.box.hi.z})
                        b.push_back(v);
                return b;
            },
            "Influence bounds of every constraint, flat [lo, hi] x K, world units.")
        .def("index_stats", [](const md::Evaluator& ev) {
            ev.prepare();
            auto s = ev.index_stats();
            return nb::make_tuple(s.cells, s.entries, s.global);
        });
}
