// Bezier curve constraint of degree n >= 1 (paper section 1): the nearest point of B(u), u in [0, 1],
// is an end point or a root of h(u) = (P - B(u)) . B'(u), a polynomial of degree 2n - 1. h is built
// in Bernstein form (its coefficients are affine in P, precomputed per curve) and its roots in
// [0, 1] are isolated by recursive de Casteljau subdivision with Descartes' rule of signs for the
// Bernstein basis (no sign change: no root; one: exactly one root, refined to machine precision
// by Newton's method in a bracket for curves of degree <= 4, by the Illinois method above). No
// fixed sampling. Params: n + 1 >= 2 control points (3 each).
//
// Culling (exact): the curve is cut into kPieces sub-curves, each with the bounding box of its
// control polygon (which contains it) and h's coefficients over its parameter interval. A point
// looks only at the pieces whose box is nearer than the radius (beyond it f = 0, so the distance
// is reported as the radius), nearest box first, and stops at the first box that is no nearer
// than the nearest point found so far.
#pragma once
#include <array>
#include <cmath>
#include <vector>

#include "../metrics.h"
#include "params.h"

namespace md {

struct BezierKind {
    static constexpr const char* name = "bezier";
    static constexpr int kMaxDegree = 31;
    std::vector<Vec3> b;  // control points
    std::vector<Vec3> D;  // h_k(P) = dot(P, D_k) - E_k, k = 0 .. 2n - 1
    std::vector<double> E;
    static constexpr int kPieces = 8;
    struct Piece {
        double u0, u1;
        Vec3 p0, p1;          // B(u0), B(u1)
        std::vector<Vec3> D;  // h's Bernstein coefficients over [u0, u1], affine in P as above
        std::vector<double> E;
    };
    std::vector<Piece> pieces;
    // the pieces' boxes, structure of arrays (box_lo[a][s]): the distances to all of them in one
    // vectorized loop
    std::array<std::array<double, kPieces>, 3> box_lo{}, box_hi{};
    std::array<double, 3> hull_lo{}, hull_hi{};               // the union of the pieces' boxes
    double cutoff = std::numeric_limits<double>::infinity();  // the constraint's radius (set by the evaluator)

    static double binom(int n, int k) {
        double r = 1;
        for (int i = 1; i <= k; ++i) r = r * (n - k + i) / i;
        return r;
    }

    static BezierKind make(const std::vector<double>& v) {
        Params p{v, name};
        BezierKind k;
        k.b = p.rows(2);
        const int n = int(k.b.size()) - 1;
        if (n > kMaxDegree) throw SpecError("bezier: degree must be <= 31");
        std::vector<Vec3> d(n);  // B'(u) = sum_j d_j B_j^{n-1}(u)
        bool moves = false;
        for (int j = 0; j < n; ++j) {
            d[j] = double(n) * (k.b[j + 1] - k.b[j]);
            moves = moves || norm2(d[j]) > 0;
        }
        if (!moves) throw SpecError("bezier: all control points coincide (the curve is a point)");
        const int m = 2 * n - 1;
        k.D.assign(m + 1, Vec3{});
        k.E.assign(m + 1, 0.0);
        for (int i = 0; i <= n; ++i)
            for (int j = 0; j < n; ++j) {
                double w = binom(n, i) * binom(n - 1, j) / binom(m, i + j);
                k.D[i + j] += w * d[j];
                k.E[i + j] += w * dot(k.b[i], d[j]);
            }
        for (int s = 0; s < kPieces; ++s) {
            Piece pc;
            pc.u0 = double(s) / kPieces;
            pc.u1 = double(s + 1) / kPieces;
            pc.p0 = k.point_at(pc.u0);
            pc.p1 = k.point_at(pc.u1);
            AABB box;  // of the piece's control polygon, which contains the piece
            for (auto& c : sub(k.b, pc.u0, pc.u1)) box.expand(c);
            for (int a = 0; a < 3; ++a) {
                k.box_lo[a][s] = box.lo[a];
                k.box_hi[a][s] = box.hi[a];
                k.hull_lo[a] = s == 0 ? box.lo[a] : std::min(k.hull_lo[a], box.lo[a]);
                k.hull_hi[a] = s == 0 ? box.hi[a] : std::max(k.hull_hi[a], box.hi[a]);
            }
            pc.D = sub(k.D, pc.u0, pc.u1);
            pc.E = sub(k.E, pc.u0, pc.u1);
            k.pieces.push_back(std::move(pc));
        }
        return k;
    }

