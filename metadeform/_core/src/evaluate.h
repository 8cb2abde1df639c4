// The deformer (paper eq. 3): Deform(P) = P + sum_i dD_i f(r(P, C_i), R_i), evaluated in one
// parallel pass over the points. A constraint is looked at only where P lies in its influence
// bounds; with several constraints a uniform grid over those bounds (spatial_index.h) gives each
// point the short list of constraints that can reach it (a per-point loop over the list of the
// point's cell, point_loop.h). The common kinds (euclidean point, segment and Bezier curve
// constraints) have a specialized form (forms.h), a few of them the vectorized block kernel
// (block_kernel.h); the others go through their kind's distance. The passes are compiled once per
// instruction set and the widest the CPU has runs (kernels.h).
#pragma once
#include <cstdint>
#include <type_traits>
#include <vector>

#include "constraint.h"
#include "forms.h"
#include "spatial_index.h"
#include "vec.h"

namespace md {

// A strided, read-only view of (N, 3) points of type T.
template <class T>
struct PointsView {
    const T* data;
    int64_t n, s0, s1;  // strides in elements
    Vec3 at(int64_t i) const {
        const T* p = data + i * s0;
        return {double(p[0]), double(p[s1]), double(p[2 * s1])};
    }
};

// What one pass over the points computes. Pointers that are null are not computed.
template <class T>
struct Pass {
    PointsView<T> pts;
    const double* weights = nullptr;  // (N,) in [0, 1]: P + w d(P), J = I + w (J - I)
    T* out = nullptr;                 // (N, 3) C-contiguous: P + d(P) (deformed) or d(P)
    bool deformed = true;
    const PointsView<T>* normals = nullptr;  // (N, 3): carried as J^-T n, re-normalized
    T* normals_out = nullptr;                // (N, 3) C-contiguous
    double* jac = nullptr;                   // (N, 3, 3) C-contiguous float64
    double* det = nullptr;                   // (N,) float64: det J (of I + w (J - I) with weights)
    bool f32 = false;                        // float32 points: float32 arithmetic where the block kernel applies
};

// A point copied out of its array, with its index (the bucketed order of a chunk, order.h).
template <class T>
struct Ordered {
    T x, y, z;
    int64_t i;
};

class Evaluator {
public:
    void add(Constraint c);
    size_t size() const { return cs_.size(); }
    const std::vector<Constraint>& constraints() const { return cs_; }

    // The pass: displacements or deformed points, normals and Jacobians, in one loop over the points
    // (through the kernels of the instruction set chosen at import, kernels.h).
    template <class T>
    void run(const Pass<T>& pass, int threads) const;
    // out[i] = P_i + d(P_i) (deformed = true) or d(P_i); out is C-contiguous (N, 3) of type T.
    template <class T>
    void displace(const PointsView<T>& pts, T* out, bool deformed, int threads) const {
        Pass<T> p{pts};
        p.out = out;
        p.deformed = deformed;
        run(p, threads);
    }
    // jac: C-contiguous (N, 3, 3) float64, J = I + sum_i dD_i (df_i/dr) grad r_i^T.
    template <class T>
    void jacobian(const PointsView<T>& pts, double* jac, int threads) const {
        Pass<T> p{pts};
        p.jac = jac;
        run(p, threads);
    }

    // Statistics of the spatial index, for tests and benchmarks.
    struct IndexStats { int64_t cells = 0, entries = 0, global = 0; };
    IndexStats index_stats() const;
    // Builds the spatial index if constraints changed. Call before evaluating concurrently.
    void prepare() const {
        if (!index_ready_) build_index();
    }
    // Whether a pass buckets its points by grid leaf (grid constraints; after prepare()).
    bool orders_points() const { return use_order_; }

    // What the kernels read, after prepare(): constraint k's specialized form, the spatial index
    // (when used_index()), whether the block kernel applies, the cells of the order of grid
    // constraints' points (orders_points()).
    const std::vector<Hot>& hot() const { return hot_; }
    const std::vector<HotSegment>& hot_segments() const { return hot_seg_; }
    const std::vector<HotProfile>& hot_profiles() const { return hot_prof_; }
    const std::vector<uint8_t>& forms() const { return form_; }
    const std::vector<uint32_t>& all_items() const { return all_items_; }  // 0 .. K-1
    bool uses_index() const { return use_index_; }
    const SpatialIndex& index() const { return index_; }
    bool uses_block() const { return use_block_; }
    const CellKey& order_key() const { return order_key_; }

private:
    void add_hot(const Constraint& c);
    void build_index() const;

    std::vector<Constraint> cs_;
    std::vector<Hot> hot_;
    std::vector<HotSegment> hot_seg_;
    std::vector<HotProfile> hot_prof_;
    std::vector<uint8_t> form_;
    std::vector<uint32_t> all_items_;
    // Spatial index (built lazily, on first use after a change).
    mutable bool index_ready_ = false;
    mutable bool use_index_ = false;
    mutable bool use_block_ = false;
    mutable bool use_order_ = false;  // grid constraints: chunks in the order of their leaves (order.h)
    mutable double order_voxel_ = 0;
    mutable CellKey order_key_;
    mutable SpatialIndex index_;
};

}  // namespace md
