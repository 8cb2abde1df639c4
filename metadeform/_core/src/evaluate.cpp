// The Evaluator of evaluate.h: the lazily built spatial index (a uniform grid of constraint lists
// over the influence bounds) and the parallel pass over the points: per point, the constraints of
// its cell, each through its specialized form (euclidean point or segment, with t^2 and no square
// root for the polynomial potentials) or its kind's distance. The pass computes, on request, the
// moved points (or displacements), the Jacobians and the normals carried by J^-T (paper eq. 3; the
// Jacobian as in docs/paper.md).
#include "evaluate.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cmath>
#include <type_traits>

namespace md {

namespace {
constexpr size_t kLinearScanMax = 2;       // up to this many constraints: no index
constexpr size_t kBlockMax = 8;            // up to this many fast-form constraints: the block kernel
constexpr int64_t kBlock = 256;            // points of one block (structure of arrays)
constexpr int64_t kOrderChunk = 1 << 17;   // points bucketed together when grids are sampled
constexpr int64_t kMaxCells = 1 << 21;     // grid size cap
constexpr int64_t kGlobalCells = 1 << 12;  // a constraint covering more cells goes to the global list
constexpr int64_t kGrain = 4096;           // points per parallel task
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

// The bounds of a block of points (NaN never wins a comparison; a block whose bounds hold a NaN
// culls nothing): the block kernels skip the constraints whose influence box misses them (scans
// come in scan order, so blocks are small in space).
template <class A>
struct Bounds {
    A lo[3], hi[3];
    bool valid;
    Bounds(const A* px, const A* py, const A* pz, int64_t n) {
        // kLanes running minima and maxima per axis (independent lanes vectorize; one chain per
        // axis would not), all starting from the first point, then folded
        constexpr int64_t kLanes = 8;
        const A* p[3] = {px, py, pz};
        for (int a = 0; a < 3; ++a) {
            alignas(64) A l[kLanes], h[kLanes];
            for (int64_t q = 0; q < kLanes; ++q) l[q] = h[q] = p[a][0];
            int64_t j = 0;
            for (; j + kLanes <= n; j += kLanes)
                for (int64_t q = 0; q < kLanes; ++q) {
                    const A v = p[a][j + q];
                    l[q] = v < l[q] ? v : l[q];
                    h[q] = v > h[q] ? v : h[q];
                }
            for (int64_t q = 0; j + q < n; ++q) {
                const A v = p[a][j + q];
                l[q] = v < l[q] ? v : l[q];
                h[q] = v > h[q] ? v : h[q];
            }
            lo[a] = l[0];
            hi[a] = h[0];
            for (int64_t q = 1; q < kLanes; ++q) {
                lo[a] = l[q] < lo[a] ? l[q] : lo[a];
                hi[a] = h[q] > hi[a] ? h[q] : hi[a];
            }
        }
        valid = !std::isnan(double(lo[0] + lo[1] + lo[2] + hi[0] + hi[1] + hi[2]));
    }
    bool misses(const AABB& b) const {
        return valid && (double(hi[0]) < b.lo.x || double(lo[0]) > b.hi.x || double(hi[1]) < b.lo.y ||
                         double(lo[1]) > b.hi.y || double(hi[2]) < b.lo.z || double(lo[2]) > b.hi.z);
    }
};
// Interleaved store of a block's structure of arrays.
template <class T, class A>
MD_INLINE void store_xyz(T* o, const A* x, const A* y, const A* z, int64_t n) {
    for (int64_t j = 0; j < n; ++j) {
        o[3 * j] = T(x[j]);
        o[3 * j + 1] = T(y[j]);
        o[3 * j + 2] = T(z[j]);
    }
}

// A block's output: P + d (deformed) or d, where mv (the sum of the |f|) says whether any
// constraint reached the point. Unmoved points come out bit-identical (-0.0 stays -0.0; T -> A -> T
// is exact) and with a zero displacement (+0 where w = 0 made w d a -0); selects, not branches, so
// that the loops vectorize. d is overwritten.
template <class T, class A>
MD_INLINE void store_block(T* o, const A* px, const A* py, const A* pz, A* dx, A* dy, A* dz, const A* mv, int64_t n,
                           bool deformed) {
    for (int64_t j = 0; j < n; ++j) {
        const bool m = mv[j] != 0;
        dx[j] = m ? (deformed ? px[j] + dx[j] : dx[j]) : (deformed ? px[j] : A(0));
        dy[j] = m ? (deformed ? py[j] + dy[j] : dy[j]) : (deformed ? py[j] : A(0));
        dz[j] = m ? (deformed ? pz[j] + dz[j] : dz[j]) : (deformed ? pz[j] : A(0));
    }
    store_xyz(o, dx, dy, dz, n);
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
    });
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
    std::vector<uint32_t> count(ncell + 1, 0);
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
            for (int64_t c = 0; c < ncell; ++c) count[c + 1] += count[c];
            cell_start_.assign(count.begin(), count.end());
            cell_items_.assign(cell_start_.back(), 0);
            std::fill(count.begin(), count.end(), 0);
        }
    }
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
    // In cell units from the grid's corner; NaN fails every comparison, so it is outside.
    const double fx = (p.x - glo_.x) * inv_cell_, fy = (p.y - glo_.y) * inv_cell_, fz = (p.z - glo_.z) * inv_cell_;
    if (!(fx >= 0 && fy >= 0 && fz >= 0 && fx < double(dims_[0]) && fy < double(dims_[1]) && fz < double(dims_[2])))
        return ncell_;
    return (int64_t(fz) * dims_[1] + int64_t(fy)) * dims_[0] + int64_t(fx);
}

