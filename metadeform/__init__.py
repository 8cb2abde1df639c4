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

from . import _signals, examples  # noqa: F401  (_signals first: the command line's signal handlers; md.examples)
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
]