    // The Bernstein coefficients over [u0, u1] of the polynomial with coefficients c over [0, 1]
    // (two de Casteljau splits; linear in c, so it applies to vectors and scalars alike).
    template <class V>
    static std::vector<V> sub(const std::vector<V>& c, double u0, double u1) {
        const size_t n = c.size();
        std::vector<V> w(c);
        // the right part at u0: coefficients over [u0, 1]
        std::vector<V> right(n);
        for (size_t k = 0; k < n; ++k) {
            right[n - 1 - k] = w[n - 1 - k];
            for (size_t i = 0; i + 1 < n - k; ++i) w[i] = (1 - u0) * w[i] + u0 * w[i + 1];
        }
        // the left part of that at (u1 - u0) / (1 - u0): coefficients over [u0, u1]
        const double t = u0 < 1 ? (u1 - u0) / (1 - u0) : 1.0;
        w = right;
        std::vector<V> left(n);
        for (size_t k = 0; k < n; ++k) {
            left[k] = w[0];
            for (size_t i = 0; i + 1 < n - k; ++i) w[i] = (1 - t) * w[i] + t * w[i + 1];
        }
        return left;
    }

    AABB influence_bounds(double R) const {  // the control polygon's hull contains the curve
        AABB box;
        for (auto& c : b) box.expand(c);
        return box.grown({R, R, R});
    }

    Vec3 point_at(double u) const {
        std::array<Vec3, kMaxDegree + 1> w;
        const size_t n = b.size();
        for (size_t i = 0; i < n; ++i) w[i] = b[i];
        for (size_t k = n; k > 1; --k)
            for (size_t i = 0; i + 1 < k; ++i) w[i] = (1 - u) * w[i] + u * w[i + 1];
        return w[0];
    }

    static double bern_eval(const double* c, int m, double s) {
        double w[2 * kMaxDegree];
        for (int i = 0; i <= m; ++i) w[i] = c[i];
        for (int k = m; k > 0; --k)
            for (int i = 0; i < k; ++i) w[i] = (1 - s) * w[i] + s * w[i + 1];
        return w[0];
    }

    // A sign-change bracket [lo, hi] of a root in (0, 1) with the values at its ends, for the
    // Illinois method: the value kept at an end is halved when the same end stays twice, so that
    // both ends move, and the false position of the ends is the next guess.
    struct Bracket {
        double flo, fhi, lo = 0, hi = 1;
        int side = 0;  // the end moved last: -1 hi, 1 lo
        // s, with value f, becomes the hi end (hi_side: f has the sign at hi) or the lo end
        void move(double s, double f, bool hi_side) {
            if (hi_side) {
                hi = s;
                fhi = f;
                if (side == -1) flo *= 0.5;
                side = -1;
            } else {
                lo = s;
                flo = f;
                if (side == 1) fhi *= 0.5;
                side = 1;
            }
        }
        double false_position() const { return (lo * fhi - hi * flo) / (fhi - flo); }
        bool inside(double s) const { return s > lo && s < hi; }
    };

    // The one root in (0, 1) of the Bernstein polynomial c of degree m, whose end coefficients
    // differ in sign: the Illinois method on de Casteljau evaluations, to a bracket of a few ulp
    // (1e-17 could never be reached near t = 1/2: the loop then ran its 100 iterations). Any degree.
    static double illinois(const double* c, int m) {
        Bracket br{c[0], c[m]};
        const bool rising = c[m] > 0;  // the sign of c at 1; c[0] has the other
        for (int it = 0; it < 100 && br.hi - br.lo > 4e-16; ++it) {
            double s = br.false_position();
            if (!br.inside(s)) s = 0.5 * (br.lo + br.hi);
            const double fs = bern_eval(c, m, s);
            if (fs == 0) return s;
            br.move(s, fs, (fs > 0) == rising);
        }
        return 0.5 * (br.lo + br.hi);
    }

