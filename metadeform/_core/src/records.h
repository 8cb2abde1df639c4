// The deformer applied to a block of a file's fixed-size point records in place: the positions
// (and normals) are read from their fields, deformed by the Evaluator's pass, and written back in
// the fields' own type where they changed; every other byte of the records stays as it was. This
// is how a streamed file (binary PLY or PCD vertices, LAS/LAZ points) is deformed without copying
// its coordinates into (N, 3) arrays and back.
#pragma once
#include <cstdint>

#include "evaluate.h"

namespace md {

// The type of a record field: 'f' float32, 'd' float64 (both native byte order) or 'i' int32
// holding a quantized coordinate (world = int * scale + offset, as LAS stores X, Y, Z).
struct RecordLayout {
    uint8_t* data = nullptr;  // n records of `itemsize` bytes, writable
    int64_t n = 0, itemsize = 0;
    int64_t pos[3] = {0, 0, 0};  // byte offsets of x, y, z in a record
    char pos_type = 'd';
    double scale[3] = {1, 1, 1}, offset[3] = {0, 0, 0};  // 'i' only, world units per unit
    bool has_normals = false;                            // carried as J^-T n (paper eq. 3's Jacobian)
    int64_t nrm[3] = {0, 0, 0};
    char nrm_type = 'd';
};

// What the pass did; `bad` >= 0 is the first record whose new value does not fit its field
// (nothing after it is guaranteed written).
struct RecordResult {
    int64_t moved = 0;      // finite points whose position changed
    int64_t nonfinite = 0;  // points with a NaN or infinite coordinate (left as they are)
    int64_t bad = -1;
    int bad_axis = 0;
    bool bad_normal = false;
    double bad_value = 0;  // the value (world units) that does not fit
};

// Deforms the records in place. weights: null or n values in [0, 1] (see Pass). f32: float32
// arithmetic for float32 fields where the block kernel applies.
RecordResult deform_records(const Evaluator& ev, const RecordLayout& rl, const double* weights, int threads, bool f32);

}  // namespace md
