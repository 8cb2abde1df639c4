// The deformer (paper eq. 3): Deform(P) = P + sum_i dD_i f(r(P, C_i), R_i), evaluated in one
// parallel pass over the points. A constraint is looked at only where P lies in its influence
// bounds; with several constraints a uniform grid over those bounds gives each point the short
// list of constraints that can reach it (a per-point loop over the list of the point's cell).
// The common kinds (euclidean point and segment constraints) have a specialized inline form; the
// others go through their kind's distance.
#pragma once
#include <cstdint>
#include <type_traits>
#include <vector>

#include "constraint.h"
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

    // The pass: displacements or deformed points, normals and Jacobians, in one loop over the points.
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

private:
    // The specialized form of a constraint: what a euclidean point needs in one cache line, what a
    // segment adds in a second array, and the form (and whether f is a polynomial of t^2) in a third.
    struct alignas(64) Hot {
        Vec3 a;  // point: the centre; segment: the start
        double R2 = 0;
        Vec3 offset;
        double inv_R2 = 0;
    };
    struct HotSegment {
        Vec3 d;               // end - start
        double inv_len2 = 0;  // 1 / |d|^2
    };
    // CURVE: a euclidean Bezier curve (at most kCurveMax in the block kernel): its offset p - B(u*)
    // from bezier_lanes::nearest (BezierKind::nearest without AVX-512), then as a point.
    enum Form : uint8_t {
        GENERIC = 0,
        POINT = 1,
        SEGMENT = 2,
        POLY_WYVILL = 4,
        POLY_MURAKAMI = 8,
        RADIAL = 16,
        CURVE = 32
    };
    // The radial profile of a point or segment constraint that is not a polynomial of t^2 without
    // plateau (RADIAL): f(r) from R, R_U and the potential; a Bezier potential of degree <= 8 as a
    // power-basis polynomial padded to 9 coefficients (the same operations for every point, so that
    // the block kernel and the per-point loop give the same bits).
    static constexpr uint8_t kCubic = 16;  // HotProfile::pot of a Bezier potential of degree <= 3
    struct HotProfile {
        double R = 1, RU = 0, iw = 1;
        uint8_t pot = 0;  // Potential::Type, or kCubic
        double a[9] = {}, da[9] = {};
    };
    template <int kPot, class A>
    static A radial_as(const HotProfile& hp, A r, A* dfdr);
    template <class A>
    static A radial(const HotProfile& hp, A r, A* dfdr);
    // fn(std::integral_constant<int, hp.pot>{}): one switch for any number of radial_as calls
    template <class Fn>
    MD_INLINE static decltype(auto) with_potential(const HotProfile& hp, Fn&& fn) {
        using P = Potential;
        switch (hp.pot) {
            case P::WYVILL: return fn(std::integral_constant<int, P::WYVILL>{});
            case P::MURAKAMI: return fn(std::integral_constant<int, P::MURAKAMI>{});
            case P::NISHIMURA: return fn(std::integral_constant<int, P::NISHIMURA>{});
            case P::LINEAR: return fn(std::integral_constant<int, P::LINEAR>{});
            case kCubic: return fn(std::integral_constant<int, kCubic>{});
            default: return fn(std::integral_constant<int, P::BEZIER>{});
        }
    }
    void add_hot(const Constraint& c);
    template <bool kGrad>
    double term(uint32_t k, Vec3 p, Vec3* grad) const;
    struct Span {
        const uint32_t* items;
        uint32_t n;
    };
    template <bool kGrad>
    void accumulate(uint32_t k, Vec3 p, Vec3& d, double (&J)[3][3], bool& moved, bool& bent) const;
    int64_t cell_of(Vec3 p) const;  // grid cell of p; the cell count when outside (or NaN)
    template <class T, bool kGrad>
    void run_range(const Pass<T>& pass, int64_t b, int64_t e, const Ordered<T>* order) const;  // or b .. e
    template <class T, class A, bool kNormals>
    void run_blocks(const Pass<T>& pass, int64_t b, int64_t e, bool stream) const;

    void build_index() const;

    std::vector<Constraint> cs_;
    std::vector<Hot> hot_;
    std::vector<HotSegment> hot_seg_;
    std::vector<HotProfile> hot_prof_;
    std::vector<uint8_t> form_;
    std::vector<uint32_t> all_items_;  // 0 .. K-1
    // Spatial index (built lazily, on first use after a change).
    mutable bool index_ready_ = false;
    mutable bool use_index_ = false;
    mutable bool use_block_ = false;
    mutable bool use_order_ = false;  // grid constraints: chunks in the order of their leaves (order.h)
    mutable double order_voxel_ = 0;
    mutable CellKey order_key_;
    mutable Vec3 glo_;
    mutable double inv_cell_ = 0;
    mutable int64_t dims_[3] = {0, 0, 0};
    mutable int64_t ncell_ = 0;
    mutable double index_candidates_ = 0;  // constraints per point through the index, on average over its cells
    mutable std::vector<uint32_t> cell_start_, cell_items_, global_items_;
};

}  // namespace md
