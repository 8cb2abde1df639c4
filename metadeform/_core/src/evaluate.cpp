// The Evaluator of evaluate.h: the lazily built spatial index (a uniform grid of constraint lists
// over the influence bounds) and the parallel pass over the points: per point, the constraints of
// its cell, each through its specialized form (euclidean point or segment, with t^2 and no square
// root for the polynomial potentials; a Bezier curve's nearest point, then as a point) or its kind's
// distance. The pass computes, on request, the moved points (or displacements), the Jacobians and
// the normals carried by J^-T (paper eq. 3; the Jacobian as in docs/paper.md).
#include "evaluate.h"
#include "kinds/bezier_lanes.h"
#include "simd.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <type_traits>

namespace md {

namespace {
constexpr size_t kLinearScanMax = 2;       // up to this many constraints: no index
constexpr size_t kBlockMax = 16;           // up to this many fast-form constraints: the block kernel
constexpr int64_t kBlock = 256;            // points of one block (its constraints culled together)
constexpr int64_t kMaxCells = 1 << 21;     // grid size cap
constexpr int64_t kGlobalCells = 1 << 12;  // a constraint covering more cells goes to the global list
constexpr int64_t kGrain = 4096;           // points per parallel task
constexpr int64_t kStreamBytes = 8 << 20;  // outputs from this size on: non-temporal stores
constexpr int kCurveMax = 4;               // Bezier curves among the block kernel's constraints, at most
constexpr int64_t kCurveChunk = 2048;      // points whose offsets from a curve are computed together
// The block kernel or the per-point pass for a block (run_blocks): cycles of a vector and
// constraint in the kernel, of a point and of each of its candidates through the index.
constexpr double kBlockCycles = 10, kPointCycles = 25, kCandidateCycles = 12;
// With normals: J - I beside the displacement, and per vector the normals' transform, in the
// kernel; per point, the gradients of the candidates and the transform of the moved points
// (fitted on AVX2 with 1e6 random points, K = 4 to 16 constraints of R = 0.02 to 0.25: the kernel
// 43 cycles a point plus 10 a point and constraint, the per-point pass 57 plus 75 a candidate).
constexpr double kBlockFixedNormals = 172, kBlockCyclesNormals = 40, kPointCyclesNormals = 57,
                 kCandidateCyclesNormals = 75;
// A block takes the radial pass (run_blocks) when its radial constraints' boxes cover less than
// this share of its own box, on average (a point's ball fills half its box; measured, one thread,
// AVX2, 8 constraints on points in random order: the pass is 1.6x faster with 7 % of the points
// in reach of each, 1.45x with 16 %, 1.2x with 41 %, 1.1x slower with 77 %, 1.25x with all).
constexpr double kRadialShare = 0.7;
// Every constraint (polynomial ones too) goes so below these shares of all the constraints' boxes,
// without normals from 4 constraints on (measured likewise, outputs given; Wyvill's potential, R =
// 0.02 to 0.3, the pass against the kernel: 1.1x faster with 4 constraints, 1.3x with 8 and 16,
// with 0.003 % to 0.3 % of the points in reach of each; 2 constraints 1.1x slower; with 3.4 % the
// same; with 11 %, 1.2x slower) and with normals (1.5x faster with 3 %, 1.1x with 11 %, 1.3-1.9x
// slower with 27 %).
constexpr double kGatherShare = 0.1, kGatherShareNormals = 0.25;
// Runs fn(begin, end) over [0, n) in chunks of about `grain`, on `threads` TBB workers (0: all),
// serially for small n or threads == 1.
template <class Fn>
void parallel_ranges(int64_t n, int64_t grain, int threads, Fn&& fn) {
    if (n <= 0) return;
    if (threads == 1 || n < 2 * grain) {
        fn(int64_t(0), n);
        return;
    }
    auto run = [&] {
        tbb::parallel_for(tbb::blocked_range<int64_t>(0, n, grain),
                          [&](const tbb::blocked_range<int64_t>& r) { fn(r.begin(), r.end()); });
    };
    if (threads > 0) {
        tbb::task_arena arena(threads);
        arena.execute(run);
    } else {
        run();
    }
}

// The least d2 of type A with d2 * inv_R2 >= 1 in A's arithmetic: since rounding is monotonic,
// d2 < it exactly where t^2 = d2 * inv_R2 < 1 (a compare in place of a multiply and a compare,
// the same bits); 0 where t^2 is NaN at d2 = 0 (inv_R2 infinite: nothing is in reach).
template <class A>
A reach_bound(A inv_R2) {
    const A inf = std::numeric_limits<A>::infinity(), one = A(1);
    if (!(A(0) * inv_R2 < one)) return A(0);
    A t = inv_R2 > A(0) ? one / inv_R2 : inf;
    while (t > A(0) && t * inv_R2 >= one) t = std::nextafter(t, A(0));
    while (t < inf && !(t * inv_R2 >= one)) t = std::nextafter(t, inf);
    return t;
}

}  // namespace

void Evaluator::add_hot(const Constraint& c) {
    Hot h;
    HotSegment hs;
    uint8_t form = GENERIC;
    const double R = c.profile.R;
    h.R2 = R * R;
    h.inv_R2 = 1.0 / h.R2;
    h.offset = c.offset;
    if (c.metric.type == Metric::L2) {
        if (auto* k = std::get_if<PointKind>(&c.kind); k && !k->aniso) {
            form = POINT;
            h.a = k->c;
        } else if (auto* s = std::get_if<SegmentKind>(&c.kind)) {
            form = SEGMENT;
            h.a = s->a;
            hs.d = s->d;
            hs.inv_len2 = s->inv_len2;
        } else if (std::holds_alternative<BezierKind>(c.kind)) {
            form = CURVE;
        }
    }
    HotProfile hp;
    const Potential& pot = c.profile.potential;
    if (form != GENERIC && c.profile.RU == 0) {
        if (pot.type == Potential::WYVILL) form |= POLY_WYVILL;
        if (pot.type == Potential::MURAKAMI) form |= POLY_MURAKAMI;
    }
    if (form != GENERIC && !(form & (POLY_WYVILL | POLY_MURAKAMI)) &&
        (pot.type != Potential::BEZIER || pot.g.size() <= Potential::kPowerMax + 1)) {
        form |= RADIAL;
        hp.R = c.profile.R;
        hp.RU = c.profile.RU;
        hp.iw = c.profile.inv_width;
        hp.pot = uint8_t(pot.type);
        for (size_t j = 0; j < pot.a.size() && pot.type == Potential::BEZIER; ++j) hp.a[j] = pot.a[j];
        for (size_t j = 0; j < pot.da.size() && pot.type == Potential::BEZIER; ++j) hp.da[j] = pot.da[j];
        if (pot.type == Potential::BEZIER && hp.a[4] == 0 && hp.a[5] == 0 && hp.a[6] == 0 && hp.a[7] == 0 &&
            hp.a[8] == 0)
            hp.pot = kCubic;  // degree <= 3 (four control values): Horner's scheme from a[3]
    }
    hot_prof_.push_back(hp);
    all_items_.push_back(uint32_t(hot_.size()));
    hot_.push_back(h);
    hot_seg_.push_back(hs);
    form_.push_back(form);
}

void Evaluator::add(Constraint c) {
    if (auto* b = std::get_if<BezierKind>(&c.kind)) b->cutoff = c.profile.R;  // culls beyond the radius
    add_hot(c);
    cs_.push_back(std::move(c));
    index_ready_ = false;
}

void Evaluator::build_index() const {
    index_ready_ = true;
    use_index_ = cs_.size() > kLinearScanMax;
    use_order_ = false;
    for (const auto& c : cs_)  // the finest grid's leaves
        if (auto* g = std::get_if<GridKind>(&c.kind); g && (!use_order_ || g->shape->voxel_size() < order_voxel_)) {
            use_order_ = true;
            order_voxel_ = g->shape->voxel_size();
            order_key_ = g->shape->order_key();
        }
    use_block_ = !cs_.empty() && cs_.size() <= kBlockMax && std::all_of(form_.begin(), form_.end(), [](uint8_t f) {
        return f & (POLY_WYVILL | POLY_MURAKAMI | RADIAL);
    }) && std::count_if(form_.begin(), form_.end(), [](uint8_t f) { return f & CURVE; }) <= kCurveMax;
    cell_start_.clear();
    cell_items_.clear();
    global_items_.clear();
    if (!use_index_) return;
    AABB all;
    std::vector<double> ext;
    for (auto& c : cs_) {
        all.expand(c.box.lo);
        all.expand(c.box.hi);
        Vec3 e = c.box.hi - c.box.lo;
        ext.push_back(std::max(e.x, std::max(e.y, e.z)));
    }
    std::nth_element(ext.begin(), ext.begin() + ext.size() / 2, ext.end());
    double cell = std::max(ext[ext.size() / 2] / 2.0, 1e-300);  // half the typical influence box
    Vec3 span = all.hi - all.lo;
    auto cells_for = [&](double h) {
        double n = 1;
        for (int k = 0; k < 3; ++k) n *= std::floor(span[k] / h) + 1;
        return n;
    };
    while (cells_for(cell) > double(kMaxCells)) cell *= 1.25;
    glo_ = all.lo;
    inv_cell_ = 1.0 / cell;
    for (int k = 0; k < 3; ++k) dims_[k] = int64_t(std::floor(span[k] * inv_cell_)) + 1;
    const int64_t ncell = dims_[0] * dims_[1] * dims_[2];
    ncell_ = ncell;
    auto range = [&](const AABB& b, int64_t lo[3], int64_t hi[3]) {
        for (int k = 0; k < 3; ++k) {
            lo[k] = std::clamp<int64_t>(int64_t(std::floor((b.lo[k] - glo_[k]) * inv_cell_)), 0, dims_[k] - 1);
            hi[k] = std::clamp<int64_t>(int64_t(std::floor((b.hi[k] - glo_[k]) * inv_cell_)), 0, dims_[k] - 1);
        }
    };
    std::vector<uint32_t> count(ncell + 2, 0);  // and cell ncell, outside the grid: always empty
    std::vector<char> global(cs_.size(), 0);
    for (int pass = 0; pass < 2; ++pass) {
        for (size_t i = 0; i < cs_.size(); ++i) {
            int64_t lo[3], hi[3];
            range(cs_[i].box, lo, hi);
            int64_t covered = (hi[0] - lo[0] + 1) * (hi[1] - lo[1] + 1) * (hi[2] - lo[2] + 1);
            if (pass == 0 && covered > kGlobalCells) {
                global[i] = 1;
                global_items_.push_back(uint32_t(i));
            }
            if (global[i]) continue;
            for (int64_t z = lo[2]; z <= hi[2]; ++z)
                for (int64_t y = lo[1]; y <= hi[1]; ++y)
                    for (int64_t x = lo[0]; x <= hi[0]; ++x) {
                        int64_t cidx = (z * dims_[1] + y) * dims_[0] + x;
                        if (pass == 0) ++count[cidx + 1];
                        else cell_items_[cell_start_[cidx] + count[cidx]++] = uint32_t(i);
                    }
        }
        if (pass == 0) {
            for (int64_t c = 0; c <= ncell; ++c) count[c + 1] += count[c];
            cell_start_.assign(count.begin(), count.end());
            cell_items_.assign(cell_start_.back(), 0);
            std::fill(count.begin(), count.end(), 0);
        }
    }
    index_candidates_ = double(cell_items_.size()) / double(ncell) + double(global_items_.size());
}

Evaluator::IndexStats Evaluator::index_stats() const {
    if (!index_ready_) build_index();
    IndexStats s;
    if (use_index_) s.cells = dims_[0] * dims_[1] * dims_[2];
    s.entries = int64_t(cell_items_.size());
    s.global = int64_t(global_items_.size());
    return s;
}

MD_INLINE int64_t Evaluator::cell_of(Vec3 p) const {
    // In cell units from the grid's corner; NaN fails every comparison, so it is outside. Without
    // branches: a third of the points may lie outside, in no predictable order.
    const double fx = (p.x - glo_.x) * inv_cell_, fy = (p.y - glo_.y) * inv_cell_, fz = (p.z - glo_.z) * inv_cell_;
    const double nx = double(dims_[0]), ny = double(dims_[1]), nz = double(dims_[2]);
    const int64_t inside = int64_t((fx >= 0) & (fy >= 0) & (fz >= 0) & (fx < nx) & (fy < ny) & (fz < nz));
    // clamped into the grid first (NaN to 0: the comparison fails), so that every conversion is defined
    auto clamp = [](double f, double n) MD_LAMBDA_INLINE {
#if defined(MD_SIMD_X86)  // maxsd gives its second operand for NaN; no branch
        return _mm_cvtsd_f64(_mm_min_sd(_mm_max_sd(_mm_set_sd(f), _mm_setzero_pd()), _mm_set_sd(n)));
#else
        return f > 0 ? (f < n ? f : n) : 0.0;
#endif
    };
    const double cx = clamp(fx, nx), cy = clamp(fy, ny), cz = clamp(fz, nz);
    const int64_t cell = (int64_t(cz) * dims_[1] + int64_t(cy)) * dims_[0] + int64_t(cx);
    const int64_t m = -inside;  // all ones inside
    return (cell & m) | (ncell_ & ~m);
}

template <int kPot, class A>
MD_INLINE A Evaluator::radial_as(const HotProfile& hp, A r, A* dfdr) {
    A t = (r - simd::lit<A>(hp.RU)) * simd::lit<A>(hp.iw);
    t = t < simd::lit<A>(0) ? simd::lit<A>(0) : t;
    A f, dt;
    if constexpr (kPot == Potential::WYVILL) {  // (1 - s)^2 (1 - 4 s / 9), s = t^2
        const A s = t * t, u = simd::lit<A>(1) - s;
        f = u * u * (simd::lit<A>(1) - simd::lit<A>(4.0 / 9) * s);
        dt = simd::lit<A>(2) * t * u * (simd::lit<A>(-22.0 / 9) + simd::lit<A>(12.0 / 9) * s);
    } else if constexpr (kPot == Potential::MURAKAMI) {
        const A u = simd::lit<A>(1) - t * t;
        f = u * u;
        dt = simd::lit<A>(-4) * t * u;
    } else if constexpr (kPot == Potential::NISHIMURA) {
        const auto lo = t <= simd::lit<A>(1.0 / 3);
        const A u = simd::lit<A>(1) - t;
        f = lo ? simd::lit<A>(1) - simd::lit<A>(3) * t * t : simd::lit<A>(1.5) * u * u;
        dt = lo ? simd::lit<A>(-6) * t : simd::lit<A>(-3) * u;
    } else if constexpr (kPot == Potential::LINEAR) {
        f = simd::lit<A>(1) - t;
        dt = simd::lit<A>(-1);
    } else if constexpr (kPot == kCubic) {  // the same bits as below: leading zeros are exact
        f = simd::lit<A>(hp.a[3]);
        dt = simd::lit<A>(hp.da[3]);
        for (int k = 2; k >= 0; --k) {
            f = f * t + simd::lit<A>(hp.a[k]);
            dt = dt * t + simd::lit<A>(hp.da[k]);
        }
    } else {  // Bezier, 9 coefficients (leading zeros are exact in Horner's scheme)
        f = simd::lit<A>(hp.a[8]);
        dt = simd::lit<A>(hp.da[8]);
        for (int k = 7; k >= 0; --k) {
            f = f * t + simd::lit<A>(hp.a[k]);
            dt = dt * t + simd::lit<A>(hp.da[k]);
        }
    }
    const auto in = r < simd::lit<A>(hp.R);
    const auto plateau = r <= simd::lit<A>(hp.RU);
    if (dfdr) *dfdr = in && !plateau ? dt * simd::lit<A>(hp.iw) : simd::lit<A>(0);
    return in ? (plateau ? simd::lit<A>(1) : f) : simd::lit<A>(0);
}

template <class A>
MD_INLINE A Evaluator::radial(const HotProfile& hp, A r, A* dfdr) {
    return with_potential(hp,
                          [&](auto kPot) MD_LAMBDA_INLINE { return radial_as<decltype(kPot)::value>(hp, r, dfdr); });
}

namespace {
// The offset v = p - B(u*) of p from a Bezier curve, as curve_chunk computes it (the same bits),
// when the curve is within sqrt(R2) of p. Out of line: the per-point pass's cold path.
MD_NOINLINE bool curve_offset(const BezierKind& bk, double R2, Vec3 p, Vec3& v) {
    using VD = bezier_lanes::V;
    constexpr int L = bezier_lanes::kLanes;
    alignas(64) double px[L] = {p.x}, py[L] = {p.y}, pz[L] = {p.z}, best[L], wx[L], wy[L], wz[L];
    if (!(simd::bits(bezier_lanes::bound_d2(bk, simd::load(px), simd::load(py), simd::load(pz)) < simd::lit<VD>(R2)) &
          1))
        return false;
    if constexpr (simd::kCompress) {
        bezier_lanes::nearest(bk, 1, px, py, pz, best, wx, wy, wz);
        v = {wx[0], wy[0], wz[0]};
        return best[0] < R2;
    } else {
        return bk.nearest(p, v) < R2;
    }
}
}  // namespace

// f(r(P, C_k)) and, with kGrad, its gradient with respect to P (world units^-1); 0 beyond the
// constraint's radius (for the generic kinds: outside its bounds, looked at first).
template <bool kGrad>
MD_INLINE double Evaluator::term(uint32_t k, Vec3 p, Vec3* grad) const {
    const Hot& h = hot_[k];
    const uint8_t form = form_[k];
    Vec3 v;
    if (form & POINT) {
        v = p - h.a;
    } else if (form & SEGMENT) {
        const HotSegment& s = hot_seg_[k];
        double t = dot(p - h.a, s.d) * s.inv_len2;
        t = t < 0 ? 0 : (t > 1 ? 1 : t);
        v = (p - h.a) - t * s.d;  // as the block kernel computes it: the same bits
    } else if (form & CURVE) {
        if (!curve_offset(std::get<BezierKind>(cs_[k].kind), h.R2, p, v)) {  // beyond the radius
            if constexpr (kGrad) *grad = Vec3{};
            return 0;
        }
    } else {
        if constexpr (kGrad) *grad = Vec3{};
        const Constraint& c = cs_[k];
        if (!c.box.contains(p)) return 0;
        if constexpr (kGrad) {
            Vec3 g;
            double df = 0;
            double f = c.profile.eval(c.distance(p, &g), &df);
            *grad = df * g;
            return f;
        } else {
            return c.profile.eval(c.distance(p, nullptr), nullptr);
        }
    }
    const double r2 = norm2(v);
    const double t2 = r2 * h.inv_R2;
    if (form & (POLY_WYVILL | POLY_MURAKAMI)) {  // f and df/d(t^2), branch-free
        const bool in = t2 < 1;
        double f, dft2;
        if (form & POLY_WYVILL) {
            const double u = 1 - t2;  // Wyvill's (1 - s)^2 (1 - 4 s / 9), s = t^2, and its derivative
            f = u * u * (1 - (4.0 / 9) * t2);
            dft2 = u * (-22.0 / 9 + (12.0 / 9) * t2);
        } else {
            const double s = 1 - t2;
            f = s * s;
            dft2 = -2 * s;
        }
        if constexpr (kGrad) *grad = in ? (2 * dft2 * h.inv_R2) * v : Vec3{};
        return in ? f : 0.0;
    }
    if constexpr (kGrad) *grad = Vec3{};
    if (!(t2 < 1)) return 0;
    const double r = std::sqrt(r2);
    if (form & RADIAL) {
        if constexpr (kGrad) {
            double df = 0;
            const double f = radial(hot_prof_[k], r, &df);
            if (r > 0) *grad = (df / r) * v;
            return f;
        } else {
            return radial<double>(hot_prof_[k], r, nullptr);
        }
    }
    const Profile& prof = cs_[k].profile;  // a Bezier potential of degree > 8
    if constexpr (kGrad) {
        double df = 0;
        const double f = prof.eval(r, &df);
        if (r > 0) *grad = (df / r) * v;
        return f;
    } else {
        return prof.eval(r, nullptr);
    }
}

template <bool kGrad>
MD_INLINE void Evaluator::accumulate(uint32_t k, Vec3 p, Vec3& d, double (&J)[3][3], bool& moved, bool& bent) const {
    Vec3 g;
    const double f = term<kGrad>(k, p, &g);
    const Vec3 o = hot_[k].offset;
    d += f * o;
    moved |= f != 0;
    if constexpr (kGrad) {
        if ((g.x != 0 || g.y != 0 || g.z != 0) && (o.x != 0 || o.y != 0 || o.z != 0)) {
            bent = true;
            for (int a = 0; a < 3; ++a)
                for (int c = 0; c < 3; ++c) J[a][c] += o[a] * g[c];
        }
    }
}

template <class T, bool kGrad>
void Evaluator::run_range(const Pass<T>& ps, int64_t b, int64_t e, const Ordered<T>* order) const {
    const PointsView<T>& pts = ps.pts;
    auto read = [&](int64_t q, int64_t& i, T& px, T& py, T& pz) MD_LAMBDA_INLINE {
        if (order) {  // the points copied in bucketed order: sequential reads
            const Ordered<T>& it = order[q - b];
            i = it.i;
            px = it.x;
            py = it.y;
            pz = it.z;
        } else {
            i = q;
            const T* src = pts.data + i * pts.s0;
            px = src[0];
            py = src[pts.s1];
            pz = src[2 * pts.s1];
        }
    };
    // The candidates of a group of points are looked up before any of them is evaluated: the
    // cells' entries, then their lists, are fetched for all of them together (each is a likely cache
    // miss, and the points are in no spatial order).
    constexpr int kGroup = 16;
    const Span global = use_index_ ? Span{global_items_.data(), uint32_t(global_items_.size())}
                                   : Span{all_items_.data(), uint32_t(all_items_.size())};
    for (int64_t q0 = b; q0 < e; q0 += kGroup) {
        const int g = int(std::min<int64_t>(kGroup, e - q0));
        uint32_t first[kGroup] = {}, count[kGroup] = {};  // each point's cell list
        if (use_index_) {
            int64_t cell[kGroup];
            for (int j = 0; j < g; ++j) {
                int64_t i;
                T px, py, pz;
                read(q0 + j, i, px, py, pz);
                cell[j] = cell_of(Vec3{double(px), double(py), double(pz)});
                __builtin_prefetch(cell_start_.data() + cell[j]);
            }
            for (int j = 0; j < g; ++j) {
                first[j] = cell_start_[cell[j]];
                count[j] = cell_start_[cell[j] + 1] - first[j];
                __builtin_prefetch(cell_items_.data() + first[j]);
            }
        }
        for (int j = 0; j < g; ++j) {
            int64_t i;
            T px, py, pz;
            read(q0 + j, i, px, py, pz);
            const Vec3 p{double(px), double(py), double(pz)};
            Vec3 d{};
            double J[3][3] = {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}};  // J - I
            bool moved = false, bent = false;
            // a non-finite point is outside the grid and beyond every radius: it does not move
            for (uint32_t c = 0; c < global.n; ++c) accumulate<kGrad>(global.items[c], p, d, J, moved, bent);
            const uint32_t* list = cell_items_.data() + first[j];
            for (uint32_t c = 0; c < count[j]; ++c) accumulate<kGrad>(list[c], p, d, J, moved, bent);
            if (ps.weights) {
                const double w = ps.weights[i];
                if (w == 0) {
                    moved = bent = false;
                    d = Vec3{};
                } else if (w != 1) {
                    d = w * d;
                    for (auto& row : J)
                        for (double& x : row) x *= w;
                }
            }
            if (ps.out) {
                T* o = ps.out + 3 * i;
                if (!ps.deformed) {
                    o[0] = T(d.x);
                    o[1] = T(d.y);
                    o[2] = T(d.z);
                } else if (moved) {
                    o[0] = T(p.x + d.x);
                    o[1] = T(p.y + d.y);
                    o[2] = T(p.z + d.z);
                } else {  // bit-identical (also -0.0 and NaN payloads)
                    o[0] = px;
                    o[1] = py;
                    o[2] = pz;
                }
            }
            if constexpr (kGrad) {
                if (ps.jac) {
                    double* o = ps.jac + 9 * i;
                    for (int a = 0; a < 3; ++a)
                        for (int c = 0; c < 3; ++c) o[3 * a + c] = J[a][c] + (a == c ? 1.0 : 0.0);
                }
                if (ps.det) {  // the triple product of J's columns; exactly 1 where nothing bends
                    const Vec3 ca{1 + J[0][0], J[1][0], J[2][0]}, cb{J[0][1], 1 + J[1][1], J[2][1]},
                        cc{J[0][2], J[1][2], 1 + J[2][2]};
                    ps.det[i] = bent ? dot(ca, cross(cb, cc)) : 1.0;
                }
                if (ps.normals_out) {
                    const PointsView<T>& nv = *ps.normals;
                    const T* ns = nv.data + i * nv.s0;
                    const T nx = ns[0], ny = ns[nv.s1], nz = ns[2 * nv.s1];
                    T* o = ps.normals_out + 3 * i;
                    if (!bent) {
                        o[0] = nx;
                        o[1] = ny;
                        o[2] = nz;
                    } else {
                        // n' = J^-T n = cof(J) n / det J; with J's columns a, b, c, cof(J)'s are
                        // b x c, c x a, a x b. Only the sign of det J matters: n' keeps n's length.
                        const Vec3 ca{1 + J[0][0], J[1][0], J[2][0]}, cb{J[0][1], 1 + J[1][1], J[2][1]},
                            cc{J[0][2], J[1][2], 1 + J[2][2]};
                        const Vec3 n{double(nx), double(ny), double(nz)};
                        const Vec3 bc = cross(cb, cc);
                        Vec3 t = n.x * bc + n.y * cross(cc, ca) + n.z * cross(ca, cb);
                        const double det = dot(ca, bc);
                        const double sgn = det > 0 ? 1.0 : (det < 0 ? -1.0 : 0.0);
                        t = sgn * t;
                        const double tl = norm(t);
                        const double scale = tl > 0 ? norm(n) / tl : 0.0;
                        o[0] = T(t.x * scale);
                        o[1] = T(t.y * scale);
                        o[2] = T(t.z * scale);
                    }
                }
            }
        }
    }
}

