// Potential functions f(t), t = r / R in [0, 1], f(0) = 1, f(1) = 0 (paper eq. 2 and section 2),
// and the plateau extension: f = 1 for r <= R_U, then the potential of (r - R_U) / (R - R_U).
// Each polynomial is written once (namespace pot): for a number here, for a vector of lanes in the
// kernels (kernels.cpp), the same operations in the same order either way, so that every path
// gives the same bits.
#pragma once
#include <cstdint>
#include <type_traits>
#include <utility>
#include <vector>

#include "vec.h"

namespace md {

// The constant v as an A: a number (A float or double) or a vector of them (every lane v).
template <class A>
MD_INLINE A lit(double v) {
    if constexpr (std::is_floating_point_v<A>) {
        return A(v);
    } else {
        using Lane = std::remove_cv_t<std::remove_reference_t<decltype(std::declval<A>()[0])>>;
        // lane by lane, which compilers make one broadcast; A{} + v would be an addition (of +0,
        // which changes -0: it cannot be folded away)
        A r;
        for (size_t q = 0; q < sizeof(A) / sizeof(Lane); ++q) r[q] = Lane(v);
        return r;
    }
}

// The polynomials of the potentials, of a number or of a vector of lanes A (always inlined: no
// copy of them exists out of line, whatever instruction set the caller is compiled for).
namespace pot {

// HotProfile::pot (forms.h) of a Bezier potential of degree <= 3: Horner's scheme from a[3].
constexpr int kCubic = 16;

// Wyvill's potential as a polynomial of s = t^2: (1 - s)^2 (1 - 4 s / 9), no cancellation near
// s = 1; with d, *d = df/ds = (1 - s) (-22/9 + 12/9 s), or k df/ds with k (k = 2 t: df/dt).
template <class A>
MD_INLINE A wyvill(A s, A* d, const A* k = nullptr) {
    const A u = lit<A>(1) - s;
    if (d) {
        const A lin = lit<A>(-22.0 / 9) + lit<A>(12.0 / 9) * s;
        *d = k ? *k * u * lin : u * lin;
    }
    return u * u * (lit<A>(1) - lit<A>(4.0 / 9) * s);
}

// Murakami's potential (1 - s)^2 as a polynomial of s = t^2; *d = -2 (1 - s), or k times it.
template <class A>
MD_INLINE A murakami(A s, A* d, const A* k = nullptr) {
    const A u = lit<A>(1) - s;
    if (d) *d = k ? *k * lit<A>(-2) * u : lit<A>(-2) * u;
    return u * u;
}

// f(t) of potential kPot (Potential::Type, or kCubic) for t in [0, 1]; with dt, *dt = f'(t). A
// Bezier potential of degree <= Potential::kPowerMax: its power-basis coefficients a and those of
// its derivative da, padded with zeros to 9 (leading zeros are exact in Horner's scheme).
template <int kPot, class A>
MD_INLINE A at(A t, const double* a, const double* da, A* dt);

}  // namespace pot

struct Potential {
    enum Type { WYVILL = 0, MURAKAMI = 1, NISHIMURA = 2, LINEAR = 3, BEZIER = 4 };
    Type type = WYVILL;
    std::vector<double> g;   // Bezier control values g_0 = 1 .. g_n = 0
    std::vector<double> dg;  // n (g_{j+1} - g_j), the derivative's control values

    // Up to degree kPowerMax the power basis (well conditioned there, to a few ulp); de Casteljau's
    // algorithm beyond.
    static constexpr size_t kPowerMax = 8;
    // The power-basis coefficients of the Bezier polynomial, f(t) = sum_k a_k t^k, and of its
    // derivative, padded with zeros to kPowerMax + 1 (degree <= kPowerMax only).
    double a[kPowerMax + 1] = {}, da[kPowerMax + 1] = {};

