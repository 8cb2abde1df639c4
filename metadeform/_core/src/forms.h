// The specialized forms of the common constraints, which the Evaluator (evaluate.h) derives from
// each constraint as it is added and the kernels (kernels.cpp) read: what a euclidean point needs
// in one cache line, what a segment adds in a second array, and the form (and whether f is a
// polynomial of t^2) in a third; the radial profile of the others.
#pragma once
#include <cstddef>
#include <cstdint>
#include <type_traits>

#include "potentials.h"
#include "vec.h"

namespace md {

constexpr size_t kLinearScanMax = 2;  // up to this many constraints: no spatial index
constexpr size_t kBlockMax = 16;      // up to this many fast-form constraints: the block kernel
constexpr int kCurveMax = 4;          // Bezier curves among the block kernel's constraints, at most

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
// from bezier_lanes::nearest (BezierKind::nearest without cheap compress), then as a point.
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
struct HotProfile {
    double R = 1, RU = 0, iw = 1;
    uint8_t pot = 0;  // Potential::Type, or pot::kCubic
    double a[9] = {}, da[9] = {};
};

// f(r) of the profile with potential kPot (hp.pot) at the distances r, a number or a vector of
// them; with dfdr, *dfdr = df/dr (0 beyond R and on the plateau).
template <int kPot, class A>
MD_INLINE A radial(const HotProfile& hp, A r, A* dfdr) {
    A t = (r - lit<A>(hp.RU)) * lit<A>(hp.iw);
    t = t < lit<A>(0) ? lit<A>(0) : t;
    A dt;
    const A f = pot::at<kPot>(t, hp.a, hp.da, dfdr ? &dt : nullptr);
    const auto in = r < lit<A>(hp.R);
    const auto plateau = r <= lit<A>(hp.RU);
    if (dfdr) *dfdr = in && !plateau ? dt * lit<A>(hp.iw) : lit<A>(0);
    return in ? (plateau ? lit<A>(1) : f) : lit<A>(0);
}

// fn(std::integral_constant<int, hp.pot>{}): one switch for any number of radial calls
template <class Fn>
MD_INLINE decltype(auto) with_potential(const HotProfile& hp, Fn&& fn) {
    using P = Potential;
    switch (hp.pot) {
        case P::WYVILL: return fn(std::integral_constant<int, P::WYVILL>{});
        case P::MURAKAMI: return fn(std::integral_constant<int, P::MURAKAMI>{});
        case P::NISHIMURA: return fn(std::integral_constant<int, P::NISHIMURA>{});
        case P::LINEAR: return fn(std::integral_constant<int, P::LINEAR>{});
        case pot::kCubic: return fn(std::integral_constant<int, pot::kCubic>{});
        default: return fn(std::integral_constant<int, P::BEZIER>{});
    }
}

// f(r) of the profile, whatever its potential (one switch).
template <class A>
MD_INLINE A radial(const HotProfile& hp, A r, A* dfdr) {
    return with_potential(hp, [&](auto kPot) MD_LAMBDA_INLINE { return radial<decltype(kPot)::value>(hp, r, dfdr); });
}

}  // namespace md
