"""Editor section of ``metadeform bench``: the latency of one edit in ``metadeform edit``, from the
change of a field to the new positions sent, against the bare deformer call on the same points.

The cases: a terrain of N points (x, y uniform in the unit square, z a gentle wave), one point
constraint in its middle, of radius 0.2 (an eighth of the points move) or 0.8 (nearly all of
them); the edit sets its offset (alternating between two values,
so that every edit moves the points). The methods:

* ``deformer call``: ``Deformer.__call__`` on the N preview points into a caller's array (what the
  preview's recomputation cannot do with less);
* ``edit -> positions queued``: the field set and checked (the validator, a new deformer), the
  preview recomputed (positions, colors by f, det J at the moved points) and the new positions and
  colors of the blocks of 65,536 points that changed (``blocks sent``) handed to viser's outgoing
  queue; det J (min det J, the fold color) follows (:meth:`metadeform.edit.Editor.update` up to
  :meth:`~metadeform.edit.scene.SceneView.show`);
* ``edit -> positions received``: the same, until a websocket client on this machine, in a process
  of its own as a browser is (the page's protocol, no rendering), has received the frame that holds
  the positions (serialized by viser's event loop, sent and read).
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import require

__all__ = ["rows", "DEFAULT_SIZES", "terrain"]

DEFAULT_SIZES = (10**6,)
#: (label, radius): a local edit (an eighth of the points move) and one that moves nearly all of them.
CASES = (("R=0.2", 0.2), ("R=0.8", 0.8))


def terrain(n: int, seed: int = 0) -> np.ndarray:
    """N points of a terrain in the unit square (z a wave of amplitude 0.02), ``(N, 3) float64``."""
    rng = np.random.default_rng(seed)
    xy = rng.random((n, 2))
    z = 0.02 * np.sin(6.0 * xy[:, 0]) * np.cos(5.0 * xy[:, 1])
    return np.column_stack([xy, z])


#: The page's side, run in a process of its own (as a browser is): prints a line for each frame of at
#: least MIN bytes the editor sends.
_LISTENER = """
import asyncio, sys, websockets
async def main(url, protocol, min_bytes):
    async with websockets.connect(url, subprotocols=[protocol], max_size=None) as ws:
        print("ready", flush=True)
        async for msg in ws:
            if len(msg) >= min_bytes:
                print("frame", flush=True)
try:
    asyncio.run(main(sys.argv[1], sys.argv[2], int(sys.argv[3])))
except Exception:
    pass
"""


class _Listener:
    """A websocket client of the editor's page protocol, in another process, that notes when a
    frame of at least ``min_bytes`` arrives."""

    def __init__(self, port: int, version: str, min_bytes: int):
        import subprocess
        import sys

        self.proc = subprocess.Popen(
            [sys.executable, "-c", _LISTENER, f"ws://127.0.0.1:{port}", f"viser-v{version}", str(min_bytes)],
            stdout=subprocess.PIPE,
            text=True,
        )
        self.ready = threading.Event()
        self.got = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            (self.ready if line.startswith("ready") else self.got).set()
        self.ready.set()

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(5.0)
        self._thread.join(5.0)


def rows(sizes: Sequence[int] | None = None, repeat: int = 5) -> list[dict]:
    """Rows of the editor section: per N (default 1e6), the median milliseconds of each method and
    its ratio to the bare deformer call."""
    viser = require("viser", "metadeform bench --only edit", "pip install 'metadeform[edit]'")
    from ..edit import Editor

    out = []
    for n in sizes or DEFAULT_SIZES:
        pts = terrain(int(n))
        with tempfile.TemporaryDirectory(prefix="metadeform-bench-edit-") as tmp:
            np.save(os.path.join(tmp, "scan.npy"), pts)
            spec = os.path.join(tmp, "spec.json")
            for case, radius in CASES:
                c = {"kind": "point", "center": [0.5, 0.5, 0.0], "radius": radius, "offset": [0.0, 0.0, 0.05]}
                with open(spec, "w", encoding="utf-8") as fh:
                    json.dump({"constraints": [c]}, fh)
                editor = Editor(os.path.join(tmp, "scan.npy"), spec=spec, port=0, max_points=int(n))
                try:
                    out += [{"case": case, **r} for r in _case(editor, int(n), repeat, viser.__version__)]
                finally:
                    editor.close()
    return out


def _case(editor, n: int, repeat: int, version: str) -> list[dict]:
    pts = editor.sample.points
    buf = np.empty_like(pts)
    moved = 0
    offsets = ([0.0, 0.0, 0.05], [0.0, 0.0, 0.06])
    k = [0]

    def bare() -> None:
        editor.state.built.deformer(pts, out=buf)

    times: dict[str, list[float]] = {"bare": [], "queued": [], "received": []}
    from ..edit.preview import BLOCK

    # an edit sends the blocks it changed, in one frame: at least one block's float32 positions
    listener = _Listener(editor.port, version, min_bytes=12 * min(BLOCK, n))
    listener.ready.wait(30.0)
    time.sleep(0.5)  # the persisted scene sent to the new client
    bare()
    editor.update()
    rounds = max(repeat, 3) * 3
    for _ in range(rounds):
        t0 = time.perf_counter()
        bare()
        times["bare"].append(time.perf_counter() - t0)
        listener.got.clear()
        t0 = time.perf_counter()
        k[0] += 1
        assert editor.state.set_field(0, "offset", offsets[k[0] % 2]) is None
        sent = _update_until_sent(editor)
        times["queued"].append(sent - t0)
        listener.got.wait(10.0)  # that frame out of the way
        time.sleep(0.05)
        listener.got.clear()
        t0 = time.perf_counter()
        k[0] += 1
        assert editor.state.set_field(0, "offset", offsets[k[0] % 2]) is None
        editor.update()
        if listener.got.wait(10.0):
            times["received"].append(time.perf_counter() - t0)
        moved = editor.frame.moved
    listener.close()
    bare_ms = float(np.median(times["bare"])) * 1e3
    sent = int(editor.frame.blocks.size) if editor.frame is not None else 0
    rows: list[dict[str, Any]] = [
        {"points": n, "moved": moved, "blocks sent": sent, "method": "deformer call", "ms": bare_ms, "ratio": 1.0},
        {
            "points": n,
            "moved": moved,
            "blocks sent": sent,
            "method": "edit -> positions queued",
            "ms": float(np.median(times["queued"])) * 1e3,
        },
    ]
    if times["received"]:
        rows.append(
            {
                "points": n,
                "moved": moved,
                "blocks sent": sent,
                "method": "edit -> positions received (websocket client)",
                "ms": float(np.median(times["received"])) * 1e3,
            }
        )
    for r in rows[1:]:
        r["ratio"] = r["ms"] / bare_ms
    return rows


def _update_until_sent(editor) -> float:
    """Run the editor's update and return the moment its positions were handed to viser."""
    scene = editor.scene
    stamp = [0.0]
    show = scene.show

    def timed(frame, positions=True):
        show(frame, positions)
        if positions and not stamp[0]:
            stamp[0] = time.perf_counter()

    scene.show = timed
    try:
        editor.update()
    finally:
        del scene.show
    return stamp[0]
