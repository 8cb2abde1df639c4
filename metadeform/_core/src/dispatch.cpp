// The choice of kernels.h: the targets this build holds (MD_KERNELS_* from CMakeLists.txt), the
// CPU's support of each (CPUID through the compiler's __builtin_cpu_supports, which checks that the
// operating system saves the wider registers too) and METADEFORM_SIMD.
#include "kernels.h"

#include <stdexcept>
#include <string>

namespace md::dispatch {

namespace {

bool cpu_has(const char* target) {
    const std::string t = target;
    if (t == "baseline" || t == "native") return true;  // the module itself needs them
#if defined(__x86_64__) || defined(__i386__)
    __builtin_cpu_init();
    if (t == "avx2") return __builtin_cpu_supports("x86-64-v3");
    if (t == "avx512") return __builtin_cpu_supports("x86-64-v4");
#endif
    return false;
}

std::vector<Target> make_targets() {
    std::vector<Target> v;
    auto add = [&](const char* name, const KernelTable* t) { v.push_back({name, t, cpu_has(name)}); };
#if defined(MD_KERNELS_NATIVE)
    add("native", md_kernels_native());
#else
    add("baseline", md_kernels_baseline());
#if defined(MD_KERNELS_AVX2)
    add("avx2", md_kernels_avx2());
#endif
#if defined(MD_KERNELS_AVX512)
    add("avx512", md_kernels_avx512());
#endif
#endif
    return v;
}

const KernelTable* g_active = nullptr;
const char* g_reason = "";

std::string names(bool supported_only) {
    std::string s;
    for (const Target& t : targets())
        if (t.supported || !supported_only) s += std::string(s.empty() ? "" : ", ") + t.name;
    return s;
}

}  // namespace

const std::vector<Target>& targets() {
    static const std::vector<Target> v = make_targets();
    return v;
}

void select(const char* forced) {
    const std::vector<Target>& ts = targets();
    if (!forced || !*forced) {
        for (const Target& t : ts)
            if (t.supported) g_active = t.table;  // narrowest first: the last is the widest
        g_reason = "widest supported";
        return;
    }
    for (const Target& t : ts) {
        if (t.name != std::string(forced)) continue;
        if (!t.supported)
            throw std::invalid_argument("METADEFORM_SIMD=" + std::string(forced) +
                                        ": this CPU does not support it (it runs " + names(true) + ")");
        g_active = t.table;
        g_reason = "METADEFORM_SIMD";
        return;
    }
    throw std::invalid_argument("METADEFORM_SIMD=" + std::string(forced) + ": unknown target; this build has " +
                                names(false));
}

const KernelTable& active() {
    if (!g_active) select(nullptr);
    return *g_active;
}

const char* reason() { return g_reason; }

}  // namespace md::dispatch
