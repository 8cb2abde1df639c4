// Sampled-grid constraint kind: the distance to an arbitrary shape (triangle mesh, point set,
// imported level set) baked into an OpenVDB float grid and sampled trilinearly per point.
//
//   surface mode: r = |v|          (unsigned distance to the surface / the points)
//   volume mode:  r = max(v, 0)    (signed distance; 0 inside a closed shape)
//
// v is the trilinear interpolant of the grid's voxel values (world units). The gradient written for
// `grad` is the exact gradient of that interpolant (piecewise trilinear, continuous across voxels in
// value, not in gradient), mapped to world space. Sampling uses one ValueAccessor per thread
// (tbb::enumerable_thread_specific) so concurrent calls from TBB workers never share an accessor.
#pragma once
#include <openvdb/openvdb.h>
#include <openvdb/tools/Interpolation.h>
#include <tbb/enumerable_thread_specific.h>

#include <algorithm>
#include <cmath>
#include <memory>
#include <string>
#include <vector>

#include "../errors.h"
#include "../order.h"
#include "../vec.h"

namespace md {

enum class GridMode { Surface = 0, Volume = 1 };

inline const char* grid_mode_name(GridMode m) { return m == GridMode::Surface ? "surface" : "volume"; }

inline GridMode parse_grid_mode(const std::string& s) {
    if (s == "surface") return GridMode::Surface;
    if (s == "volume") return GridMode::Volume;
    throw InputError("mode: must be 'surface' or 'volume', got '" + s + "'");
}

// A baked or loaded float grid plus what sampling needs. Immutable tree after construction (the
// metadata of the grid may still be edited before it is shared); safe for concurrent sampling.
class GridShape {
public:
    using GridT = openvdb::FloatGrid;
    using Accessor = GridT::ConstAccessor;

    GridShape(GridT::Ptr grid, GridMode mode)
        : grid_(std::move(grid)), mode_(mode), accessors_([this] { return grid_->getConstAccessor(); }) {
        if (!grid_) throw InputError("grid: null grid");
        const openvdb::math::Transform& xf = grid_->transform();
        if (!xf.isLinear())
            throw InputError("grid '" + grid_->getName() + "': non-linear (frustum) transforms are not supported");
        auto vs = xf.voxelSize();
        uniform_ = xf.hasUniformScale() && (xf.mapType() == openvdb::math::UniformScaleMap::mapType() ||
                                            xf.mapType() == openvdb::math::UniformScaleTranslateMap::mapType() ||
                                            xf.mapType() == openvdb::math::ScaleMap::mapType() ||
                                            xf.mapType() == openvdb::math::ScaleTranslateMap::mapType());
        voxel_ = vs[0];
        inv_voxel_ = 1.0 / voxel_;
        auto o = xf.indexToWorld(openvdb::Vec3d(0, 0, 0));
        origin_ = {o[0], o[1], o[2]};
        compute_bounds();
    }
    GridShape(const GridShape&) = delete;
    GridShape& operator=(const GridShape&) = delete;

    const GridT& grid() const { return *grid_; }
    GridT::Ptr grid_ptr() const { return grid_; }  // metadata edits only; do not modify the tree
    GridMode mode() const { return mode_; }
    double voxel_size() const { return voxel_; }
    double background() const { return grid_->background(); }
    // Largest distance (world units) the grid represents faithfully: the exterior band half-width.
    double band_distance() const { return std::fabs(double(grid_->background())); }
    // Bounds of the shape itself: voxels with r <= 1 voxel, grown by one voxel (world units).
    const AABB& bounds() const { return bounds_; }
    AABB influence_bounds(double R) const {
        if (bounds_.lo.x > bounds_.hi.x) return bounds_;
        return bounds_.grown({R, R, R});
    }

    // p in index space (voxel units).
    openvdb::Vec3d index_of(const Vec3& p) const {
        if (uniform_)
            return openvdb::Vec3d((p.x - origin_.x) * inv_voxel_, (p.y - origin_.y) * inv_voxel_,
                                  (p.z - origin_.z) * inv_voxel_);
        return grid_->transform().worldToIndex(openvdb::Vec3d(p.x, p.y, p.z));
    }