// The constraints that can reach p: [list, list + n) and [list2, list2 + n2).
MD_INLINE void Evaluator::candidates(Vec3 p, Span& s1, Span& s2) const {
    if (!use_index_) {
        s1 = {all_items_.data(), uint32_t(all_items_.size())};
        s2 = {nullptr, 0};
        return;
    }
    s1 = {global_items_.data(), uint32_t(global_items_.size())};
    const int64_t cidx = cell_of(p);
    if (cidx == ncell_) {
        s2 = {nullptr, 0};
        return;
    }
    s2 = {cell_items_.data() + cell_start_[cidx], cell_start_[cidx + 1] - cell_start_[cidx]};
}

template <int kPot, class A>
MD_INLINE A Evaluator::radial_as(const HotProfile& hp, A r, A* dfdr) {
    A t = (r - A(hp.RU)) * A(hp.iw);
    t = t < A(0) ? A(0) : t;
    A f, dt;
    if constexpr (kPot == Potential::WYVILL) {  // (1 - s)^2 (1 - 4 s / 9), s = t^2
        const A s = t * t, u = A(1) - s;
        f = u * u * (A(1) - A(4.0 / 9) * s);
        dt = A(2) * t * u * (A(-22.0 / 9) + A(12.0 / 9) * s);
    } else if constexpr (kPot == Potential::MURAKAMI) {
        const A u = A(1) - t * t;
        f = u * u;
        dt = A(-4) * t * u;
    } else if constexpr (kPot == Potential::NISHIMURA) {
        const bool lo = t <= A(1.0 / 3);
        const A u = A(1) - t;
        f = lo ? A(1) - A(3) * t * t : A(1.5) * u * u;
        dt = lo ? A(-6) * t : A(-3) * u;
    } else if constexpr (kPot == Potential::LINEAR) {
        f = A(1) - t;
        dt = A(-1);
    } else if constexpr (kPot == kCubic) {  // the same bits as below: leading zeros are exact
        f = A(hp.a[3]);
        dt = A(hp.da[3]);
        for (int k = 2; k >= 0; --k) {
            f = f * t + A(hp.a[k]);
            dt = dt * t + A(hp.da[k]);
        }
    } else {  // Bezier, 9 coefficients (leading zeros are exact in Horner's scheme)
        f = A(hp.a[8]);
        dt = A(hp.da[8]);
        for (int k = 7; k >= 0; --k) {
            f = f * t + A(hp.a[k]);
            dt = dt * t + A(hp.da[k]);
        }
    }
    const bool in = r < A(hp.R), plateau = r <= A(hp.RU);
    if (dfdr) *dfdr = in && !plateau ? dt * A(hp.iw) : A(0);
    return in ? (plateau ? A(1) : f) : A(0);
}

