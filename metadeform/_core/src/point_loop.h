// The per-point loop of the Evaluator (evaluate.h): per point, the constraints of its cell of the
// spatial index (or all of them), each through its specialized form (forms.h: a euclidean point or
// segment, with t^2 and no square root for the polynomial potentials; a Bezier curve's nearest
// point, then as a point) or its kind's distance; the moved points (or displacements), the
// Jacobians and the normals carried by J^-T (paper eq. 3; the Jacobian as in docs/paper.md). One
// copy per kernel target (kernels.h).
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <variant>
#include <vector>

#include "evaluate.h"
#include "kinds/bezier_lanes.h"
#include "simd.h"
#include "target.h"

namespace md {
inline namespace MD_TARGET {

// The offset v = p - B(u*) of p from a Bezier curve, as curve_chunk computes it (the same bits),
// when the curve is within sqrt(R2) of p. Out of line: the per-point pass's cold path.
MD_NOINLINE inline bool curve_offset(const BezierKind& bk, double R2, Vec3 p, Vec3& v) {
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

template <class T>
struct PointLoop {
    const Pass<T>& ps;
    const Constraint* cs;
    const Hot* hot;
    const HotSegment* seg;
    const HotProfile* prof;
    const uint8_t* forms;
    const std::vector<uint32_t>& all;
    const SpatialIndex& idx;
    const bool use_index;

    PointLoop(const Evaluator& ev, const Pass<T>& pass)
        : ps(pass),
          cs(ev.constraints().data()),
          hot(ev.hot().data()),
          seg(ev.hot_segments().data()),
          prof(ev.hot_profiles().data()),
          forms(ev.forms().data()),
          all(ev.all_items()),
          idx(ev.index()),
          use_index(ev.uses_index()) {}

    struct Span {
        const uint32_t* items;
        uint32_t n;
    };

    // f(r(P, C_k)) and, with kGrad, its gradient with respect to P (world units^-1); 0 beyond the
    // constraint's radius (for the generic kinds: outside its bounds, looked at first).
    template <bool kGrad>
    MD_INLINE double term(uint32_t k, Vec3 p, Vec3* grad) const {
        const Hot& h = hot[k];
        const uint8_t form = forms[k];
        Vec3 v;
        if (form & POINT) {
            v = p - h.a;
        } else if (form & SEGMENT) {
            const HotSegment& s = seg[k];
            double t = dot(p - h.a, s.d) * s.inv_len2;
            t = t < 0 ? 0 : (t > 1 ? 1 : t);
            v = (p - h.a) - t * s.d;  // as the block kernel computes it: the same bits
        } else if (form & CURVE) {
            if (!curve_offset(std::get<BezierKind>(cs[k].kind), h.R2, p, v)) {  // beyond the radius
                if constexpr (kGrad) *grad = Vec3{};
                return 0;
            }
        } else {
            if constexpr (kGrad) *grad = Vec3{};
            const Constraint& c = cs[k];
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
            double dft2;
            const double f = form & POLY_WYVILL ? pot::wyvill(t2, kGrad ? &dft2 : nullptr)
                                                : pot::murakami(t2, kGrad ? &dft2 : nullptr);
            if constexpr (kGrad) *grad = in ? (2 * dft2 * h.inv_R2) * v : Vec3{};
            return in ? f : 0.0;
        }
        if constexpr (kGrad) *grad = Vec3{};
        if (!(t2 < 1)) return 0;
        const double r = std::sqrt(r2);
        if (form & RADIAL) {
            if constexpr (kGrad) {
                double df = 0;
                const double f = radial(prof[k], r, &df);
                if (r > 0) *grad = (df / r) * v;
                return f;
            } else {
                return radial<double>(prof[k], r, nullptr);
            }
        }
        const Profile& profile = cs[k].profile;  // a Bezier potential of degree > 8
        if constexpr (kGrad) {
            double df = 0;
            const double f = profile.eval(r, &df);
            if (r > 0) *grad = (df / r) * v;
            return f;
        } else {
            return profile.eval(r, nullptr);
        }
    }

    template <bool kGrad>
    MD_INLINE void accumulate(uint32_t k, Vec3 p, Vec3& d, double (&J)[3][3], bool& moved, bool& bent) const {
        Vec3 g;
        const double f = term<kGrad>(k, p, &g);
        const Vec3 o = hot[k].offset;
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

    // The points b .. e (in the order of `order`, read from it, unless null).
    template <bool kGrad>
    void run(int64_t b, int64_t e, const Ordered<T>* order) const {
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
        const Span global = use_index ? Span{idx.global_items.data(), uint32_t(idx.global_items.size())}
                                      : Span{all.data(), uint32_t(all.size())};
        for (int64_t q0 = b; q0 < e; q0 += kGroup) {
            const int g = int(std::min<int64_t>(kGroup, e - q0));
            uint32_t first[kGroup] = {}, count[kGroup] = {};  // each point's cell list
            if (use_index) {
                int64_t cell[kGroup];
                for (int j = 0; j < g; ++j) {
                    int64_t i;
                    T px, py, pz;
                    read(q0 + j, i, px, py, pz);
                    cell[j] = idx.cell_of(Vec3{double(px), double(py), double(pz)});
                    __builtin_prefetch(idx.cell_start.data() + cell[j]);
                }
                for (int j = 0; j < g; ++j) {
                    first[j] = idx.cell_start[cell[j]];
                    count[j] = idx.cell_start[cell[j] + 1] - first[j];
                    __builtin_prefetch(idx.cell_items.data() + first[j]);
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
                const uint32_t* list = idx.cell_items.data() + first[j];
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
};

}  // namespace MD_TARGET
}  // namespace md