    // The Bezier potential sum_j g_j B_j^n(t) in the power basis, computed once: a_k =
    // C(n, k) sum_{j <= k} (-1)^(k - j) C(k, j) g_j (the forward differences of g), so that f and
    // f' cost one Horner loop each.
    void set_bezier(std::vector<double> values) {
        type = BEZIER;
        g = std::move(values);
        const int n = int(g.size()) - 1;
        for (double& v : a) v = 0;
        for (double& v : da) v = 0;
        if (size_t(n) <= kPowerMax) {
            for (int k = 0; k <= n; ++k) {
                double diff = 0, ckj = 1;  // C(k, j)
                for (int j = 0; j <= k; ++j) {
                    diff += ((k - j) % 2 ? -1.0 : 1.0) * ckj * g[j];
                    ckj = ckj * (k - j) / (j + 1);
                }
                double cnk = 1;
                for (int i = 1; i <= k; ++i) cnk = cnk * (n - k + i) / i;
                a[k] = cnk * diff;
            }
            for (int k = 1; k <= n; ++k) da[k - 1] = k * a[k];
        }
        dg.clear();
        for (int j = 0; j < n; ++j) dg.push_back(n * (g[j + 1] - g[j]));
    }
    // Whether the Bezier potential is evaluated through a and da (else de Casteljau's algorithm).
    bool power_basis() const { return g.size() <= kPowerMax + 1; }

    static double casteljau(const std::vector<double>& c, double t, double* work) {
        const size_t n = c.size();
        for (size_t j = 0; j < n; ++j) work[j] = c[j];
        for (size_t k = n; k > 1; --k)
            for (size_t j = 0; j + 1 < k; ++j) work[j] = (1 - t) * work[j] + t * work[j + 1];
        return work[0];
    }

    double eval_bezier(double t, double* df) const {
        if (power_basis()) return pot::at<BEZIER>(t, a, da, df);
        double work[64];
        if (df) *df = dg.empty() ? 0 : casteljau(dg, t, work);
        return casteljau(g, t, work);
    }

    // f(t) for t in [0, 1]; writes f'(t) to *df when df != nullptr.
    MD_INLINE double eval(double t, double* df) const {
        switch (type) {
            case WYVILL: return pot::at<WYVILL>(t, a, da, df);
            case MURAKAMI: return pot::at<MURAKAMI>(t, a, da, df);
            case NISHIMURA: return pot::at<NISHIMURA>(t, a, da, df);
            case LINEAR: return pot::at<LINEAR>(t, a, da, df);
            case BEZIER: return eval_bezier(t, df);
        }
        return 0;
    }
};

namespace pot {
template <int kPot, class A>
MD_INLINE A at(A t, const double* a, const double* da, A* dt) {
    if constexpr (kPot == Potential::WYVILL) {
        const A k = lit<A>(2) * t;  // ds/dt
        return wyvill(t * t, dt, &k);
    } else if constexpr (kPot == Potential::MURAKAMI) {
        const A k = lit<A>(2) * t;
        return murakami(t * t, dt, &k);
    } else if constexpr (kPot == Potential::NISHIMURA) {  // 1 - 3 t^2 up to t = 1/3, then 3/2 (1 - t)^2
        const auto lo = t <= lit<A>(1.0 / 3);
        const A u = lit<A>(1) - t;
        if (dt) *dt = lo ? lit<A>(-6) * t : lit<A>(-3) * u;
        return lo ? lit<A>(1) - lit<A>(3) * t * t : lit<A>(1.5) * u * u;
    } else if constexpr (kPot == Potential::LINEAR) {
        if (dt) *dt = lit<A>(-1);
        return lit<A>(1) - t;
    } else {  // Bezier: Horner's scheme from a[3] (kCubic) or a[8], the same bits
        constexpr int top = kPot == kCubic ? 3 : int(Potential::kPowerMax);
        A f = lit<A>(a[top]), d = lit<A>(da[top]);
        for (int k = top - 1; k >= 0; --k) {
            f = f * t + lit<A>(a[k]);
            if (dt) d = d * t + lit<A>(da[k]);
        }
        if (dt) *dt = d;
        return f;
    }
}
}  // namespace pot

// The radial profile of one constraint: radius R and plateau R_U (world units, or dimensionless
// for anisotropic point constraints, whose distance is already divided by the radii).
struct Profile {
    double R = 1, RU = 0;
    double inv_width = 1;  // 1 / (R - RU), see set()
    Potential potential;

    void set(double radius, double plateau) {
        R = radius;
        RU = plateau;
        inv_width = 1.0 / (R - RU);
    }

    // f(r) and df/dr (written when df != nullptr). Zero for r >= R.
    MD_INLINE double eval(double r, double* df) const {
        if (r >= R) {
            if (df) *df = 0;
            return 0;
        }
        if (r <= RU) {
            if (df) *df = 0;
            return 1;
        }
        double d = 0;
        double f = potential.eval((r - RU) * inv_width, df ? &d : nullptr);
        if (df) *df = d * inv_width;
        return f;
    }
};

}  // namespace md