template <class A>
MD_INLINE A Evaluator::radial(const HotProfile& hp, A r, A* dfdr) {
    switch (hp.pot) {
        case Potential::WYVILL: return radial_as<Potential::WYVILL>(hp, r, dfdr);
        case Potential::MURAKAMI: return radial_as<Potential::MURAKAMI>(hp, r, dfdr);
        case Potential::NISHIMURA: return radial_as<Potential::NISHIMURA>(hp, r, dfdr);
        case Potential::LINEAR: return radial_as<Potential::LINEAR>(hp, r, dfdr);
        case kCubic: return radial_as<kCubic>(hp, r, dfdr);
        default: return radial_as<Potential::BEZIER>(hp, r, dfdr);
    }
}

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
    for (int64_t q = b; q < e; ++q) {
        int64_t i;
        T px, py, pz;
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
        const Vec3 p{double(px), double(py), double(pz)};
        Vec3 d{};
        double J[3][3] = {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}};  // J - I
        bool moved = false, bent = false;
        {  // a non-finite point is outside the grid and beyond every radius: it does not move
            Span s1, s2;
            candidates(p, s1, s2);
            for (uint32_t j = 0; j < s1.n; ++j) accumulate<kGrad>(s1.items[j], p, d, J, moved, bent);
            for (uint32_t j = 0; j < s2.n; ++j) accumulate<kGrad>(s2.items[j], p, d, J, moved, bent);
        }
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

