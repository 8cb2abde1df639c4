"""Exceptions raised by metadeform.

Every error message names what was wrong and where: the argument (``points: expected shape (N, 3),
got (5, 2)``) or the spec path (``constraints[2].radius: must be > 0, got -1``). Errors raised in
the C++ core reach Python through the one translation table in ``metadeform._core`` and arrive as
the classes below.
"""

__all__ = [
    "MetadeformError",
    "SpecError",
    "InputError",
    "FormatError",
    "ResourceError",
    "MissingDependencyError",
    "MetadeformWarning",
]


class MetadeformError(Exception):
    """Base class of every error metadeform raises on purpose."""


class SpecError(MetadeformError, ValueError):
    """A deformation spec (dict, JSON or TOML file) or a constraint's arguments are invalid."""


class InputError(MetadeformError, ValueError):
    """An input array or argument has the wrong shape, type or value."""


class FormatError(MetadeformError, ValueError):
    """A file is missing, unreadable, corrupt or of an unsupported format."""


class ResourceError(MetadeformError, MemoryError):
    """An operation would exceed a configured resource limit (memory, grid size)."""


class MissingDependencyError(MetadeformError, ImportError):
    """An optional dependency is needed for this operation and is not installed."""


class MetadeformWarning(UserWarning):
    """Something the user should know and that is not an error: a dropped attribute, a fold risk,
    columns that look like normals. The command line prints it as one line,
    ``metadeform: warning: ...``."""


def one_line(exc: BaseException) -> str:
    """An exception's message on one line (its whitespace runs, newlines included, made one
    space), or its type's name when it has none: what metadeform puts after a file's name."""
    return " ".join(str(exc).split()) or type(exc).__name__


def require(module: str, feature: str, install: str):
    """Import an optional dependency, or raise :class:`MissingDependencyError`.

    Parameters
    ----------
    module : str
        Module to import, e.g. ``"open3d"``.
    feature : str
        What needs it, for the message, e.g. ``"metadeform.open3d"``.
    install : str
        What to install: the extra that brings the module, e.g. ``"pip install 'metadeform[open3d]'"``
        (pyproject.toml's optional dependencies; tests/test_imports.py checks that it does).
    """
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError(
            f"{feature} needs the optional dependency '{module}', which is not installed "
            f"({exc}); install it with: {install}"
        ) from None
