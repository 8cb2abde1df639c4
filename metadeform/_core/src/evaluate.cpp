// The Evaluator of evaluate.h: its constraints, their specialized forms (forms.h) and the choice of
// the spatial index (spatial_index.h); the passes themselves are the kernels' (kernels.h).
#include "evaluate.h"

#include <algorithm>
#include <stdexcept>
#include <type_traits>

#include "kernels.h"

namespace md {

void Evaluator::add_hot(const Constraint& c) {
    Hot h;
    HotSegment hs;
    uint8_t form = GENERIC;
    const double R = c.profile.R;
    h.R2 = R * R;
    h.inv_R2 = 1.0 / h.R2;
    h.offset = c.offset;
    if (c.metric.type == Metric::L2) {
        if (auto* k = std::get_if<PointKind>(&c.kind); k && !k->aniso) {
            form = POINT;
            h.a = k->c;
        } else if (auto* s = std::get_if<SegmentKind>(&c.kind)) {
            form = SEGMENT;
            h.a = s->a;
            hs.d = s->d;
            hs.inv_len2 = s->inv_len2;
        } else if (std::holds_alternative<BezierKind>(c.kind)) {
            form = CURVE;
        }
    }
    HotProfile hp;
    const Potential& potential = c.profile.potential;
    if (form != GENERIC && c.profile.RU == 0) {
        if (potential.type == Potential::WYVILL) form |= POLY_WYVILL;
        if (potential.type == Potential::MURAKAMI) form |= POLY_MURAKAMI;
    }
    if (form != GENERIC && !(form & (POLY_WYVILL | POLY_MURAKAMI)) &&
        (potential.type != Potential::BEZIER || potential.power_basis())) {
        form |= RADIAL;
        hp.R = c.profile.R;
        hp.RU = c.profile.RU;
        hp.iw = c.profile.inv_width;
        hp.pot = uint8_t(potential.type);
        for (size_t j = 0; j <= Potential::kPowerMax && potential.type == Potential::BEZIER; ++j) {
            hp.a[j] = potential.a[j];
            hp.da[j] = potential.da[j];
        }
        if (potential.type == Potential::BEZIER && hp.a[4] == 0 && hp.a[5] == 0 && hp.a[6] == 0 && hp.a[7] == 0 &&
            hp.a[8] == 0)
            hp.pot = pot::kCubic;  // degree <= 3 (four control values): Horner's scheme from a[3]
    }
    hot_prof_.push_back(hp);
    all_items_.push_back(uint32_t(hot_.size()));
    hot_.push_back(h);
    hot_seg_.push_back(hs);
    form_.push_back(form);
}

void Evaluator::add(Constraint c) {
    if (auto* b = std::get_if<BezierKind>(&c.kind)) b->cutoff = c.profile.R;  // culls beyond the radius
    add_hot(c);
    cs_.push_back(std::move(c));
    index_ready_ = false;
}

void Evaluator::build_index() const {
    index_ready_ = true;
    use_index_ = cs_.size() > kLinearScanMax;
    use_order_ = false;
    for (const auto& c : cs_)  // the finest grid's leaves
        if (auto* g = std::get_if<GridKind>(&c.kind); g && (!use_order_ || g->shape->voxel_size() < order_voxel_)) {
            use_order_ = true;
            order_voxel_ = g->shape->voxel_size();
            order_key_ = g->shape->order_key();
        }
    use_block_ = !cs_.empty() && cs_.size() <= kBlockMax && std::all_of(form_.begin(), form_.end(), [](uint8_t f) {
        return f & (POLY_WYVILL | POLY_MURAKAMI | RADIAL);
    }) && std::count_if(form_.begin(), form_.end(), [](uint8_t f) { return f & CURVE; }) <= kCurveMax;
    if (use_index_) index_.build(cs_);
    else index_.clear();
}

Evaluator::IndexStats Evaluator::index_stats() const {
    if (!index_ready_) build_index();
    IndexStats s;
    if (use_index_) s.cells = index_.dims[0] * index_.dims[1] * index_.dims[2];
    s.entries = int64_t(index_.cell_items.size());
    s.global = int64_t(index_.global_items.size());
    return s;
}

template <class T>
void Evaluator::run(const Pass<T>& pass, int threads) const {
    if (!index_ready_) throw std::logic_error("Evaluator::prepare() was not called");
    const KernelTable& k = dispatch::active();
    if constexpr (std::is_same_v<T, double>) k.run_f64(*this, pass, threads);
    else k.run_f32(*this, pass, threads);
}

template void Evaluator::run<double>(const Pass<double>&, int) const;
template void Evaluator::run<float>(const Pass<float>&, int) const;

}  // namespace md
