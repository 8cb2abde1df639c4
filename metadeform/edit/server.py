"""The editor: a viser server on one input and one spec, and what its controls do.

:class:`Editor` ties the parts together: the sample and its :class:`~metadeform.edit.preview.Preview`,
the :class:`~metadeform.edit.state.EditorState`, the :class:`~metadeform.edit.scene.SceneView` and the
:class:`~metadeform.edit.panel.Panel`. Every change recomputes the preview with the C++ core and sends
only the new positions and colors (a background thread does it, the latest state first: a drag
that outruns the recomputation skips the states in between).

The server listens on 127.0.0.1 unless told otherwise; another host is a warning, since anyone who
reaches the port can edit and save. "Save spec" writes the output the command line named, and only
there.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import os
import threading
import time
import warnings
from typing import Any

import numpy as np

from ..errors import InputError, MetadeformError, MetadeformWarning, require
from .landmarks import LandmarkSet
from .panel import UP_CHOICES, Panel
from .preview import DEFAULT_MAX_POINTS, Frame, Preview, sample_file
from .scene import SceneView
from .state import EditorState, new_entry

__all__ = ["Editor", "serve", "LOCAL_HOSTS", "default_output"]

#: Hosts that only this machine reaches.
LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")

_UP = {
    "+x": (1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0),
    "+z": (0.0, 0.0, 1.0),
    "-x": (-1.0, 0.0, 0.0),
    "-y": (0.0, -1.0, 0.0),
    "-z": (0.0, 0.0, -1.0),
}


def default_output(input: str | os.PathLike, spec: str | os.PathLike | None) -> str:
    """Where "Save spec" writes without ``-o``: the spec itself, else ``INPUT-stem.spec.json``
    beside the input."""
    if spec is not None:
        return os.fspath(spec)
    stem = os.path.splitext(os.fspath(input))[0]
    return stem + ".spec.json"


def _read_landmarks(value: Any) -> tuple:
    """(names, sources, targets) of the editor's ``landmarks`` argument (see :class:`Editor`)."""
    from ..io.landmarks import load_landmarks, read_points

    paths = [value] if isinstance(value, (str, os.PathLike)) else list(value)
    if len(paths) == 2:
        pairs = load_landmarks(paths[0], paths[1])
        return pairs.names, pairs.source, pairs.target
    if len(paths) != 1:
        raise InputError(f"landmarks: expected one file or two (SOURCE TARGET), got {len(paths)}")
    path = os.fspath(paths[0])
    if path.lower().endswith(".pp"):  # picked points: the targets start where they are
        names, points = read_points(path)
        return names, points, points
    pairs = load_landmarks(path)
    return pairs.names, pairs.source, pairs.target


def landmarks_path(output: str) -> str:
    """Where "Save landmarks" writes: ``OUT-stem.landmarks.csv`` beside the spec."""
    return os.path.splitext(output)[0] + ".landmarks.csv"


