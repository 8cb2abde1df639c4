"""Blender section of ``metadeform bench``: Blender's Hook and Warp modifiers (``bpy`` from PyPI)
against the deformer on the same float32 vertices, timed round robin.

A point constraint with the Bezier potential ``[1, 1, 0, 0]`` is Blender's SMOOTH falloff:
f(t) = (1 - t)^2 (1 + 2 t) = 3 u^2 - 2 u^3 with u = 1 - t, t = |P - C| / R (docs/paper.md 4.3;
Blender's ``hook_falloff`` and the Warp modifier use the same smoothstep of u). A Hook modifier
whose empty moved by dD, with that center and ``falloff_radius`` R, moves P by f dD, as the
constraint does; so does a Warp modifier from an empty at C to one at C + dD. Blender evaluates its
modifiers one after another (each on the positions the previous one left), metadeform sums every
constraint at the undeformed position: the two agree where no vertex is in the reach of two
constraints, which is how the bench places them (eight disjoint spheres, one per octant).

bpy pins its own numpy, so it lives in a folder of its own, never in metadeform's environment:
``make bpy`` (``pip install --target .bpy "bpy>=5,<6"``), or any folder named by the environment
variable ``METADEFORM_BPY``. Blender runs in a subprocess of the same Python with that folder on
``PYTHONPATH`` (``_blender_worker.py``); the depsgraph update and the read-back of the evaluated
positions are timed there as one call, round robin with the deformer here.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any, cast

import numpy as np

from ..errors import MissingDependencyError, ResourceError
from ._timing import SHORT_S, interleaved

__all__ = [
    "rows",
    "bpy_folder",
    "bpy_missing",
    "BlenderScene",
    "smooth_falloff_spec",
    "octant_hooks",
    "INSTALL",
]

#: The Bezier potential equal to Blender's SMOOTH falloff (3 u^2 - 2 u^3, u = 1 - t).
SMOOTH = [1.0, 1.0, 0.0, 0.0]
#: How to install bpy for this section (the Makefile target runs the pip command).
INSTALL = 'make bpy  (or: pip install --target .bpy "bpy>=5,<6"; or set METADEFORM_BPY to a folder holding bpy)'
_WORKER = Path(__file__).with_name("_blender_worker.py")


def bpy_folder() -> Path:
    """The folder that holds bpy: ``$METADEFORM_BPY``, else ``.bpy`` at the repository root."""
    env = os.environ.get("METADEFORM_BPY")
    return Path(env) if env else Path(__file__).resolve().parents[2] / ".bpy"


def _environment() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONHOME", "PYTHONSTARTUP")}
    env["PYTHONPATH"] = str(bpy_folder())  # before site-packages: bpy's numpy, not the venv's
    env["PYTHONNOUSERSITE"] = "1"
    return env


@functools.cache
def _probe(folder: str) -> str | None:
    if not Path(folder).is_dir():
        return f"no folder {folder}"
    code = "import bpy, sys; sys.stdout.write(bpy.app.version_string)"
    try:
        run = subprocess.run(
            [sys.executable, "-s", "-c", code], env=_environment(), capture_output=True, text=True, timeout=300
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"cannot start Python with {folder} on PYTHONPATH ({exc})"
    if run.returncode != 0:
        last = (run.stderr.strip().splitlines() or ["no message"])[-1]
        return f"'import bpy' fails with {folder} on PYTHONPATH ({last})"
    return None


def bpy_missing() -> str | None:
    """Why bpy cannot be used (a sentence), or None when it can."""
    return _probe(str(bpy_folder()))


def _require_bpy() -> None:
    reason = bpy_missing()
    if reason is not None:
        raise MissingDependencyError(
            f"metadeform bench (blender section) needs bpy: {reason}; install it with: {INSTALL}"
        )


def smooth_falloff_spec(centers: Any, offsets: Any, radii: Any) -> dict:
    """The metadeform spec of Hook (or Warp) modifiers with the SMOOTH falloff: one point
    constraint per modifier, with the Bezier potential ``[1, 1, 0, 0]``.

    Parameters
    ----------
    centers, offsets : (K, 3) array_like
        Hook centers and the moves of their empties, in world units.
    radii : (K,) array_like
        Falloff radii, in world units.

    Returns
    -------
    dict
        A spec for :meth:`metadeform.Deformer.from_spec`.
    """
    c, o = np.asarray(centers, dtype=np.float64), np.asarray(offsets, dtype=np.float64)
    r = np.asarray(radii, dtype=np.float64)
    return {
        "constraints": [
            {
                "kind": "point",
                "center": ci.tolist(),
                "radius": float(ri),
                "offset": oi.tolist(),
                "potential": {"bezier": SMOOTH},
            }
            for ci, oi, ri in zip(c, o, r)
        ]
    }


def octant_hooks(k: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``k`` (1 to 8) hooks for points in [-1, 1]^3 whose reaches no vertex shares: one at the
    origin (k = 1) or one per octant at (+-0.5, +-0.5, +-0.5), radius 0.35, moves of at most 0.05
    (a moved vertex stays out of every other reach: 0.35 + 0.05 < 1 - 0.35 - 0.05).

    Returns
    -------
    centers (K, 3), offsets (K, 3), radii (K,) : float64 ndarray
    """
    if k == 1:
        centers = np.zeros((1, 3))
        radii = np.array([0.5])
    elif 1 < k <= 8:
        centers = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])[:k]
        radii = np.full(k, 0.35)
    else:
        raise ValueError(f"k: expected 1 to 8 hooks, got {k}")
    offsets = rng.uniform(-0.05, 0.05, (k, 3)) / np.sqrt(3.0)
    return centers, offsets, radii


