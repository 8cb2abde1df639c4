// Python bindings of the OpenVDB part, the submodule metadeform._core._ext.vdb: the GridShape
// class, baking (vdb_bake.h), sampling, .vdb files (vdb_files.h) and deform-volume (vdb_volume.h).
// Errors are md::InputError / FormatError / ResourceError, translated by the one table in
// module.cpp.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/pair.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <cstring>

#include <openvdb/io/File.h>

#include "bind_arrays.h"
#include "bindings.h"
#include "vdb_bake.h"
#include "vdb_files.h"
#include "vdb_init.h"
#include "vdb_volume.h"

namespace nb = nanobind;

namespace {

using Pts = nb::ndarray<const double, nb::shape<-1, 3>, nb::c_contig, nb::device::cpu>;
using Faces = nb::ndarray<const int64_t, nb::shape<-1, 3>, nb::c_contig, nb::device::cpu>;

nb::dict meta_to_dict(const openvdb::MetaMap& mm) {
    nb::dict d;
    for (auto it = mm.beginMeta(); it != mm.endMeta(); ++it) {
        const auto& m = *it->second;
        const std::string t = m.typeName();
        nb::object v;
        if (t == "string") v = nb::str(static_cast<const openvdb::StringMetadata&>(m).value().c_str());
        else if (t == "double") v = nb::float_(static_cast<const openvdb::DoubleMetadata&>(m).value());
        else if (t == "float") v = nb::float_(static_cast<const openvdb::FloatMetadata&>(m).value());
        else if (t == "int32") v = nb::int_(static_cast<const openvdb::Int32Metadata&>(m).value());
        else if (t == "int64") v = nb::int_(static_cast<const openvdb::Int64Metadata&>(m).value());
        else if (t == "bool") v = nb::bool_(static_cast<const openvdb::BoolMetadata&>(m).value());
        else if (t == "vec3d") {
            auto x = static_cast<const openvdb::Vec3DMetadata&>(m).value();
            v = nb::make_tuple(x[0], x[1], x[2]);
        } else if (t == "vec3i") {
            auto x = static_cast<const openvdb::Vec3IMetadata&>(m).value();
            v = nb::make_tuple(x[0], x[1], x[2]);
        } else v = nb::str(m.str().c_str());
        d[it->first.c_str()] = v;
    }
    return d;
}

void set_meta(openvdb::MetaMap& mm, const std::string& key, nb::handle value) {
    if (key.empty()) throw md::InputError("metadata: empty key");
    if (nb::isinstance<nb::bool_>(value)) mm.insertMeta(key, openvdb::BoolMetadata(nb::cast<bool>(value)));
    else if (nb::isinstance<nb::int_>(value)) mm.insertMeta(key, openvdb::Int64Metadata(nb::cast<int64_t>(value)));
    else if (nb::isinstance<nb::float_>(value)) mm.insertMeta(key, openvdb::DoubleMetadata(nb::cast<double>(value)));
    else if (nb::isinstance<nb::str>(value)) mm.insertMeta(key, openvdb::StringMetadata(nb::cast<std::string>(value)));
    else throw md::InputError("metadata['" + key + "']: values must be str, int, float or bool");
}

openvdb::MetaMap dict_to_meta(const nb::dict& d) {
    openvdb::MetaMap mm;
    for (auto [k, v] : d) set_meta(mm, nb::cast<std::string>(k), v);
    return mm;
}

md::GridMode mode_arg(const std::string& s) { return md::parse_grid_mode(s); }

}  // namespace

