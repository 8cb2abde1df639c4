// Batch sampling of a GridShape (kinds/grid.h): many points in parallel, optionally in a spatially
// coherent order.
#include "grid.h"

#include "../order.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_sort.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cstdint>
#include <utility>
#include <vector>

namespace md {

void GridShape::sample_many(const double* pts, size_t n, double* r, double* grad, bool sorted) const {
    auto at = [&](size_t i) { return Vec3{pts[3 * i], pts[3 * i + 1], pts[3 * i + 2]}; };
    auto body = [&](size_t i, Vec3 p, Accessor& acc) {  // point i, at p
        Vec3 g;
        r[i] = distance(acc, p, grad ? &g : nullptr);
        if (grad) {
            grad[3 * i] = g.x;
            grad[3 * i + 1] = g.y;
            grad[3 * i + 2] = g.z;
        }
    };
    if (!sorted) {  // chunks of points bucketed by leaf node (order.h), not a global sort
        if (n < 2 * kOrderChunkMin) {
            Accessor& acc = local_accessor();
            for (size_t i = 0; i < n; ++i) body(i, at(i), acc);
            return;
        }
        const CellKey cells = order_key();
        struct Item {
            Vec3 p;
            int64_t i;
        };
        const size_t chunk = order_chunk(n, size_t(tbb::this_task_arena::max_concurrency()));
        tbb::parallel_for(tbb::blocked_range<size_t>(0, n, chunk), [&](const tbb::blocked_range<size_t>& rg) {
            Accessor& acc = local_accessor();
            std::vector<uint32_t> key, count;
            std::vector<Item> items;
            for (size_t s = rg.begin(); s < rg.end(); s += chunk) {
                const size_t e = std::min(rg.end(), s + chunk);
                // The points copied into the bucketed order as they are read (sequential reads;
                // the sampling then reads the copy in order, not the input through a permutation).
                items.resize(e - s);
                cell_order(int64_t(s), int64_t(e), cells, at, key, count,
                           [&](int64_t pos, int64_t i) { items[size_t(pos)] = {at(i), i}; });
                for (const Item& it : items) body(size_t(it.i), it.p, acc);
            }
        });
        return;
    }
    // Spatially coherent order: sort by the Morton code of the 8^3-voxel leaf cell of each point.
    std::vector<std::pair<uint64_t, uint32_t>> key(n);
    auto spread = [](uint64_t x) {  // 21 bits -> every third bit
        x &= 0x1fffff;
        x = (x | x << 32) & 0x1f00000000ffffULL;
        x = (x | x << 16) & 0x1f0000ff0000ffULL;
        x = (x | x << 8) & 0x100f00f00f00f00fULL;
        x = (x | x << 4) & 0x10c30c30c30c30c3ULL;
        x = (x | x << 2) & 0x1249249249249249ULL;
        return x;
    };
    const double s = inv_voxel_ / 8.0;
    tbb::parallel_for(tbb::blocked_range<size_t>(0, n, 4096), [&](const tbb::blocked_range<size_t>& rg) {
        for (size_t i = rg.begin(); i < rg.end(); ++i) {
            auto q = [&](int k) {
                double c = (pts[3 * i + k] - origin_[k]) * s + double(1 << 20);
                return uint64_t(std::min(std::max(c, 0.0), double((1 << 21) - 1)));
            };
            key[i] = {spread(q(0)) | spread(q(1)) << 1 | spread(q(2)) << 2, uint32_t(i)};
        }
    });
    tbb::parallel_sort(key.begin(), key.end());
    tbb::parallel_for(tbb::blocked_range<size_t>(0, n, 1024), [&](const tbb::blocked_range<size_t>& rg) {
        Accessor& acc = local_accessor();
        for (size_t j = rg.begin(); j < rg.end(); ++j) body(key[j].second, at(key[j].second), acc);
    });
}

}  // namespace md