// The block kernel: a few euclidean point or segment constraints with a polynomial potential,
// every constraint against every point of a block of consecutive points, in loops without
// branches that the compiler vectorizes (the displacement pass only). The arithmetic is of type A:
// double, or float for float32 points with precision="float32" (twice the lanes).
template <class T, class A>
void Evaluator::run_blocks(const Pass<T>& ps, int64_t b, int64_t e) const {
    alignas(64) A px[kBlock], py[kBlock], pz[kBlock], dx[kBlock], dy[kBlock], dz[kBlock], mv[kBlock];
    const PointsView<T>& pts = ps.pts;
    const int64_t s0 = pts.s0, s1 = pts.s1;
    for (int64_t s = b; s < e; s += kBlock) {
        const int64_t n = std::min(kBlock, e - s);
        const T* src = pts.data + s * s0;
        if (s0 == 3 && s1 == 1) {  // C-contiguous: no runtime stride
            for (int64_t j = 0; j < n; ++j) {
                px[j] = A(src[3 * j]);
                py[j] = A(src[3 * j + 1]);
                pz[j] = A(src[3 * j + 2]);
            }
        } else {
            for (int64_t j = 0; j < n; ++j) {
                px[j] = A(src[j * s0]);
                py[j] = A(src[j * s0 + s1]);
                pz[j] = A(src[j * s0 + 2 * s1]);
            }
        }
        if (s + kBlock < e && s0 == 3 && s1 == 1) {
            // the next block's points and output: in flight while this block computes
            const char* nsrc = reinterpret_cast<const char*>(src + 3 * kBlock);
            const char* nout = reinterpret_cast<const char*>(ps.out + 3 * (s + kBlock));
            const int64_t bytes = 3 * std::min(kBlock, e - s - kBlock) * int64_t(sizeof(T));
            for (int64_t o = 0; o < bytes; o += 64) {
                __builtin_prefetch(nsrc + o, 0, 3);
                __builtin_prefetch(nout + o, 1, 3);
            }
        }
        for (int64_t j = 0; j < n; ++j) dx[j] = dy[j] = dz[j] = mv[j] = 0;
        const Bounds bb(px, py, pz, n);
        for (size_t k = 0; k < hot_.size(); ++k) {
            if (bb.misses(cs_[k].box)) continue;
            const uint8_t form = form_[k];
            const bool wyvill = form & POLY_WYVILL;
            const A ax = A(hot_[k].a.x), ay = A(hot_[k].a.y), az = A(hot_[k].a.z), iR2 = A(hot_[k].inv_R2);
            const A ox = A(hot_[k].offset.x), oy = A(hot_[k].offset.y), oz = A(hot_[k].offset.z);
            const A sx = A(hot_seg_[k].d.x), sy = A(hot_seg_[k].d.y), sz = A(hot_seg_[k].d.z);
            const A il2 = A(hot_seg_[k].inv_len2);
            // f >= 0 on [0, 1) for both polynomials, 0 beyond: mv (the sum of the f) is 0 exactly
            // where no constraint reaches the point
            const HotProfile& hp = hot_prof_[k];
            // f >= 0 for the polynomials of t^2, any sign for a Bezier potential: mv (the sum of
            // |f|) is 0 exactly where no constraint reaches the point
            auto poly = [&](auto distance2) MD_LAMBDA_INLINE {
                for (int64_t j = 0; j < n; ++j) {
                    const A t2 = distance2(j) * iR2;
                    A f;
                    if (wyvill) {
                        const A u = A(1) - t2;  // Wyvill's (1 - s)^2 (1 - 4 s / 9), s = t^2: no cancellation near s = 1
                        f = u * u * (A(1) - A(4.0 / 9) * t2);
                    } else {
                        const A u = A(1) - t2;
                        f = u * u;
                    }
                    f = t2 < A(1) ? f : A(0);
                    dx[j] += f * ox;
                    dy[j] += f * oy;
                    dz[j] += f * oz;
                    mv[j] += f;
                }
            };
            auto general = [&](auto distance2, auto pot) MD_LAMBDA_INLINE {
                constexpr int kPot = decltype(pot)::value;
                for (int64_t j = 0; j < n; ++j) {
                    const A r2 = distance2(j);
                    const A t2 = r2 * iR2;
                    A f = radial_as<kPot, A>(hp, std::sqrt(r2), nullptr);
                    f = t2 < A(1) ? f : A(0);
                    dx[j] += f * ox;
                    dy[j] += f * oy;
                    dz[j] += f * oz;
                    mv[j] += std::fabs(f);
                }
            };
            auto accumulate = [&](auto distance2) MD_LAMBDA_INLINE {
                if (!(form & RADIAL)) return poly(distance2);
                switch (hp.pot) {
                    case Potential::WYVILL: return general(distance2, std::integral_constant<int, Potential::WYVILL>{});
                    case Potential::MURAKAMI:
                        return general(distance2, std::integral_constant<int, Potential::MURAKAMI>{});
                    case Potential::NISHIMURA:
                        return general(distance2, std::integral_constant<int, Potential::NISHIMURA>{});
                    case Potential::LINEAR: return general(distance2, std::integral_constant<int, Potential::LINEAR>{});
                    case kCubic: return general(distance2, std::integral_constant<int, kCubic>{});
                    default: return general(distance2, std::integral_constant<int, Potential::BEZIER>{});
                }
            };
            if (form & POINT) {
                accumulate([&](int64_t j) MD_LAMBDA_INLINE {
                    const A vx = px[j] - ax, vy = py[j] - ay, vz = pz[j] - az;
                    return vx * vx + vy * vy + vz * vz;
                });
            } else {
                accumulate([&](int64_t j) MD_LAMBDA_INLINE {
                    const A wx = px[j] - ax, wy = py[j] - ay, wz = pz[j] - az;
                    A t = (wx * sx + wy * sy + wz * sz) * il2;
                    t = t < A(0) ? A(0) : (t > A(1) ? A(1) : t);
                    const A vx = wx - t * sx, vy = wy - t * sy, vz = wz - t * sz;
                    return vx * vx + vy * vy + vz * vz;
                });
            }
        }
        if (ps.weights)
            for (int64_t j = 0; j < n; ++j) {
                const A w = A(ps.weights[s + j]);
                dx[j] *= w;
                dy[j] *= w;
                dz[j] *= w;
                mv[j] *= w;
            }
        store_block(ps.out + 3 * s, px, py, pz, dx, dy, dz, mv, n, ps.deformed);
    }
}