class BlenderScene:
    """A Blender process holding a mesh of ``points`` and one Hook (or Warp) modifier per row of
    ``centers, offsets, radii``, SMOOTH falloff (see ``_blender_worker.py``).

    Parameters
    ----------
    points : (N, 3) array_like
        Vertices, in world units (stored as float32, as Blender does).
    centers, offsets, radii : array_like
        See :func:`smooth_falloff_spec`.
    kind : {"hook", "warp"}
        The modifier.

    Raises
    ------
    MissingDependencyError
        If bpy is not installed (see :data:`INSTALL`).

    Examples
    --------
    >>> with BlenderScene(points, centers, offsets, radii) as scene:  # doctest: +SKIP
    ...     seconds = scene.run()
    ...     moved = scene.positions()
    """

    def __init__(self, points: Any, centers: Any, offsets: Any, radii: Any, kind: str = "hook"):
        _require_bpy()
        self._tmp = tempfile.TemporaryDirectory(prefix="metadeform-blender-")
        scene = os.path.join(self._tmp.name, "scene.npz")
        np.savez(
            scene,
            points=np.asarray(points, dtype=np.float32),
            centers=np.asarray(centers, dtype=np.float64),
            offsets=np.asarray(offsets, dtype=np.float64),
            radii=np.asarray(radii, dtype=np.float64),
            kind=np.array(kind),
        )
        self._log = open(os.path.join(self._tmp.name, "blender.log"), "w+")  # noqa: SIM115 (closed by close())
        self._proc = subprocess.Popen(
            [sys.executable, "-s", str(_WORKER), scene],
            env=_environment(),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._log,
            text=True,
            bufsize=1,
        )
        try:
            self._expect("ready")
        except BaseException:
            self.close()
            raise

    def _expect(self, word: str) -> str:
        out = cast(IO[str], self._proc.stdout)
        for line in out:
            if line.startswith("@md "):
                answer = line[4:].strip()
                if answer.split(" ", 1)[0] != word:
                    raise ResourceError(f"Blender answered {answer!r} where {word!r} was expected")
                return answer
        self._log.seek(0)
        tail = " ".join(self._log.read().strip().splitlines()[-3:])
        raise ResourceError(f"Blender stopped (exit status {self._proc.wait()}): {tail or 'no message'}")

    def _send(self, command: str, word: str) -> str:
        stdin = cast(IO[str], self._proc.stdin)
        stdin.write(command + "\n")
        stdin.flush()
        return self._expect(word)

    def run(self) -> float:
        """Evaluate the modifiers (depsgraph update) and read the positions back; its seconds."""
        return float(self._send("run", "ran").split()[1])

    def positions(self) -> np.ndarray:
        """(N, 3) float32 ndarray: the evaluated positions of the last :meth:`run`."""
        path = os.path.join(self._tmp.name, "positions.npy")
        self._send(f"save {path}", "saved")
        return np.load(path)

    def close(self) -> None:
        """End the Blender process and remove its files."""
        if self._proc.poll() is None:
            try:
                self._send("quit", "bye")
                self._proc.wait(timeout=60)
            except (OSError, ResourceError, subprocess.TimeoutExpired):
                self._proc.kill()
                self._proc.wait()
        for pipe in (self._proc.stdin, self._proc.stdout):
            if pipe is not None:
                pipe.close()
        self._log.close()
        self._tmp.cleanup()

    def __enter__(self) -> BlenderScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def rows(sizes: Sequence[int] | None = None, repeat: int = 5) -> list[dict]:
    """Blender's Hook and Warp modifiers (K = 8, SMOOTH falloff) against the deformer with the
    equal spec, on the same float32 vertices (default 1e6, uniform in [-1, 1]^3), round robin.

    Returns
    -------
    list of dict
        One row per method and size: ``case``, ``N``, ``K``, ``seconds`` (median), ``x metadeform``
        and ``x metadeform float32`` (seconds over the deformer's, with float64 and with float32
        arithmetic, Blender's own) and ``max_abs_diff`` (largest coordinate difference from the
        deformer's float64-arithmetic result, world units).

    Raises
    ------
    MissingDependencyError
        If bpy is not installed; the message says how to install it.
    """
    _require_bpy()
    from ..deformer import Deformer

    out: list[dict] = []
    for n in tuple(sizes) if sizes else (10**6,):
        rng = np.random.default_rng(8)
        pts = rng.uniform(-1.0, 1.0, (int(n), 3)).astype(np.float32)
        centers, offsets, radii = octant_hooks(8, rng)
        d = Deformer.from_spec(smooth_falloff_spec(centers, offsets, radii))
        d32 = Deformer(d.constraints, precision="float32")  # float32 arithmetic, as Blender's
        ref = d(pts)
        buf, buf32 = np.empty_like(pts), np.empty_like(pts)
        with (
            BlenderScene(pts, centers, offsets, radii, "hook") as hook,
            BlenderScene(pts, centers, offsets, radii, "warp") as warp,
        ):
            names = {
                "metadeform Deformer(points, out=)": lambda: d(pts, out=buf),
                'metadeform, precision="float32"': lambda: d32(pts, out=buf32),
                "Blender Hook modifiers (depsgraph update + read back)": hook.run,
                "Blender Warp modifiers (depsgraph update + read back)": warp.run,
            }
            t = interleaved(names, repeat, short_s=SHORT_S)
            results = [buf, buf32, hook.positions(), warp.positions()]
        own = t["metadeform Deformer(points, out=)"]
        own32 = t['metadeform, precision="float32"']
        for (name, seconds), got in zip(t.items(), results):
            out.append(
                {
                    "case": name,
                    "N": int(n),
                    "K": len(radii),
                    "seconds": seconds,
                    "x metadeform": seconds / own,
                    "x metadeform float32": seconds / own32,
                    "max_abs_diff": float(np.abs(got.astype(np.float64) - ref).max()),
                }
            )
    return out