    // The same root by Newton's method on the power form of c (Horner: value and derivative in
    // O(m), against de Casteljau's O(m^2) value alone), kept inside the shrinking sign-change
    // bracket: a step that leaves it takes the bracket's false position instead (Illinois: the
    // value kept at an end is halved when that end stays twice, so that both ends move), and
    // bisects if that is not inside either; to machine precision. For low degrees
    // only (kNewtonMax), where the power form is well conditioned on [0, 1].
    static constexpr int kNewtonMax = 7;  // h of a curve of degree <= 4
    // to_power(m)[k][i]: the weight of c_i in the power coefficient a_k, C(m, k) (-1)^(k-i) C(k, i)
    // (integers, exact in double), built once per degree
    using PowerTable = std::array<std::array<double, kNewtonMax + 1>, kNewtonMax + 1>;
    static const PowerTable& to_power(int m) {
        static const std::array<PowerTable, kNewtonMax + 1> tables = [] {
            std::array<PowerTable, kNewtonMax + 1> t{};
            for (int mm = 0; mm <= kNewtonMax; ++mm)
                for (int k = 0; k <= mm; ++k)
                    for (int i = 0; i <= k; ++i) t[mm][k][i] = binom(mm, k) * ((k - i) & 1 ? -1.0 : 1.0) * binom(k, i);
            return t;
        }();
        return tables[m];
    }
    static double newton(const double* c, int m) {
        const PowerTable& w = to_power(m);
        double a[kNewtonMax + 1];
        for (int k = 0; k <= m; ++k) {
            double sum = 0;
            for (int i = 0; i <= k; ++i) sum += w[k][i] * c[i];
            a[k] = sum;
        }
        Bracket br{c[0], c[m]};
        const bool rising = c[m] > 0;     // the sign of c at 1; c[0] has the other
        double s = c[0] / (c[0] - c[m]);  // the chord's root
        for (int it = 0; it < 60; ++it) {
            double f = a[m], df = 0;
            for (int k = m - 1; k >= 0; --k) {
                df = df * s + f;
                f = f * s + a[k];
            }
            if (f == 0) return s;
            br.move(s, f, (f > 0) == rising);
            double next = s - f / df;
            // a step below half an ulp of s rounds to s, which is then an end of the bracket (br.move
            // just put it there): s is the root to machine precision, not a point outside to bisect
            // from (which took up to 50 more iterations to shrink the bracket onto s)
            const bool newton_step = br.inside(next) || next == s;
            if (!newton_step) {
                next = br.false_position();
                if (!br.inside(next)) next = 0.5 * (br.lo + br.hi);
            }
            const double step = std::fabs(next - s);
            s = next;
            // quadratic convergence: after a Newton step of 1e-10 the next one would be below the
            // rounding of s (a few 1e-17 times h''/h'), so s is already the root to a few ulp
            if ((newton_step && step <= 1e-10) || br.hi - br.lo <= 4e-16) break;
        }
        return s;
    }

    // Roots in [lo, hi] of the Bernstein polynomial c (degree m, over [lo, hi]).
    static void roots(const double* c, int m, double lo, double hi, int depth, double* out, int& nout) {
        // A root exactly at an end of the interval (e.g. at a subdivision point) has a zero end
        // coefficient, which the sign count below cannot see: take the end point as a candidate.
        if (c[0] == 0 && nout < 4 * kMaxDegree) out[nout++] = lo;
        if (c[m] == 0 && nout < 4 * kMaxDegree) out[nout++] = hi;
        int changes = 0, last = 0;
        for (int i = 0; i <= m; ++i) {
            int s = c[i] > 0 ? 1 : (c[i] < 0 ? -1 : 0);
            if (s == 0) continue;
            if (last != 0 && s != last) ++changes;
            last = s;
        }
        if (last == 0) {  // identically zero here: every point is stationary
            if (nout < 4 * kMaxDegree) out[nout++] = 0.5 * (lo + hi);
            return;
        }
        if (changes == 0) return;
        if (changes == 1 && c[0] != 0 && c[m] != 0) {  // exactly one root in (lo, hi)
            const double s = m <= kNewtonMax ? newton(c, m) : illinois(c, m);
            if (nout < 4 * kMaxDegree) out[nout++] = lo + s * (hi - lo);
            return;
        }
        if (depth >= 60 || hi - lo < 1e-15) {
            if (nout < 4 * kMaxDegree) out[nout++] = 0.5 * (lo + hi);
            return;
        }
        double left[2 * kMaxDegree], right[2 * kMaxDegree], w[2 * kMaxDegree];
        for (int i = 0; i <= m; ++i) w[i] = c[i];
        for (int k = 0; k <= m; ++k) {  // de Casteljau at 1/2
            left[k] = w[0];
            right[m - k] = w[m - k];
            for (int i = 0; i < m - k; ++i) w[i] = 0.5 * (w[i] + w[i + 1]);
        }
        double mid = 0.5 * (lo + hi);
        roots(left, m, lo, mid, depth + 1, out, nout);
        roots(right, m, mid, hi, depth + 1, out, nout);
    }

