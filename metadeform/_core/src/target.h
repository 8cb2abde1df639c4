// The target a kernel object is compiled for (kernels.h): MD_TARGET names it (baseline, avx2,
// avx512 or native) and is the inline namespace of everything the object defines, so that the
// copies built for each target never share a name.
#pragma once
#if !defined(MD_TARGET)
#error "kernel code: compiled only as one of the kernel objects, with MD_TARGET set (CMakeLists.txt)"
#endif
