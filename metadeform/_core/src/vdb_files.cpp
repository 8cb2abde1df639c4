// .vdb file I/O: opening files with FormatError on failure, float grids to GridShape, widening
// the band of a level set for a larger radius, writing grids. See vdb_files.h.
#include "vdb_files.h"

#include <openvdb/io/File.h>
#include <openvdb/io/GridDescriptor.h>
#include <openvdb/tools/LevelSetRebuild.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <exception>
#include <filesystem>
#include <fstream>
#include <system_error>

#include "vdb_init.h"

namespace md {

namespace {

std::string class_name(const openvdb::GridBase& g) { return openvdb::GridBase::gridClassToString(g.getGridClass()); }

// The file's layout checked before OpenVDB reads it: the header, the file's metadata and every
// grid descriptor read through a stream that throws at the end of the file, and every grid's end
// inside the file. OpenVDB's own reads do not throw there: on a truncated file a failed read
// leaves a count unset, and reading the grid then allocates gigabytes before it fails.
class LayoutCheck : public openvdb::io::Archive {
public:
    static void check(const std::string& path, std::uintmax_t size) {
        std::ifstream is(path, std::ios::binary);
        is.exceptions(std::ios::failbit | std::ios::badbit);
        LayoutCheck a;
        const bool offsets = a.readHeader(is);
        openvdb::io::setVersion(is, a.libraryVersion(), a.fileVersion());
        openvdb::MetaMap meta;
        meta.readMeta(is);
        if (!offsets) return;  // files before format 212 hold no grid offsets to check
        const int32_t n = readGridCount(is);
        for (int32_t i = 0; i < n; ++i) {
            openvdb::io::GridDescriptor gd;
            gd.read(is);
            if (gd.getEndPos() < 0 || std::uintmax_t(gd.getEndPos()) > size)
                throw FormatError(path + ": truncated .vdb file (grid '" + gd.gridName() + "' ends at byte " +
                                  std::to_string(gd.getEndPos()) + ", the file has " + std::to_string(size) +
                                  " bytes)");
            gd.seekToEnd(is);
        }
    }
};

struct OpenFile {
    openvdb::io::File file;
    explicit OpenFile(const std::string& path) : file(path) {
        vdb_init();
        std::error_code ec;
        if (!std::filesystem::is_regular_file(path, ec)) throw FormatError(path + ": no such file");
        const std::uintmax_t size = std::filesystem::file_size(path, ec);
        try {
            LayoutCheck::check(path, size);
        } catch (const FormatError&) {
            throw;
        } catch (const std::ios_base::failure&) {
            throw FormatError(path + ": truncated .vdb file (its header runs past the file's " + std::to_string(size) +
                              " bytes)");
        } catch (const std::exception& e) {
            throw FormatError(path + ": not a readable .vdb file (" + e.what() + ")");
        }
        try {
            file.open(false);
        } catch (const std::exception& e) {
            throw FormatError(path + ": not a readable .vdb file (" + e.what() + ")");
        }
    }
    ~OpenFile() {
        try {
            if (file.isOpen()) file.close();
        } catch (...) {
        }
    }
};

std::string grid_names(openvdb::io::File& f) {
    std::string s;
    for (auto it = f.beginName(); it != f.endName(); ++it) s += (s.empty() ? "'" : ", '") + *it + "'";
    return s.empty() ? "none" : s;
}

std::shared_ptr<GridShape> to_shape(openvdb::GridBase::Ptr base, const std::string& path, bool need_level_set) {
    const std::string name = base->getName();
    auto g = openvdb::gridPtrCast<openvdb::FloatGrid>(base);
    if (!g)
        throw FormatError(path + ": grid '" + name + "' has type '" + base->valueType() + "'; expected a float grid");
    GridMode mode = GridMode::Volume;
    auto m = g->getMetadata<openvdb::StringMetadata>("metadeform_mode");
    if (m) {
        mode = parse_grid_mode(m->value());
    } else if (need_level_set && g->getGridClass() != openvdb::GRID_LEVEL_SET) {
        throw FormatError(path + ": grid '" + name + "' has class '" + class_name(*g) +
                          "'; a vdb constraint needs a level set (signed distance grid)");
    }
    if (!g->transform().isLinear())
        throw FormatError(path + ": grid '" + name + "' has a non-linear (frustum) transform");
    return std::make_shared<GridShape>(g, mode);
}

openvdb::GridBase::Ptr read_one(OpenFile& of, const std::string& path, const std::string& name) {
    try {
        return of.file.readGrid(name);
    } catch (const std::exception& e) {
        throw FormatError(path + ": cannot read grid '" + name + "' (" + e.what() + ")");
    }
}

}  // namespace

std::vector<VdbGridInfo> list_vdb(const std::string& path) {
    OpenFile of(path);
    std::vector<VdbGridInfo> out;
    openvdb::GridPtrVecPtr metas;
    try {
        metas = of.file.readAllGridMetadata();
    } catch (const std::exception& e) {
        throw FormatError(path + ": corrupt .vdb file (" + e.what() + ")");
    }
    for (auto& g : *metas) out.push_back({g->getName(), g->valueType(), class_name(*g)});
    return out;
}

std::shared_ptr<GridShape> read_vdb(const std::string& path, const std::string& grid_name, double min_band) {
    OpenFile of(path);
    std::string name = grid_name;
    if (name.empty()) {
        std::vector<std::string> names;
        for (auto it = of.file.beginName(); it != of.file.endName(); ++it) names.push_back(*it);
        if (names.size() != 1)
            throw InputError("grid: " + path + " holds " + std::to_string(names.size()) + " grids (" +
                             grid_names(of.file) + "); name one");
        name = names[0];
    } else if (!of.file.hasGrid(name)) {
        throw InputError("grid: no grid named '" + name + "' in " + path + " (grids: " + grid_names(of.file) + ")");
    }
    auto shape = to_shape(read_one(of, path, name), path, true);
    const double band = shape->band_distance();
    if (min_band > band) {
        const auto& g = shape->grid();
        // Level sets (foreign or baked in volume mode) are rebuilt; unsigned grids cannot be.
        if (g.getGridClass() != openvdb::GRID_LEVEL_SET || shape->mode() != GridMode::Volume)
            throw InputError("grid: '" + name + "' in " + path + " has a band of " + fmt(band) +
                             " world units; the radius needs at least " + fmt(min_band) +
                             ": bake it again with this radius");
        // Widen the narrow band of a foreign level set so that every point within R is inside it.
        const double vx = shape->voxel_size();
        const float ex = float(std::ceil(min_band / vx) + 1),
                    in = float(std::max(3.0, std::fabs(double(g.background())) / vx));
        auto wide = openvdb::tools::levelSetRebuild(g, 0.f, ex, in);
        for (auto it = g.beginMeta(); it != g.endMeta(); ++it) wide->insertMeta(it->first, *it->second);
        wide->setName(g.getName());
        wide->setGridClass(openvdb::GRID_LEVEL_SET);
        shape = std::make_shared<GridShape>(wide, GridMode::Volume);
    }
    return shape;
}

std::vector<std::shared_ptr<GridShape>> read_vdb_all(const std::string& path, openvdb::MetaMap* file_meta) {
    OpenFile of(path);
    std::vector<std::shared_ptr<GridShape>> out;
    std::vector<std::string> names;
    for (auto it = of.file.beginName(); it != of.file.endName(); ++it) names.push_back(*it);
    if (names.empty()) throw FormatError(path + ": holds no grids");
    for (auto& n : names) out.push_back(to_shape(read_one(of, path, n), path, false));
    if (file_meta) {
        try {
            auto mm = of.file.getMetadata();
            *file_meta = *mm;
        } catch (const std::exception& e) {
            throw FormatError(path + ": corrupt file metadata (" + e.what() + ")");
        }
    }
    return out;
}

void write_vdb(const std::string& path, const std::vector<std::shared_ptr<const GridShape>>& grids,
               const openvdb::MetaMap& file_meta) {
    vdb_init();
    if (grids.empty()) throw InputError("grids: nothing to write");
    openvdb::GridCPtrVec v;
    for (auto& g : grids) v.push_back(g->grid_ptr());
    try {
        openvdb::io::File f(path);
        f.write(v, file_meta);
        f.close();
    } catch (const std::exception& e) {
        throw FormatError(path + ": cannot write (" + e.what() + ")");
    }
}

}  // namespace md
