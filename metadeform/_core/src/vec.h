// Small fixed-size vector algebra used by every constraint kind. World units throughout.
#pragma once
#include <algorithm>
#include <cmath>
#include <limits>

// Hot, small functions the kernel's loops must inline (GCC's heuristics otherwise keep the
// per-point distance out of line, which costs more than the distance itself).
#if defined(__GNUC__)
#define MD_INLINE inline __attribute__((always_inline))
// The same for a lambda (after its parameter list): the block kernels' loops vectorize only inlined.
#define MD_LAMBDA_INLINE __attribute__((always_inline))
#define MD_NOINLINE __attribute__((noinline))
#else
#define MD_INLINE inline
#define MD_LAMBDA_INLINE
#define MD_NOINLINE
#endif

namespace md {

struct Vec3 {
    double x = 0, y = 0, z = 0;
    constexpr Vec3() = default;
    constexpr Vec3(double x_, double y_, double z_) : x(x_), y(y_), z(z_) {}
    double operator[](int i) const { return i == 0 ? x : (i == 1 ? y : z); }
    double& operator[](int i) { return i == 0 ? x : (i == 1 ? y : z); }
};
inline Vec3 operator+(Vec3 a, Vec3 b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
inline Vec3 operator-(Vec3 a, Vec3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
inline Vec3 operator-(Vec3 a) { return {-a.x, -a.y, -a.z}; }
inline Vec3 operator*(double s, Vec3 a) { return {s * a.x, s * a.y, s * a.z}; }
inline Vec3 operator*(Vec3 a, double s) { return {s * a.x, s * a.y, s * a.z}; }
inline Vec3 operator/(Vec3 a, double s) { return {a.x / s, a.y / s, a.z / s}; }
inline Vec3& operator+=(Vec3& a, Vec3 b) {
    a.x += b.x;
    a.y += b.y;
    a.z += b.z;
    return a;
}
inline double dot(Vec3 a, Vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline Vec3 cross(Vec3 a, Vec3 b) { return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x}; }
inline double norm2(Vec3 a) { return dot(a, a); }
inline double norm(Vec3 a) { return std::sqrt(dot(a, a)); }
inline Vec3 cwise_min(Vec3 a, Vec3 b) { return {std::min(a.x, b.x), std::min(a.y, b.y), std::min(a.z, b.z)}; }
inline Vec3 cwise_max(Vec3 a, Vec3 b) { return {std::max(a.x, b.x), std::max(a.y, b.y), std::max(a.z, b.z)}; }

// 3x3 matrix, row-major: m[r][c].
struct Mat3 {
    double m[3][3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
    Vec3 mul(Vec3 v) const {  // M v
        return {
            m[0][0] * v.x + m[0][1] * v.y + m[0][2] * v.z,
            m[1][0] * v.x + m[1][1] * v.y + m[1][2] * v.z,
            m[2][0] * v.x + m[2][1] * v.y + m[2][2] * v.z,
        };
    }
    Vec3 tmul(Vec3 v) const {  // M^T v
        return {
            m[0][0] * v.x + m[1][0] * v.y + m[2][0] * v.z,
            m[0][1] * v.x + m[1][1] * v.y + m[2][1] * v.z,
            m[0][2] * v.x + m[1][2] * v.y + m[2][2] * v.z,
        };
    }
};

// Axis-aligned bounding box in world units. An empty box has lo > hi.
struct AABB {
    Vec3 lo{std::numeric_limits<double>::infinity(), std::numeric_limits<double>::infinity(),
            std::numeric_limits<double>::infinity()};
    Vec3 hi{-std::numeric_limits<double>::infinity(), -std::numeric_limits<double>::infinity(),
            -std::numeric_limits<double>::infinity()};
    void expand(Vec3 p) {
        lo = cwise_min(lo, p);
        hi = cwise_max(hi, p);
    }
    AABB grown(Vec3 by) const { return {lo - by, hi + by}; }
    bool contains(Vec3 p) const {
        return p.x >= lo.x && p.x <= hi.x && p.y >= lo.y && p.y <= hi.y && p.z >= lo.z && p.z <= hi.z;
    }
};

// Closest point on segment [a, a + d] to p (euclidean); returns the parameter in [0, 1].
inline double segment_param(Vec3 p, Vec3 a, Vec3 d, double inv_len2) {
    double t = dot(p - a, d) * inv_len2;
    return t < 0 ? 0 : (t > 1 ? 1 : t);
}

}  // namespace md