// The block kernel with normals (Deformer.deform_with_normals): the same constraints as
// run_blocks, the positions computed as there (the same bits), and J - I accumulated per point in
// structure of arrays for n' = J^-T n (float64 arithmetic).
template <class T>
void Evaluator::run_blocks_normals(const Pass<T>& ps, int64_t b, int64_t e) const {
    using A = double;
    alignas(64) A px[kBlock], py[kBlock], pz[kBlock], dx[kBlock], dy[kBlock], dz[kBlock], mv[kBlock], bt[kBlock];
    alignas(64) A J[9][kBlock];
    const PointsView<T>& pts = ps.pts;
    const PointsView<T>& nv = *ps.normals;
    for (int64_t s = b; s < e; s += kBlock) {
        const int64_t n = std::min(kBlock, e - s);
        for (int64_t j = 0; j < n; ++j) {
            const T* src = pts.data + (s + j) * pts.s0;
            px[j] = A(src[0]);
            py[j] = A(src[pts.s1]);
            pz[j] = A(src[2 * pts.s1]);
            dx[j] = dy[j] = dz[j] = mv[j] = bt[j] = 0;
        }
        for (auto& row : J)
            for (int64_t j = 0; j < n; ++j) row[j] = 0;
        const Bounds bb(px, py, pz, n);
        for (size_t k = 0; k < hot_.size(); ++k) {
            if (bb.misses(cs_[k].box)) continue;
            const uint8_t form = form_[k];
            const HotProfile& hp = hot_prof_[k];
            const A ax = hot_[k].a.x, ay = hot_[k].a.y, az = hot_[k].a.z, iR2 = hot_[k].inv_R2;
            const A o[3] = {hot_[k].offset.x, hot_[k].offset.y, hot_[k].offset.z};
            const A sx = hot_seg_[k].d.x, sy = hot_seg_[k].d.y, sz = hot_seg_[k].d.z, il2 = hot_seg_[k].inv_len2;
            const bool has_o = o[0] != 0 || o[1] != 0 || o[2] != 0;
            const A ho = has_o ? A(1) : A(0);
            auto run_as = [&](auto pot, auto point) MD_LAMBDA_INLINE {
                constexpr int kPot = decltype(pot)::value;  // -1: the polynomial of t^2 without plateau
                for (int64_t j = 0; j < n; ++j) {
                    A vx, vy, vz;
                    if constexpr (decltype(point)::value) {
                        vx = px[j] - ax;
                        vy = py[j] - ay;
                        vz = pz[j] - az;
                    } else {
                        const A wx = px[j] - ax, wy = py[j] - ay, wz = pz[j] - az;
                        A t = (wx * sx + wy * sy + wz * sz) * il2;
                        t = t < A(0) ? A(0) : (t > A(1) ? A(1) : t);
                        vx = wx - t * sx;
                        vy = wy - t * sy;
                        vz = wz - t * sz;
                    }
                    const A r2 = vx * vx + vy * vy + vz * vz;
                    const A t2 = r2 * iR2;
                    const bool in = t2 < A(1);
                    A f, gs;
                    if constexpr (kPot < 0) {
                        const A u = A(1) - t2;
                        A dft2;
                        if (form & POLY_WYVILL) {
                            f = u * u * (A(1) - A(4.0 / 9) * t2);
                            dft2 = u * (A(-22.0 / 9) + A(12.0 / 9) * t2);
                        } else {
                            f = u * u;
                            dft2 = A(-2) * u;
                        }
                        gs = in ? A(2) * dft2 * iR2 : A(0);
                    } else {
                        const A r = std::sqrt(r2);
                        A dfdr;
                        f = radial_as<kPot, A>(hp, r, &dfdr);
                        gs = in && r > A(0) ? dfdr / r : A(0);
                    }
                    f = in ? f : A(0);
                    dx[j] += f * o[0];
                    dy[j] += f * o[1];
                    dz[j] += f * o[2];
                    mv[j] += std::fabs(f);
                    const A g[3] = {gs * vx, gs * vy, gs * vz};
                    const A bend = ho * std::fabs(gs) * r2;
                    bt[j] += in ? bend : A(0);  // a select: 0 * NaN is NaN for a non-finite point
                    for (int a = 0; a < 3; ++a)
                        for (int c = 0; c < 3; ++c) J[3 * a + c][j] += o[a] * g[c];
                }
            };
            auto run = [&](auto pot) MD_LAMBDA_INLINE {
                if (form & POINT) run_as(pot, std::true_type{});
                else run_as(pot, std::false_type{});
            };
            if (!(form & RADIAL)) {
                run(std::integral_constant<int, -1>{});
                continue;
            }
            switch (hp.pot) {
                case Potential::WYVILL: run(std::integral_constant<int, Potential::WYVILL>{}); break;
                case Potential::MURAKAMI: run(std::integral_constant<int, Potential::MURAKAMI>{}); break;
                case Potential::NISHIMURA: run(std::integral_constant<int, Potential::NISHIMURA>{}); break;
                case Potential::LINEAR: run(std::integral_constant<int, Potential::LINEAR>{}); break;
                case kCubic: run(std::integral_constant<int, kCubic>{}); break;
                default: run(std::integral_constant<int, Potential::BEZIER>{});
            }
        }
        if (ps.weights)
            for (int64_t j = 0; j < n; ++j) {
                const A w = ps.weights[s + j];
                dx[j] *= w;
                dy[j] *= w;
                dz[j] *= w;
                mv[j] *= w;
                bt[j] *= w;
                for (auto& row : J) row[j] *= w;
            }
        store_block(ps.out + 3 * s, px, py, pz, dx, dy, dz, mv, n, true);
        // The normals, in the arrays of the points (done with): n' = cof(J) n / det J up to a
        // positive scale (as in run_range), every point, then a select where J = I.
        for (int64_t j = 0; j < n; ++j) {
            const T* ns = nv.data + (s + j) * nv.s0;
            px[j] = A(ns[0]);
            py[j] = A(ns[nv.s1]);
            pz[j] = A(ns[2 * nv.s1]);
        }
        for (int64_t j = 0; j < n; ++j) {
            const A cax = 1 + J[0][j], cay = J[3][j], caz = J[6][j];
            const A cbx = J[1][j], cby = 1 + J[4][j], cbz = J[7][j];
            const A ccx = J[2][j], ccy = J[5][j], ccz = J[8][j] + 1;
            const A bcx = cby * ccz - cbz * ccy, bcy = cbz * ccx - cbx * ccz, bcz = cbx * ccy - cby * ccx;
            const A cax_ = ccy * caz - ccz * cay, cay_ = ccz * cax - ccx * caz, caz_ = ccx * cay - ccy * cax;
            const A abx = cay * cbz - caz * cby, aby = caz * cbx - cax * cbz, abz = cax * cby - cay * cbx;
            A tx = px[j] * bcx + py[j] * cax_ + pz[j] * abx;
            A ty = px[j] * bcy + py[j] * cay_ + pz[j] * aby;
            A tz = px[j] * bcz + py[j] * caz_ + pz[j] * abz;
            const A det = cax * bcx + cay * bcy + caz * bcz;
            const A sgn = det > 0 ? A(1) : (det < 0 ? A(-1) : A(0));
            tx *= sgn;
            ty *= sgn;
            tz *= sgn;
            const A tl = std::sqrt(tx * tx + ty * ty + tz * tz);
            const A nl = std::sqrt(px[j] * px[j] + py[j] * py[j] + pz[j] * pz[j]);
            const A scale = tl > 0 ? nl / (tl > 0 ? tl : A(1)) : A(0);
            const bool bent = bt[j] != 0;  // else J = I: the normal bit-identical
            dx[j] = bent ? tx * scale : px[j];
            dy[j] = bent ? ty * scale : py[j];
            dz[j] = bent ? tz * scale : pz[j];
        }
        store_xyz(ps.normals_out + 3 * s, dx, dy, dz, n);
    }
}