namespace {
// The offsets p - B(u*) from a Bezier curve of the n points from s on (any type and layout), into
// out[0 .. n), out[kCurveChunk ..), out[2 kCurveChunk ..) (one row per axis, n <= kCurveChunk): the
// points within the radius of the curve's box (a vectorized test; most are beyond it) are gathered
// for bezier_lanes::nearest, a chunk of blocks at a time so that its vectors are full; the others,
// and the points where the curve is beyond the radius, get (2 R, 0, 0), beyond it too.
template <class T, class A>
void curve_chunk(const BezierKind& bk, const PointsView<T>& pts, int64_t s, int64_t n, A* out) {
    using V = bezier_lanes::V;
    constexpr int L = bezier_lanes::kLanes;
    struct Scratch {  // per thread, kept between calls
        std::vector<int32_t> idx = std::vector<int32_t>(kCurveChunk + L);
        std::vector<double> c[7];
        Scratch() {
            for (auto& v : c) v.assign(kCurveChunk + L, 0.0);
        }
    };
    thread_local Scratch sc;
    int32_t* idx = sc.idx.data();
    double *cx = sc.c[0].data(), *cy = sc.c[1].data(), *cz = sc.c[2].data(), *best = sc.c[3].data();
    double *vx = sc.c[4].data(), *vy = sc.c[5].data(), *vz = sc.c[6].data();
    const double cut2 = bk.cutoff * bk.cutoff;
    const V vcut2 = simd::lit<V>(cut2);
    for (int64_t i = 0; i < n; ++i) {
        out[i] = A(2 * bk.cutoff);
        out[kCurveChunk + i] = A(0);
        out[2 * kCurveChunk + i] = A(0);
    }
    const bool direct = std::is_same_v<T, double> && pts.s0 == 3 && pts.s1 == 1;
    int nc = 0;
    for (int64_t j = 0; j < n; j += L) {
        V x, y, z;
        if (direct && j + L <= n) {
            simd::load_xyz<double>(reinterpret_cast<const double*>(pts.data) + 3 * (s + j), x, y, z);
        } else {
            x = y = z = V{};
            for (int64_t l = 0; l < L && j + l < n; ++l) {
                const T* p = pts.data + (s + j + l) * pts.s0;
                x[l] = double(p[0]);
                y[l] = double(p[pts.s1]);
                z[l] = double(p[2 * pts.s1]);
            }
        }
        uint32_t m = simd::bits(bezier_lanes::bound_d2(bk, x, y, z) < vcut2);
        if (j + L > n) m &= (1u << (n - j)) - 1;
        simd::compress(m, x, cx + nc);
        simd::compress(m, y, cy + nc);
        simd::compress(m, z, cz + nc);
        nc += simd::compress_index(m, int32_t(j), idx + nc);
    }
    for (int l = nc; l < nc + L; ++l) cx[l] = cy[l] = cz[l] = 0;  // the last vector's unused lanes
    if constexpr (simd::kCompress) {
        bezier_lanes::nearest(bk, nc, cx, cy, cz, best, vx, vy, vz);
    } else {  // without cheap compress and gathers, the point by point search is faster
        for (int q = 0; q < nc; ++q) {
            Vec3 v;
            best[q] = bk.nearest(Vec3{cx[q], cy[q], cz[q]}, v);
            vx[q] = v.x;
            vy[q] = v.y;
            vz[q] = v.z;
        }
    }
    for (int q = 0; q < nc; q += L) {  // where in reach (a mask, not a branch per point)
        const uint32_t in =
            simd::bits(simd::load(best + q) < vcut2) & (nc - q >= L ? (1u << L) - 1 : (1u << (nc - q)) - 1);
        if constexpr (std::is_same_v<A, double>) {
            simd::scatter(out, idx + q, in, simd::load(vx + q));
            simd::scatter(out + kCurveChunk, idx + q, in, simd::load(vy + q));
            simd::scatter(out + 2 * kCurveChunk, idx + q, in, simd::load(vz + q));
        } else {
            for (uint32_t b = in; b; b &= b - 1) {
                const int l = __builtin_ctz(b);
                const int64_t i = idx[q + l];
                out[i] = A(vx[q + l]);
                out[kCurveChunk + i] = A(vy[q + l]);
                out[2 * kCurveChunk + i] = A(vz[q + l]);
            }
        }
    }
}
}  // namespace