    // The nearest point of the curve to p within the radius: returns |p - B(u*)|^2 and sets v to
    // p - B(u*), or returns a value >= cutoff^2 (v untouched) when the curve is beyond the radius.
    double nearest(Vec3 p, Vec3& v) const {
        const int m = int(D.size()) - 1;
        double best = std::numeric_limits<double>::infinity();
        auto consider = [&](Vec3 q) {
            const Vec3 w = p - q;
            const double r2 = norm2(w);
            if (r2 < best) {
                best = r2;
                v = w;
            }
        };
        const double cut2 = cutoff * cutoff;
        // the squared distances to the pieces' boxes (lower bounds of the pieces' own)
        double d2[kPieces];
        for (int s = 0; s < kPieces; ++s) d2[s] = 0;
        for (int a = 0; a < 3; ++a)
            for (int s = 0; s < kPieces; ++s) {
                const double lo = box_lo[a][s] - p[a], hi = p[a] - box_hi[a][s];
                const double e = lo > 0 ? lo : (hi > 0 ? hi : 0.0);
                d2[s] += e * e;
            }
        // the pieces within reach, nearest box first (insertion sort of at most kPieces)
        int order[kPieces];
        double lb2[kPieces];
        int k = 0;
        for (int s = 0; s < kPieces; ++s) {
            const double d = d2[s];
            if (!(d < cut2)) continue;
            int j = k++;
            for (; j > 0 && lb2[j - 1] > d; --j) {
                lb2[j] = lb2[j - 1];
                order[j] = order[j - 1];
            }
            lb2[j] = d;
            order[j] = s;
        }
        // a piece lies in its box: once a box is no nearer than the best point found (an end or a
        // stationary point of a nearer piece), neither is its piece nor any later one
        for (int q = 0; q < k && lb2[q] < best; ++q) {
            const Piece& pc = pieces[order[q]];
            consider(pc.p0);
            consider(pc.p1);
            double c[2 * kMaxDegree];
            for (int i = 0; i <= m; ++i) c[i] = dot(p, pc.D[i]) - pc.E[i];
            stationary_points(pc, c, p, best, v);
        }
        return best;
    }

    // The stationary points of |p - B(u)|^2 on the piece, the roots of h with coefficients c over
    // it (roots): where one is nearer than best, best = its squared distance and v = p - B(u).
    void stationary_points(const Piece& pc, const double* c, Vec3 p, double& best, Vec3& v) const {
        double cand[4 * kMaxDegree + 2];
        int nc = 0;
        roots(c, int(D.size()) - 1, pc.u0, pc.u1, 0, cand, nc);
        for (int i = 0; i < nc; ++i) {
            const Vec3 w = p - point_at(cand[i]);
            const double r2 = norm2(w);
            if (r2 < best) {
                best = r2;
                v = w;
            }
        }
    }

    double distance(Vec3 p, const Metric&, Vec3* grad) const {
        Vec3 v;
        const double best = nearest(p, v);
        if (!(best < cutoff * cutoff)) {  // beyond the radius everywhere: f = 0
            if (grad) *grad = Vec3{};
            return cutoff;
        }
        double r = std::sqrt(best);
        if (grad) *grad = r > 0 ? v / r : Vec3{};
        return r;
    }
};

}  // namespace md
