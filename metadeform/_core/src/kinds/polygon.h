// Planar polygon constraint, convex or not (paper section 1, with docs/paper.md, correction 2): r
// is the distance to the plane when the foot of the perpendicular falls inside the polygon
// (even-odd rule), else the distance to the closed boundary polyline. Params: M >= 3 vertices
// (3 each), coplanar, not collinear.
#pragma once

#include <algorithm>
#include <limits>
#include <vector>

#include "../metrics.h"
#include "params.h"

namespace md {

struct PolygonKind {
    static constexpr const char* name = "polygon";
    std::vector<Vec3> v, d;  // vertices, edge vectors v[i+1] - v[i] (closed)
    std::vector<double> inv_len2;
    std::vector<double> u2, w2;  // vertices in the plane's 2-D frame
    Vec3 o, n, eu, ew;           // plane origin, unit normal, in-plane axes

    static PolygonKind make(const std::vector<double>& params) {
        Params p{params, name};
        PolygonKind k;
        k.v = p.rows(3);
        const size_t M = k.v.size();
        Vec3 c{};
        for (auto& a : k.v) c += a;
        k.o = c / double(M);
        // Newell's normal of the vertices relative to their centroid: in absolute coordinates its
        // sums cancel (a small polygon far from the origin read as not coplanar).
        Vec3 nn{};
        double scale = 0, far = 0;
        for (size_t i = 0; i < M; ++i) {
            const Vec3 a = k.v[i] - k.o, b = k.v[(i + 1) % M] - k.o;
            nn += Vec3{(a.y - b.y) * (a.z + b.z), (a.z - b.z) * (a.x + b.x), (a.x - b.x) * (a.y + b.y)};
            scale = std::max(scale, norm(a));
            far = std::max({far, std::fabs(k.v[i].x), std::fabs(k.v[i].y), std::fabs(k.v[i].z)});
        }
        if (!(norm(nn) > 1e-12 * scale * scale))
            throw SpecError("polygon: vertices are collinear (the polygon has no area)");
        k.n = nn / norm(nn);
        // Coplanar within 1e-9 of the polygon's size, plus the rounding of its coordinates (a few
        // ulps of the largest one: the vertices of a plane far from the origin are rounded there).
        const double tol = 1e-9 * scale + 16 * std::numeric_limits<double>::epsilon() * far;
        for (size_t i = 0; i < M; ++i) {
            if (std::fabs(dot(k.v[i] - k.o, k.n)) > tol) throw SpecError("polygon: vertices are not coplanar");
            Vec3 e = k.v[(i + 1) % M] - k.v[i];
            if (!(norm2(e) > 0)) throw SpecError("polygon: consecutive vertices coincide");
            k.d.push_back(e);
            k.inv_len2.push_back(1.0 / norm2(e));
        }
        Vec3 ax = std::fabs(k.n.x) < 0.9 ? Vec3{1, 0, 0} : Vec3{0, 1, 0};
        k.eu = cross(k.n, ax);
        k.eu = k.eu / norm(k.eu);
        k.ew = cross(k.n, k.eu);
        for (auto& a : k.v) {
            k.u2.push_back(dot(a - k.o, k.eu));
            k.w2.push_back(dot(a - k.o, k.ew));
        }
        return k;
    }

    AABB influence_bounds(double R) const {
        AABB b;
        for (auto& a : v) b.expand(a);
        return b.grown({R, R, R});
    }

    bool inside(double pu, double pw) const {  // even-odd crossing test in the plane
        bool in = false;
        const size_t M = u2.size();
        for (size_t i = 0, j = M - 1; i < M; j = i++) {
            if ((w2[i] > pw) != (w2[j] > pw)) {
                double x = u2[j] + (pw - w2[j]) * (u2[i] - u2[j]) / (w2[i] - w2[j]);
                if (pu < x) in = !in;
            }
        }
        return in;
    }

    double distance(Vec3 p, const Metric&, Vec3* grad) const {
        Vec3 q = p - o;
        double h = dot(q, n);
        if (inside(dot(q, eu), dot(q, ew))) {
            if (grad) *grad = h > 0 ? n : (h < 0 ? -n : Vec3{});
            return std::fabs(h);
        }
        double best = std::numeric_limits<double>::infinity();
        Vec3 bv;
        for (size_t i = 0; i < v.size(); ++i) {
            Vec3 w = p - (v[i] + segment_param(p, v[i], d[i], inv_len2[i]) * d[i]);
            double r2 = norm2(w);
            if (r2 < best) {
                best = r2;
                bv = w;
            }
        }
        double r = std::sqrt(best);
        if (grad) *grad = r > 0 ? bv / r : Vec3{};
        return r;
    }
};

}  // namespace md