void bind_vdb(nb::module_& parent) {
    nb::module_ m = parent.def_submodule("vdb", "OpenVDB distance grids (baking, sampling, files)");

    nb::class_<md::GridShape>(m, "GridShape", "A float grid (baked distance field, level set or fog volume).")
        .def_prop_ro("mode", [](const md::GridShape& g) { return std::string(md::grid_mode_name(g.mode())); })
        .def_prop_ro("voxel_size", &md::GridShape::voxel_size)
        .def_prop_ro("background", &md::GridShape::background)
        .def_prop_ro("band_distance", &md::GridShape::band_distance)
        .def_prop_rw(
            "name", [](const md::GridShape& g) { return g.grid().getName(); },
            [](md::GridShape& g, const std::string& n) { g.grid_ptr()->setName(n); })
        .def_prop_ro(
            "grid_class",
            [](const md::GridShape& g) { return openvdb::GridBase::gridClassToString(g.grid().getGridClass()); })
        .def_prop_ro("active_voxel_count", [](const md::GridShape& g) { return uint64_t(g.grid().activeVoxelCount()); })
        .def_prop_ro("mem_bytes", [](const md::GridShape& g) { return uint64_t(g.grid().memUsage()); })
        .def_prop_ro("bounds",
                     [](const md::GridShape& g) {
                         const auto& b = g.bounds();
                         return nb::make_tuple(nb::make_tuple(b.lo.x, b.lo.y, b.lo.z),
                                               nb::make_tuple(b.hi.x, b.hi.y, b.hi.z));
                     })
        .def_prop_ro("index_to_world",
                     [](const md::GridShape& g) {
                         auto mat = g.grid().transform().baseMap()->getAffineMap()->getMat4();
                         nb::list rows;  // openvdb uses row vectors: transpose to the column-vector convention
                         for (int r = 0; r < 4; ++r)
                             rows.append(nb::make_tuple(mat(0, r), mat(1, r), mat(2, r), mat(3, r)));
                         return rows;
                     })
        .def_prop_ro("metadata",
                     [](const md::GridShape& g) {
                         // user metadata only (not the grid's own name/class/... entries)
                         openvdb::MetaMap mm;
                         for (auto it = g.grid().beginMeta(); it != g.grid().endMeta(); ++it)
                             if (it->first.rfind("__", 0) != 0 && it->first != openvdb::GridBase::META_GRID_NAME &&
                                 it->first != openvdb::GridBase::META_GRID_CLASS &&
                                 it->first != openvdb::GridBase::META_GRID_CREATOR &&
                                 it->first != openvdb::GridBase::META_VECTOR_TYPE &&
                                 it->first != openvdb::GridBase::META_IS_LOCAL_SPACE &&
                                 it->first != openvdb::GridBase::META_SAVE_HALF_FLOAT && it->first != "file_bbox_min" &&
                                 it->first != "file_bbox_max" && it->first != "file_mem_bytes" &&
                                 it->first != "file_voxel_count" && it->first != "file_compression" &&
                                 it->first != "file_delayed_load")
                                 mm.insertMeta(it->first, *it->second);
                         return meta_to_dict(mm);
                     })
        .def(
            "set_grid_class",
            [](md::GridShape& g, const std::string& c) {
                auto cls = openvdb::GridBase::stringToGridClass(c);
                if (cls == openvdb::GRID_UNKNOWN && c != "unknown")
                    throw md::InputError(
                        "grid_class: expected 'level set', 'fog volume', 'staggered' or 'unknown', got '" + c + "'");
                g.grid_ptr()->setGridClass(cls);
            },
            nb::arg("grid_class"))
        .def(
            "remove_metadata", [](md::GridShape& g, const std::string& k) { g.grid_ptr()->removeMeta(k); },
            nb::arg("key"))
        .def(
            "set_metadata", [](md::GridShape& g, const std::string& k, nb::handle v) { set_meta(*g.grid_ptr(), k, v); },
            nb::arg("key"), nb::arg("value"));

    // For tests of the error paths: a small grid of another value type (vec3s or int32).
    m.def(
        "_write_test_grid",
        [](const std::string& path, const std::string& name, const std::string& type) {
            md::vdb_init();
            openvdb::GridPtrVec grids;
            if (type == "vec3s") {
                auto g = openvdb::Vec3SGrid::create(openvdb::Vec3s(0));
                g->tree().setValue(openvdb::Coord(0, 0, 0), openvdb::Vec3s(1, 2, 3));
                g->setName(name);
                grids.push_back(g);
            } else if (type == "int32") {
                auto g = openvdb::Int32Grid::create(0);
                g->tree().setValue(openvdb::Coord(0, 0, 0), 7);
                g->setName(name);
                grids.push_back(g);
            } else {
                throw md::InputError("type: expected 'vec3s' or 'int32'");
            }
            openvdb::io::File f(path);
            f.write(grids);
            f.close();
        },
        nb::arg("path"), nb::arg("name"), nb::arg("type"));

    m.def("band_voxels_for", &md::band_voxels_for, nb::arg("radius"), nb::arg("voxel_size"));

    m.def(
        "estimate_mesh_memory",
        [](Pts V, Faces F, double voxel, double radius, const std::string& mode) {
            md::GridMode gm = mode_arg(mode);
            md::MemoryEstimate e;
            {
                nb::gil_scoped_release rel;
                e = md::estimate_mesh_memory(V.data(), V.shape(0), F.data(), F.shape(0), voxel, radius, gm);
            }
            return nb::make_tuple(e.voxels, e.peak_bytes, e.grid_bytes);
        },
        nb::arg("vertices"), nb::arg("faces"), nb::arg("voxel_size"), nb::arg("radius"), nb::arg("mode"));

    m.def(
        "estimate_points_memory",
        [](Pts P, double voxel, double radius) {
            md::MemoryEstimate e;
            {
                nb::gil_scoped_release rel;
                e = md::estimate_points_memory(P.data(), P.shape(0), voxel, radius);
            }
            return nb::make_tuple(e.voxels, e.peak_bytes, e.grid_bytes);
        },
        nb::arg("points"), nb::arg("voxel_size"), nb::arg("radius"));

    m.def(
        "bake_mesh",
        [](Pts V, Faces F, double voxel, double radius, const std::string& mode, double limit,
           const std::string& hash) {
            md::GridMode gm = mode_arg(mode);
            nb::gil_scoped_release rel;
            return md::bake_mesh(V.data(), V.shape(0), F.data(), F.shape(0), voxel, radius, gm, limit, hash);
        },
        nb::arg("vertices"), nb::arg("faces"), nb::arg("voxel_size"), nb::arg("radius"), nb::arg("mode"),
        nb::arg("memory_limit"), nb::arg("source_hash") = "");

    m.def(
        "bake_points",
        [](Pts P, double voxel, double radius, double limit, const std::string& hash) {
            nb::gil_scoped_release rel;
            return md::bake_points(P.data(), P.shape(0), voxel, radius, limit, hash);
        },
        nb::arg("points"), nb::arg("voxel_size"), nb::arg("radius"), nb::arg("memory_limit"),
        nb::arg("source_hash") = "");

    m.def(
        "list_vdb",
        [](const std::string& path) {
            std::vector<md::VdbGridInfo> v;
            {
                nb::gil_scoped_release rel;
                v = md::list_vdb(path);
            }
            nb::list out;
            for (auto& g : v) out.append(nb::make_tuple(g.name, g.type, g.grid_class));
            return out;
        },
        nb::arg("path"));

    m.def(
        "read_vdb",
        [](const std::string& path, const std::string& name, double min_band) {
            nb::gil_scoped_release rel;
            return md::read_vdb(path, name, min_band);
        },
        nb::arg("path"), nb::arg("grid") = "", nb::arg("min_band") = 0.0);

    m.def(
        "read_vdb_all",
        [](const std::string& path) {
            openvdb::MetaMap mm;
            std::vector<std::shared_ptr<md::GridShape>> v;
            {
                nb::gil_scoped_release rel;
                v = md::read_vdb_all(path, &mm);
            }
            return nb::make_tuple(v, meta_to_dict(mm));
        },
        nb::arg("path"));

    m.def(
        "write_vdb",
        [](const std::string& path, const std::vector<std::shared_ptr<md::GridShape>>& grids, const nb::dict& meta) {
            openvdb::MetaMap mm = dict_to_meta(meta);
            std::vector<std::shared_ptr<const md::GridShape>> g(grids.begin(), grids.end());
            nb::gil_scoped_release rel;
            md::write_vdb(path, g, mm);
        },
        nb::arg("path"), nb::arg("grids"), nb::arg("metadata") = nb::dict());

    m.def(
        "sample",
        [](const md::GridShape& g, Pts P, bool want_grad, bool sorted) {
            const size_t n = P.shape(0);
            std::vector<double> r(n), gr(want_grad ? 3 * n : 0);
            {
                nb::gil_scoped_release rel;
                g.sample_many(P.data(), n, r.data(), want_grad ? gr.data() : nullptr, sorted);
            }
            nb::object ro = nb::cast(owned_array(std::move(r), {n}));
            if (!want_grad) return ro;
            return nb::object(nb::make_tuple(ro, owned_array(std::move(gr), {n, 3})));
        },
        nb::arg("grid"), nb::arg("points"), nb::arg("grad") = false, nb::arg("sorted") = false,
        "Constraint distance r (world units) per point; with grad=True also dr/dp (N, 3).");

    m.def(
        "deform_grid",
        [](const md::GridShape& g, nb::callable fn, double tol, int max_iter) {
            // fn(points (n, 3) float64) -> (displacement (n, 3), jacobian (n, 3, 3) = I + dd/dP)
            md::DeformFn f = [&fn](const double* pts, size_t n, double* disp, double* jac) {
                nb::gil_scoped_acquire acq;
                std::vector<double> copy(pts, pts + 3 * n);
                nb::object res = fn(owned_array(std::move(copy), {n, 3}));
                auto d = nb::cast<nb::ndarray<const double, nb::c_contig, nb::device::cpu>>(res[0]);
                auto j = nb::cast<nb::ndarray<const double, nb::c_contig, nb::device::cpu>>(res[1]);
                if (d.size() != 3 * n || j.size() != 9 * n)
                    throw md::InputError("deformer: expected (n, 3) displacements and (n, 3, 3) jacobians");
                std::memcpy(disp, d.data(), 3 * n * sizeof(double));
                std::memcpy(jac, j.data(), 9 * n * sizeof(double));
            };
            md::DeformGridResult r;
            {
                nb::gil_scoped_release rel;
                r = md::deform_grid(g, f, tol, max_iter);
            }
            return nb::make_tuple(r.grid, r.voxels, r.folded, r.max_iterations);
        },
        nb::arg("grid"), nb::arg("deformer"), nb::arg("tol_voxels") = 1e-3, nb::arg("max_iter") = 30);
}
