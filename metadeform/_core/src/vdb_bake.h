// Baking shapes into OpenVDB distance grids, .vdb file I/O and volume deformation (issue 3).
//
// Units: voxel sizes, distances and radii in world units; band half-widths in voxels.
// Errors: md::InputError (bad arguments or meshes), md::FormatError (missing/corrupt files, wrong
// grid type or class), md::ResourceError (a bake that would exceed the memory limit).
#pragma once
#include <openvdb/openvdb.h>

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "errors.h"
#include "kinds/grid.h"

namespace md {

// openvdb::initialize(), once per process (thread-safe).
void vdb_init();

// Exterior band half-width in voxels for an influence radius R (world units):
// ceil(R / voxel_size) + 1, at least 3 (every point within R of the shape lies inside the band).
double band_voxels_for(double radius, double voxel_size);

// Memory estimate (bytes, peak during baking) and the voxel count behind it.
struct MemoryEstimate {
    double voxels = 0;      // estimated active voxels of the result
    double peak_bytes = 0;  // estimated peak memory while baking
    double grid_bytes = 0;  // estimated memory of the resulting grid
};
MemoryEstimate estimate_mesh_memory(const double* V, size_t nv, const int64_t* F, size_t nf,
                                    double voxel_size, double radius, GridMode mode);
MemoryEstimate estimate_points_memory(const double* P, size_t n, double voxel_size, double radius);

// Triangle mesh (V: nv x 3 world coordinates, F: nf x 3 vertex indices) -> distance grid.
// surface: unsigned distance to the triangles; volume: signed distance (negative inside), which
// needs a closed, consistently oriented, edge-manifold mesh (InputError otherwise).
// memory_limit_bytes <= 0 means no limit. The grid gets metadata metadeform_* (see vdb_bake.cpp).
std::shared_ptr<GridShape> bake_mesh(const double* V, size_t nv, const int64_t* F, size_t nf,
                                     double voxel_size, double radius, GridMode mode,
                                     double memory_limit_bytes, const std::string& source_hash);

// Point set (n x 3) -> unsigned distance to the nearest point (exact at voxel centres: each
// point is a degenerate triangle for meshToVolume). Always surface mode.
std::shared_ptr<GridShape> bake_points(const double* P, size_t n, double voxel_size, double radius,
                                       double memory_limit_bytes, const std::string& source_hash);

// Contents of a .vdb file.
struct VdbGridInfo {
    std::string name, type, grid_class;
};
std::vector<VdbGridInfo> list_vdb(const std::string& path);

// One float grid as a constraint shape. Grids baked by metadeform carry their mode in metadata;
// any other grid must be a level set (volume mode). If min_band (world units) exceeds the grid's
// exterior band, a level set is rebuilt with a wider band (others: InputError).
std::shared_ptr<GridShape> read_vdb(const std::string& path, const std::string& grid_name,
                                    double min_band);
// Every grid of a file (float grids only, else FormatError), for deform-volume; the file's
// metadata is returned in file_meta if non-null.
std::vector<std::shared_ptr<GridShape>> read_vdb_all(const std::string& path, openvdb::MetaMap* file_meta);
void write_vdb(const std::string& path, const std::vector<std::shared_ptr<const GridShape>>& grids,
               const openvdb::MetaMap& file_meta);

// The deformation as seen by deform_grid: for n points (pts, 3n doubles, world units) write the
// displacement d(P) (3n) and the deformation's Jacobian J = I + dd/dP (9n, row-major per point).
using DeformFn = std::function<void(const double* pts, size_t n, double* disp, double* jac)>;

struct DeformGridResult {
    std::shared_ptr<GridShape> grid;
    size_t voxels = 0;   // output voxels evaluated
    size_t folded = 0;   // voxels where Newton did not converge or det J <= 0 at the solution
    int max_iterations = 0;
};

// Resample a float grid (level set or fog volume) through the inverse of the deformation: the
// output value at X is the input sampled at P with P + d(P) = X (Newton from X - d(X), tolerance
// tol_voxels voxels, at most max_iter steps). Keeps grid class, name, transform and metadata;
// level sets are re-normalized (signed flood fill, LevelSetTracker normalize + resize to the
// input's half-width).
DeformGridResult deform_grid(const GridShape& in, const DeformFn& fn, double tol_voxels = 1e-3,
                             int max_iter = 30);

}  // namespace md