class Editor:
    """A running editor.

    Parameters
    ----------
    input : path
        The scan or mesh (any format :mod:`metadeform.io` reads).
    spec : path, optional
        The spec to start from (``.json`` / ``.toml``); None: no constraints.
    output : path, optional
        What "Save spec" writes (default: :func:`default_output`).
    host : str
        The address listened on.
    port : int
        The port (0: any free one).
    max_points : int
        The most preview points (a uniform random sample of the file's points beyond).
    up : str
        The initial up direction, one of ``+z +y +x -z -y -x``.
    seed : int
        Seed of the preview's sample.
    landmarks : path or (path, path), optional
        Landmarks to start from, in the files ``metadeform fit`` reads: a ``.csv`` (or ``.json``) of
        pairs, a pair of point files (``.pp``, ``.csv`` of ``name,x,y,z``) paired by name, or one
        point file (MeshLab's PickPoints ``.pp``) whose targets start at the points.

    Raises
    ------
    MetadeformError
        The input or the spec cannot be read, or the spec is not valid.
    """

    def __init__(
        self,
        input: str | os.PathLike,
        spec: str | os.PathLike | None = None,
        output: str | os.PathLike | None = None,
        host: str = "127.0.0.1",
        port: int = 8080,
        max_points: int = DEFAULT_MAX_POINTS,
        up: str = "+z",
        seed: int = 0,
        landmarks: Any = None,
    ):
        viser = require("viser", "metadeform edit", "pip install 'metadeform[edit]'")
        if isinstance(max_points, bool) or int(max_points) < 1:
            raise InputError(f"max_points: must be >= 1, got {max_points!r}")
        if up not in _UP:
            raise InputError(f"up: expected one of {', '.join(UP_CHOICES)}, got {up!r}")
        self.input = os.fspath(input)
        self.output = os.fspath(output) if output is not None else default_output(input, spec)
        self.landmarks_output = landmarks_path(self.output)
        self.state = EditorState(spec)
        self.sample = sample_file(input, int(max_points), seed=seed)
        if len(self.sample.points) == 0:
            raise InputError(f"{self.input}: no finite points to show")
        self.preview = Preview(self.sample)
        self.sample = self.preview.sample  # in the preview's (Z) order
        self.landmarks = LandmarkSet()
        if landmarks is not None:
            self.landmarks.load(*_read_landmarks(landmarks))
        self.landmarking = False
        self.selected: int | None = 0 if len(self.state) else None
        self.selected_landmark: int | None = None
        self.picked: np.ndarray | None = None  # world position of the last click on the scan
        self.frame: Frame | None = None
        self.updates = 0  # previews sent
        self._typing: str | None = None
        self._lock = threading.RLock()
        self._dirty = threading.Condition()
        self._pending = False
        self._closed = False
        if host not in LOCAL_HOSTS:
            warnings.warn(
                f"edit: listening on {host}:{port}: anyone who can reach this port can edit the spec and save it "
                f"to {self.output}",
                MetadeformWarning,
                stacklevel=2,
            )
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints its own banner
            self.server = viser.ViserServer(host=host, port=int(port), verbose=False)
        self.host, self.port = host, int(self.server.get_port())
        self.scene = SceneView(self.server, self.preview, _UP[up])
        self.panel = Panel(
            self.server, self, f"{self.input}: {self.sample.describe()}", self.output, self.landmarks_output, up
        )
        self.server.scene.on_click()(self._on_click)
        self.update()
        self._worker = threading.Thread(target=self._run, name="metadeform-edit", daemon=True)
        self._worker.start()

    @property
    def url(self) -> str:
        """The page's address."""
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.port}"

    # -- recomputing -----------------------------------------------------------------------------
    def deformer(self) -> Any:
        """The deformer previewed: the fit in landmark mode (when there are landmarks), else the
        spec's."""
        if self.landmarking and len(self.landmarks):
            fit = self.landmarks.fit(self.state, self.diag())
            if fit is not None:
                return fit
        return self.state.built.deformer

    def diag(self) -> float:
        return self.scene.diag

    def update(self) -> Frame:
        """Recompute the preview now and send it (positions and colors), with the drawings, the
        gizmos and the panel; returns the frame sent."""
        with self._lock:
            built = self.state.built
            deformer = self.deformer()
            frame = self.preview.deform(deformer, check=False)
            self.scene.show(frame)  # the positions first; det J after (the fold color, the figures)
            min_det, folded, recolored = self.preview.check_folds(deformer)
            frame = dataclasses.replace(frame, min_det=min_det, folded=folded)
            if len(recolored):
                self.scene.show(dataclasses.replace(frame, blocks=recolored), positions=False)
            self.frame = frame
            self.updates += 1
            n = len(built.entries)
            if self.selected is not None and self.selected >= n:
                self.selected = n - 1 if n else None
            entry = built.entries[self.selected] if self.selected is not None else None
            self.scene.draw(built.entries, built.deformer.bounds(), self.selected)
            self.scene.gizmos(entry, self.selected, self._on_gizmo)
            self.panel.show_list(built.entries, self.selected)
            self.panel.show_fields(entry, self.selected, skip=self._typing)
            self.panel.show_status(frame, self.sample.describe(), built.warnings)
            self.panel.show_history(self.state.can_undo, self.state.can_redo)
            self._show_landmarks()
            return frame

    def changed(self) -> None:
        """Ask for a recomputation (done by the background thread, the latest state)."""
        with self._dirty:
            self._pending = True
            self._dirty.notify()

    def _run(self) -> None:
        while True:
            with self._dirty:
                while not self._pending and not self._closed:
                    self._dirty.wait()
                if self._closed:
                    return
                self._pending = False
            try:
                self.update()
            except Exception as exc:  # shown, never the end of the editor
                self.panel.show_message(f"internal error: {exc}")

    def wait_idle(self, timeout: float = 10.0) -> bool:
        """Wait until no recomputation is pending or running (tests)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._dirty:
                pending = self._pending
            if not pending and self._lock.acquire(timeout=0.05):
                self._lock.release()
                with self._dirty:
                    if not self._pending:
                        return True
            time.sleep(0.01)
        return False

    def close(self) -> None:
        """Stop the server."""
        with self._dirty:
            self._closed = True
            self._dirty.notify()
        with contextlib.redirect_stdout(io.StringIO()):
            self.server.stop()

    def serve_forever(self) -> None:
        """Block until stopped (Ctrl-C, SIGTERM or SIGHUP: the editor's normal end, after its saves;
        what was saved stays saved)."""
        from .. import _signals

        try:
            while True:
                time.sleep(1.0)
        except (_signals.Interrupted, KeyboardInterrupt):
            _signals.handled()
        finally:
            self.close()

    # -- the panel's actions ---------------------------------------------------------------------
    def _result(self, error: str | None, done: str = "") -> None:
        self.panel.show_message(error or done, error=error is not None)
        if error is None:
            self.changed()

    def add(self, kind: str, client: Any = None) -> None:
        """Add a constraint of ``kind`` where the scan was last clicked, else at the view centre."""
        if self.picked is not None:
            at = self.picked
        elif client is not None:
            at = self.scene.world(client.camera.look_at)
        else:
            at = 0.5 * (self.scene.lo + self.scene.hi)
        self.picked = None
        radius = 0.1 * self.diag()
        with self._lock:
            error = self.state.add(new_entry(kind, at, radius, self.scene.up))
            if error is None:
                self.selected = len(self.state) - 1
                self._typing = None
        self._result(error)

    def select(self, index: int | None) -> None:
        with self._lock:
            self.selected = index
            self._typing = None
            self.state.end_gesture()
        self.changed()

    def remove(self) -> None:
        with self._lock:
            if self.selected is None:
                return
            error = self.state.remove(self.selected)
        self._result(error)

    def field(self, key: str, text: str) -> None:
        """A field of the selected constraint typed into: parsed (JSON, else text), checked."""
        from .state import parse_value

        with self._lock:
            if self.selected is None:
                return
            self._typing = key
            error = self.state.set_field(self.selected, key, parse_value(text), tag=f"field:{self.selected}:{key}")
        self._result(error)

    def _on_gizmo(self, key: str, j: int | None, world: np.ndarray, phase: str) -> None:
        with self._lock:
            if self.selected is None:
                return
            i = self.selected
            entry = self.state.entry(i)
            self._typing = None
            if key == "offset":
                from ..viz import offset_anchor

                anchor = offset_anchor(entry)
                if anchor is None:
                    return
                value: Any = (world - anchor).tolist()
                field = "offset"
            else:
                value = world.tolist()
                field = key if j is None else f"{key}[{j}]"
            error = self.state.set_field(i, field, value, tag=f"gizmo:{i}:{field}")
            if phase == "end":
                self.state.end_gesture()
        self._result(error)
        if phase == "end":  # a refused position: the gizmo goes back to the constraint's
            self.changed()

    def undo(self) -> None:
        with self._lock:
            done = self.state.undo()
            self._typing = None
        self._result(None, "" if done else "nothing to undo")

    def redo(self) -> None:
        with self._lock:
            done = self.state.redo()
            self._typing = None
        self._result(None, "" if done else "nothing to redo")

    def save(self) -> str | None:
        """Write the spec to the output, checked, atomically; returns the path (None: refused,
        the message in the panel)."""
        try:
            with self._lock:
                path = self.state.save(self.output)
        except MetadeformError as exc:
            self.panel.show_message(str(exc))
            return None
        self.panel.show_message(f"saved {path} ({len(self.state)} constraints)", error=False)
        return path

    def set_up(self, up: str) -> None:
        if up in _UP:
            self.scene.set_up(_UP[up])
            self.scene.frame_clients()

    # -- clicks and landmarks --------------------------------------------------------------------
    def _on_click(self, event: Any) -> None:
        frame = self.frame
        if frame is None:
            return
        k = self.scene.pick(frame.positions, event.ray_origin, event.ray_direction)
        if k is None:
            return
        rest = np.asarray(self.sample.points[k], dtype=np.float64)
        if self.landmarking:
            with self._lock:
                shown = self.scene.world(frame.positions[k])
                self.selected_landmark = self.landmarks.add(rest, shown)
            self.changed()
            return
        self.picked = rest
        self.panel.show_message(
            f"picked point {int(self.sample.index[k])} at {_xyz(rest)}: Add places the next one there", error=False
        )

    def landmark_mode(self, on: bool) -> None:
        with self._lock:
            self.landmarking = bool(on)
        self.changed()

    def select_landmark(self, index: int | None) -> None:
        with self._lock:
            self.selected_landmark = index
        self.changed()

    def landmark_target(self, text: str) -> None:
        from .state import parse_value

        with self._lock:
            k = self.selected_landmark
            if k is None:
                return
            error = self.landmarks.set_target(k, parse_value(text))
        self._result(error)

    def remove_landmark(self) -> None:
        with self._lock:
            k = self.selected_landmark
            if k is None:
                return
            self.landmarks.remove(k)
            self.selected_landmark = None if not len(self.landmarks) else min(k, len(self.landmarks) - 1)
        self.changed()

    def save_landmarks(self) -> str | None:
        """Write the landmarks as CSV beside the spec; returns the path (None: refused)."""
        try:
            with self._lock:
                path = self.landmarks.save(self.landmarks_output)
        except MetadeformError as exc:
            self.panel.show_message(str(exc))
            return None
        self.panel.show_message(f"saved {path} ({len(self.landmarks)} landmarks)", error=False)
        return path

    def _show_landmarks(self) -> None:
        lm = self.landmarks
        k = self.selected_landmark
        self.scene.landmarks(lm.sources, lm.targets, k)
        self.scene.target_gizmo(k, lm.targets[k] if k is not None else None, self._on_target_gizmo)
        self.panel.show_landmarks(lm.names, lm.sources, lm.targets, k, lm.status)

    def _on_target_gizmo(self, world: np.ndarray, phase: str) -> None:
        with self._lock:
            k = self.selected_landmark
            if k is None:
                return
            error = self.landmarks.set_target(k, world.tolist())
        self._result(error)


def _xyz(p: np.ndarray) -> str:
    return "[" + ", ".join(repr(float(v)) for v in p) + "]"


def serve(
    input: str | os.PathLike,
    spec: str | os.PathLike | None = None,
    output: str | os.PathLike | None = None,
    host: str = "127.0.0.1",
    port: int = 8080,
    open_browser: bool = True,
    max_points: int = DEFAULT_MAX_POINTS,
    up: str = "+z",
    landmarks: Any = None,
) -> None:
    """Run the editor until interrupted (see :class:`Editor`); opens the page in the browser unless
    ``open_browser`` is False."""
    from .. import _signals

    editor = Editor(
        input, spec=spec, output=output, host=host, port=port, max_points=max_points, up=up, landmarks=landmarks
    )
    try:  # from here on, Ctrl-C or SIGTERM is the editor's normal end (what was saved stays saved)
        shown = editor.sample.describe()
        print(f"metadeform edit: {editor.url} ({shown}; Save spec writes {editor.output})", flush=True)
        if open_browser:
            import webbrowser

            webbrowser.open(editor.url)
        while True:
            time.sleep(1.0)
    except (_signals.Interrupted, KeyboardInterrupt):
        _signals.handled()
    finally:
        editor.close()
