// The Evaluator's spatial index (evaluate.h): a uniform grid over the constraints' influence
// bounds, each cell the list of the constraints whose bounds meet it; a constraint covering too
// many cells goes to a global list instead (looked at for every point). Built once per change of
// the constraints, read by the per-point loop of every kernel target (kernels.cpp).
#pragma once
#include <cstdint>
#include <vector>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "constraint.h"
#include "vec.h"

namespace md {

struct SpatialIndex {
    Vec3 lo;              // the grid's corner
    double inv_cell = 0;  // 1 / cell side
    int64_t dims[3] = {0, 0, 0};
    int64_t ncell = 0;
    double candidates = 0;  // constraints per point through the index, on average over its cells
    // cell c's constraints: cell_items[cell_start[c] .. cell_start[c + 1]); cell ncell (outside
    // the grid) is empty
    std::vector<uint32_t> cell_start, cell_items, global_items;

    void clear();
    // The grid over the bounds of cs, of about half the typical bounds' extent per cell.
    void build(const std::vector<Constraint>& cs);

    // The grid cell of p; ncell where p lies outside (or has a NaN).
    MD_INLINE int64_t cell_of(Vec3 p) const {
        // In cell units from the grid's corner; NaN fails every comparison, so it is outside.
        // Without branches: a third of the points may lie outside, in no predictable order.
        const double fx = (p.x - lo.x) * inv_cell, fy = (p.y - lo.y) * inv_cell, fz = (p.z - lo.z) * inv_cell;
        const double nx = double(dims[0]), ny = double(dims[1]), nz = double(dims[2]);
        const int64_t inside = int64_t((fx >= 0) & (fy >= 0) & (fz >= 0) & (fx < nx) & (fy < ny) & (fz < nz));
        const double cx = clamp(fx, nx), cy = clamp(fy, ny), cz = clamp(fz, nz);
        const int64_t cell = (int64_t(cz) * dims[1] + int64_t(cy)) * dims[0] + int64_t(cx);
        const int64_t m = -inside;  // all ones inside
        return (cell & m) | (ncell & ~m);
    }

private:
    // f clamped into [0, n] (NaN to 0: the comparison fails), so that every conversion is defined
    MD_INLINE static double clamp(double f, double n) {
#if defined(__SSE2__)  // maxsd gives its second operand for NaN; no branch
        return _mm_cvtsd_f64(_mm_min_sd(_mm_max_sd(_mm_set_sd(f), _mm_setzero_pd()), _mm_set_sd(n)));
#else
        return f > 0 ? (f < n ? f : n) : 0.0;
#endif
    }
};

}  // namespace md
