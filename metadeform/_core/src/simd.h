// Portable vectors of the target's register width (GCC's and Clang's vector extension: 64 bytes
// with AVX-512, 32 with AVX, 16 otherwise; a wider vector than the registers spills, 20x slower on
// AVX2 when they were 64 bytes everywhere) and the moves between an interleaved (N, 3) array and
// one vector per axis, for the block kernel (block_kernel.h). Only the kernel objects include it
// (kernels.h): everything here is in the target's namespace, md::MD_TARGET.
#pragma once
#include "target.h"

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#define MD_SIMD_X86 1
#endif

#include <cmath>
#include <cstdint>
#include <cstring>
#include <type_traits>
#include <utility>

#include "potentials.h"

#if defined(__AVX512F__)
#define MD_SIMD_BYTES 64
#elif defined(__AVX__)
#define MD_SIMD_BYTES 32
#else
#define MD_SIMD_BYTES 16
#endif

namespace md {
inline namespace MD_TARGET {
namespace simd {

constexpr int kBytes = MD_SIMD_BYTES;

template <class A>
struct VecOf;
template <>
struct VecOf<double> {
    typedef double type __attribute__((vector_size(MD_SIMD_BYTES)));
};
template <>
struct VecOf<float> {
    typedef float type __attribute__((vector_size(MD_SIMD_BYTES)));
};
// kLanes<A> values of type A in one vector.
template <class A>
using Vec = typename VecOf<A>::type;
template <class A>
constexpr int kLanes = int(kBytes / sizeof(A));

using ::md::lit;  // the constant v as an A (potentials.h)

// Whether compress and gather below are a few instructions (AVX-512; AVX2's four lanes through a
// table of permutations), so that lanes can be regrouped cheaply; elsewhere loops over the lanes.
constexpr bool kCompress =
#if (defined(__AVX512F__) && defined(__AVX512VL__) && defined(__AVX512DQ__)) || \
    (defined(__AVX2__) && MD_SIMD_BYTES == 32)
    true;
#else
    false;
#endif
#if defined(__AVX2__) && MD_SIMD_BYTES == 32 && !defined(__AVX512F__)
#define MD_SIMD_AVX2_TABLES 1
namespace detail {
// For each mask of four lanes: the 32-bit halves of its set lanes first (compress), and the set
// lanes' numbers first (compress_index).
struct CompressTables {
    alignas(32) int32_t halves[16][8] = {};
    alignas(16) int32_t lanes[16][4] = {};
    constexpr CompressTables() {
        for (int m = 0; m < 16; ++m) {
            int k = 0;
            for (int q = 0; q < 4; ++q)
                if (m >> q & 1) {
                    halves[m][2 * k] = 2 * q;
                    halves[m][2 * k + 1] = 2 * q + 1;
                    lanes[m][k++] = q;
                }
        }
    }
};
inline constexpr CompressTables kCompressTables{};
}  // namespace detail
#endif
// The number of the lowest set bit of m, 64 where none is (tzcnt, without a branch, with BMI).
inline int lowest_bit(uint64_t m) {
#if defined(__BMI__)
    return int(_tzcnt_u64(m));
#else
    return m ? __builtin_ctzll(m) : 64;
#endif
}
// Lane masks (bit q: lane q) of vectors of doubles, for the Bezier curves' candidates
// (kinds/bezier_lanes.h): the set lanes of v stored contiguously at dst (which has room for a
// whole vector), base + q for each set lane q likewise, and gathers and scatters through kLanes
// indices.
inline int compress(uint32_t m, Vec<double> v, double* dst) {
#if defined(__AVX512F__)
    _mm512_storeu_pd(dst, _mm512_maskz_compress_pd(__mmask8(m), __m512d(v)));
#elif defined(MD_SIMD_AVX2_TABLES)
    const __m256i perm = _mm256_load_si256(reinterpret_cast<const __m256i*>(detail::kCompressTables.halves[m]));
    _mm256_storeu_pd(dst, _mm256_castps_pd(_mm256_permutevar8x32_ps(_mm256_castpd_ps(__m256d(v)), perm)));
#else
    int k = 0;
    for (int q = 0; q < kLanes<double>; ++q)
        if (m >> q & 1) dst[k++] = v[q];
#endif
    return __builtin_popcount(m);
}
inline int compress_index(uint32_t m, int32_t base, int32_t* dst) {
#if defined(__AVX512F__) && defined(__AVX512VL__)
    const __m256i v = _mm256_add_epi32(_mm256_set1_epi32(base), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(dst), _mm256_maskz_compress_epi32(__mmask8(m), v));
#elif defined(MD_SIMD_AVX2_TABLES)
    const __m128i q = _mm_load_si128(reinterpret_cast<const __m128i*>(detail::kCompressTables.lanes[m]));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(dst), _mm_add_epi32(_mm_set1_epi32(base), q));
#else
    int k = 0;
    for (int q = 0; q < kLanes<double>; ++q)
        if (m >> q & 1) dst[k++] = base + q;
#endif
    return __builtin_popcount(m);
}
inline Vec<double> gather(const double* base, const int32_t* idx) {
#if defined(__AVX512F__)
    return Vec<double>(_mm512_i32gather_pd(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(idx)), base, 8));
#elif defined(MD_SIMD_AVX2_TABLES)
    return Vec<double>(_mm256_i32gather_pd(base, _mm_loadu_si128(reinterpret_cast<const __m128i*>(idx)), 8));
#else
    Vec<double> v;
    for (int q = 0; q < kLanes<double>; ++q) v[q] = base[idx[q]];
    return v;
#endif
}
inline void scatter(double* base, const int32_t* idx, uint32_t m, Vec<double> v) {
#if defined(__AVX512F__)
    _mm512_mask_i32scatter_pd(base, __mmask8(m), _mm256_loadu_si256(reinterpret_cast<const __m256i*>(idx)), __m512d(v),
                              8);
#else
    for (int q = 0; q < kLanes<double>; ++q)
        if (m >> q & 1) base[idx[q]] = v[q];
#endif
}
// 0, 1, 2, ... in the lanes of a vector of type A.
template <class A>
inline A iota() {
    A v{};
    for (int q = 0; q < int(sizeof(A) / sizeof(v[0])); ++q) v[q] = q;
    return v;
}
// Square root of every lane (correctly rounded, as std::sqrt).
template <class A>
inline Vec<A> sqrt(Vec<A> v) {
#if defined(__AVX512F__)
    if constexpr (sizeof(A) == 8) return Vec<A>(_mm512_sqrt_pd(__m512d(v)));
    else return Vec<A>(_mm512_sqrt_ps(__m512(v)));
#elif defined(__AVX__)
    if constexpr (sizeof(A) == 8) return Vec<A>(_mm256_sqrt_pd(__m256d(v)));
    else return Vec<A>(_mm256_sqrt_ps(__m256(v)));
#elif defined(__SSE2__)
    if constexpr (sizeof(A) == 8) return Vec<A>(_mm_sqrt_pd(__m128d(v)));
    else return Vec<A>(_mm_sqrt_ps(__m128(v)));
#else
    for (int q = 0; q < kLanes<A>; ++q) v[q] = std::sqrt(v[q]);
    return v;
#endif
}
// The lanes of a comparison's result that are true, as bits (lane q: bit q).
template <class M>
inline uint32_t bits(M m) {
#if defined(__AVX512DQ__)
    if constexpr (sizeof(m[0]) == 8) return uint32_t(_mm512_movepi64_mask(__m512i(m)));
    else return uint32_t(_mm512_movepi32_mask(__m512i(m)));
#elif defined(__AVX__)  // the sign bits
    if constexpr (sizeof(m[0]) == 8) return uint32_t(_mm256_movemask_pd(__m256d(m)));
    else return uint32_t(_mm256_movemask_ps(__m256(m)));
#elif defined(__SSE2__)
    if constexpr (sizeof(m[0]) == 8) return uint32_t(_mm_movemask_pd(__m128d(m)));
    else return uint32_t(_mm_movemask_ps(__m128(m)));
#else
    uint32_t r = 0;
    for (int q = 0; q < int(kBytes / sizeof(m[0])); ++q) r |= uint32_t(m[q] != 0) << q;
    return r;
#endif
}
template <class A>
inline Vec<A> load(const A* p) {
    Vec<A> v;
    std::memcpy(&v, p, sizeof v);
    return v;
}
// kLanes<A> float64 values as a vector of A.
template <class A>
inline Vec<A> load_from_double(const double* p) {
    if constexpr (sizeof(A) == sizeof(double)) {
        return load(p);
    } else {
        typedef double Wide __attribute__((vector_size(MD_SIMD_BYTES * sizeof(double) / sizeof(A))));
        Wide w;
        std::memcpy(&w, p, sizeof w);
        return __builtin_convertvector(w, Vec<A>);
    }
}
template <class A>
inline void store(A* p, Vec<A> v) {
    std::memcpy(p, &v, sizeof v);
}

namespace detail {
// Lane q of the result is element F::at(q) of the concatenation a | b (one two-source permute).
template <class A, class F, size_t... Q>
inline Vec<A> shuffle(Vec<A> a, Vec<A> b, std::index_sequence<Q...>) {
#if defined(__clang__) || __GNUC__ >= 12
    return __builtin_shufflevector(a, b, F::at(Q)...);
#else
    typedef std::conditional_t<sizeof(A) == 8, long long, int> Lane;
    typedef Lane Mask __attribute__((vector_size(MD_SIMD_BYTES)));
    return __builtin_shuffle(a, b, Mask{Lane(F::at(Q))...});
#endif
}
template <class A, class F>
inline Vec<A> shuffle(Vec<A> a, Vec<A> b) {
    return shuffle<A, F>(a, b, std::make_index_sequence<size_t(kLanes<A>)>{});
}
// De-interleave, axis C of N points held in three vectors a | b | c: first the elements 3q + C
// that lie in a | b, then those in c.
template <int C, int N>
struct AxisFromAB {
    static constexpr int at(size_t q) { return 3 * int(q) + C < 2 * N ? 3 * int(q) + C : 0; }
};
template <int C, int N>
struct AxisFromC {
    static constexpr int at(size_t q) { return 3 * int(q) + C < 2 * N ? int(q) : N + 3 * int(q) + C - 2 * N; }
};
// Interleave, output vector I: element e = I N + q is axis e % 3 of point e / 3; first from x | y,
// then the z lanes from z.
template <int I, int N>
struct FromXY {
    static constexpr int at(size_t q) {
        const int e = I * N + int(q);
        return e % 3 == 0 ? e / 3 : (e % 3 == 1 ? N + e / 3 : 0);
    }
};
template <int I, int N>
struct FromZ {
    static constexpr int at(size_t q) {
        const int e = I * N + int(q);
        return e % 3 == 2 ? N + e / 3 : int(q);
    }
};
}  // namespace detail

// x, y, z of the kLanes<A> points at p (3 kLanes<A> values, interleaved).
template <class A>
inline void load_xyz(const A* p, Vec<A>& x, Vec<A>& y, Vec<A>& z) {
    using namespace detail;
    constexpr int N = kLanes<A>;
    const Vec<A> a = load(p), b = load(p + N), c = load(p + 2 * N);
#if defined(__AVX__) && !defined(__AVX512F__)
    if constexpr (sizeof(A) == 8) {  // 4 points: two blends, one lane swap, three in-lane shuffles
        // a = x0 y0 z0 x1, b = y1 z1 x2 y2, c = z2 x3 y3 z3
        const __m256d u = _mm256_blend_pd(__m256d(a), __m256d(b), 0b1100);       // x0 y0 | x2 y2
        const __m256d v = _mm256_permute2f128_pd(__m256d(a), __m256d(c), 0x21);  // z0 x1 | z2 x3
        const __m256d w = _mm256_blend_pd(__m256d(b), __m256d(c), 0b1100);       // y1 z1 | y3 z3
        x = Vec<A>(_mm256_shuffle_pd(u, v, 0b1010));
        y = Vec<A>(_mm256_shuffle_pd(u, w, 0b0101));
        z = Vec<A>(_mm256_shuffle_pd(v, w, 0b1010));
        return;
    } else {  // 8 points: each 128-bit half made to hold 4 of them (SSE's layout), five shuffles
        const __m256 m03 = _mm256_blend_ps(__m256(a), __m256(b), 0xF0);         // points 0-1 | 4-5
        const __m256 m14 = _mm256_permute2f128_ps(__m256(a), __m256(c), 0x21);  // 1-2 | 5-6
        const __m256 m25 = _mm256_blend_ps(__m256(b), __m256(c), 0xF0);         // 2-3 | 6-7
        const __m256 xy = _mm256_shuffle_ps(m14, m25, _MM_SHUFFLE(2, 1, 3, 2));
        const __m256 yz = _mm256_shuffle_ps(m03, m14, _MM_SHUFFLE(1, 0, 2, 1));
        x = Vec<A>(_mm256_shuffle_ps(m03, xy, _MM_SHUFFLE(2, 0, 3, 0)));
        y = Vec<A>(_mm256_shuffle_ps(yz, xy, _MM_SHUFFLE(3, 1, 2, 0)));
        z = Vec<A>(_mm256_shuffle_ps(yz, m25, _MM_SHUFFLE(3, 0, 3, 1)));
        return;
    }
#endif
    x = shuffle<A, AxisFromC<0, N>>(shuffle<A, AxisFromAB<0, N>>(a, b), c);
    y = shuffle<A, AxisFromC<1, N>>(shuffle<A, AxisFromAB<1, N>>(a, b), c);
    z = shuffle<A, AxisFromC<2, N>>(shuffle<A, AxisFromAB<2, N>>(a, b), c);
}

// The three interleaved vectors of x, y, z (the inverse of load_xyz).
template <class A>
inline void interleave_xyz(Vec<A> x, Vec<A> y, Vec<A> z, Vec<A> (&o)[3]) {
    using namespace detail;
    constexpr int N = kLanes<A>;
#if defined(__AVX__) && !defined(__AVX512F__)
    if constexpr (sizeof(A) == 8) {                                           // load_xyz's steps backwards
        const __m256d u = _mm256_shuffle_pd(__m256d(x), __m256d(y), 0b0000);  // x0 y0 | x2 y2
        const __m256d v = _mm256_shuffle_pd(__m256d(z), __m256d(x), 0b1010);  // z0 x1 | z2 x3
        const __m256d w = _mm256_shuffle_pd(__m256d(y), __m256d(z), 0b1111);  // y1 z1 | y3 z3
        o[0] = Vec<A>(_mm256_permute2f128_pd(u, v, 0x20));
        o[1] = Vec<A>(_mm256_blend_pd(w, u, 0b1100));
        o[2] = Vec<A>(_mm256_permute2f128_pd(v, w, 0x31));
        return;
    } else {
        const __m256 rxy = _mm256_shuffle_ps(__m256(x), __m256(y), _MM_SHUFFLE(2, 0, 2, 0));
        const __m256 ryz = _mm256_shuffle_ps(__m256(y), __m256(z), _MM_SHUFFLE(3, 1, 3, 1));
        const __m256 rzx = _mm256_shuffle_ps(__m256(z), __m256(x), _MM_SHUFFLE(3, 1, 2, 0));
        const __m256 r03 = _mm256_shuffle_ps(rxy, rzx, _MM_SHUFFLE(2, 0, 2, 0));
        const __m256 r14 = _mm256_shuffle_ps(ryz, rxy, _MM_SHUFFLE(3, 1, 2, 0));
        const __m256 r25 = _mm256_shuffle_ps(rzx, ryz, _MM_SHUFFLE(3, 1, 3, 1));
        o[0] = Vec<A>(_mm256_permute2f128_ps(r03, r14, 0x20));
        o[1] = Vec<A>(_mm256_permute2f128_ps(r25, r03, 0x30));
        o[2] = Vec<A>(_mm256_permute2f128_ps(r14, r25, 0x31));
        return;
    }
#endif
    o[0] = shuffle<A, FromZ<0, N>>(shuffle<A, FromXY<0, N>>(x, y), z);
    o[1] = shuffle<A, FromZ<1, N>>(shuffle<A, FromXY<1, N>>(x, y), z);
    o[2] = shuffle<A, FromZ<2, N>>(shuffle<A, FromXY<2, N>>(x, y), z);
}

// A vector to memory aligned to its size with a non-temporal store: the cache line is written
// whole, without being read first (what a large copy does), once its other vectors are stored too.
template <class A>
inline void stream(A* p, Vec<A> v) {
#if !defined(MD_SIMD_X86)
    store(p, v);
#elif defined(__AVX512F__)
    _mm512_stream_si512(reinterpret_cast<__m512i*>(p), reinterpret_cast<__m512i&>(v));
#elif defined(__AVX__)
    _mm256_stream_si256(reinterpret_cast<__m256i*>(p), reinterpret_cast<__m256i&>(v));
#else
    _mm_stream_si128(reinterpret_cast<__m128i*>(p), reinterpret_cast<__m128i&>(v));
#endif
}
// Orders the non-temporal stores before what follows (end of a thread's range).
inline void stream_fence() {
#if defined(MD_SIMD_X86)
    _mm_sfence();
#endif
}

// The bounds of n interleaved points (lo[3], hi[3]); NaN never wins a comparison, every lane
// starts from the first point (so a NaN there gives NaN bounds, which cull nothing).
template <class A>
inline void bounds_xyz(const A* p, int64_t n, A (&lo)[3], A (&hi)[3]) {
    constexpr int N = kLanes<A>;
    Vec<A> l[3], h[3];
    for (int i = 0; i < 3; ++i)
        for (int q = 0; q < N; ++q) l[i][q] = h[i][q] = p[(i * N + q) % 3];
    int64_t j = 0;
    for (; j + N <= n; j += N)
        for (int i = 0; i < 3; ++i) {
            const Vec<A> v = load(p + 3 * j + i * N);
            l[i] = v < l[i] ? v : l[i];
            h[i] = v > h[i] ? v : h[i];
        }
    for (int a = 0; a < 3; ++a) lo[a] = hi[a] = p[a];
    for (int i = 0; i < 3; ++i)
        for (int q = 0; q < N; ++q) {
            const int a = (i * N + q) % 3;
            lo[a] = l[i][q] < lo[a] ? l[i][q] : lo[a];
            hi[a] = h[i][q] > hi[a] ? h[i][q] : hi[a];
        }
    for (; j < n; ++j)
        for (int a = 0; a < 3; ++a) {
            const A v = p[3 * j + a];
            lo[a] = v < lo[a] ? v : lo[a];
            hi[a] = v > hi[a] ? v : hi[a];
        }
}

}  // namespace simd
}  // namespace MD_TARGET
}  // namespace md