template <class T>
void Evaluator::run(const Pass<T>& pass, int threads) const {
    if (!index_ready_) throw std::logic_error("Evaluator::prepare() was not called");
    const bool grad = pass.jac || pass.normals_out;
    const bool blocks = use_block_ && !grad && pass.out;
    const bool block_normals = use_block_ && pass.normals_out && !pass.jac && pass.out && pass.deformed;
    if (use_order_ && pass.pts.n >= kOrderChunk) {
        // Grid constraints: each chunk in an order bucketed by the finest grid's leaf nodes, so
        // that its accessor keeps finding the leaf in its cache (order.h).
        parallel_ranges(pass.pts.n, kOrderChunk, threads, [&](int64_t b, int64_t e) {
            std::vector<uint32_t> key, count;
            std::vector<Ordered<T>> order;
            const PointsView<T>& pts = pass.pts;
            for (int64_t s = b; s < e; s += kOrderChunk) {
                const int64_t t = std::min(e, s + kOrderChunk);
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
    parallel_ranges(pass.pts.n, kGrain, threads, [&](int64_t b, int64_t e) {
        if (block_normals) run_blocks_normals<T>(pass, b, e);
        else if (blocks && std::is_same_v<T, float> && pass.f32) run_blocks<T, float>(pass, b, e);
        else if (blocks) run_blocks<T, double>(pass, b, e);
        else if (grad) run_range<T, true>(pass, b, e, nullptr);
        else run_range<T, false>(pass, b, e, nullptr);
    });
}

template void Evaluator::run<double>(const Pass<double>&, int) const;
template void Evaluator::run<float>(const Pass<float>&, int) const;

}  // namespace md
