"""metadeform: constrained space deformation by generalized metaballs.

Every point P of space moves to ``P + sum_i dD_i f(r(P, C_i), R_i)`` (Jin and Peng, "General
Constrained Deformations Based on Generalized Metaballs"): C_i is a constraint (point, segment,
polyline, Bezier curve, polygon, triangle, sphere, box, capsule, or any mesh, point set
or level set baked into an OpenVDB grid), R_i its influence radius, dD_i
its offset, r the distance from P to C_i and f a potential that is 1 on the constraint and 0 from
R_i on. The same deformer serves point clouds, meshes, scans and volumes.

>>> import metadeform as md
>>> d = md.Deformer.from_spec(md.examples.path("fig3_cow_segment"))   # doctest: +SKIP
>>> moved = d(points)                                            # doctest: +SKIP

Importing metadeform loads numpy and the compiled core only; Open3D, pymeshlab and Dask are
imported by the modules that use them (``metadeform.open3d``, ``metadeform.meshlab``, ...).
"""

import sys as _sys

from . import _signals  # first: the command line's signal handlers

try:  # the compiled core first: it chooses the kernels' instruction set (METADEFORM_SIMD)
    from . import _core  # noqa: F401
except ImportError as _exc:
    # A target this CPU lacks (or an unknown one) named from the command line (python -m metadeform
    # or the metadeform script): one line on stderr and exit status 2, as every CLI error. Else the
    # ImportError, whose message is that line.
    if _signals.is_command_line() and str(_exc).startswith("METADEFORM_SIMD="):
        print(f"metadeform: {_exc}", file=_sys.stderr)
        raise SystemExit(2) from None
    raise

from . import examples  # noqa: F401  (md.examples.path(...))
from .constraints import (
    Bezier,
    Box,
    Capsule,
    Constraint,
    Mesh,
    Point,
    Points,
    Polygon,
    Polyline,
    Segment,
    Sphere,
    Triangle,
    Vdb,
)
from .deformer import CheckReport, Deformer, FoldWarning, as_deformer
from .errors import FormatError, InputError, MetadeformError, MissingDependencyError, ResourceError, SpecError
from .fit import fit_landmarks
from .mask import Mask
from .metrics import Metric
from .potentials import Potential
from .solve import solve_exact
from .spec import load_spec, parse_constraints, schema
from .transform import Transform

__version__ = "0.1.0"


def show_config() -> None:
    """Print how this metadeform runs: its version, the instruction set of the core's kernels (the
    widest the CPU supports, chosen at import; ``METADEFORM_SIMD=baseline|avx2|avx512`` forces a
    narrower one), the targets built in and those this CPU supports, and the Python and numpy
    versions."""
    import platform

    import numpy

    from . import _core

    s = _core.simd()
    print(f"metadeform {__version__}")
    print(_core.simd_line())
    runs = ", ".join(t for t, ok in s["targets"].items() if ok)
    print(f"  vector width: {s['vector_bytes']} bytes; this CPU runs: {runs}")
    print(f"python {platform.python_version()} ({platform.machine()}), numpy {numpy.__version__}")


__all__ = [
    "Deformer",
    "CheckReport",
    "FoldWarning",
    "as_deformer",
    "Constraint",
    "Point",
    "Segment",
    "Polyline",
    "Bezier",
    "Polygon",
    "Triangle",
    "Sphere",
    "Box",
    "Capsule",
    "Mesh",
    "Points",
    "Vdb",
    "Potential",
    "Metric",
    "Transform",
    "Mask",
    "solve_exact",
    "fit_landmarks",
    "load_spec",
    "parse_constraints",
    "schema",
    "MetadeformError",
    "SpecError",
    "InputError",
    "FormatError",
    "ResourceError",
    "MissingDependencyError",
    "show_config",
]