// The block kernel: a few euclidean point, segment or Bezier curve constraints (kBlockMax at most,
// kCurveMax curves) with a polynomial potential or a radial profile, every constraint whose box
// meets a block of kBlock consecutive points applied to every point of the block; one vector of
// points (simd.h) goes from its load to its store in registers, a curve's offsets read from those
// curve_chunk computed for the chunk of blocks. The arithmetic is of type A: double, or float for float32
// points with precision="float32" (twice the lanes; not with normals). Points, normals and outputs
// of another type or layout go through a copy of the block in A. With kNormals
// (Deformer.deform_with_normals), J - I is accumulated per point beside the displacement (the
// positions are the same bits) and the normals come out as J^-T n. Blocks whose constraints cover
// little of them take the radial pass instead (radial_block: the constraints at their in-reach
// points only; with normals, J - I summed there too). With `stream` (large outputs
// of type A), the positions are written in whole cache lines by non-temporal stores (neither read
// first nor kept in the caches), each block's lines aligned by a short first block.
template <class T, class A, bool kNormals>
void Evaluator::run_blocks(const Pass<T>& ps, int64_t b, int64_t e, bool stream) const {
    using V = simd::Vec<A>;
    constexpr int64_t N = simd::kLanes<A>;
    struct Coeffs {
        V ax, ay, az, iR2, r2, o[3], sx, sy, sz, il2, ho;  // r2: reach_bound(inv R^2)
        const HotProfile* hp;
        const BezierKind* curve;  // CURVE, its offsets in cv[slot]
        int slot;
        uint8_t form;
        bool row[3];  // offset component a is not 0: row a of J - I gets o_a grad f
    };
    const size_t K = hot_.size();
    Coeffs cf[kBlockMax];
    int curves = 0;
    for (size_t k = 0; k < K; ++k) {
        const Hot& h = hot_[k];
        const HotSegment& g = hot_seg_[k];
        const bool row[3] = {h.offset.x != 0, h.offset.y != 0, h.offset.z != 0};
        cf[k] = {simd::lit<V>(h.a.x),
                 simd::lit<V>(h.a.y),
                 simd::lit<V>(h.a.z),
                 simd::lit<V>(h.inv_R2),
                 simd::lit<V>(double(reach_bound(A(h.inv_R2)))),
                 {simd::lit<V>(h.offset.x), simd::lit<V>(h.offset.y), simd::lit<V>(h.offset.z)},
                 simd::lit<V>(g.d.x),
                 simd::lit<V>(g.d.y),
                 simd::lit<V>(g.d.z),
                 simd::lit<V>(g.inv_len2),
                 simd::lit<V>(row[0] || row[1] || row[2] ? 1 : 0),
                 &hot_prof_[k],
                 std::get_if<BezierKind>(&cs_[k].kind),
                 form_[k] & CURVE ? curves++ : -1,
                 form_[k],
                 {row[0], row[1], row[2]}};
    }
    // (constants, not captured: a store through a may-alias vector type would make every use reload them)
    static constexpr V zero{}, one = V{} + A(1), c49 = V{} + A(4.0 / 9);
    const bool deformed = ps.deformed;
    // the curves' offsets (curve_chunk), per thread: curve q's for the points [lo[q], hi[q]) from
    // cvbuf + 3 q kCurveChunk on, computed from the first block the curve's box meets
    thread_local std::vector<A> cvbuf;
    if (curves > 0 && cvbuf.size() < size_t(3 * kCurveMax * kCurveChunk + N))
        cvbuf.assign(3 * kCurveMax * kCurveChunk + N, A(0));
    int64_t chunk_lo[kCurveMax] = {}, chunk_hi[kCurveMax] = {};
    const A* cv[kCurveMax] = {};  // the current block's first point there
    // The offset v of kLanes points (x, y, z; the block's points jo on) from constraint c's nearest
    // point, and its squared length.
    auto offset = [&](auto kForm, const Coeffs& c, V x, V y, V z, int64_t jo, V& vx, V& vy, V& vz) MD_LAMBDA_INLINE {
        constexpr int kF = decltype(kForm)::value;  // 0, or a form every constraint has (POINT)
        if (kF & POINT || c.form & POINT) {
            vx = x - c.ax;
            vy = y - c.ay;
            vz = z - c.az;
        } else if (c.form & CURVE) {
            const A* q = cv[c.slot] + jo;
            vx = simd::load(q);
            vy = simd::load(q + kCurveChunk);
            vz = simd::load(q + 2 * kCurveChunk);
        } else {
            const V wx = x - c.ax, wy = y - c.ay, wz = z - c.az;
            V t = (wx * c.sx + wy * c.sy + wz * c.sz) * c.il2;
            t = t < zero ? zero : (t > one ? one : t);
            vx = wx - t * c.sx;
            vy = wy - t * c.sy;
            vz = wz - t * c.sz;
        }
        return vx * vx + vy * vy + vz * vz;
    };
    // Whether constraint c takes a radial profile (else Wyvill's or Murakami's polynomial of t^2),
    // and whether that polynomial is Wyvill's: from kForm where it says, else from c's form.
    auto is_radial = [](auto kForm, const Coeffs& c) MD_LAMBDA_INLINE {
        constexpr int kF = decltype(kForm)::value;
        if constexpr (kF & RADIAL) return true;
        else if constexpr (kF & (POLY_WYVILL | POLY_MURAKAMI)) return false;
        else return (c.form & RADIAL) != 0;
    };
    auto is_wyvill = [](auto kForm, const Coeffs& c) MD_LAMBDA_INLINE {
        constexpr int kF = decltype(kForm)::value;
        if constexpr ((kF & (POLY_WYVILL | POLY_MURAKAMI)) != 0) return (kF & POLY_WYVILL) != 0;
        else return (c.form & POLY_WYVILL) != 0;
    };
    // The next block's lines (from the point at `in` of a block read in place), read by its bounds
    // while this one computes.
    auto prefetch_next = [](const A* in) MD_LAMBDA_INLINE {
        __builtin_prefetch(in + 3 * kBlock);
        __builtin_prefetch(in + 3 * kBlock + 64 / sizeof(A));
    };
    // f of Wyvill's or Murakami's potential at t^2 = r^2 / R^2 (for t^2 < 1); Wyvill's as
    // (1 - s)^2 (1 - 4 s / 9), s = t^2: no cancellation near s = 1
    auto polynomial = [&](bool wyvill, V t2) MD_LAMBDA_INLINE {
        const V u = one - t2;
        return wyvill ? u * u * (one - c49 * t2) : u * u;
    };
    // the gradient's scale (df/dr) / r of that polynomial: 2 (df/d(t^2)) / R^2
    auto polynomial_gs = [&](bool wyvill, V t2, V iR2) MD_LAMBDA_INLINE {
        const V u = one - t2;
        const V dft2 = wyvill ? u * (simd::lit<V>(-22.0 / 9) + simd::lit<V>(12.0 / 9) * t2) : simd::lit<V>(-2) * u;
        return simd::lit<V>(2) * dft2 * iR2;
    };
    // f of a radial profile at the distances r (and df/dr at dp, unless null); any sign for a Bezier potential
    auto profile = [](const HotProfile& hp, V r, V* dp) MD_LAMBDA_INLINE {
        return with_potential(
            hp, [&](auto kPot) MD_LAMBDA_INLINE { return radial_as<decltype(kPot)::value, V>(hp, r, dp); });
    };
    // The points x, y, z moved by d (weighted by w, unless null) where mv != 0, into o, interleaved
    // (the moved points with dfm, else the displacements: `deformed`, passed down so that the
    // loops keep it in a register, where a vector store could alias the captured one).
    auto place = [&](V x, V y, V z, V dx, V dy, V dz, V mv, const double* w, bool dfm, V(&o)[3]) MD_LAMBDA_INLINE {
        if (w) {
            const V wv = simd::load_from_double<A>(w);
            dx *= wv;
            dy *= wv;
            dz *= wv;
            mv *= wv;
        }
        // unmoved points come out bit-identical (-0.0 stays -0.0) and with a zero displacement
        // (+0 where w = 0 made w d a -0)
        const auto m = mv != zero;
        if (dfm) {
            x = m ? x + dx : x;
            y = m ? y + dy : y;
            z = m ? z + dz : z;
        } else {
            x = m ? dx : zero;
            y = m ? dy : zero;
            z = m ? dz : zero;
        }
        simd::interleave_xyz<A>(x, y, z, o);
    };
    // n' = cof(J) n / det J up to a positive scale (as in run_range), the length of n kept, into
    // t (J: J - I by rows)
    auto carried = [&](const V(&J)[9], V nx, V ny, V nz, V& tx, V& ty, V& tz) MD_LAMBDA_INLINE {
        const V cax = one + J[0], cay = J[3], caz = J[6];
        const V cbx = J[1], cby = one + J[4], cbz = J[7];
        const V ccx = J[2], ccy = J[5], ccz = J[8] + one;
        const V bcx = cby * ccz - cbz * ccy, bcy = cbz * ccx - cbx * ccz, bcz = cbx * ccy - cby * ccx;
        const V cax_ = ccy * caz - ccz * cay, cay_ = ccz * cax - ccx * caz, caz_ = ccx * cay - ccy * cax;
        const V abx = cay * cbz - caz * cby, aby = caz * cbx - cax * cbz, abz = cax * cby - cay * cbx;
        tx = nx * bcx + ny * cax_ + nz * abx;
        ty = nx * bcy + ny * cay_ + nz * aby;
        tz = nx * bcz + ny * caz_ + nz * abz;
        const V det = cax * bcx + cay * bcy + caz * bcz;
        const V sgn = det > zero ? one : (det < zero ? -one : zero);
        tx *= sgn;
        ty *= sgn;
        tz *= sgn;
        const V tl = simd::sqrt<A>(tx * tx + ty * ty + tz * tz);
        const V nl = simd::sqrt<A>(nx * nx + ny * ny + nz * nz);
        const V scale = tl > zero ? nl / (tl > zero ? tl : one) : zero;
        tx *= scale;
        ty *= scale;
        tz *= scale;
    };
    // A radial profile costs a square root per constraint and vector of points, wherever they lie;
    // with few points in reach of each constraint (the usual case), it is cheaper to take the roots
    // and the profile over the in-reach points only, a full vector at a time. A block with such a
    // constraint goes in sub-blocks of kSub points: (1) f of every polynomial constraint, and the
    // squared distance of every radial one (with a bit per in-reach point), into fb, a constraint
    // at a time over the sub-block's coordinates stored by axis (its coefficients loaded once, its
    // bits gathered in a register: by vector and constraint in turn, this pass cost as much as
    // Wyvill's whole kernel); (2) in
    // constraint order, each radial constraint's profile at its in-reach points, read kLanes at a
    // time through its bits (lanes past the last read and write row [kSub]), added point by point
    // to the sums of the displacement and of |f| (those of a polynomial constraint a vector at a
    // time): the sums the kernel forms (the same bits; an offset's zero component adds +-0 to a
    // sum that is never -0, so it is left out); (3) the points moved by their sums, one sub-block
    // behind (1) and (2): sums written lane by lane and read a vector at a time right after would
    // wait for the stores to leave the store queue, so (3) reads the other of two buffers (and
    // zeroes it). In the arithmetic of the pass (float32 too), four lanes or more.
    // Where the boxes of all the block's constraints cover little of it (gather_all; always so with
    // normals), the polynomial ones go through their in-reach points too (their t^2 from fb in
    // (2)): the kernel's time goes to vectors and constraints where no point is in reach. With
    // normals, where J - I and its transform cost the kernel far more than the positions, (1) sets
    // the bits only; (2) reads the in-reach points' coordinates, takes their offsets again, f and
    // its gradient, and adds to the sums of J - I and of the bend (the kernel's `bt`) beside those
    // of the displacement; (3) copies the sub-block's normals and transforms those of its bent
    // points (bend not 0), kLanes at a time through their bits, the spare lanes repeating the first.
    constexpr bool kRadialPass = N >= 4;
    constexpr int kSub = 64;                  // the bits of a uint64_t; simd::lowest_bit(0) = kSub
    constexpr int kRows = kNormals ? 14 : 4;  // x, y, z, |f|; with normals J - I by rows (4 ..), the bend (13)
    alignas(64) A fb[kRadialPass && !kNormals ? kBlockMax : 1][kSub + 16];
    alignas(64) A sums[2][kRows][kRadialPass ? kSub + 16 : 1];
    alignas(64) A ax[3][kRadialPass ? kSub : 1];  // a sub-block's coordinates, by axis
    bool zeroed = false;                          // by the first block that takes the pass (not on every call)
    // the n points at P (of the block from s on; their normals at NP) through act[0 .. na) into O
    // (non-temporal with nt; the next block's points prefetched with pf, its normals with npf) and NO
    auto radial_block = [&](auto kForm, const A* P, A* O, const A* NP, A* NO, int64_t s, int64_t n, const uint32_t* act,
                            int na, bool gather_all, bool nt, bool pf, bool npf) {
        if constexpr (kRadialPass) {
            if (!zeroed) {
                std::memset(fb, 0, sizeof fb);
                std::memset(sums, 0, sizeof sums);
            }
            zeroed = true;
            const int64_t full = n / N * N;  // the rest through a padded copy
            alignas(64) A tin[3 * N] = {}, tout[3 * N];
            double tw[N] = {};
            if (full < n) {
                std::memcpy(tin, P + 3 * full, size_t(3 * (n - full)) * sizeof(A));
                if (ps.weights) std::memcpy(tw, ps.weights + s + full, size_t(n - full) * sizeof(double));
            }
            bool jrow[3] = {false, false, false};  // rows of J - I some constraint adds to
            for (int q = 0; q < na; ++q)
                for (int a = 0; a < 3; ++a) jrow[a] = jrow[a] || cf[act[q]].row[a];
            // (3) of the sub-block from j0 on (its sums at S, zeroed after)
            auto move = [&](int64_t j0, A(*S)[kSub + 16]) {
                const int64_t j1 = std::min(n, j0 + kSub);
                uint64_t bent = 0;  // bit j: the normal of point j0 + j is transformed
                for (int64_t j = j0; j < j1; j += N) {
                    const bool whole = j < full;
                    const double* w = ps.weights ? (whole ? ps.weights + s + j : tw) : nullptr;
                    V x, y, z, d[4], o[3];
                    simd::load_xyz<A>(whole ? P + 3 * j : tin, x, y, z);
                    for (int a = 0; a < 4; ++a) {
                        d[a] = simd::load(S[a] + (j - j0));
                        simd::store(S[a] + (j - j0), zero);
                    }
                    if constexpr (kNormals) {
                        V bt = simd::load(S[13] + (j - j0));
                        simd::store(S[13] + (j - j0), zero);
                        if (w) bt *= simd::load_from_double<A>(w);
                        bent |= uint64_t(simd::bits(bt != zero)) << (j - j0);
                    }
                    place(x, y, z, d[0], d[1], d[2], d[3], w, deformed, o);
                    if (whole) {
                        for (int v = 0; v < 3; ++v) {
                            if (nt) simd::stream(O + 3 * j + v * N, o[v]);
                            else simd::store(O + 3 * j + v * N, o[v]);
                        }
                    } else {
                        for (int v = 0; v < 3; ++v) simd::store(tout + v * N, o[v]);
                        std::memcpy(O + 3 * j, tout, size_t(3 * (n - j)) * sizeof(A));
                    }
                }
                if constexpr (kNormals) {
                    if (NO != NP) std::memcpy(NO + 3 * j0, NP + 3 * j0, size_t(3 * (j1 - j0)) * sizeof(A));
                    for (uint64_t m = bent; m;) {
                        int at[N];
                        for (int l = 0; l < int(N); ++l) {
                            const int b = simd::lowest_bit(m);
                            m &= m - 1;
                            at[l] = b < kSub ? b : at[0];
                        }
                        V J[9], nx, ny, nz, tx, ty, tz;
                        for (int r = 0; r < 9; ++r) {
                            J[r] = zero;
                            if (jrow[r / 3])
                                for (int l = 0; l < int(N); ++l) J[r][l] = S[4 + r][at[l]];
                        }
                        for (int l = 0; l < int(N); ++l) {
                            const A* q = NP + 3 * (j0 + at[l]);
                            nx[l] = q[0];
                            ny[l] = q[1];
                            nz[l] = q[2];
                        }
                        if (ps.weights) {
                            V w;
                            for (int l = 0; l < int(N); ++l) w[l] = A(ps.weights[s + j0 + at[l]]);
                            for (V& v : J) v *= w;
                        }
                        carried(J, nx, ny, nz, tx, ty, tz);
                        for (int l = 0; l < int(N); ++l) {
                            A* q = NO + 3 * (j0 + at[l]);
                            q[0] = tx[l];
                            q[1] = ty[l];
                            q[2] = tz[l];
                        }
                    }
                    for (int r = 0; r < 9; ++r)
                        if (jrow[r / 3])
                            for (int64_t j = 0; j < j1 - j0; j += N) simd::store(S[4 + r] + j, zero);
                }
            };
            for (int64_t j0 = 0; j0 < n; j0 += kSub) {
                const int64_t j1 = std::min(n, j0 + kSub);
                A(*S)[kSub + 16] = sums[(j0 / kSub) & 1];
                uint64_t reach_bits[kBlockMax];  // of a constraint taken so: bit j of point j0 + j
                const int64_t len = j1 - j0;
                for (int64_t j = 0; j < len; j += N) {  // (1) the coordinates by axis, then constraint by constraint
                    const int64_t jb = j0 + j;
                    const A* in = jb < full ? P + 3 * jb : tin;
                    if (pf && jb < full) prefetch_next(in);
                    if (kNormals && npf && jb < full) prefetch_next(NP + 3 * jb);
                    V x, y, z;
                    simd::load_xyz<A>(in, x, y, z);
                    simd::store(ax[0] + j, x);
                    simd::store(ax[1] + j, y);
                    simd::store(ax[2] + j, z);
                }
                const uint64_t valid = len == kSub ? ~uint64_t(0) : (uint64_t(1) << len) - 1;
                for (int q = 0; q < na; ++q) {
                    const Coeffs& c = cf[act[q]];
                    A* fq = fb[kNormals ? 0 : q];
                    auto each = [&](auto fn) MD_LAMBDA_INLINE {
                        for (int64_t j = 0; j < len; j += N) {
                            V vx, vy, vz;
                            fn(j, offset(kForm, c, simd::load(ax[0] + j), simd::load(ax[1] + j), simd::load(ax[2] + j),
                                         j0 + j, vx, vy, vz));
                        }
                    };
                    if (gather_all || is_radial(kForm, c)) {  // d2 < r2: t^2 < 1
                        uint64_t bits = 0;
                        each([&](int64_t j, V d2) MD_LAMBDA_INLINE {
                            bits |= uint64_t(simd::bits(d2 < c.r2)) << j;
                            if constexpr (!kNormals) simd::store(fq + j, d2);
                        });
                        reach_bits[q] = bits & valid;
                    } else {
                        reach_bits[q] = 0;
                        if constexpr (!kNormals) {
                            const bool wyvill = is_wyvill(kForm, c);
                            each([&](int64_t j, V d2) MD_LAMBDA_INLINE {
                                // (t2 compared as the kernel does: used only once, the compiler would
                                // fuse it into the polynomial's first subtraction, another rounding)
                                const V t2 = d2 * c.iR2;
                                simd::store(fq + j, t2 < one ? polynomial(wyvill, t2) : zero);
                            });
                        }
                    }
                }
                for (int q = 0; q < na; ++q) {  // (2)
                    const Coeffs& c = cf[act[q]];
                    if constexpr (!kNormals) {
                        if (!gather_all && !is_radial(kForm, c)) {
                            for (int64_t j = 0; j < j1 - j0; j += N) {
                                const V f = simd::load(fb[q] + j);
                                for (int a = 0; a < 3; ++a)
                                    if (c.row[a]) simd::store(S[a] + j, simd::load(S[a] + j) + f * c.o[a]);
                                simd::store(S[3] + j, simd::load(S[3] + j) + f);  // f >= 0
                            }
                            continue;
                        }
                    }
                    if (!reach_bits[q]) continue;
                    const HotProfile& hp = *c.hp;
                    const A o[3] = {c.o[0][0], c.o[1][0], c.o[2][0]}, ho = c.ho[0];
                    // kPot: a potential (radial_as), or -1: c's polynomial of t^2 (gather_all)
                    auto gathered = [&](auto kPot) MD_LAMBDA_INLINE {
                        constexpr int kP = decltype(kPot)::value;
                        for (uint64_t m = reach_bits[q]; m;) {  // kLanes of them at a time
                            int ix[N];                          // their rows in the sums
                            V d2, vx, vy, vz, f, gs;
                            for (int l = 0; l < int(N); ++l) {
                                ix[l] = simd::lowest_bit(m);  // kSub once m is spent
                                m &= m - 1;
                            }
                            if constexpr (kNormals) {  // the offsets again, from the points (spare lanes: the first)
                                int at[N];
                                V x, y, z;
                                for (int l = 0; l < int(N); ++l) {
                                    at[l] = ix[l] < kSub ? ix[l] : ix[0];
                                    const A* p = P + 3 * (j0 + at[l]);
                                    x[l] = p[0];
                                    y[l] = p[1];
                                    z[l] = p[2];
                                }
                                if (!(decltype(kForm)::value & POINT) && (c.form & CURVE)) {
                                    for (int l = 0; l < int(N); ++l) {
                                        const A* cq = cv[c.slot] + j0 + at[l];
                                        vx[l] = cq[0];
                                        vy[l] = cq[kCurveChunk];
                                        vz[l] = cq[2 * kCurveChunk];
                                    }
                                    d2 = vx * vx + vy * vy + vz * vz;
                                } else {
                                    d2 = offset(kForm, c, x, y, z, 0, vx, vy, vz);
                                }
                            } else {
                                for (int l = 0; l < int(N); ++l) d2[l] = fb[q][ix[l]];
                            }
                            if constexpr (kP < 0) {
                                const bool wyvill = is_wyvill(kForm, c);
                                const V t2 = d2 * c.iR2;
                                f = polynomial(wyvill, t2);
                                if constexpr (kNormals) gs = polynomial_gs(wyvill, t2, c.iR2);
                            } else if constexpr (kNormals) {
                                const V r = simd::sqrt<A>(d2);
                                V dfdr;
                                f = radial_as<kP, V>(hp, r, &dfdr);
                                gs = r > zero ? dfdr / r : zero;
                            } else {
                                f = radial_as<kP, V>(hp, simd::sqrt<A>(d2), nullptr);
                            }
                            for (int l = 0; l < int(N); ++l) {
                                const A fl = f[l];
                                for (int a = 0; a < 3; ++a)
                                    if (c.row[a]) S[a][ix[l]] += fl * o[a];
                                S[3][ix[l]] += fl < 0 ? -fl : fl;
                                if constexpr (kNormals) {  // as the kernel's J and bt
                                    const A gl = gs[l], g[3] = {gl * vx[l], gl * vy[l], gl * vz[l]};
                                    for (int a = 0; a < 3; ++a)
                                        if (c.row[a])
                                            for (int k = 0; k < 3; ++k) S[4 + 3 * a + k][ix[l]] += o[a] * g[k];
                                    S[13][ix[l]] += ho * (gl < 0 ? -gl : gl) * d2[l];
                                }
                            }
                        }
                    };
                    if (!is_radial(kForm, c)) gathered(std::integral_constant<int, -1>{});
                    else with_potential(hp, gathered);
                }
                // (3) for the sub-block before this one
                if (j0 > 0) move(j0 - kSub, sums[(j0 / kSub - 1) & 1]);
            }
            move((n - 1) / kSub * kSub, sums[((n - 1) / kSub) & 1]);
        }
    };
    // kLanes points at `in` (their weights at w, or none; their normals at nin) through the
    // constraints act[0 .. na) into o (and the normals into no), interleaved
    // (kForm: 0, or POINT | POLY_WYVILL or POINT | POLY_MURAKAMI, the form of every one of them,
    // tested at compile time)
    auto kernel = [&](auto kForm, const A* in, int64_t jo, const double* w, bool dfm, const uint32_t* act, int na,
                      V(&o)[3], const A* nin, V(&no)[3]) MD_LAMBDA_INLINE {
        V x, y, z;
        simd::load_xyz<A>(in, x, y, z);
        V dx = zero, dy = zero, dz = zero, mv = zero;
        V J[9], bt = zero;  // J - I, and whether it is not 0 (kNormals)
        if constexpr (kNormals)
            for (V& v : J) v = zero;
        for (int q = 0; q < na; ++q) {
            const Coeffs& c = cf[act[q]];
            const bool wyvill = is_wyvill(kForm, c);
            V vx, vy, vz;
            const V d2 = offset(kForm, c, x, y, z, jo, vx, vy, vz);
            const V t2 = d2 * c.iR2;
            const auto in = t2 < one;
            V f, gs;                     // gs: df/dr / r, the gradient's scale
            if (!is_radial(kForm, c)) {  // f >= 0 on [0, 1), 0 beyond
                f = polynomial(wyvill, t2);
                if constexpr (kNormals) gs = in ? polynomial_gs(wyvill, t2, c.iR2) : zero;
            } else {  // any sign for a Bezier potential
                const V r = simd::sqrt<A>(d2);
                V dfdr;
                f = profile(*c.hp, r, kNormals ? &dfdr : nullptr);
                if constexpr (kNormals) gs = in && r > zero ? dfdr / r : zero;
            }
            f = in ? f : zero;
            dx += f * c.o[0];
            dy += f * c.o[1];
            dz += f * c.o[2];
            mv += f < zero ? -f : f;  // 0 exactly where no constraint reaches the point
            if constexpr (kNormals) {
                const V g[3] = {gs * vx, gs * vy, gs * vz};
                const V bend = c.ho * (gs < zero ? -gs : gs) * d2;
                bt += in ? bend : zero;      // a select: 0 * NaN is NaN for a non-finite point
                for (int a = 0; a < 3; ++a)  // a row of zeros adds +-0: no bit changes (J is never -0)
                    if (c.row[a])
                        for (int k = 0; k < 3; ++k) J[3 * a + k] += c.o[a] * g[k];
            }
        }
        if constexpr (kNormals)
            if (w) {
                const V wv = simd::load_from_double<A>(w);
                bt *= wv;
                for (V& v : J) v *= wv;
            }
        place(x, y, z, dx, dy, dz, mv, w, dfm, o);
        if constexpr (kNormals) {
            // where J = I, n bit-identical
            V nx, ny, nz, tx, ty, tz;
            simd::load_xyz<A>(nin, nx, ny, nz);
            carried(J, nx, ny, nz, tx, ty, tz);
            const auto bent = bt != zero;
            simd::interleave_xyz<A>(bent ? tx : nx, bent ? ty : ny, bent ? tz : nz, no);
        }
    };
    const PointsView<T>& pts = ps.pts;
    // The cost of a point through the index (cell look-up, then its candidates), against a block's
    // na constraints on every one of its points: with few lanes (AVX2, SSE) and many small
    // constraints on points in random order (every block meets them all), the per-point pass is
    // cheaper, and gives the same bits (float64 arithmetic, no curve: not considered otherwise).
    // Cycles estimated from the bench's cases (and timed there, README): about 10 a vector and
    // constraint here, 25 a point and 12 a candidate there; with AVX-512's 8 lanes a block of 16
    // constraints never switches. With normals, the costs of kBlockFixedNormals and after.
    const double per_point_cycles = use_index_ && std::is_same_v<A, double> && curves == 0
                                        ? (kNormals ? kPointCyclesNormals + kCandidateCyclesNormals * index_candidates_
                                                    : kPointCycles + kCandidateCycles * index_candidates_)
                                        : std::numeric_limits<double>::infinity();
    auto kernel_cycles = [](int na) {  // a point's, through the kernel
        return kNormals ? (kBlockFixedNormals + double(na) * kBlockCyclesNormals) / double(N)
                        : double(na) * kBlockCycles / double(N);
    };
    constexpr bool same = std::is_same_v<T, A>;
    const bool direct = same && pts.s0 == 3 && pts.s1 == 1;  // the points themselves, no copy
    const PointsView<T>* nv = ps.normals;
    const bool ndirect = kNormals && same && nv->s0 == 3 && nv->s1 == 1;
    stream = stream && same;
    alignas(64) A stage_in[3 * kBlock], stage_out[same ? 1 : 3 * kBlock];
    alignas(64) A nstage_in[kNormals ? 3 * kBlock : 1], nstage_out[kNormals && !same ? 3 * kBlock : 1];
    auto gather = [](const PointsView<T>& v, int64_t s, int64_t n, A* to) {
        if (v.s0 == 3 && v.s1 == 1) {  // another type, C-contiguous: one conversion loop (vectorized)
            const T* from = v.data + 3 * s;
            for (int64_t i = 0; i < 3 * n; ++i) to[i] = A(from[i]);
            return;
        }
        for (int64_t j = 0; j < n; ++j)
            for (int a = 0; a < 3; ++a) to[3 * j + a] = A(v.data[(s + j) * v.s0 + a * v.s1]);
    };
    auto block = [&](int64_t s, int64_t n, bool nt) {
        const A* P = stage_in;
        const A* NP = nstage_in;
        A* O = stage_out;
        A* NO = nstage_out;
        if constexpr (same) {
            if (direct) P = pts.data + 3 * s;
            if (ndirect) NP = nv->data + 3 * s;
            O = ps.out + 3 * s;
            if constexpr (kNormals) NO = ps.normals_out + 3 * s;
        }
        if (!direct) gather(pts, s, n, stage_in);
        if (kNormals && !ndirect) gather(*nv, s, n, nstage_in);
        A lo[3], hi[3];
        simd::bounds_xyz(P, n, lo, hi);
        // NaN never wins a comparison: bounds holding a NaN cull nothing
        const bool valid = !std::isnan(double(lo[0] + lo[1] + lo[2] + hi[0] + hi[1] + hi[2]));
        uint32_t act[kBlockMax];
        int na = 0;
        for (size_t k = 0; k < K; ++k) {
            const AABB& box = cs_[k].box;
            const bool misses =
                valid && (double(hi[0]) < box.lo.x || double(lo[0]) > box.hi.x || double(hi[1]) < box.lo.y ||
                          double(lo[1]) > box.hi.y || double(hi[2]) < box.lo.z || double(lo[2]) > box.hi.z);
            if (!misses) act[na++] = uint32_t(k);
        }
        // The radial pass where the boxes cover little of the block's: those of its radial
        // constraints, or (gather_all: every constraint at its in-reach points) those of all of them.
        bool radial = false, gather_all = false;
        if constexpr (kRadialPass) {
            double share = 0, share_r = 0;
            int nr = 0;
            for (int a = 0; a < na; ++a) {
                const AABB& box = cs_[act[a]].box;
                double f = 1;
                for (int ax = 0; ax < 3; ++ax) {
                    const double l = double(lo[ax]), h = double(hi[ax]);
                    const double over = std::min(h, box.hi[ax]) - std::max(l, box.lo[ax]);
                    f *= h > l ? std::clamp(over / (h - l), 0.0, 1.0) : 1.0;
                }
                share += f;
                if (cf[act[a]].form & RADIAL) share_r += f, ++nr;
            }
            if (valid && na > 0) {
                gather_all = share < (kNormals ? kGatherShareNormals : kGatherShare) * na && (kNormals || na >= 4);
                radial = gather_all || (!kNormals && nr > 0 && share_r < kRadialShare * nr);
            }
        }
        if (!gather_all && kernel_cycles(na) > per_point_cycles) {  // cheaper point by point
            run_range<T, kNormals>(ps, s, s + n, nullptr);
            return;
        }
        for (int a = 0; a < na && curves > 0; ++a) {
            const Coeffs& c = cf[act[a]];
            if (!c.curve) continue;
            A* buf = cvbuf.data() + 3 * c.slot * kCurveChunk;
            if (s < chunk_lo[c.slot] || s + n > chunk_hi[c.slot]) {  // the next chunk, from this block on
                chunk_lo[c.slot] = s;
                chunk_hi[c.slot] = std::min(e, s + kCurveChunk);
                curve_chunk<T, A>(*c.curve, pts, s, chunk_hi[c.slot] - s, buf);
            }
            cv[c.slot] = buf + (s - chunk_lo[c.slot]);
        }

        // every point comes out as it went in (and its normal)
        const bool copy = na == 0 && deformed && !ps.weights;
        V o[3], no[3];
        uint8_t all = 0xff;  // the form bits every constraint has
        for (int a = 0; a < na; ++a) all &= cf[act[a]].form;
        using Any = std::integral_constant<int, 0>;
        if (radial && all == (POINT | RADIAL))
            radial_block(std::integral_constant<int, POINT | RADIAL>{}, P, O, NP, NO, s, n, act, na, gather_all, nt,
                         direct, ndirect);
        else if (radial && all == (POINT | POLY_WYVILL))
            radial_block(std::integral_constant<int, POINT | POLY_WYVILL>{}, P, O, NP, NO, s, n, act, na, gather_all,
                         nt, direct, ndirect);
        else if (radial) radial_block(Any{}, P, O, NP, NO, s, n, act, na, gather_all, nt, direct, ndirect);
        int64_t j = radial ? n : 0;  // the vector loop and the tail below: nothing left after the pass
        auto vectors = [&](auto kForm) MD_LAMBDA_INLINE {
            // (the flags and pointers as locals: held in registers across the loop's vector stores)
            const bool pf = direct, npf = ndirect, cp = copy, dfm = deformed, ntl = nt;
            const double* W = ps.weights ? ps.weights + s : nullptr;
            for (; j + N <= n; j += N) {
                const A* in = P + 3 * j;
                if (pf) prefetch_next(in);
                if (kNormals && npf) prefetch_next(NP + 3 * j);
                if (cp) {
                    for (int v = 0; v < 3; ++v) o[v] = simd::load(in + v * N);
                    if constexpr (kNormals)
                        for (int v = 0; v < 3; ++v) no[v] = simd::load(NP + 3 * j + v * N);
                } else {
                    kernel(kForm, in, j, W ? W + j : nullptr, dfm, act, na, o, NP + 3 * j, no);
                }
                for (int v = 0; v < 3; ++v) {
                    if (ntl) simd::stream(O + 3 * j + v * N, o[v]);
                    else simd::store(O + 3 * j + v * N, o[v]);
                    if constexpr (kNormals) simd::store(NO + 3 * j + v * N, no[v]);
                }
            }
        };
        if (all == (POINT | POLY_WYVILL)) vectors(std::integral_constant<int, POINT | POLY_WYVILL>{});
        else if (all == (POINT | POLY_MURAKAMI)) vectors(std::integral_constant<int, POINT | POLY_MURAKAMI>{});
        else vectors(Any{});
        if (j < n) {  // the last points of a range: through a padded copy
            alignas(64) A in[3 * N] = {}, ob[3 * N], nin[3 * N] = {}, nob[3 * N];
            double w[N] = {};
            const size_t bytes = size_t(3 * (n - j)) * sizeof(A);
            std::memcpy(in, P + 3 * j, bytes);
            if constexpr (kNormals) std::memcpy(nin, NP + 3 * j, bytes);
            if (ps.weights) std::memcpy(w, ps.weights + s + j, size_t(n - j) * sizeof(double));
            kernel(Any{}, in, j, ps.weights ? w : nullptr, deformed, act, na, o, nin, no);
            for (int v = 0; v < 3; ++v) {
                simd::store(ob + v * N, o[v]);
                if constexpr (kNormals) simd::store(nob + v * N, no[v]);
            }
            std::memcpy(O + 3 * j, ob, bytes);
            if constexpr (kNormals) std::memcpy(NO + 3 * j, nob, bytes);
        }
        if constexpr (!same) {
            for (int64_t i = 0; i < 3 * n; ++i) ps.out[3 * s + i] = T(stage_out[i]);
            if constexpr (kNormals)
                for (int64_t i = 0; i < 3 * n; ++i) ps.normals_out[3 * s + i] = T(nstage_out[i]);
        }
    };
    // the first block ends where the output's cache lines start (points of whole lines after it)
    int64_t head = 0;
    if (stream) {
        const uintptr_t a = reinterpret_cast<uintptr_t>(ps.out + 3 * b);
        constexpr int64_t kLine = 64 / sizeof(A);  // 3 kLine points reach every line boundary
        while (head < kLine && (a + uintptr_t(3 * head) * sizeof(A)) % 64 != 0) ++head;
        if (head == kLine) stream = false, head = 0;  // not aligned to its own type
    }
    if (head > 0) block(b, std::min(head, e - b), false);
    for (int64_t s = b + head; s < e; s += kBlock) block(s, std::min(kBlock, e - s), stream);
    if (stream) simd::stream_fence();
}

