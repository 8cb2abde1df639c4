// One kernel object (kernels.h), compiled once per target with MD_TARGET naming it: the pass over
// the points of Evaluator::run, through the per-point loop (point_loop.h) or the block kernel
// (block_kernel.h), in parallel ranges (TBB).
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cstdint>
#include <type_traits>
#include <vector>

#include "block_kernel.h"
#include "evaluate.h"
#include "kernels.h"
#include "order.h"
#include "point_loop.h"
#include "simd.h"
#include "target.h"

#define MD_CAT2(a, b) a##b
#define MD_CAT(a, b) MD_CAT2(a, b)

namespace md {
inline namespace MD_TARGET {

namespace {

constexpr int64_t kGrain = 4096;           // points per parallel task
constexpr int64_t kStreamBytes = 8 << 20;  // outputs from this size on: non-temporal stores

// Runs fn(begin, end) over [0, n) in chunks of about `grain`, on `threads` TBB workers (0: all),
// serially for small n or threads == 1.
template <class Fn>
void parallel_ranges(int64_t n, int64_t grain, int threads, Fn&& fn) {
    if (n <= 0) return;
    if (threads == 1 || n < 2 * grain) {
        fn(int64_t(0), n);
        return;
    }
    auto run = [&] {
        tbb::parallel_for(tbb::blocked_range<int64_t>(0, n, grain),
                          [&](const tbb::blocked_range<int64_t>& r) { fn(r.begin(), r.end()); });
    };
    if (threads > 0) {
        tbb::task_arena arena(threads);
        arena.execute(run);
    } else {
        run();
    }
}

template <class T>
void run(const Evaluator& ev, const Pass<T>& pass, int threads) {
    const bool grad = pass.jac || pass.normals_out || pass.det;
    const bool blocks = ev.uses_block() && !grad && pass.out;
    const bool block_normals =
        ev.uses_block() && pass.normals_out && !pass.jac && !pass.det && pass.out && pass.deformed;
    if (ev.orders_points() && pass.pts.n >= int64_t(2 * GridShape::kOrderChunkMin)) {
        // Grid constraints: each chunk in an order bucketed by the finest grid's leaf nodes, so
        // that its accessor keeps finding the leaf in its cache (order.h).
        // (two chunks a worker at least: parallel_ranges runs fewer than two grains serially)
        const int64_t chunk = int64_t(GridShape::order_chunk(
            size_t(pass.pts.n), 2 * size_t(threads > 0 ? threads : tbb::this_task_arena::max_concurrency())));
        parallel_ranges(pass.pts.n, chunk, threads, [&](int64_t b, int64_t e) {
            std::vector<uint32_t> key, count;
            std::vector<Ordered<T>> order;
            const PointsView<T>& pts = pass.pts;
            const PointLoop<T> loop(ev, pass);
            for (int64_t s = b; s < e; s += chunk) {
                const int64_t t = std::min(e, s + chunk);
                order.resize(size_t(t - s));
                cell_order(
                    s, t, ev.order_key(), [&](int64_t i) { return pts.at(i); }, key, count,
                    [&](int64_t pos, int64_t i) {
                        const T* src = pts.data + i * pts.s0;
                        order[size_t(pos)] = {src[0], src[pts.s1], src[2 * pts.s1], i};
                    });
                if (grad) loop.template run<true>(s, t, order.data());
                else loop.template run<false>(s, t, order.data());
            }
        });
        return;
    }
    const bool stream = pass.pts.n * 3 * int64_t(sizeof(T)) >= kStreamBytes;
    parallel_ranges(pass.pts.n, kGrain, threads, [&](int64_t b, int64_t e) {
        if (block_normals) BlockKernel<T, double, true>(ev, pass, e, stream).run(b);
        else if (blocks && std::is_same_v<T, float> && pass.f32)
            BlockKernel<T, float, false>(ev, pass, e, stream).run(b);
        else if (blocks) BlockKernel<T, double, false>(ev, pass, e, stream).run(b);
        else if (grad) PointLoop<T>(ev, pass).template run<true>(b, e, nullptr);
        else PointLoop<T>(ev, pass).template run<false>(b, e, nullptr);
    });
}

#define MD_STR2(a) #a
#define MD_STR(a) MD_STR2(a)
const KernelTable kTable{MD_STR(MD_TARGET), simd::kBytes, &run<double>, &run<float>};

}  // namespace
}  // namespace MD_TARGET
}  // namespace md

extern "C" const md::KernelTable* MD_CAT(md_kernels_, MD_TARGET)() { return &md::kTable; }
