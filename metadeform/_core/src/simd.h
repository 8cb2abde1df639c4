// Portable 64-byte vectors (GCC's and Clang's vector extension: the compiler lowers them to the
// building machine's vector unit, one AVX-512 register or two AVX ones or four SSE ones) and the
// moves between an interleaved (N, 3) array and one vector per axis, for the block kernel
// (evaluate.cpp).
#pragma once

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#define MD_SIMD_X86 1
#endif

#include <cmath>
#include <cstdint>
#include <cstring>
#include <type_traits>
#include <utility>

namespace md::simd {

template <class A>
struct VecOf;
template <>
struct VecOf<double> {
    typedef double type __attribute__((vector_size(64)));
};
template <>
struct VecOf<float> {
    typedef float type __attribute__((vector_size(64)));
};
// kLanes<A> values of type A in one 64-byte vector.
template <class A>
using Vec = typename VecOf<A>::type;
template <class A>
constexpr int kLanes = int(64 / sizeof(A));

// The constant v as an A: a number (A float or double) or a vector of them (every lane v).
template <class A>
inline A lit(double v) {
    if constexpr (std::is_floating_point_v<A>) {
        return A(v);
    } else {
        using Lane = std::remove_cv_t<std::remove_reference_t<decltype(std::declval<A>()[0])>>;
        return A{} + Lane(v);
    }
}
// Square root of every lane (correctly rounded, as std::sqrt).
template <class A>
inline Vec<A> sqrt(Vec<A> v) {
#if defined(__AVX512F__)
    if constexpr (sizeof(A) == 8) return Vec<A>(_mm512_sqrt_pd(__m512d(v)));
    else return Vec<A>(_mm512_sqrt_ps(__m512(v)));
#else
    for (int q = 0; q < kLanes<A>; ++q) v[q] = std::sqrt(v[q]);
    return v;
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
        typedef double Wide __attribute__((vector_size(64 * sizeof(double) / sizeof(A))));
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
    typedef Lane Mask __attribute__((vector_size(64)));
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
    x = shuffle<A, AxisFromC<0, N>>(shuffle<A, AxisFromAB<0, N>>(a, b), c);
    y = shuffle<A, AxisFromC<1, N>>(shuffle<A, AxisFromAB<1, N>>(a, b), c);
    z = shuffle<A, AxisFromC<2, N>>(shuffle<A, AxisFromAB<2, N>>(a, b), c);
}

// The three interleaved vectors of x, y, z (the inverse of load_xyz).
template <class A>
inline void interleave_xyz(Vec<A> x, Vec<A> y, Vec<A> z, Vec<A> (&o)[3]) {
    using namespace detail;
    constexpr int N = kLanes<A>;
    o[0] = shuffle<A, FromZ<0, N>>(shuffle<A, FromXY<0, N>>(x, y), z);
    o[1] = shuffle<A, FromZ<1, N>>(shuffle<A, FromXY<1, N>>(x, y), z);
    o[2] = shuffle<A, FromZ<2, N>>(shuffle<A, FromXY<2, N>>(x, y), z);
}

// A 64-byte vector to 64-byte aligned memory with a non-temporal store: the cache line is written
// whole, without being read first (what a large copy does).
template <class A>
inline void stream(A* p, Vec<A> v) {
#if !defined(MD_SIMD_X86)
    store(p, v);
#elif defined(__AVX512F__)
    _mm512_stream_si512(reinterpret_cast<__m512i*>(p), reinterpret_cast<__m512i&>(v));
#elif defined(__AVX__)
    _mm256_stream_si256(reinterpret_cast<__m256i*>(p), reinterpret_cast<const __m256i*>(&v)[0]);
    _mm256_stream_si256(reinterpret_cast<__m256i*>(p) + 1, reinterpret_cast<const __m256i*>(&v)[1]);
#else
    for (int h = 0; h < 4; ++h)
        _mm_stream_si128(reinterpret_cast<__m128i*>(p) + h, reinterpret_cast<const __m128i*>(&v)[h]);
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

}  // namespace md::simd
