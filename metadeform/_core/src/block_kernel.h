// The block kernel of the Evaluator (evaluate.h): a few euclidean point, segment or Bezier curve
// constraints (kBlockMax at most, kCurveMax curves) with a polynomial potential or a radial
// profile, every constraint whose box meets a block of kBlock consecutive points applied to every
// point of the block; one vector of points (simd.h) goes from its load to its store in registers,
// a curve's offsets read from those curve_chunk computed for the chunk of blocks. The arithmetic
// is of type A: double, or float for float32 points with precision="float32" (twice the lanes;
// not with normals). Points, normals and outputs of another type or layout go through a copy of
// the block in A. With kNormals (Deformer.deform_with_normals), J - I is accumulated per point
// beside the displacement (the positions are the same bits) and the normals come out as J^-T n.
// Blocks whose constraints cover little of them take the radial pass instead (radial_block: the
// constraints at their in-reach points only; with normals, J - I summed there too). With
// `stream` (large outputs of type A), the positions are written in whole cache lines by
// non-temporal stores (neither read first nor kept in the caches), each block's lines aligned by
// a short first block. One copy per kernel target (kernels.h).
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <type_traits>
#include <variant>
#include <vector>

#include "evaluate.h"
#include "kinds/bezier_lanes.h"
#include "point_loop.h"
#include "simd.h"
#include "target.h"

