"""The editor's 3-D scene (viser): the preview point cloud, each constraint drawn from the numpy
pieces of :mod:`metadeform.viz` (the constraint, its region of influence as a wireframe, its offset
as an arrow), the transform gizmos of the selected constraint (one on each geometry handle, one at
the tip of its offset arrow) and the landmarks.

The scene is in coordinates relative to :attr:`SceneView.origin` (the preview's), so that float32
on the wire keeps the precision of far-from-zero scan coordinates; every method takes and gives
world coordinates.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import numpy as np

from ..constraints import KINDS
from ..viz import (
    ANALYTIC_KINDS,
    COLORS,
    constraint_wire,
    influence_radius,
    influence_wire,
    offset_anchor,
)
from .preview import Frame, Preview

__all__ = ["SceneView", "handles_of", "view_pose", "LANDMARK_COLOR", "TARGET_COLOR"]

#: Landmark (source) and target colors, RGB 0-255.
LANDMARK_COLOR = (255, 140, 0)
TARGET_COLOR = (20, 120, 255)
_SELECTED = (255, 200, 0)


def _rgb(name: str) -> tuple[int, int, int]:
    r, g, b = (int(round(255 * v)) for v in COLORS[name])
    return r, g, b


def handles_of(entry: dict) -> list[tuple[str, int | None]]:
    """The geometry handles of a constraint spec dict: ``(key, None)`` for a 3-vector position
    (a centre, an end point), ``(key, j)`` for row j of a list of points (vertices, control
    points); none for the kinds without positions (mesh, points, vdb)."""
    cls = KINDS.get(entry["kind"])
    out: list[tuple[str, int | None]] = []
    for key in cls.positions if cls is not None else ():
        value = entry.get(key)
        if value is None:
            continue
        if np.ndim(value) == 1:
            out.append((key, None))
        else:
            out.extend((key, j) for j in range(len(value)))
    return out


def handle_position(entry: dict, key: str, j: int | None) -> np.ndarray:
    """Where handle ``(key, j)`` of a constraint is, world units."""
    value = entry[key] if j is None else entry[key][j]
    return np.asarray(value, dtype=np.float64)


def view_pose(lo: np.ndarray, hi: np.ndarray, up: np.ndarray, fov: float = np.pi / 3) -> tuple[np.ndarray, np.ndarray]:
    """A camera that frames the box ``[lo, hi]``: ``(position, look_at)``, world units, looking at
    the box's centre from the front, a little above, far enough for its bounding sphere to fit
    ``fov`` (radians)."""
    center = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-9)
    u = up / np.linalg.norm(up)
    helper = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(u, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    direction = 0.45 * e1 - 1.0 * e2 + 0.6 * u
    direction /= np.linalg.norm(direction)
    distance = 1.05 * radius / np.sin(0.5 * fov)
    return center + distance * direction, center


def _segments(points: np.ndarray, lines: np.ndarray, origin: np.ndarray) -> np.ndarray:
    return (np.asarray(points, np.float64)[np.asarray(lines)] - origin).astype(np.float32)


def _box_lines(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    signs = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    corners = lo + signs * (hi - lo)
    lines = np.array([[i, j] for i in range(8) for j in range(i + 1, 8) if np.abs(signs[i] - signs[j]).sum() == 1])
    return corners, lines


class SceneView:
    """The viser scene of one editor.

    Parameters
    ----------
    server : viser.ViserServer
    preview : Preview
        The points (their origin is the scene's).
    up : (3,) array_like
        The scene's up direction.
    """

    def __init__(self, server: Any, preview: Preview, up: Any = (0.0, 0.0, 1.0)):
        self.server = server
        self.origin = preview.origin
        pts = preview.sample.points
        self.lo = pts.min(axis=0) if len(pts) else np.zeros(3)
        self.hi = pts.max(axis=0) if len(pts) else np.ones(3)
        self.diag = max(float(np.linalg.norm(self.hi - self.lo)), 1e-9)
        n = max(len(pts), 1)
        self.point_size = float(np.clip(0.8 * self.diag / np.sqrt(n), 1e-4 * self.diag, 0.01 * self.diag))
        self.set_up(up)
        self.preview = preview
        self.clouds = [
            server.scene.add_point_cloud(
                f"/scan/{b}",
                points=preview.rest_positions[preview.block(b)],
                colors=np.broadcast_to(
                    np.asarray((178, 178, 178), np.uint8), preview.rest_positions[preview.block(b)].shape
                ),
                point_size=self.point_size,
                point_shape="circle",
                precision="float32",
            )
            for b in range(preview.n_blocks)
        ]
        self._gizmos: dict[tuple[str, int | None], Any] = {}
        self._gizmo_sig: tuple | None = None
        self._drawn = 0
        self._drawn_geometry: dict[int, str] = {}  # what each constraint's drawing was made from
        self._drawn_arrow: dict[int, str] = {}
        self._marks = 0
        self.dragging: tuple[str, int | None] | None = None
        self._target_gizmo: Any = None
        self._target_index: int | None = None
        self._target_dragging = False

    # -- coordinates -----------------------------------------------------------------------------
    def local(self, world: Any) -> np.ndarray:
        return np.asarray(world, dtype=np.float64) - self.origin

    def world(self, local: Any) -> np.ndarray:
        return np.asarray(local, dtype=np.float64) + self.origin

    def set_up(self, up: Any) -> None:
        """Set the up direction and the camera that frames the scan from it (for new pages and the
        view's reset)."""
        self.up = np.asarray(up, dtype=np.float64)
        self.server.scene.set_up_direction(tuple(self.up))
        position, look_at = view_pose(self.lo, self.hi, self.up)
        cam = self.server.initial_camera
        cam.up = tuple(self.up)
        cam.look_at = tuple(self.local(look_at))
        cam.position = tuple(self.local(position))
        cam.near = 1e-3 * self.diag
        cam.far = 100.0 * self.diag

    def frame_clients(self) -> None:
        """Point every connected page's camera at the scan."""
        position, look_at = view_pose(self.lo, self.hi, self.up)
        for client in self.server.get_clients().values():
            with client.atomic():
                client.camera.up_direction = tuple(self.up)
                client.camera.look_at = tuple(self.local(look_at))
                client.camera.position = tuple(self.local(position))

    # -- the preview -----------------------------------------------------------------------------
    def show(self, frame: Frame, positions: bool = True) -> None:
        """Send a deformed preview: the new positions (unless ``positions`` is False) and colors of
        the blocks that changed, at once (not at the end of viser's message window)."""
        with self.server.atomic():
            for b in frame.blocks:
                sl = self.preview.block(int(b))
                cloud = self.clouds[int(b)]
                if positions:
                    cloud.points = frame.positions[sl]
                cloud.colors = frame.colors[sl]
        self.server.flush()

    def shown(self) -> np.ndarray:
        """The positions the page holds (the last ones sent), scene coordinates, ``(n, 3) float32``."""
        return np.concatenate([np.asarray(c.points) for c in self.clouds]) if self.clouds else np.zeros((0, 3))

    def pick(self, positions: np.ndarray, ray_origin: Any, ray_direction: Any) -> int | None:
        """The index of the preview point a click ray hits (the nearest along the ray of those
        within a few point sizes of it, else the one closest to it in angle), or None.

        Parameters
        ----------
        positions : (n, 3) float32 ndarray
            The points as shown (scene coordinates).
        ray_origin, ray_direction : (3,) array_like
            The click's ray, scene coordinates.
        """
        if len(positions) == 0:
            return None
        o = np.asarray(ray_origin, np.float32)
        d = np.asarray(ray_direction, np.float32)
        d = d / np.linalg.norm(d)
        rel = positions - o
        t = rel @ d
        perp2 = np.einsum("ij,ij->i", rel, rel) - t * t
        front = t > 0
        if not front.any():
            return None
        tol = 0.75 * self.point_size  # a click on the disk drawn for a point
        near = front & (perp2 <= tol * tol)
        if near.any():
            cand = np.flatnonzero(near)
            return int(cand[np.argmin(t[cand])])
        cand = np.flatnonzero(front)
        return int(cand[np.argmin(perp2[cand] / (t[cand] * t[cand]))])

    # -- constraints -----------------------------------------------------------------------------
    def draw(self, entries: list[dict], bounds: np.ndarray, selected: int | None) -> None:
        """Draw every constraint: itself (red; the selected one yellow), its region of influence
        (blue wireframe), its offset (green arrow). Mesh, points and vdb constraints are drawn by
        their influence bounds."""
        scene = self.server.scene
        with self.server.atomic():
            for i, c in enumerate(entries):
                name = f"/constraints/{i}"
                color = _SELECTED if i == selected else _rgb("constraint")
                width = 4.0 if i == selected else 2.5
                box = None if c["kind"] in ANALYTIC_KINDS else np.asarray(bounds[i], np.float64)
                geometry = json.dumps(
                    [
                        {k: v for k, v in c.items() if k != "offset"},
                        i == selected,
                        None if box is None else box.tolist(),
                    ]
                )
                if self._drawn_geometry.get(i) != geometry:  # the shape and its region: only when they change
                    if box is None:
                        shape, wire = constraint_wire(c), influence_wire(c)
                    else:
                        shape, wire = _box_lines(box[0], box[1]), None
                    assert shape is not None
                    scene.add_line_segments(
                        f"{name}/shape",
                        _segments(*shape, self.origin),
                        color,
                        thickness=width,
                        thickness_units="screen",
                    )
                    if wire is not None:
                        scene.add_line_segments(
                            f"{name}/influence",
                            _segments(*wire, self.origin),
                            _rgb("influence"),
                            thickness=1.2,
                            thickness_units="screen",
                        )
                    else:
                        scene.remove_by_name(f"{name}/influence")
                    self._drawn_geometry[i] = geometry
                anchor = offset_anchor(c) if box is None else 0.5 * (box[0] + box[1])
                assert anchor is not None
                offset = np.asarray(c["offset"], np.float64)
                arrow = json.dumps([anchor.tolist(), offset.tolist()])
                if self._drawn_arrow.get(i) == arrow:
                    continue
                self._drawn_arrow[i] = arrow
                length = float(np.linalg.norm(offset))
                if length > 0:
                    shaft = 0.02 * min(influence_radius(c), self.diag)
                    tip = np.stack([self.local(anchor), self.local(anchor + offset)]).astype(np.float32)[None]
                    scene.add_arrows(
                        f"{name}/offset",
                        tip,
                        _rgb("offset"),
                        shaft_radius=shaft,
                        head_radius=2.5 * shaft,
                        head_length=min(0.35 * length, 8 * shaft),
                    )
                else:
                    scene.remove_by_name(f"{name}/offset")
            for i in range(len(entries), self._drawn):
                scene.remove_by_name(f"/constraints/{i}")
                self._drawn_geometry.pop(i, None)
                self._drawn_arrow.pop(i, None)
        self._drawn = len(entries)

    def gizmos(
        self,
        entry: dict | None,
        index: int | None,
        on_move: Callable[[str, int | None, np.ndarray, str], None],
    ) -> None:
        """The transform gizmos of the selected constraint: one per geometry handle and one at the
        tip of its offset arrow (key ``"offset"``). Gizmos that stay are moved, not made again (a
        drag in progress goes on).

        Parameters
        ----------
        entry : dict or None
            The selected constraint's spec dict (None: no gizmos).
        index : int or None
            Its index (a new index makes new gizmos).
        on_move : callable
            ``on_move(key, j, world_position, phase)`` while a gizmo is dragged (phase "start",
            "update", "end").
        """
        want: dict[tuple[str, int | None], np.ndarray] = {}
        if entry is not None:
            for key, j in handles_of(entry):
                want[(key, j)] = handle_position(entry, key, j)
            anchor = offset_anchor(entry) if entry["kind"] in ANALYTIC_KINDS else None
            if anchor is not None:
                want[("offset", None)] = anchor + np.asarray(entry["offset"], np.float64)
        sig = (index, entry["kind"] if entry else None, tuple(want))
        scene = self.server.scene
        if sig != self._gizmo_sig:
            for g in self._gizmos.values():
                g.remove()
            self._gizmos = {}
            self._gizmo_sig = sig
            size = 0.08 * self.diag
            if entry is not None and entry.get("radius") is not None:
                size = min(size, 0.6 * float(entry["radius"]))
            for (key, j), pos in want.items():
                name = f"/gizmos/{key}" + ("" if j is None else f"_{j}")
                g = scene.add_transform_controls(
                    name,
                    scale=size,
                    disable_rotations=True,
                    depth_test=False,
                    position=tuple(self.local(pos)),
                )

                def cb(event: Any, key: str = key, j: int | None = j) -> None:
                    self.dragging = None if event.phase == "end" else (key, j)
                    on_move(key, j, self.world(event.target.position), event.phase)

                g.on_update(cb)
                self._gizmos[(key, j)] = g
            return
        for kj, pos in want.items():
            if kj != self.dragging:
                self._gizmos[kj].position = tuple(self.local(pos))

    # -- landmarks -------------------------------------------------------------------------------
    def landmarks(self, sources: np.ndarray, targets: np.ndarray, selected: int | None) -> None:
        """Draw the landmarks (orange), their targets (blue) and the lines between them."""
        scene = self.server.scene
        r = 1.5 * self.point_size
        with self.server.atomic():
            for k, (s, t) in enumerate(zip(sources, targets)):
                scene.add_icosphere(
                    f"/landmarks/{k}/source",
                    radius=r * (1.6 if k == selected else 1.0),
                    color=LANDMARK_COLOR,
                    position=tuple(self.local(s)),
                )
                scene.add_icosphere(
                    f"/landmarks/{k}/target", radius=r, color=TARGET_COLOR, position=tuple(self.local(t))
                )
                seg = np.stack([self.local(s), self.local(t)]).astype(np.float32)[None]
                scene.add_line_segments(
                    f"/landmarks/{k}/line", seg, TARGET_COLOR, thickness=2.0, thickness_units="screen"
                )
            for k in range(len(sources), self._marks):
                scene.remove_by_name(f"/landmarks/{k}")
        self._marks = len(sources)

    def target_gizmo(self, index: int | None, target: Any, on_move: Callable[[np.ndarray, str], None]) -> None:
        """A gizmo on the selected landmark's target (none for ``index`` None); ``on_move(world,
        phase)`` while it is dragged."""
        if index != self._target_index:
            if self._target_gizmo is not None:
                self._target_gizmo.remove()
                self._target_gizmo = None
            self._target_index = index
            if index is None:
                return
            g = self.server.scene.add_transform_controls(
                "/gizmos/landmark_target",
                scale=0.05 * self.diag,
                disable_rotations=True,
                depth_test=False,
                position=tuple(self.local(target)),
            )

            def cb(event: Any) -> None:
                self._target_dragging = event.phase != "end"
                on_move(self.world(event.target.position), event.phase)

            g.on_update(cb)
            self._target_gizmo = g
        elif self._target_gizmo is not None and not self._target_dragging:
            self._target_gizmo.position = tuple(self.local(target))
