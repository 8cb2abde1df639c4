// The spatial index of spatial_index.h.
#include "spatial_index.h"

#include <algorithm>
#include <cmath>

namespace md {

namespace {
constexpr int64_t kMaxCells = 1 << 21;     // grid size cap
constexpr int64_t kGlobalCells = 1 << 12;  // a constraint covering more cells goes to the global list
}  // namespace

void SpatialIndex::clear() {
    cell_start.clear();
    cell_items.clear();
    global_items.clear();
    dims[0] = dims[1] = dims[2] = 0;
    ncell = 0;
    candidates = 0;
}

void SpatialIndex::build(const std::vector<Constraint>& cs) {
    clear();
    AABB all;
    std::vector<double> ext;
    for (auto& c : cs) {
        all.expand(c.box.lo);
        all.expand(c.box.hi);
        Vec3 e = c.box.hi - c.box.lo;
        ext.push_back(std::max(e.x, std::max(e.y, e.z)));
    }
    std::nth_element(ext.begin(), ext.begin() + ext.size() / 2, ext.end());
    double cell = std::max(ext[ext.size() / 2] / 2.0, 1e-300);  // half the typical influence box
    Vec3 span = all.hi - all.lo;
    auto cells_for = [&](double h) {
        double n = 1;
        for (int k = 0; k < 3; ++k) n *= std::floor(span[k] / h) + 1;
        return n;
    };
    while (cells_for(cell) > double(kMaxCells)) cell *= 1.25;
    lo = all.lo;
    inv_cell = 1.0 / cell;
    for (int k = 0; k < 3; ++k) dims[k] = int64_t(std::floor(span[k] * inv_cell)) + 1;
    ncell = dims[0] * dims[1] * dims[2];
    auto range = [&](const AABB& b, int64_t rlo[3], int64_t rhi[3]) {
        for (int k = 0; k < 3; ++k) {
            rlo[k] = std::clamp<int64_t>(int64_t(std::floor((b.lo[k] - lo[k]) * inv_cell)), 0, dims[k] - 1);
            rhi[k] = std::clamp<int64_t>(int64_t(std::floor((b.hi[k] - lo[k]) * inv_cell)), 0, dims[k] - 1);
        }
    };
    std::vector<uint32_t> count(ncell + 2, 0);  // and cell ncell, outside the grid: always empty
    std::vector<char> global(cs.size(), 0);
    for (int pass = 0; pass < 2; ++pass) {
        for (size_t i = 0; i < cs.size(); ++i) {
            int64_t rlo[3], rhi[3];
            range(cs[i].box, rlo, rhi);
            int64_t covered = (rhi[0] - rlo[0] + 1) * (rhi[1] - rlo[1] + 1) * (rhi[2] - rlo[2] + 1);
            if (pass == 0 && covered > kGlobalCells) {
                global[i] = 1;
                global_items.push_back(uint32_t(i));
            }
            if (global[i]) continue;
            for (int64_t z = rlo[2]; z <= rhi[2]; ++z)
                for (int64_t y = rlo[1]; y <= rhi[1]; ++y)
                    for (int64_t x = rlo[0]; x <= rhi[0]; ++x) {
                        int64_t cidx = (z * dims[1] + y) * dims[0] + x;
                        if (pass == 0) ++count[cidx + 1];
                        else cell_items[cell_start[cidx] + count[cidx]++] = uint32_t(i);
                    }
        }
        if (pass == 0) {
            for (int64_t c = 0; c <= ncell; ++c) count[c + 1] += count[c];
            cell_start.assign(count.begin(), count.end());
            cell_items.assign(cell_start.back(), 0);
            std::fill(count.begin(), count.end(), 0);
        }
    }
    candidates = double(cell_items.size()) / double(ncell) + double(global_items.size());
}

}  // namespace md