template <class T>
void Evaluator::run(const Pass<T>& pass, int threads) const {
    if (!index_ready_) throw std::logic_error("Evaluator::prepare() was not called");
    const bool grad = pass.jac || pass.normals_out || pass.det;
    const bool blocks = use_block_ && !grad && pass.out;
    const bool block_normals = use_block_ && pass.normals_out && !pass.jac && !pass.det && pass.out && pass.deformed;
    if (use_order_ && pass.pts.n >= int64_t(2 * GridShape::kOrderChunkMin)) {
        // Grid constraints: each chunk in an order bucketed by the finest grid's leaf nodes, so
        // that its accessor keeps finding the leaf in its cache (order.h).
        // (two chunks a worker at least: parallel_ranges runs fewer than two grains serially)
        const int64_t chunk = int64_t(GridShape::order_chunk(
            size_t(pass.pts.n), 2 * size_t(threads > 0 ? threads : tbb::this_task_arena::max_concurrency())));
        parallel_ranges(pass.pts.n, chunk, threads, [&](int64_t b, int64_t e) {
            std::vector<uint32_t> key, count;
            std::vector<Ordered<T>> order;
            const PointsView<T>& pts = pass.pts;
            for (int64_t s = b; s < e; s += chunk) {
                const int64_t t = std::min(e, s + chunk);
                order.resize(size_t(t - s));
                cell_order(
                    s, t, order_key_, [&](int64_t i) { return pts.at(i); }, key, count,
                    [&](int64_t pos, int64_t i) {
                        const T* src = pts.data + i * pts.s0;
                        order[size_t(pos)] = {src[0], src[pts.s1], src[2 * pts.s1], i};
                    });
                if (grad) run_range<T, true>(pass, s, t, order.data());
                else run_range<T, false>(pass, s, t, order.data());
            }
        });
        return;
    }
    const bool stream = pass.pts.n * 3 * int64_t(sizeof(T)) >= kStreamBytes;
    parallel_ranges(pass.pts.n, kGrain, threads, [&](int64_t b, int64_t e) {
        if (block_normals) run_blocks<T, double, true>(pass, b, e, stream);
        else if (blocks && std::is_same_v<T, float> && pass.f32) run_blocks<T, float, false>(pass, b, e, stream);
        else if (blocks) run_blocks<T, double, false>(pass, b, e, stream);
        else if (grad) run_range<T, true>(pass, b, e, nullptr);
        else run_range<T, false>(pass, b, e, nullptr);
    });
}

template void Evaluator::run<double>(const Pass<double>&, int) const;
template void Evaluator::run<float>(const Pass<float>&, int) const;

}  // namespace md
