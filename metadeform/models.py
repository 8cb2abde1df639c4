"""The models of the demo and the gallery: pymeshlab's sample cow and the Utah teapot.

The cow is ``pymeshlab/tests/sample_meshes/cow.obj`` of the installed pymeshlab (2904 vertices,
5804 triangles; y is up, the head points to +z, the cow's right side is -x); the teapot is
tessellated from Newell's Bezier patches (:mod:`metadeform.gallery.teapot`).
"""

from __future__ import annotations

import os

from .errors import FormatError, InputError, require

__all__ = ["MODELS", "cow_path", "model_path"]

#: The models the demo has (a spec's ``"model"`` must be one of them).
MODELS = ("cow", "teapot")


def cow_path() -> str:
    """Path of the cow mesh shipped with the installed pymeshlab.

    Returns
    -------
    str

    Raises
    ------
    MissingDependencyError
        If pymeshlab is not installed.
    FormatError
        If the installed pymeshlab has no ``tests/sample_meshes/cow.obj``.
    """
    pymeshlab = require(
        "pymeshlab", "the metadeform demo (it uses pymeshlab's sample cow)", "pip install 'metadeform[meshlab]'"
    )
    path = os.path.join(os.path.dirname(pymeshlab.__file__), "tests", "sample_meshes", "cow.obj")
    if not os.path.isfile(path):
        raise FormatError(
            f"{path}: no such file; this pymeshlab ({getattr(pymeshlab, '__version__', '?')}) "
            "does not ship the sample cow"
        )
    return path


def model_path(model: str, out_dir: str | os.PathLike = "out") -> str:
    """The mesh file of a model of :data:`MODELS` (the teapot is tessellated into ``out_dir``).

    Parameters
    ----------
    model : str
        One of :data:`MODELS`.
    out_dir : str or os.PathLike
        Where the teapot's OBJ is written (created if missing).

    Returns
    -------
    str

    Raises
    ------
    InputError
        For a model that is not one of :data:`MODELS`.
    """
    if model == "cow":
        return cow_path()
    if model == "teapot":
        from .gallery.teapot import write_teapot

        os.makedirs(os.fspath(out_dir), exist_ok=True)
        return write_teapot(os.path.join(os.fspath(out_dir), "teapot.obj"))
    raise InputError(f"model: the demo has no model {model!r}; one of {', '.join(MODELS)}")
