// Gradient of a distance function by central differences of the exact distance. Used where the
// envelope formula grad r = grad ||P - Q*|| does not hold: for a segment in the L1, L-inf, p-norm
// or blend metric the nearest parameter often sits on a kink of the metric, and moves with P.
#pragma once
#include <algorithm>
#include <cmath>

#include "../vec.h"

namespace md {

template <class F>
inline Vec3 central_gradient(Vec3 p, F&& dist) {
    const double h = 1e-6 * (1.0 + std::max(std::fabs(p.x), std::max(std::fabs(p.y), std::fabs(p.z))));
    Vec3 g;
    for (int k = 0; k < 3; ++k) {
        Vec3 a = p, b = p;
        a[k] += h;
        b[k] -= h;
        g[k] = (dist(a) - dist(b)) / (2 * h);
    }
    return g;
}

}  // namespace md
