"""MeshLab adapter (thin shim).

The adapter itself lives in the separate, GPL-3.0-or-later distribution ``metadeform-meshlab``
(``plugins/meshlab`` in the source tree) because it uses pymeshlab; the metadeform core stays MIT.
This module re-exports its API when it is installed::

    pip install ./plugins/meshlab

and raises :class:`~metadeform.errors.MissingDependencyError` on import otherwise. The
``.mlx`` filter-script writer needs neither: see :mod:`metadeform.mlx`.
"""

from .errors import require

_impl = require("metadeform_meshlab", "metadeform.meshlab", "pip install ./plugins/meshlab")

deform_meshset = _impl.deform_meshset
bench_rows = _impl.bench_rows

__all__ = ["deform_meshset", "bench_rows"]