    // Raw interpolated grid value v (world units) and, if g, dv/dp in world space.
    double sample_value(Accessor& acc, const Vec3& p, Vec3* g) const {
        const openvdb::Vec3d ip = index_of(p);
        const double fx = std::floor(ip[0]), fy = std::floor(ip[1]), fz = std::floor(ip[2]);
        // Far outside the int32 index range: background.
        if (!(std::fabs(fx) < 2.0e9 && std::fabs(fy) < 2.0e9 && std::fabs(fz) < 2.0e9)) {
            if (g) *g = {};
            return grid_->background();
        }
        openvdb::Coord ijk(static_cast<int>(fx), static_cast<int>(fy), static_cast<int>(fz));
        float d[2][2][2];
        using LeafT = GridT::TreeType::LeafNodeType;
        constexpr int kMask = int(LeafT::DIM) - 1;
        if ((ijk[0] & kMask) != kMask && (ijk[1] & kMask) != kMask && (ijk[2] & kMask) != kMask) {
            // The 2x2x2 stencil lies inside one leaf: one tree look-up instead of eight.
            if (const LeafT* leaf = acc.probeConstLeaf(ijk)) {
                const float* buf = leaf->buffer().data();
                const openvdb::Index o = LeafT::coordToOffset(ijk);
                constexpr openvdb::Index X = 1u << (2 * LeafT::LOG2DIM), Y = 1u << LeafT::LOG2DIM;
                d[0][0][0] = buf[o];
                d[0][0][1] = buf[o + 1];
                d[0][1][0] = buf[o + Y];
                d[0][1][1] = buf[o + Y + 1];
                d[1][0][0] = buf[o + X];
                d[1][0][1] = buf[o + X + 1];
                d[1][1][0] = buf[o + X + Y];
                d[1][1][1] = buf[o + X + Y + 1];
            } else {
                // No leaf: a tile or the background, constant over the stencil.
                if (g) *g = {};
                return acc.getValue(ijk);
            }
        } else {
            // The stencil crosses into the next leaf along some axes: the 2, 4 or 8 leaves it
            // touches looked up once each, the values read from their buffers (a tile or the
            // background where there is no leaf).
            const bool cx = (ijk[0] & kMask) == kMask, cy = (ijk[1] & kMask) == kMask, cz = (ijk[2] & kMask) == kMask;
            const LeafT* leaves[2][2][2] = {};
            for (int i = 0; i <= int(cx); ++i)
                for (int j = 0; j <= int(cy); ++j)
                    for (int k = 0; k <= int(cz); ++k) leaves[i][j][k] = acc.probeConstLeaf(ijk.offsetBy(i, j, k));
            for (int i = 0; i < 2; ++i)
                for (int j = 0; j < 2; ++j)
                    for (int k = 0; k < 2; ++k) {
                        const openvdb::Coord c = ijk.offsetBy(i, j, k);
                        const LeafT* leaf = leaves[cx ? i : 0][cy ? j : 0][cz ? k : 0];
                        d[i][j][k] = leaf ? leaf->buffer().data()[LeafT::coordToOffset(c)] : acc.getValue(c);
                    }
        }
        const double u = ip[0] - fx, v = ip[1] - fy, w = ip[2] - fz;
        // d[i][j][k] at (x+i, y+j, z+k)
        const double c00 = d[0][0][0] + (d[0][0][1] - d[0][0][0]) * w;
        const double c01 = d[0][1][0] + (d[0][1][1] - d[0][1][0]) * w;
        const double c10 = d[1][0][0] + (d[1][0][1] - d[1][0][0]) * w;
        const double c11 = d[1][1][0] + (d[1][1][1] - d[1][1][0]) * w;
        const double c0 = c00 + (c01 - c00) * v;
        const double c1 = c10 + (c11 - c10) * v;
        const double val = c0 + (c1 - c0) * u;
        if (g) {
            const double gx = c1 - c0;
            const double gy = (1 - u) * (c01 - c00) + u * (c11 - c10);
            const double e0 = (1 - v) * (d[0][0][1] - d[0][0][0]) + v * (d[0][1][1] - d[0][1][0]);
            const double e1 = (1 - v) * (d[1][0][1] - d[1][0][0]) + v * (d[1][1][1] - d[1][1][0]);
            const double gz = (1 - u) * e0 + u * e1;
            if (uniform_) {
                *g = {gx * inv_voxel_, gy * inv_voxel_, gz * inv_voxel_};
            } else {
                auto gw = grid_->transform().baseMap()->applyIJT(openvdb::Vec3d(gx, gy, gz), ip);
                *g = {gw[0], gw[1], gw[2]};
            }
        }
        return val;
    }