namespace md {
inline namespace MD_TARGET {

constexpr int64_t kBlock = 256;        // points of one block (its constraints culled together)
constexpr int64_t kCurveChunk = 2048;  // points whose offsets from a curve are computed together
// The block kernel or the per-point pass for a block (BlockKernel::block): cycles of a vector and
// constraint in the kernel, of a point and of each of its candidates through the index.
constexpr double kBlockCycles = 10, kPointCycles = 25, kCandidateCycles = 12;
// With normals: J - I beside the displacement, and per vector the normals' transform, in the
// kernel; per point, the gradients of the candidates and the transform of the moved points
// (fitted on AVX2 with 1e6 random points, K = 4 to 16 constraints of R = 0.02 to 0.25: the kernel
// 43 cycles a point plus 10 a point and constraint, the per-point pass 57 plus 75 a candidate).
constexpr double kBlockFixedNormals = 172, kBlockCyclesNormals = 40, kPointCyclesNormals = 57,
                 kCandidateCyclesNormals = 75;
// A block takes the radial pass (radial_block) when its radial constraints' boxes cover less than
// this share of its own box, on average (a point's ball fills half its box; measured, one thread,
// AVX2, 8 constraints on points in random order: the pass is 1.6x faster with 7 % of the points
// in reach of each, 1.45x with 16 %, 1.2x with 41 %, 1.1x slower with 77 %, 1.25x with all).
constexpr double kRadialShare = 0.7;
// Every constraint (polynomial ones too) goes so below these shares of all the constraints' boxes,
// without normals from 4 constraints on (measured likewise, outputs given; Wyvill's potential, R =
// 0.02 to 0.3, the pass against the kernel: 1.1x faster with 4 constraints, 1.3x with 8 and 16,
// with 0.003 % to 0.3 % of the points in reach of each; 2 constraints 1.1x slower; with 3.4 % the
// same; with 11 %, 1.2x slower) and with normals (1.5x faster with 3 %, 1.1x with 11 %, 1.3-1.9x
// slower with 27 %).
constexpr double kGatherShare = 0.1, kGatherShareNormals = 0.25;

// The least d2 of type A with d2 * inv_R2 >= 1 in A's arithmetic: since rounding is monotonic,
// d2 < it exactly where t^2 = d2 * inv_R2 < 1 (a compare in place of a multiply and a compare,
// the same bits); 0 where t^2 is NaN at d2 = 0 (inv_R2 infinite: nothing is in reach).
template <class A>
A reach_bound(A inv_R2) {
    const A inf = std::numeric_limits<A>::infinity(), one = A(1);
    if (!(A(0) * inv_R2 < one)) return A(0);
    A t = inv_R2 > A(0) ? one / inv_R2 : inf;
    while (t > A(0) && t * inv_R2 >= one) t = std::nextafter(t, A(0));
    while (t < inf && !(t * inv_R2 >= one)) t = std::nextafter(t, inf);
    return t;
}

// The offsets p - B(u*) from a Bezier curve of the n points from s on (any type and layout), into
// out[0 .. n), out[kCurveChunk ..), out[2 kCurveChunk ..) (one row per axis, n <= kCurveChunk): the
// points within the radius of the curve's box (a vectorized test; most are beyond it) are gathered
// for bezier_lanes::nearest, a chunk of blocks at a time so that its vectors are full; the others,
// and the points where the curve is beyond the radius, get (2 R, 0, 0), beyond it too.
template <class T, class A>
void curve_chunk(const BezierKind& bk, const PointsView<T>& pts, int64_t s, int64_t n, A* out) {
    using V = bezier_lanes::V;
    constexpr int L = bezier_lanes::kLanes;
    struct Scratch {  // per thread, kept between calls
        std::vector<int32_t> idx = std::vector<int32_t>(kCurveChunk + L);
        std::vector<double> c[7];
        Scratch() {
            for (auto& v : c) v.assign(kCurveChunk + L, 0.0);
        }
    };
    thread_local Scratch sc;
    int32_t* idx = sc.idx.data();
    double *cx = sc.c[0].data(), *cy = sc.c[1].data(), *cz = sc.c[2].data(), *best = sc.c[3].data();
    double *vx = sc.c[4].data(), *vy = sc.c[5].data(), *vz = sc.c[6].data();
    const double cut2 = bk.cutoff * bk.cutoff;
    const V vcut2 = simd::lit<V>(cut2);
    for (int64_t i = 0; i < n; ++i) {
        out[i] = A(2 * bk.cutoff);
        out[kCurveChunk + i] = A(0);
        out[2 * kCurveChunk + i] = A(0);
    }
    const bool direct = std::is_same_v<T, double> && pts.s0 == 3 && pts.s1 == 1;
    int nc = 0;
    for (int64_t j = 0; j < n; j += L) {
        V x, y, z;
        if (direct && j + L <= n) {
            simd::load_xyz<double>(reinterpret_cast<const double*>(pts.data) + 3 * (s + j), x, y, z);
        } else {
            x = y = z = V{};
            for (int64_t l = 0; l < L && j + l < n; ++l) {
                const T* p = pts.data + (s + j + l) * pts.s0;
                x[l] = double(p[0]);
                y[l] = double(p[pts.s1]);
                z[l] = double(p[2 * pts.s1]);
            }
        }
        uint32_t m = simd::bits(bezier_lanes::bound_d2(bk, x, y, z) < vcut2);
        if (j + L > n) m &= (1u << (n - j)) - 1;
        simd::compress(m, x, cx + nc);
        simd::compress(m, y, cy + nc);
        simd::compress(m, z, cz + nc);
        nc += simd::compress_index(m, int32_t(j), idx + nc);
    }
    for (int l = nc; l < nc + L; ++l) cx[l] = cy[l] = cz[l] = 0;  // the last vector's unused lanes
    if constexpr (simd::kCompress) {
        bezier_lanes::nearest(bk, nc, cx, cy, cz, best, vx, vy, vz);
    } else {  // without cheap compress and gathers, the point by point search is faster
        for (int q = 0; q < nc; ++q) {
            Vec3 v;
            best[q] = bk.nearest(Vec3{cx[q], cy[q], cz[q]}, v);
            vx[q] = v.x;
            vy[q] = v.y;
            vz[q] = v.z;
        }
    }
    for (int q = 0; q < nc; q += L) {  // where in reach (a mask, not a branch per point)
        const uint32_t in =
            simd::bits(simd::load(best + q) < vcut2) & (nc - q >= L ? (1u << L) - 1 : (1u << (nc - q)) - 1);
        if constexpr (std::is_same_v<A, double>) {
            simd::scatter(out, idx + q, in, simd::load(vx + q));
            simd::scatter(out + kCurveChunk, idx + q, in, simd::load(vy + q));
            simd::scatter(out + 2 * kCurveChunk, idx + q, in, simd::load(vz + q));
        } else {
            for (uint32_t b = in; b; b &= b - 1) {
                const int l = __builtin_ctz(b);
                const int64_t i = idx[q + l];
                out[i] = A(vx[q + l]);
                out[kCurveChunk + i] = A(vy[q + l]);
                out[2 * kCurveChunk + i] = A(vz[q + l]);
            }
        }
    }
}

// The kernel over the points [b, e) of a pass (run()), its state: the constraints' coefficients
// as vectors, the curves' offsets of the current chunk, the copies of a block in A.
template <class T, class A, bool kNormals>
struct BlockKernel {
    using V = simd::Vec<A>;
    static constexpr int64_t N = simd::kLanes<A>;
    // (constants, not members of the object: a store through a may-alias vector type would make
    // every use reload them)
    static constexpr V zero{}, one = V{} + A(1);
    static constexpr bool same = std::is_same_v<T, A>;
    // The radial pass needs four lanes or more (kSub points in sub-blocks, radial_block).
    static constexpr bool kRadialPass = N >= 4;
    static constexpr int kSub = 64;                  // the bits of a uint64_t; simd::lowest_bit(0) = kSub
    static constexpr int kRows = kNormals ? 14 : 4;  // x, y, z, |f|; with normals J - I by rows (4 ..), the bend (13)
    using Sums = A (*)[kSub + 16];                   // a sub-block's sums, kRows rows

    struct Coeffs {
        V ax, ay, az, iR2, r2, o[3], sx, sy, sz, il2, ho;  // r2: reach_bound(inv R^2)
        const HotProfile* hp;
        const BezierKind* curve;  // CURVE, its offsets in cv[slot]
        int slot;
        uint8_t form;
        bool row[3];  // offset component a is not 0: row a of J - I gets o_a grad f
    };

    const Evaluator& ev;
    const Pass<T>& ps;
    const PointsView<T>& pts;
    const PointsView<T>* nv;  // the normals (kNormals)
    const int64_t e;          // the end of the range
    const bool deformed;
    size_t K = 0;
    Coeffs cf[kBlockMax];
    int curves = 0;
    // the curves' offsets (curve_chunk), per thread: curve q's for the points [chunk_lo[q],
    // chunk_hi[q]) from cvbuf + 3 q kCurveChunk on, computed from the first block the curve's box meets
    A* cvbuf = nullptr;
    int64_t chunk_lo[kCurveMax] = {}, chunk_hi[kCurveMax] = {};
    const A* cv[kCurveMax] = {};  // the current block's first point there
    double per_point_cycles = 0;  // of a point through the per-point loop (block)
    bool direct = false;          // the points themselves, no copy
    bool ndirect = false;         // the normals likewise
    bool stream = false;
    alignas(64) A stage_in[3 * kBlock], stage_out[same ? 1 : 3 * kBlock];
    alignas(64) A nstage_in[kNormals ? 3 * kBlock : 1], nstage_out[kNormals && !same ? 3 * kBlock : 1];
    // the radial pass's: f of a sub-block's polynomial constraints (or squared distances of its
    // radial ones), the sums of two sub-blocks (the one being moved, the one being summed), the
    // coordinates of a sub-block by axis
    alignas(64) A fb[kRadialPass && !kNormals ? kBlockMax : 1][kSub + 16];
    alignas(64) A sums[2][kRows][kRadialPass ? kSub + 16 : 1];
    alignas(64) A ax[3][kRadialPass ? kSub : 1];
    bool zeroed = false;  // by the first block that takes the pass (not on every call)

    BlockKernel(const Evaluator& evaluator, const Pass<T>& pass, int64_t end, bool streamed)
        : ev(evaluator), ps(pass), pts(pass.pts), nv(pass.normals), e(end), deformed(pass.deformed) {
        const std::vector<Hot>& hot = ev.hot();
        K = hot.size();
        for (size_t k = 0; k < K; ++k) {
            const Hot& h = hot[k];
            const HotSegment& g = ev.hot_segments()[k];
            const uint8_t form = ev.forms()[k];
            const bool row[3] = {h.offset.x != 0, h.offset.y != 0, h.offset.z != 0};
            cf[k] = {simd::lit<V>(h.a.x),
                     simd::lit<V>(h.a.y),
                     simd::lit<V>(h.a.z),
                     simd::lit<V>(h.inv_R2),
                     simd::lit<V>(double(reach_bound(A(h.inv_R2)))),
                     {simd::lit<V>(h.offset.x), simd::lit<V>(h.offset.y), simd::lit<V>(h.offset.z)},
                     simd::lit<V>(g.d.x),
                     simd::lit<V>(g.d.y),
                     simd::lit<V>(g.d.z),
                     simd::lit<V>(g.inv_len2),
                     simd::lit<V>(row[0] || row[1] || row[2] ? 1 : 0),
                     &ev.hot_profiles()[k],
                     std::get_if<BezierKind>(&ev.constraints()[k].kind),
                     form & CURVE ? curves++ : -1,
                     form,
                     {row[0], row[1], row[2]}};
        }
        thread_local std::vector<A> buf;
        if (curves > 0 && buf.size() < size_t(3 * kCurveMax * kCurveChunk + N))
            buf.assign(3 * kCurveMax * kCurveChunk + N, A(0));
        cvbuf = buf.data();
        // The cost of a point through the index (cell look-up, then its candidates), against a
        // block's na constraints on every one of its points: with few lanes (AVX2, SSE) and many
        // small constraints on points in random order (every block meets them all), the per-point
        // pass is cheaper, and gives the same bits (float64 arithmetic, no curve: not considered
        // otherwise). Cycles estimated from the bench's cases (and timed there, README): about 10 a
        // vector and constraint here, 25 a point and 12 a candidate there; with AVX-512's 8 lanes a
        // block of 16 constraints never switches. With normals, the costs of kBlockFixedNormals and after.
        const double cand = ev.index().candidates;
        per_point_cycles = ev.uses_index() && std::is_same_v<A, double> && curves == 0
                               ? (kNormals ? kPointCyclesNormals + kCandidateCyclesNormals * cand
                                           : kPointCycles + kCandidateCycles * cand)
                               : std::numeric_limits<double>::infinity();
        direct = same && pts.s0 == 3 && pts.s1 == 1;
        ndirect = kNormals && same && nv->s0 == 3 && nv->s1 == 1;
        stream = streamed && same;
    }

    // A point's cycles through the kernel, with na constraints.
    static double kernel_cycles(int na) {
        return kNormals ? (kBlockFixedNormals + double(na) * kBlockCyclesNormals) / double(N)
                        : double(na) * kBlockCycles / double(N);
    }

    // The offset v of kLanes points (x, y, z; the block's points jo on) from constraint c's nearest
    // point, and its squared length.
    template <class Form>
    MD_INLINE V offset(Form, const Coeffs& c, V x, V y, V z, int64_t jo, V& vx, V& vy, V& vz) const {
        constexpr int kF = Form::value;  // 0, or a form every constraint has (POINT)
        if (kF & POINT || c.form & POINT) {
            vx = x - c.ax;
            vy = y - c.ay;
            vz = z - c.az;
        } else if (c.form & CURVE) {
            const A* q = cv[c.slot] + jo;
            vx = simd::load(q);
            vy = simd::load(q + kCurveChunk);
            vz = simd::load(q + 2 * kCurveChunk);
        } else {
            const V wx = x - c.ax, wy = y - c.ay, wz = z - c.az;
            V t = (wx * c.sx + wy * c.sy + wz * c.sz) * c.il2;
            t = t < zero ? zero : (t > one ? one : t);
            vx = wx - t * c.sx;
            vy = wy - t * c.sy;
            vz = wz - t * c.sz;
        }
        return vx * vx + vy * vy + vz * vz;
    }

    // Whether constraint c takes a radial profile (else Wyvill's or Murakami's polynomial of t^2),
    // and whether that polynomial is Wyvill's: from the form where it says, else from c's form.
    template <class Form>
    MD_INLINE static bool is_radial(Form, const Coeffs& c) {
        constexpr int kF = Form::value;
        if constexpr (kF & RADIAL) return true;
        else if constexpr (kF & (POLY_WYVILL | POLY_MURAKAMI)) return false;
        else return (c.form & RADIAL) != 0;
    }
    template <class Form>
    MD_INLINE static bool is_wyvill(Form, const Coeffs& c) {
        constexpr int kF = Form::value;
        if constexpr ((kF & (POLY_WYVILL | POLY_MURAKAMI)) != 0) return (kF & POLY_WYVILL) != 0;
        else return (c.form & POLY_WYVILL) != 0;
    }

    // The next block's lines (from the point at `in` of a block read in place), read by its bounds
    // while this one computes.
    MD_INLINE static void prefetch_next(const A* in) {
        __builtin_prefetch(in + 3 * kBlock);
        __builtin_prefetch(in + 3 * kBlock + 64 / sizeof(A));
    }

    // f of Wyvill's or Murakami's potential at t^2 = r^2 / R^2 (for t^2 < 1; potentials.h)
    MD_INLINE static V polynomial(bool wyvill, V t2) {
        return wyvill ? pot::wyvill<V>(t2, nullptr) : pot::murakami<V>(t2, nullptr);
    }
    // the gradient's scale (df/dr) / r of that polynomial: 2 (df/d(t^2)) / R^2
    MD_INLINE static V polynomial_gs(bool wyvill, V t2, V iR2) {
        V dft2;
        if (wyvill) pot::wyvill<V>(t2, &dft2);
        else pot::murakami<V>(t2, &dft2);
        return simd::lit<V>(2) * dft2 * iR2;
    }

    // The points x, y, z moved by d (weighted by w, unless null) where mv != 0, into o, interleaved
    // (the moved points with dfm, else the displacements: `deformed`, passed down so that the
    // loops keep it in a register, where a vector store could alias the member).
    MD_INLINE static void place(V x, V y, V z, V dx, V dy, V dz, V mv, const double* w, bool dfm, V (&o)[3]) {
        if (w) {
            const V wv = simd::load_from_double<A>(w);
            dx *= wv;
            dy *= wv;
            dz *= wv;
            mv *= wv;
        }
        // unmoved points come out bit-identical (-0.0 stays -0.0) and with a zero displacement
        // (+0 where w = 0 made w d a -0)
        const auto m = mv != zero;
        if (dfm) {
            x = m ? x + dx : x;
            y = m ? y + dy : y;
            z = m ? z + dz : z;
        } else {
            x = m ? dx : zero;
            y = m ? dy : zero;
            z = m ? dz : zero;
        }
        simd::interleave_xyz<A>(x, y, z, o);
    }

    // n' = cof(J) n / det J up to a positive scale (as in PointLoop::run), the length of n kept,
    // into t (J: J - I by rows)
    MD_INLINE static void carried(const V (&J)[9], V nx, V ny, V nz, V& tx, V& ty, V& tz) {
        const V cax = one + J[0], cay = J[3], caz = J[6];
        const V cbx = J[1], cby = one + J[4], cbz = J[7];
        const V ccx = J[2], ccy = J[5], ccz = J[8] + one;
        const V bcx = cby * ccz - cbz * ccy, bcy = cbz * ccx - cbx * ccz, bcz = cbx * ccy - cby * ccx;
        const V cax_ = ccy * caz - ccz * cay, cay_ = ccz * cax - ccx * caz, caz_ = ccx * cay - ccy * cax;
        const V abx = cay * cbz - caz * cby, aby = caz * cbx - cax * cbz, abz = cax * cby - cay * cbx;
        tx = nx * bcx + ny * cax_ + nz * abx;
        ty = nx * bcy + ny * cay_ + nz * aby;
        tz = nx * bcz + ny * caz_ + nz * abz;
        const V det = cax * bcx + cay * bcy + caz * bcz;
        const V sgn = det > zero ? one : (det < zero ? -one : zero);
        tx *= sgn;
        ty *= sgn;
        tz *= sgn;
        const V tl = simd::sqrt<A>(tx * tx + ty * ty + tz * tz);
        const V nl = simd::sqrt<A>(nx * nx + ny * ny + nz * nz);
        const V scale = tl > zero ? nl / (tl > zero ? tl : one) : zero;
        tx *= scale;
        ty *= scale;
        tz *= scale;
    }

    // kLanes points at `in` (their weights at w, or none; their normals at nin) through the
    // constraints act[0 .. na) into o (and the normals into no), interleaved
    // (Form: 0, or POINT | POLY_WYVILL or POINT | POLY_MURAKAMI, the form of every one of them,
    // tested at compile time)
    template <class Form>
    MD_INLINE void kernel(Form form, const A* in, int64_t jo, const double* w, bool dfm, const uint32_t* act, int na,
                          V (&o)[3], const A* nin, V (&no)[3]) const {
        V x, y, z;
        simd::load_xyz<A>(in, x, y, z);
        V dx = zero, dy = zero, dz = zero, mv = zero;
        V J[9], bt = zero;  // J - I, and whether it is not 0 (kNormals)
        if constexpr (kNormals)
            for (V& v : J) v = zero;
        for (int q = 0; q < na; ++q) {
            const Coeffs& c = cf[act[q]];
            const bool wyvill = is_wyvill(form, c);
            V vx, vy, vz;
            const V d2 = offset(form, c, x, y, z, jo, vx, vy, vz);
            const V t2 = d2 * c.iR2;
            const auto in_reach = t2 < one;
            V f, gs;                    // gs: df/dr / r, the gradient's scale
            if (!is_radial(form, c)) {  // f >= 0 on [0, 1), 0 beyond
                f = polynomial(wyvill, t2);
                if constexpr (kNormals) gs = in_reach ? polynomial_gs(wyvill, t2, c.iR2) : zero;
            } else {  // any sign for a Bezier potential
                const V r = simd::sqrt<A>(d2);
                V dfdr;
                f = radial(*c.hp, r, kNormals ? &dfdr : nullptr);
                if constexpr (kNormals) gs = in_reach && r > zero ? dfdr / r : zero;
            }
            f = in_reach ? f : zero;
            dx += f * c.o[0];
            dy += f * c.o[1];
            dz += f * c.o[2];
            mv += f < zero ? -f : f;  // 0 exactly where no constraint reaches the point
            if constexpr (kNormals) {
                const V g[3] = {gs * vx, gs * vy, gs * vz};
                const V bend = c.ho * (gs < zero ? -gs : gs) * d2;
                bt += in_reach ? bend : zero;  // a select: 0 * NaN is NaN for a non-finite point
                for (int a = 0; a < 3; ++a)    // a row of zeros adds +-0: no bit changes (J is never -0)
                    if (c.row[a])
                        for (int k = 0; k < 3; ++k) J[3 * a + k] += c.o[a] * g[k];
            }
        }
        if constexpr (kNormals)
            if (w) {
                const V wv = simd::load_from_double<A>(w);
                bt *= wv;
                for (V& v : J) v *= wv;
            }
        place(x, y, z, dx, dy, dz, mv, w, dfm, o);
        if constexpr (kNormals) {
            // where J = I, n bit-identical
            V nx, ny, nz, tx, ty, tz;
            simd::load_xyz<A>(nin, nx, ny, nz);
            carried(J, nx, ny, nz, tx, ty, tz);
            const auto bent = bt != zero;
            simd::interleave_xyz<A>(bent ? tx : nx, bent ? ty : ny, bent ? tz : nz, no);
        }
    }

    // A radial profile costs a square root per constraint and vector of points, wherever they lie;
    // with few points in reach of each constraint (the usual case), it is cheaper to take the roots
    // and the profile over the in-reach points only, a full vector at a time. A block with such a
    // constraint goes in sub-blocks of kSub points: (1) f of every polynomial constraint, and the
    // squared distance of every radial one (with a bit per in-reach point), into fb, a constraint
    // at a time over the sub-block's coordinates stored by axis (its coefficients loaded once, its
    // bits gathered in a register: by vector and constraint in turn, this pass cost as much as
    // Wyvill's whole kernel); (2) in constraint order, each radial constraint's profile at its
    // in-reach points, read kLanes at a time through its bits (lanes past the last read and write
    // row [kSub]), added point by point to the sums of the displacement and of |f| (those of a
    // polynomial constraint a vector at a time): the sums the kernel forms (the same bits; an
    // offset's zero component adds +-0 to a sum that is never -0, so it is left out); (3) the
    // points moved by their sums, one sub-block behind (1) and (2): sums written lane by lane and
    // read a vector at a time right after would wait for the stores to leave the store queue, so
    // (3) reads the other of two buffers (and zeroes it). In the arithmetic of the pass (float32
    // too), four lanes or more.
    // Where the boxes of all the block's constraints cover little of it (gather_all; always so with
    // normals), the polynomial ones go through their in-reach points too (their t^2 from fb in
    // (2)): the kernel's time goes to vectors and constraints where no point is in reach. With
    // normals, where J - I and its transform cost the kernel far more than the positions, (1) sets
    // the bits only; (2) reads the in-reach points' coordinates, takes their offsets again, f and
    // its gradient, and adds to the sums of J - I and of the bend (the kernel's `bt`) beside those
    // of the displacement; (3) copies the sub-block's normals and transforms those of its bent
    // points (bend not 0), kLanes at a time through their bits, the spare lanes repeating the first.
    //
    // The pass's state over one block: its points P (from s on, n of them; their normals NP) and
    // outputs O (non-temporal with nt) and NO, the full vectors' points (the rest through the
    // padded copies tin, tout with the weights tw), the rows of J - I some constraint adds to.
    struct Radial {
        const A* P;
        A* O;
        const A* NP;
        A* NO;
        int64_t s, n, full;
        const uint32_t* act;
        int na;
        bool gather_all, nt;
        alignas(64) A tin[3 * N] = {}, tout[3 * N];
        double tw[N] = {};
        bool jrow[3] = {false, false, false};
    };

    // (3) of the sub-block from j0 on (its sums at S, zeroed after)
    void move(Radial& rb, int64_t j0, Sums S) {
        const int64_t j1 = std::min(rb.n, j0 + kSub);
        uint64_t bent = 0;  // bit j: the normal of point j0 + j is transformed
        for (int64_t j = j0; j < j1; j += N) {
            const bool whole = j < rb.full;
            const double* w = ps.weights ? (whole ? ps.weights + rb.s + j : rb.tw) : nullptr;
            V x, y, z, d[4], o[3];
            simd::load_xyz<A>(whole ? rb.P + 3 * j : rb.tin, x, y, z);
            for (int a = 0; a < 4; ++a) {
                d[a] = simd::load(S[a] + (j - j0));
                simd::store(S[a] + (j - j0), zero);
            }
            if constexpr (kNormals) {
                V bt = simd::load(S[13] + (j - j0));
                simd::store(S[13] + (j - j0), zero);
                if (w) bt *= simd::load_from_double<A>(w);
                bent |= uint64_t(simd::bits(bt != zero)) << (j - j0);
            }
            place(x, y, z, d[0], d[1], d[2], d[3], w, deformed, o);
            if (whole) {
                for (int v = 0; v < 3; ++v) {
                    if (rb.nt) simd::stream(rb.O + 3 * j + v * N, o[v]);
                    else simd::store(rb.O + 3 * j + v * N, o[v]);
                }
            } else {
                for (int v = 0; v < 3; ++v) simd::store(rb.tout + v * N, o[v]);
                std::memcpy(rb.O + 3 * j, rb.tout, size_t(3 * (rb.n - j)) * sizeof(A));
            }
        }
        if constexpr (kNormals) {
            if (rb.NO != rb.NP) std::memcpy(rb.NO + 3 * j0, rb.NP + 3 * j0, size_t(3 * (j1 - j0)) * sizeof(A));
            for (uint64_t m = bent; m;) {
                int at[N];
                for (int l = 0; l < int(N); ++l) {
                    const int b = simd::lowest_bit(m);
                    m &= m - 1;
                    at[l] = b < kSub ? b : at[0];
                }
                V J[9], nx, ny, nz, tx, ty, tz;
                for (int r = 0; r < 9; ++r) {
                    J[r] = zero;
                    if (rb.jrow[r / 3])
                        for (int l = 0; l < int(N); ++l) J[r][l] = S[4 + r][at[l]];
                }
                for (int l = 0; l < int(N); ++l) {
                    const A* q = rb.NP + 3 * (j0 + at[l]);
                    nx[l] = q[0];
                    ny[l] = q[1];
                    nz[l] = q[2];
                }
                if (ps.weights) {
                    V w;
                    for (int l = 0; l < int(N); ++l) w[l] = A(ps.weights[rb.s + j0 + at[l]]);
                    for (V& v : J) v *= w;
                }
                carried(J, nx, ny, nz, tx, ty, tz);
                for (int l = 0; l < int(N); ++l) {
                    A* q = rb.NO + 3 * (j0 + at[l]);
                    q[0] = tx[l];
                    q[1] = ty[l];
                    q[2] = tz[l];
                }
            }
            for (int r = 0; r < 9; ++r)
                if (rb.jrow[r / 3])
                    for (int64_t j = 0; j < j1 - j0; j += N) simd::store(S[4 + r] + j, zero);
        }
    }

    // fn(j, d2) for the vectors of the sub-block's points j0 + j (j < len), d2 their squared
    // distances from constraint c (offset)
    template <class Form, class Fn>
    MD_INLINE void each(Form form, const Coeffs& c, int64_t j0, int64_t len, Fn&& fn) const {
        for (int64_t j = 0; j < len; j += N) {
            V vx, vy, vz;
            fn(j, offset(form, c, simd::load(ax[0] + j), simd::load(ax[1] + j), simd::load(ax[2] + j), j0 + j, vx, vy,
                         vz));
        }
    }

    // (2) for constraint c (act[q]) at its in-reach points `reach` of the sub-block from j0 on,
    // added to the sums S. kPot: a potential (radial), or -1: c's polynomial of t^2 (gather_all).
    template <int kP, class Form>
    MD_INLINE void gathered(Form form, const Radial& rb, const Coeffs& c, int q, uint64_t reach, int64_t j0, Sums S) {
        const HotProfile& hp = *c.hp;
        const A o[3] = {c.o[0][0], c.o[1][0], c.o[2][0]}, ho = c.ho[0];
        for (uint64_t m = reach; m;) {  // kLanes of them at a time
            int ix[N];                  // their rows in the sums
            V d2, vx, vy, vz, f, gs;
            for (int l = 0; l < int(N); ++l) {
                ix[l] = simd::lowest_bit(m);  // kSub once m is spent
                m &= m - 1;
            }
            if constexpr (kNormals) {  // the offsets again, from the points (spare lanes: the first)
                int at[N];
                V x, y, z;
                for (int l = 0; l < int(N); ++l) {
                    at[l] = ix[l] < kSub ? ix[l] : ix[0];
                    const A* p = rb.P + 3 * (j0 + at[l]);
                    x[l] = p[0];
                    y[l] = p[1];
                    z[l] = p[2];
                }
                if (!(Form::value & POINT) && (c.form & CURVE)) {
                    for (int l = 0; l < int(N); ++l) {
                        const A* cq = cv[c.slot] + j0 + at[l];
                        vx[l] = cq[0];
                        vy[l] = cq[kCurveChunk];
                        vz[l] = cq[2 * kCurveChunk];
                    }
                    d2 = vx * vx + vy * vy + vz * vz;
                } else {
                    d2 = offset(form, c, x, y, z, 0, vx, vy, vz);
                }
            } else {
                for (int l = 0; l < int(N); ++l) d2[l] = fb[q][ix[l]];
            }
            if constexpr (kP < 0) {
                const bool wyvill = is_wyvill(form, c);
                const V t2 = d2 * c.iR2;
                f = polynomial(wyvill, t2);
                if constexpr (kNormals) gs = polynomial_gs(wyvill, t2, c.iR2);
            } else if constexpr (kNormals) {
                const V r = simd::sqrt<A>(d2);
                V dfdr;
                f = radial<kP, V>(hp, r, &dfdr);
                gs = r > zero ? dfdr / r : zero;
            } else {
                f = radial<kP, V>(hp, simd::sqrt<A>(d2), nullptr);
            }
            for (int l = 0; l < int(N); ++l) {
                const A fl = f[l];
                for (int a = 0; a < 3; ++a)
                    if (c.row[a]) S[a][ix[l]] += fl * o[a];
                S[3][ix[l]] += fl < 0 ? -fl : fl;
                if constexpr (kNormals) {  // as the kernel's J and bt
                    const A gl = gs[l], g[3] = {gl * vx[l], gl * vy[l], gl * vz[l]};
                    for (int a = 0; a < 3; ++a)
                        if (c.row[a])
                            for (int k = 0; k < 3; ++k) S[4 + 3 * a + k][ix[l]] += o[a] * g[k];
                    S[13][ix[l]] += ho * (gl < 0 ? -gl : gl) * d2[l];
                }
            }
        }
    }

    // The n points at P (of the block from s on; their normals at NP) through act[0 .. na) into O
    // (non-temporal with nt; the next block's points prefetched with pf, its normals with npf) and NO.
    template <class Form>
    void radial_block(Form form, const A* P, A* O, const A* NP, A* NO, int64_t s, int64_t n, const uint32_t* act,
                      int na, bool gather_all, bool nt, bool pf, bool npf) {
        if constexpr (kRadialPass) {
            if (!zeroed) {
                std::memset(fb, 0, sizeof fb);
                std::memset(sums, 0, sizeof sums);
            }
            zeroed = true;
            Radial rb{P, O, NP, NO, s, n, n / N * N, act, na, gather_all, nt};
            if (rb.full < n) {
                std::memcpy(rb.tin, P + 3 * rb.full, size_t(3 * (n - rb.full)) * sizeof(A));
                if (ps.weights) std::memcpy(rb.tw, ps.weights + s + rb.full, size_t(n - rb.full) * sizeof(double));
            }
            for (int q = 0; q < na; ++q)
                for (int a = 0; a < 3; ++a) rb.jrow[a] = rb.jrow[a] || cf[act[q]].row[a];
            for (int64_t j0 = 0; j0 < n; j0 += kSub) {
                const int64_t j1 = std::min(n, j0 + kSub);
                Sums S = sums[(j0 / kSub) & 1];
                uint64_t reach_bits[kBlockMax];  // of a constraint taken so: bit j of point j0 + j
                const int64_t len = j1 - j0;
                for (int64_t j = 0; j < len; j += N) {  // (1) the coordinates by axis, then constraint by constraint
                    const int64_t jb = j0 + j;
                    const A* in = jb < rb.full ? P + 3 * jb : rb.tin;
                    if (pf && jb < rb.full) prefetch_next(in);
                    if (kNormals && npf && jb < rb.full) prefetch_next(NP + 3 * jb);
                    V x, y, z;
                    simd::load_xyz<A>(in, x, y, z);
                    simd::store(ax[0] + j, x);
                    simd::store(ax[1] + j, y);
                    simd::store(ax[2] + j, z);
                }
                const uint64_t valid = len == kSub ? ~uint64_t(0) : (uint64_t(1) << len) - 1;
                for (int q = 0; q < na; ++q) {
                    const Coeffs& c = cf[act[q]];
                    A* fq = fb[kNormals ? 0 : q];
                    if (gather_all || is_radial(form, c)) {  // d2 < r2: t^2 < 1
                        uint64_t bits = 0;
                        each(form, c, j0, len, [&](int64_t j, V d2) MD_LAMBDA_INLINE {
                            bits |= uint64_t(simd::bits(d2 < c.r2)) << j;
                            if constexpr (!kNormals) simd::store(fq + j, d2);
                        });
                        reach_bits[q] = bits & valid;
                    } else {
                        reach_bits[q] = 0;
                        if constexpr (!kNormals) {
                            const bool wyvill = is_wyvill(form, c);
                            each(form, c, j0, len, [&](int64_t j, V d2) MD_LAMBDA_INLINE {
                                // (t2 compared as the kernel does: used only once, the compiler would
                                // fuse it into the polynomial's first subtraction, another rounding)
                                const V t2 = d2 * c.iR2;
                                simd::store(fq + j, t2 < one ? polynomial(wyvill, t2) : zero);
                            });
                        }
                    }
                }
                for (int q = 0; q < na; ++q) {  // (2)
                    const Coeffs& c = cf[act[q]];
                    if constexpr (!kNormals) {
                        if (!gather_all && !is_radial(form, c)) {
                            for (int64_t j = 0; j < j1 - j0; j += N) {
                                const V f = simd::load(fb[q] + j);
                                for (int a = 0; a < 3; ++a)
                                    if (c.row[a]) simd::store(S[a] + j, simd::load(S[a] + j) + f * c.o[a]);
                                simd::store(S[3] + j, simd::load(S[3] + j) + f);  // f >= 0
                            }
                            continue;
                        }
                    }
                    if (!reach_bits[q]) continue;
                    if (!is_radial(form, c)) {
                        gathered<-1>(form, rb, c, q, reach_bits[q], j0, S);
                    } else {
                        with_potential(*c.hp, [&](auto kPot) MD_LAMBDA_INLINE {
                            gathered<decltype(kPot)::value>(form, rb, c, q, reach_bits[q], j0, S);
                        });
                    }
                }
                // (3) for the sub-block before this one
                if (j0 > 0) move(rb, j0 - kSub, sums[(j0 / kSub - 1) & 1]);
            }
            move(rb, (n - 1) / kSub * kSub, sums[((n - 1) / kSub) & 1]);
        }
    }

    // The vectors of points from j on of the block at P (from s on, n of them; their normals at
    // NP) into O and NO, through the constraints act[0 .. na) or copied (cp); j ends past the last
    // whole vector. (The flags and pointers are parameters: held in registers across the loop's
    // vector stores.)
    template <class Form>
    MD_INLINE void vectors(Form form, int64_t& j, const A* P, A* O, const A* NP, A* NO, int64_t s, int64_t n,
                           const uint32_t* act, int na, bool pf, bool npf, bool cp, bool dfm, bool ntl) const {
        const double* W = ps.weights ? ps.weights + s : nullptr;
        V o[3], no[3];
        for (; j + N <= n; j += N) {
            const A* in = P + 3 * j;
            if (pf) prefetch_next(in);
            if (kNormals && npf) prefetch_next(NP + 3 * j);
            if (cp) {
                for (int v = 0; v < 3; ++v) o[v] = simd::load(in + v * N);
                if constexpr (kNormals)
                    for (int v = 0; v < 3; ++v) no[v] = simd::load(NP + 3 * j + v * N);
            } else {
                kernel(form, in, j, W ? W + j : nullptr, dfm, act, na, o, NP + 3 * j, no);
            }
            for (int v = 0; v < 3; ++v) {
                if (ntl) simd::stream(O + 3 * j + v * N, o[v]);
                else simd::store(O + 3 * j + v * N, o[v]);
                if constexpr (kNormals) simd::store(NO + 3 * j + v * N, no[v]);
            }
        }
    }

    // The n points of view v from s on, as A, interleaved, into `to`.
    static void gather(const PointsView<T>& v, int64_t s, int64_t n, A* to) {
        if (v.s0 == 3 && v.s1 == 1) {  // another type, C-contiguous: one conversion loop (vectorized)
            const T* from = v.data + 3 * s;
            for (int64_t i = 0; i < 3 * n; ++i) to[i] = A(from[i]);
            return;
        }
        for (int64_t j = 0; j < n; ++j)
            for (int a = 0; a < 3; ++a) to[3 * j + a] = A(v.data[(s + j) * v.s0 + a * v.s1]);
    }

    // The block of the n points from s on (non-temporal stores with nt).
    void block(int64_t s, int64_t n, bool nt) {
        const A* P = stage_in;
        const A* NP = nstage_in;
        A* O = stage_out;
        A* NO = nstage_out;
        if constexpr (same) {
            if (direct) P = pts.data + 3 * s;
            if (ndirect) NP = nv->data + 3 * s;
            O = ps.out + 3 * s;
            if constexpr (kNormals) NO = ps.normals_out + 3 * s;
        }
        if (!direct) gather(pts, s, n, stage_in);
        if (kNormals && !ndirect) gather(*nv, s, n, nstage_in);
        A lo[3], hi[3];
        simd::bounds_xyz(P, n, lo, hi);
        // NaN never wins a comparison: bounds holding a NaN cull nothing
        const bool valid = !std::isnan(double(lo[0] + lo[1] + lo[2] + hi[0] + hi[1] + hi[2]));
        const std::vector<Constraint>& cs = ev.constraints();
        uint32_t act[kBlockMax];
        int na = 0;
        for (size_t k = 0; k < K; ++k) {
            const AABB& box = cs[k].box;
            const bool misses =
                valid && (double(hi[0]) < box.lo.x || double(lo[0]) > box.hi.x || double(hi[1]) < box.lo.y ||
                          double(lo[1]) > box.hi.y || double(hi[2]) < box.lo.z || double(lo[2]) > box.hi.z);
            if (!misses) act[na++] = uint32_t(k);
        }
        // The radial pass where the boxes cover little of the block's: those of its radial
        // constraints, or (gather_all: every constraint at its in-reach points) those of all of them.
        bool radial = false, gather_all = false;
        if constexpr (kRadialPass) {
            double share = 0, share_r = 0;
            int nr = 0;
            for (int a = 0; a < na; ++a) {
                const AABB& box = cs[act[a]].box;
                double f = 1;
                for (int axis = 0; axis < 3; ++axis) {
                    const double l = double(lo[axis]), h = double(hi[axis]);
                    const double over = std::min(h, box.hi[axis]) - std::max(l, box.lo[axis]);
                    f *= h > l ? std::clamp(over / (h - l), 0.0, 1.0) : 1.0;
                }
                share += f;
                if (cf[act[a]].form & RADIAL) share_r += f, ++nr;
            }
            if (valid && na > 0) {
                gather_all = share < (kNormals ? kGatherShareNormals : kGatherShare) * na && (kNormals || na >= 4);
                radial = gather_all || (!kNormals && nr > 0 && share_r < kRadialShare * nr);
            }
        }
        if (!gather_all && kernel_cycles(na) > per_point_cycles) {  // cheaper point by point
            PointLoop<T>(ev, ps).template run<kNormals>(s, s + n, nullptr);
            return;
        }
        for (int a = 0; a < na && curves > 0; ++a) {
            const Coeffs& c = cf[act[a]];
            if (!c.curve) continue;
            A* buf = cvbuf + 3 * c.slot * kCurveChunk;
            if (s < chunk_lo[c.slot] || s + n > chunk_hi[c.slot]) {  // the next chunk, from this block on
                chunk_lo[c.slot] = s;
                chunk_hi[c.slot] = std::min(e, s + kCurveChunk);
                curve_chunk<T, A>(*c.curve, pts, s, chunk_hi[c.slot] - s, buf);
            }
            cv[c.slot] = buf + (s - chunk_lo[c.slot]);
        }

        // every point comes out as it went in (and its normal)
        const bool copy = na == 0 && deformed && !ps.weights;
        uint8_t all = 0xff;  // the form bits every constraint has
        for (int a = 0; a < na; ++a) all &= cf[act[a]].form;
        using Any = std::integral_constant<int, 0>;
        using PointRadial = std::integral_constant<int, POINT | RADIAL>;
        using PointWyvill = std::integral_constant<int, POINT | POLY_WYVILL>;
        using PointMurakami = std::integral_constant<int, POINT | POLY_MURAKAMI>;
        if (radial && all == (POINT | RADIAL))
            radial_block(PointRadial{}, P, O, NP, NO, s, n, act, na, gather_all, nt, direct, ndirect);
        else if (radial && all == (POINT | POLY_WYVILL))
            radial_block(PointWyvill{}, P, O, NP, NO, s, n, act, na, gather_all, nt, direct, ndirect);
        else if (radial) radial_block(Any{}, P, O, NP, NO, s, n, act, na, gather_all, nt, direct, ndirect);
        int64_t j = radial ? n : 0;  // the vector loop and the tail below: nothing left after the pass
        if (all == (POINT | POLY_WYVILL))
            vectors(PointWyvill{}, j, P, O, NP, NO, s, n, act, na, direct, ndirect, copy, deformed, nt);
        else if (all == (POINT | POLY_MURAKAMI))
            vectors(PointMurakami{}, j, P, O, NP, NO, s, n, act, na, direct, ndirect, copy, deformed, nt);
        else vectors(Any{}, j, P, O, NP, NO, s, n, act, na, direct, ndirect, copy, deformed, nt);
        if (j < n) {  // the last points of a range: through a padded copy
            alignas(64) A in[3 * N] = {}, ob[3 * N], nin[3 * N] = {}, nob[3 * N];
            double w[N] = {};
            V o[3], no[3];
            const size_t bytes = size_t(3 * (n - j)) * sizeof(A);
            std::memcpy(in, P + 3 * j, bytes);
            if constexpr (kNormals) std::memcpy(nin, NP + 3 * j, bytes);
            if (ps.weights) std::memcpy(w, ps.weights + s + j, size_t(n - j) * sizeof(double));
            kernel(Any{}, in, j, ps.weights ? w : nullptr, deformed, act, na, o, nin, no);
            for (int v = 0; v < 3; ++v) {
                simd::store(ob + v * N, o[v]);
                if constexpr (kNormals) simd::store(nob + v * N, no[v]);
            }
            std::memcpy(O + 3 * j, ob, bytes);
            if constexpr (kNormals) std::memcpy(NO + 3 * j, nob, bytes);
        }
        if constexpr (!same) {
            for (int64_t i = 0; i < 3 * n; ++i) ps.out[3 * s + i] = T(stage_out[i]);
            if constexpr (kNormals)
                for (int64_t i = 0; i < 3 * n; ++i) ps.normals_out[3 * s + i] = T(nstage_out[i]);
        }
    }

    // The points [b, e): the first block ends where the output's cache lines start (points of
    // whole lines after it).
    void run(int64_t b) {
        int64_t head = 0;
        if (stream) {
            const uintptr_t a = reinterpret_cast<uintptr_t>(ps.out + 3 * b);
            constexpr int64_t kLine = 64 / sizeof(A);  // 3 kLine points reach every line boundary
            while (head < kLine && (a + uintptr_t(3 * head) * sizeof(A)) % 64 != 0) ++head;
            if (head == kLine) stream = false, head = 0;  // not aligned to its own type
        }
        if (head > 0) block(b, std::min(head, e - b), false);
        for (int64_t s = b + head; s < e; s += kBlock) block(s, std::min(kBlock, e - s), stream);
        if (stream) simd::stream_fence();
    }
};

}  // namespace MD_TARGET
}  // namespace md
