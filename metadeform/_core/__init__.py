"""Private C++ core of metadeform (compiled extension ``_ext``). Not a public API.

Importing it chooses the kernels' instruction set (the widest the CPU supports, or the one the
environment variable ``METADEFORM_SIMD`` names: ``baseline``, ``avx2`` or ``avx512``; a target the
CPU lacks fails the import with one line) and installs the error translation table: exceptions
thrown in C++ arrive as the classes of :mod:`metadeform.errors`.
"""

from .. import errors as _errors

try:
    from . import _ext
except ImportError as exc:  # pragma: no cover - a broken or missing build
    if str(exc).startswith("METADEFORM_SIMD="):  # the kernels' target refused: the message says why
        raise ImportError(str(exc)) from None
    raise ImportError(
        "metadeform's compiled core (metadeform._core._ext) is missing or broken; reinstall the "
        f"package (make test, or pip install .) ({exc})"
    ) from exc

_ext._set_error_types(  # type: ignore[attr-defined]  # private: not in the generated stub
    _errors.SpecError, _errors.InputError, _errors.FormatError, _errors.ResourceError
)

Evaluator = _ext.Evaluator
#: The OpenVDB tools (bake, sample, .vdb files, volume deformation).
vdb = _ext.vdb
#: The deformer on a file's point records in place (the streaming writers).
records = _ext.records


def simd() -> dict:
    """The kernels' instruction set: ``{"active": name, "reason": why, "vector_bytes": n,
    "targets": {name: supported by this CPU}}`` (the targets this build holds, narrowest first)."""
    return dict(_ext._simd())  # type: ignore[attr-defined]  # private: not in the generated stub


def simd_line() -> str:
    """One line on the kernels' instruction set, e.g. ``kernels: avx2 (the widest this CPU supports;
    built: baseline, avx2, avx512)``."""
    s = simd()
    why = "the widest this CPU supports" if s["reason"] != "METADEFORM_SIMD" else "forced by METADEFORM_SIMD"
    return f"kernels: {s['active']} ({why}; built: {', '.join(s['targets'])})"


__all__ = ["Evaluator", "records", "simd", "simd_line", "vdb"]