    // Constraint distance r >= 0 (world units) per the mode; grad = dr/dp (0 where r == 0).
    double distance(Accessor& acc, const Vec3& p, Vec3* grad) const {
        double val = sample_value(acc, p, grad);
        if (mode_ == GridMode::Surface) {
            if (val < 0) {
                if (grad) *grad = -*grad;
                return -val;
            }
            if (val == 0 && grad) *grad = {};
            return val;
        }
        if (val <= 0) {
            if (grad) *grad = {};
            return 0;
        }
        return val;
    }

    // The calling thread's accessor (created on first use).
    Accessor& local_accessor() const { return accessors_.local(); }

    double distance(const Vec3& p, Vec3* grad) const { return distance(local_accessor(), p, grad); }

    // The cells of order.h's bucketing: leaf nodes (8 voxels) over the band around the shape,
    // coarser where that would make more than 2^kOrderBits cells.
    CellKey order_key() const {
        const double leaf = voxel_ * double(GridT::TreeType::LeafNodeType::DIM);
        const double b = band_distance();
        return CellKey(bounds_.grown({b, b, b}), leaf, kOrderBits);
    }
    // Points bucketed together: kOrderChunk, or fewer (kOrderChunkMin at least) so that each of
    // `workers` threads gets a chunk. The more points a chunk holds, the more of them share each
    // leaf's visit: raw-scale cow, 1e6 near-surface points on AVX2 (Zen 3), against raw OpenVDB:
    // chunks of 2^16 1.69x, 2^17 1.95x, 2^18 2.40x, 2^19 2.39x (1e7: 1.59x, 1.76x, 2.28x, 2.08x).
    static constexpr size_t kOrderChunk = size_t(1) << 18, kOrderChunkMin = size_t(1) << 16;
    static size_t order_chunk(size_t n, size_t workers) {
        const size_t w = workers > 0 ? workers : 1;
        return std::clamp((n + w - 1) / w, kOrderChunkMin, kOrderChunk);
    }
    static constexpr int kOrderBits = 18;

    // Batch: r (and grad, 3 per point, may be null) for n points (3 doubles each), in parallel,
    // chunks bucketed by leaf node; `sorted`: a global Morton sort instead (kinds/grid.cpp).
    void sample_many(const double* pts, size_t n, double* r, double* grad, bool sorted) const;

private:
    void compute_bounds() {
        // Voxels with r(v) <= one voxel: those straddling the surface (and, in volume mode, those
        // inside). Inactive interior tiles lie inside the surface's bounds.
        const double thr = voxel_;
        openvdb::CoordBBox box;
        bool any = false;
        for (auto it = grid_->cbeginValueOn(); it; ++it) {
            double v = *it;
            double r = mode_ == GridMode::Surface ? std::fabs(v) : std::max(v, 0.0);
            if (r > thr) continue;
            openvdb::CoordBBox b;
            it.getBoundingBox(b);
            if (!any) {
                box = b;
                any = true;
            } else box.expand(b);
        }
        bounds_ = AABB{};
        if (!any) return;
        const auto& xf = grid_->transform();
        for (int c = 0; c < 8; ++c) {
            openvdb::Vec3d ic((c & 1) ? box.max()[0] + 1.0 : box.min()[0] - 1.0,
                              (c & 2) ? box.max()[1] + 1.0 : box.min()[1] - 1.0,
                              (c & 4) ? box.max()[2] + 1.0 : box.min()[2] - 1.0);
            auto w = xf.indexToWorld(ic);
            bounds_.expand({w[0], w[1], w[2]});
        }
    }

    GridT::Ptr grid_;
    GridMode mode_;
    mutable tbb::enumerable_thread_specific<Accessor> accessors_;
    bool uniform_ = false;
    double voxel_ = 1, inv_voxel_ = 1;
    Vec3 origin_;
    AABB bounds_;
};

// The constraint kind for the evaluator: a shared, immutable grid and how to read it.
struct GridKind {
    static constexpr const char* name = "grid";
    std::shared_ptr<const GridShape> shape;

    // Grid constraints carry a grid, not packed numbers: they are added with Evaluator add_grid.
    static GridKind make(const std::vector<double>&) {
        throw SpecError("grid: constraints of this kind are added with add_grid (a baked grid), not add");
    }

    AABB bounds() const { return shape->bounds(); }
    AABB influence_bounds(double R) const { return shape->influence_bounds(R); }

    // The metric is ignored: grid constraints are always euclidean (validated on the Python side).
    template <class MetricT>
    double distance(const Vec3& p, const MetricT&, Vec3* grad) const {
        return shape->distance(p, grad);
    }
};

}  // namespace md
