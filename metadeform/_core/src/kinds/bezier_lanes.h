// The exact nearest point of a Bezier curve (paper section 1) for many points at once, a vector of
// points at a time (simd.h; the block kernel's points near a curve, evaluate.cpp): BezierKind's
// method, its work regrouped so that every lane is busy. The best point starts as the nearest piece
// end (in the same pass, each piece's list of the points whose box is nearer); then, piece by piece,
// the listed points whose box distance is still below their best are gathered, h's
// Bernstein coefficients over the piece computed, and the points sorted by sign changes (Descartes'
// rule): none, nothing to do; one (no zero coefficient), a Newton task; any other (two or more, a
// zero coefficient, or a curve whose h is beyond BezierKind::kNewtonMax), BezierKind::roots for
// that point. The Newton tasks of a piece are then run two vectors at a time (BezierKind::newton's
// iteration, each lane stopping on its own test) and their points kept where nearer. Pieces in
// their own order, not nearest box first: a piece is skipped only where its box is no nearer than
// a point of the curve already found, so the result is the nearest point either way.
#pragma once
#include <cstdint>
#include <limits>
#include <vector>

#include "../simd.h"
#include "bezier.h"

namespace md {
inline namespace MD_TARGET {
namespace bezier_lanes {

using V = simd::Vec<double>;
using M = decltype(V{} < V{});
constexpr int kLanes = simd::kLanes<double>;

// The squared distance of each lane's point to the box [lo, hi] (0 inside).
MD_INLINE V box_dist2(const double (&lo)[3], const double (&hi)[3], V x, V y, V z) {
    const V zero{};
    const V p[3] = {x, y, z};
    V d2 = zero;
    for (int a = 0; a < 3; ++a) {
        const V below = simd::lit<V>(lo[a]) - p[a], above = p[a] - simd::lit<V>(hi[a]);
        const V e = below > above ? below : above;  // not both > 0
        const V ep = e > zero ? e : zero;
        d2 += ep * ep;
    }
    return d2;
}

// To the box of piece s (a lower bound of the piece's own squared distance).
MD_INLINE V box_d2(const BezierKind& k, int s, V x, V y, V z) {
    const double lo[3] = {k.box_lo[0][s], k.box_lo[1][s], k.box_lo[2][s]};
    const double hi[3] = {k.box_hi[0][s], k.box_hi[1][s], k.box_hi[2][s]};
    return box_dist2(lo, hi, x, y, z);
}

// To the box of the whole control polygon (a lower bound of every piece's box distance).
MD_INLINE V bound_d2(const BezierKind& k, V x, V y, V z) {
    const double lo[3] = {k.hull_lo[0], k.hull_lo[1], k.hull_lo[2]};
    const double hi[3] = {k.hull_hi[0], k.hull_hi[1], k.hull_hi[2]};
    return box_dist2(lo, hi, x, y, z);
}

// B(u) of every lane (de Casteljau, as BezierKind::point_at).
inline void point_at(const BezierKind& k, V u, V& qx, V& qy, V& qz) {
    const size_t n = k.b.size();
    V wx[BezierKind::kMaxDegree + 1], wy[BezierKind::kMaxDegree + 1], wz[BezierKind::kMaxDegree + 1];
    for (size_t i = 0; i < n; ++i) {
        wx[i] = simd::lit<V>(k.b[i].x);
        wy[i] = simd::lit<V>(k.b[i].y);
        wz[i] = simd::lit<V>(k.b[i].z);
    }
    const V iu = simd::lit<V>(1) - u;
    for (size_t m = n; m > 1; --m)
        for (size_t i = 0; i + 1 < m; ++i) {
            wx[i] = iu * wx[i] + u * wx[i + 1];
            wy[i] = iu * wy[i] + u * wy[i + 1];
            wz[i] = iu * wz[i] + u * wz[i + 1];
        }
    qx = wx[0];
    qy = wy[0];
    qz = wz[0];
}

// BezierKind::newton for the lanes live[g] of kGroups vectors at once (independent chains, whose
// latencies overlap), each lane with exactly one sign change and non-zero ends: the root in (0, 1)
// of the Bernstein polynomial c[g] of degree m <= kNewtonMax, the same steps.
constexpr int kGroups = 2;
inline void newton(const V (&c)[kGroups][BezierKind::kNewtonMax + 1], int m, const M (&live)[kGroups],
                   V (&root)[kGroups]) {
    const BezierKind::PowerTable& w = BezierKind::to_power(m);
    const V zero{}, half = simd::lit<V>(0.5);
    V a[kGroups][BezierKind::kNewtonMax + 1], lo[kGroups], hi[kGroups], flo[kGroups], fhi[kGroups];
    M rising[kGroups], run[kGroups], moved_hi[kGroups], moved_lo[kGroups];
    for (int g = 0; g < kGroups; ++g) {
        for (int k = 0; k <= m; ++k) {
            V sum = zero;
            for (int i = 0; i <= k; ++i) sum += simd::lit<V>(w[k][i]) * c[g][i];
            a[g][k] = sum;
        }
        lo[g] = zero;
        hi[g] = simd::lit<V>(1);
        flo[g] = c[g][0];
        fhi[g] = c[g][m];
        rising[g] = c[g][m] > zero;
        root[g] = c[g][0] / (c[g][0] - c[g][m]);
        run[g] = live[g];
        moved_hi[g] = moved_lo[g] = live[g] & ~live[g];
    }
    for (int it = 0; it < 60; ++it) {
        uint32_t any = 0;
        for (int g = 0; g < kGroups; ++g) any |= simd::bits(run[g]);
        if (!any) break;
        for (int g = 0; g < kGroups; ++g) {
            V& s = root[g];
            V f = a[g][m], df = zero;
            for (int k = m - 1; k >= 0; --k) {
                df = df * s + f;
                f = f * s + a[g][k];
            }
            run[g] &= ~(f == zero);  // the root itself
            const M up = run[g] & ((f > zero) == rising[g]), down = run[g] & ~up;
            hi[g] = up ? s : hi[g];
            fhi[g] = up ? f : fhi[g];
            flo[g] = up && moved_hi[g] ? half * flo[g] : flo[g];
            lo[g] = down ? s : lo[g];
            flo[g] = down ? f : flo[g];
            fhi[g] = down && moved_lo[g] ? half * fhi[g] : fhi[g];
            const M moved = up | down;  // the end moved last: hi where up, lo where down
            moved_hi[g] = moved ? up : moved_hi[g];
            moved_lo[g] = moved ? down : moved_lo[g];
            V next = s - f / df;
            // a step below half an ulp of s leaves s where it is: s is the root (BezierKind::newton)
            const M newton_step = (next > lo[g] && next < hi[g]) || next == s;
            const V falsi = (lo[g] * fhi[g] - hi[g] * flo[g]) / (fhi[g] - flo[g]);
            const V other = falsi > lo[g] && falsi < hi[g] ? falsi : half * (lo[g] + hi[g]);
            next = newton_step ? next : other;
            const V step = next > s ? next - s : s - next;
            s = run[g] ? next : s;
            run[g] &= ~((newton_step && step <= simd::lit<V>(1e-10)) || hi[g] - lo[g] <= simd::lit<V>(4e-16));
        }
    }
}

// Working memory of nearest for up to n points (per thread, kept between calls).
struct Scratch {
    std::vector<int32_t> lists;  // each piece's candidates, kPieces rows of stride
    std::vector<int32_t> task;   // a piece's Newton tasks
    std::vector<double> coef;    // the tasks' coefficients, (kNewtonMax + 1) rows of stride
    size_t stride = 0;
    void reserve(int n) {
        const size_t want = size_t(n) + kGroups * kLanes;
        if (want <= stride) return;
        stride = want;
        lists.assign(want * BezierKind::kPieces, 0);
        task.assign(want, 0);
        coef.assign(want * (BezierKind::kNewtonMax + 1), 0.0);
    }
    static Scratch& local() {
        thread_local Scratch s;
        return s;
    }
};

// The nearest points of the curve to n points (x, y, z; the arrays have room for kLanes more):
// best[i] = |p_i - B(u*)|^2 and v_i = p_i - B(u*), or best[i] >= cutoff^2 where the curve is beyond
// the radius. One pass over the points finds each one's nearest piece end and lists, per piece,
// the points whose box is nearer than that end and the radius; then piece by piece the listed
// points whose box is still nearer than their best so far (which the earlier pieces may have
// lowered) are gathered a vector at a time, h's coefficients computed and the lanes sorted by sign changes;
// those with one go to a list of Newton tasks, run a full vector at a time (every lane busy,
// whatever the pieces and the sign changes of the other points).
inline void nearest(const BezierKind& k, int n, const double* x, const double* y, const double* z, double* best,
                    double* vx, double* vy, double* vz) {
    const int m = int(k.D.size()) - 1;
    const bool fast = m <= BezierKind::kNewtonMax;
    const V zero{}, inf = simd::lit<V>(std::numeric_limits<double>::infinity());
    const V cut2 = simd::lit<V>(k.cutoff * k.cutoff);
    Scratch& sc = Scratch::local();
    sc.reserve(n);
    int32_t* const lists = sc.lists.data();
    int32_t* task = sc.task.data();
    double* coef = sc.coef.data();
    const size_t stride = sc.stride;
    // one pass: the nearest piece end, and each piece's candidates, the points whose box distance is
    // below both that end's and the radius (a list per piece)
    int ns[BezierKind::kPieces] = {};
    for (int g = 0; g < n; g += kLanes) {
        const V px = simd::load(x + g), py = simd::load(y + g), pz = simd::load(z + g);
        V b = inf, bx = zero, by = zero, bz = zero;
        for (int s = 0; s <= BezierKind::kPieces; ++s) {
            const Vec3 q = s < BezierKind::kPieces ? k.pieces[size_t(s)].p0 : k.pieces.back().p1;
            const V wx = px - simd::lit<V>(q.x), wy = py - simd::lit<V>(q.y), wz = pz - simd::lit<V>(q.z);
            const V r2 = wx * wx + wy * wy + wz * wz;
            const M better = r2 < b;
            b = better ? r2 : b;
            bx = better ? wx : bx;
            by = better ? wy : by;
            bz = better ? wz : bz;
        }
        simd::store(best + g, b);
        simd::store(vx + g, bx);
        simd::store(vy + g, by);
        simd::store(vz + g, bz);
        const uint32_t live = n - g >= kLanes ? (1u << kLanes) - 1 : (1u << (n - g)) - 1;
        const V reach = b < cut2 ? b : cut2;
        for (int s = 0; s < BezierKind::kPieces; ++s) {
            const uint32_t near = simd::bits(box_d2(k, s, px, py, pz) < reach) & live;
            ns[s] += simd::compress_index(near, g, lists + size_t(s) * stride + ns[s]);
        }
    }
    auto keep = [&](const int32_t* idx, uint32_t mask, V wx, V wy, V wz) {  // where nearer
        const V r2 = wx * wx + wy * wy + wz * wz;
        const uint32_t better = simd::bits(r2 < simd::gather(best, idx)) & mask;
        simd::scatter(best, idx, better, r2);
        simd::scatter(vx, idx, better, wx);
        simd::scatter(vy, idx, better, wy);
        simd::scatter(vz, idx, better, wz);
    };
    for (int s = 0; s < BezierKind::kPieces; ++s) {
        const BezierKind::Piece& pc = k.pieces[size_t(s)];
        int32_t* const sel = lists + size_t(s) * stride;
        int nt = 0;  // the Newton tasks among them
        for (int g = 0; g < ns[s]; g += kLanes) {
            const int cnt = std::min(kLanes, ns[s] - g);
            for (int l = cnt; l < kLanes; ++l) sel[g + l] = sel[g + cnt - 1];
            const V px = simd::gather(x, sel + g), py = simd::gather(y, sel + g), pz = simd::gather(z, sel + g);
            // still below the best, which the earlier pieces may have lowered
            const uint32_t live =
                simd::bits(box_d2(k, s, px, py, pz) < simd::gather(best, sel + g)) & ((1u << cnt) - 1);
            if (!live) continue;
            V c[2 * BezierKind::kMaxDegree];
            M zeros{};  // a zero coefficient
            for (int i = 0; i <= m; ++i) {
                c[i] = px * simd::lit<V>(pc.D[size_t(i)].x) + py * simd::lit<V>(pc.D[size_t(i)].y) +
                       pz * simd::lit<V>(pc.D[size_t(i)].z) - simd::lit<V>(pc.E[size_t(i)]);
                zeros |= c[i] == zero;
            }
            uint32_t slow = live;  // the lanes for BezierKind::roots
            if (fast) {
                V changes = zero;  // sign changes (no zero coefficient)
                for (int i = 0; i < m; ++i) changes += (c[i] > zero) != (c[i + 1] > zero) ? simd::lit<V>(1) : zero;
                const uint32_t one = simd::bits(~zeros & (changes == simd::lit<V>(1))) & live;
                slow = simd::bits(zeros | (changes > simd::lit<V>(1))) & live;
                for (int i = 0; i <= m; ++i) simd::compress(one, c[i], coef + size_t(i) * stride + nt);
                for (uint32_t b = one; b; b &= b - 1) task[nt++] = sel[g + __builtin_ctz(b)];
            }
            for (uint32_t b = slow; b; b &= b - 1) {
                const int l = __builtin_ctz(b), i = sel[g + l];
                double cl[2 * BezierKind::kMaxDegree];
                for (int q = 0; q <= m; ++q) cl[q] = c[q][l];
                Vec3 v{vx[i], vy[i], vz[i]};
                k.stationary_points(pc, cl, Vec3{x[i], y[i], z[i]}, best[i], v);
                vx[i] = v.x;
                vy[i] = v.y;
                vz[i] = v.z;
            }
        }
        // one point at most once per piece: no scatter conflicts
        for (int g0 = 0; g0 < nt; g0 += kGroups * kLanes) {
            const int total = std::min(kGroups * kLanes, nt - g0);
            for (int l = total; l < kGroups * kLanes; ++l) task[g0 + l] = task[g0 + total - 1];
            V c[kGroups][BezierKind::kNewtonMax + 1], r[kGroups];
            M live[kGroups];
            for (int q = 0; q < kGroups; ++q) {
                const int g = g0 + q * kLanes, cnt = std::clamp(total - q * kLanes, 0, kLanes);
                for (int i = 0; i <= m; ++i) {
                    double* row = coef + size_t(i) * stride;
                    for (int l = cnt; l < kLanes; ++l) row[g + l] = row[g0 + total - 1];
                    c[q][i] = simd::load(row + g);
                }
                live[q] = simd::lit<V>(double(cnt)) > simd::iota<V>();
            }
            newton(c, m, live, r);
            for (int q = 0; q < kGroups; ++q) {
                const int g = g0 + q * kLanes, cnt = std::clamp(total - q * kLanes, 0, kLanes);
                if (cnt == 0) break;
                const V u = simd::lit<V>(pc.u0) + r[q] * simd::lit<V>(pc.u1 - pc.u0);
                V qx, qy, qz;
                point_at(k, u, qx, qy, qz);
                const int32_t* idx = task + g;
                keep(idx, (1u << cnt) - 1, simd::gather(x, idx) - qx, simd::gather(y, idx) - qy,
                     simd::gather(z, idx) - qz);
            }
        }
    }
}

}  // namespace bezier_lanes
}  // namespace MD_TARGET
}  // namespace md
