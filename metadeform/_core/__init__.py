"""Private C++ core of metadeform (compiled extension ``_ext``). Not a public API.

Importing it installs the error translation table: exceptions thrown in C++ arrive as the classes
of :mod:`metadeform.errors`.
"""

from .. import errors as _errors

try:
    from . import _ext
except ImportError as exc:  # pragma: no cover - a broken or missing build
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

__all__ = ["Evaluator", "records", "vdb"]
