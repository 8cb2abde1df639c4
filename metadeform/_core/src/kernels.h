// Run-time CPU dispatch of the passes over the points. The kernels (kernels.cpp: the per-point
// loop, the block kernel, the Bezier curves' lanes) are compiled once per target, each as an
// object of its own with its own copy of every function it uses (made local to it when linked:
// CMakeLists.txt), so that no instruction of a wider target runs unless that target was chosen:
// on x86-64 "baseline" (x86-64-v2: SSE4.2, POPCNT; what the rest of the module is compiled for),
// "avx2" (x86-64-v3: AVX2, FMA, BMI2) and "avx512" (x86-64-v4: AVX-512 F, BW, CD, DQ, VL);
// elsewhere "baseline" alone (the compiler's default, NEON on aarch64); a build for the building
// machine (METADEFORM_NATIVE) "native" alone. At import the widest target the CPU supports is
// chosen, or the one METADEFORM_SIMD names (a narrower one, for tests).
#pragma once
#include <string>
#include <vector>

namespace md {

template <class T>
struct Pass;
class Evaluator;

struct KernelTable {
    const char* name;
    int vector_bytes;  // of the block kernel's vectors (simd.h)
    void (*run_f64)(const Evaluator&, const Pass<double>&, int threads);
    void (*run_f32)(const Evaluator&, const Pass<float>&, int threads);
};

namespace dispatch {

struct Target {
    const char* name;
    const KernelTable* table;
    bool supported;  // this CPU runs it
};
// The targets built into the module, narrowest first.
const std::vector<Target>& targets();
// Chooses the kernels: the widest target the CPU supports, or the one named by `forced` (the
// value of METADEFORM_SIMD; null or empty: none). Throws std::invalid_argument (unknown name, or
// a target this CPU lacks: one line, naming the variable).
void select(const char* forced);
const KernelTable& active();
// Why the active target was chosen: "widest supported" or "METADEFORM_SIMD".
const char* reason();

}  // namespace dispatch
}  // namespace md

// Each kernel object's one global symbol: its table.
extern "C" {
const md::KernelTable* md_kernels_baseline();
const md::KernelTable* md_kernels_avx2();
const md::KernelTable* md_kernels_avx512();
const md::KernelTable* md_kernels_native();
}
