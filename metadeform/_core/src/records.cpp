// deform_records of records.h: the records in blocks (one per parallel task), each gathered into
// (n, 3) arrays of the pass's type, deformed by one serial Evaluator pass, and scattered back where
// the bits changed.
#include "records.h"

#include <tbb/blocked_range.h>
#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <mutex>
#include <vector>

namespace md {

namespace {

constexpr int64_t kRecordBlock = 1 << 14;   // records per task (its arrays stay in the core's cache)
constexpr int64_t kOrderedBlock = 1 << 17;  // with grid constraints: what the pass buckets by leaf

template <class F>
F load(const uint8_t* p) {
    F v;
    std::memcpy(&v, p, sizeof(F));
    return v;
}
template <class F>
void put(uint8_t* p, F v) {
    std::memcpy(p, &v, sizeof(F));
}

// T: the pass's type (float for float32 fields, double otherwise).
template <class T>
T read_field(const uint8_t* p, char type, double scale, double offset) {
    switch (type) {
        case 'f': return T(load<float>(p));
        case 'i': {
            // as numpy computes it (no fused multiply-add: this file is built with -ffp-contract=off)
            const double s = double(load<int32_t>(p)) * scale;
            return T(s + offset);
        }
        default: return T(load<double>(p));
    }
}

// Writes the new value v of a finite point into a field of `type`; false (nothing written) when
// it does not fit.
template <class T>
bool write_field(uint8_t* p, char type, double scale, double offset, T v, bool finite = true) {
    switch (type) {
        case 'f': {  // the value was finite: so must its new value be
            const float f = float(v);
            if (finite && !std::isfinite(f)) return false;
            put(p, f);
            return true;
        }
        case 'i': {
            const double q = std::nearbyint((double(v) - offset) / scale);
            if (!(q >= double(std::numeric_limits<int32_t>::min()) && q <= double(std::numeric_limits<int32_t>::max())))
                return false;
            put(p, int32_t(q));
            return true;
        }
        default:
            if (finite && !std::isfinite(double(v))) return false;
            put(p, double(v));
            return true;
    }
}

// Whether the three values at a and b have the same bits (integer compares: memcmp was a call
// per record).
template <class T>
bool same_bits(const T* a, const T* b) {
    using U = std::conditional_t<sizeof(T) == 8, uint64_t, uint32_t>;
    U x[3], y[3];
    std::memcpy(x, a, sizeof x);
    std::memcpy(y, b, sizeof y);
    return ((x[0] ^ y[0]) | (x[1] ^ y[1]) | (x[2] ^ y[2])) == 0;
}

// The positions (fields of kType at rl.pos, scaled and shifted) of records [b, b + n) into P and,
// unless kNType is 0, their normals (fields of kNType at rl.nrm) into N: 3 n values each, in one
// loop over the records, the types fixed at compile time (a switch per value kept the loop from
// vectorizing; one loop over the records is 1.15x faster than one per field on 27-byte records).
template <class T, char kType, char kNType>
void gather(const RecordLayout& rl, int64_t b, int64_t n, T* P, T* N) {
    const int64_t is = rl.itemsize;
    const uint8_t* base = rl.data + b * is;
    for (int64_t i = 0; i < n; ++i) {
        const uint8_t* r = base + i * is;
        for (int a = 0; a < 3; ++a) P[3 * i + a] = read_field<T>(r + rl.pos[a], kType, rl.scale[a], rl.offset[a]);
        if constexpr (kNType != 0)
            for (int a = 0; a < 3; ++a) N[3 * i + a] = read_field<T>(r + rl.nrm[a], kNType, 1.0, 0.0);
    }
}

template <class T, char kType>
void gather(const RecordLayout& rl, int64_t b, int64_t n, T* P, T* N) {
    if (!rl.has_normals) gather<T, kType, 0>(rl, b, n, P, N);
    else if (rl.nrm_type == 'f') gather<T, kType, 'f'>(rl, b, n, P, N);
    else gather<T, kType, 'd'>(rl, b, n, P, N);
}

template <class T>
void gather(const RecordLayout& rl, int64_t b, int64_t n, T* P, T* N) {
    switch (rl.pos_type) {
        case 'f': return gather<T, 'f'>(rl, b, n, P, N);
        case 'i': return gather<T, 'i'>(rl, b, n, P, N);
        default: return gather<T, 'd'>(rl, b, n, P, N);
    }
}

// A task's arrays, kept by its thread from block to block (grown, never zeroed).
template <class T>
struct Scratch {
    std::vector<T> P, O, N;  // points, moved points, normals (carried in place)
    void fit(int64_t n, bool normals) {
        const size_t m = size_t(3 * n);
        if (P.size() < m) {
            P.resize(m);
            O.resize(m);
        }
        if (normals && N.size() < m) N.resize(m);
    }
};

template <class T>
RecordResult run(const Evaluator& ev, const RecordLayout& rl, const double* weights, int threads, bool f32) {
    RecordResult total;
    std::mutex mu;
    tbb::enumerable_thread_specific<Scratch<T>> scratch;
    auto body = [&](const tbb::blocked_range<int64_t>& r) {
        const int64_t b = r.begin(), n = r.end() - r.begin();
        Scratch<T>& sc = scratch.local();
        sc.fit(n, rl.has_normals);
        std::vector<T>&P = sc.P, &O = sc.O, &N = sc.N;
        const int64_t is = rl.itemsize;
        gather<T>(rl, b, n, P.data(), N.data());
        Pass<T> pass{PointsView<T>{P.data(), n, 3, 1}};
        pass.out = O.data();
        pass.weights = weights ? weights + b : nullptr;
        pass.f32 = f32;
        PointsView<T> nv{nullptr, n, 3, 1};
        if (rl.has_normals) {
            nv.data = N.data();
            pass.normals = &nv;
            pass.normals_out = N.data();  // in place: the old values are in the records
        }
        ev.run(pass, 1);
        RecordResult res;
        for (int64_t i = 0; i < n && res.bad < 0; ++i) {
            uint8_t* rec = rl.data + (b + i) * is;
            const T* p = &P[3 * i];
            const T* o = &O[3 * i];
            if (!(std::isfinite(double(p[0])) && std::isfinite(double(p[1])) && std::isfinite(double(p[2])))) {
                ++res.nonfinite;
                continue;  // passed through the pass unchanged
            }
            if (!same_bits(p, o)) {
                // moved: float fields count a change of the stored value (a displacement below
                // half a float32 step is none), int32 ones a change of the world position
                if (rl.pos_type == 'f') {
                    bool changed = false;
                    for (int a = 0; a < 3; ++a) {
                        const float f = float(o[a]);
                        changed |= std::memcmp(&f, rec + rl.pos[a], sizeof(float)) != 0;
                    }
                    res.moved += changed;
                } else {
                    ++res.moved;
                }
                for (int a = 0; a < 3; ++a)  // an unchanged axis keeps its stored value (no re-quantization)
                    if (std::memcmp(&p[a], &o[a], sizeof(T)) != 0 &&
                        !write_field<T>(rec + rl.pos[a], rl.pos_type, rl.scale[a], rl.offset[a], o[a])) {
                        res.bad = b + i;
                        res.bad_axis = a;
                        res.bad_value = double(o[a]);
                        break;
                    }
            }
            if (rl.has_normals && res.bad < 0) {
                T old[3];
                for (int a = 0; a < 3; ++a) old[a] = read_field<T>(rec + rl.nrm[a], rl.nrm_type, 1.0, 0.0);
                const T* nn = &N[3 * i];
                if (!same_bits(old, nn))
                    for (int a = 0; a < 3; ++a)
                        if (std::memcmp(&old[a], &nn[a], sizeof(T)) != 0 &&
                            !write_field<T>(rec + rl.nrm[a], rl.nrm_type, 1.0, 0.0, nn[a],
                                            std::isfinite(double(old[a])))) {
                            res.bad = b + i;
                            res.bad_axis = a;
                            res.bad_normal = true;
                            res.bad_value = double(nn[a]);
                            break;
                        }
            }
        }
        std::lock_guard<std::mutex> lock(mu);
        total.moved += res.moved;
        total.nonfinite += res.nonfinite;
        if (res.bad >= 0 && (total.bad < 0 || res.bad < total.bad)) {
            total.bad = res.bad;
            total.bad_axis = res.bad_axis;
            total.bad_normal = res.bad_normal;
            total.bad_value = res.bad_value;
        }
    };
    const int64_t block = ev.orders_points() ? kOrderedBlock : kRecordBlock;
    const tbb::blocked_range<int64_t> all(0, rl.n, block);
    if (threads == 1 || rl.n <= block) {
        for (int64_t s = 0; s < rl.n; s += block) body(tbb::blocked_range<int64_t>(s, std::min(rl.n, s + block)));
    } else if (threads > 0) {
        tbb::task_arena arena(threads);
        arena.execute([&] { tbb::parallel_for(all, body, tbb::simple_partitioner()); });
    } else {
        tbb::parallel_for(all, body, tbb::simple_partitioner());
    }
    return total;
}

}  // namespace

RecordResult deform_records(const Evaluator& ev, const RecordLayout& rl, const double* weights, int threads, bool f32) {
    ev.prepare();
    if (rl.n <= 0) return {};
    // float32 fields are read as float64 (the same bits out as a float32 pass with float64
    // arithmetic, and an overflow keeps its value for the message), unless float32 arithmetic is
    // asked for
    const bool single = f32 && rl.pos_type == 'f' && (!rl.has_normals || rl.nrm_type == 'f');
    return single ? run<float>(ev, rl, weights, threads, true) : run<double>(ev, rl, weights, threads, false);
}

}  // namespace md
