"""``metadeform edit``: a local editor in the browser, built on viser.

The scan or mesh is shown as a point cloud (at most ``max_points``, a uniform random sample beyond),
deformed live by the spec's constraints with the C++ core and colored by f (the fraction of the
offset each point moves; the points where det J <= 0 in their own color). Constraints are added
from the panel, selected from its list, moved with transform gizmos on their geometry and at the
tip of their offset arrow, and typed into labelled inputs checked by the validator of
``metadeform validate``; "Save spec" writes the output the command line named, atomically. In
landmark mode a click on the scan adds a landmark, its target typed or dragged, and the fit
(:func:`metadeform.fit.fit_landmarks`) is previewed live; "Save landmarks" writes a CSV beside the
spec.

One module per part: :mod:`~metadeform.edit.preview` (the sample and its deformation, colors),
:mod:`~metadeform.edit.state` (the spec, undo and redo, validation),
:mod:`~metadeform.edit.landmarks`, :mod:`~metadeform.edit.scene` (the viser scene),
:mod:`~metadeform.edit.panel` (the viser GUI), :mod:`~metadeform.edit.server` (the editor and its
server). viser (the ``edit`` extra) is imported when an editor starts.

>>> from metadeform.edit import Editor                             # doctest: +SKIP
>>> editor = Editor("scan.ply", spec="spec.json", port=8080)       # doctest: +SKIP
>>> editor.url                                                     # doctest: +SKIP
'http://127.0.0.1:8080'
"""

from __future__ import annotations

from .server import Editor, serve

__all__ = ["Editor", "serve"]
