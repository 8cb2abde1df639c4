"""The editor's panel (viser GUI): the buttons that add constraints, the list, the selected
constraint's fields as labelled inputs, the preview's figures, undo and redo, saving, landmarks.

Every field is a text input labelled by its spec key (``radius``, ``offset``, ``plateau``,
``potential``, ``metric``, ``center``, ``vertices[2]``, ...) holding its value as JSON; what is typed
is parsed as JSON (else taken as text: ``wyvill``) and checked with the whole spec, so a refused
value is named with the message ``metadeform validate`` prints. The panel never takes a path: the
files it writes are the ones the command line named.
"""

from __future__ import annotations

import functools
import html
import json
from collections.abc import Callable
from typing import Any, Protocol

from .preview import Frame
from .state import ADD_KINDS

__all__ = ["Panel", "Actions", "field_text", "entry_fields"]

#: Fields never shown as inputs (fixed by the kind or by the file).
_HIDDEN = ("kind",)


class Actions(Protocol):
    """What the panel's controls do (the editor implements them)."""

    def add(self, kind: str, client: Any) -> None: ...
    def select(self, index: int | None) -> None: ...
    def remove(self) -> None: ...
    def field(self, key: str, text: str) -> None: ...
    def undo(self) -> None: ...
    def redo(self) -> None: ...
    def save(self) -> str | None: ...
    def set_up(self, up: str) -> None: ...
    def landmark_mode(self, on: bool) -> None: ...
    def select_landmark(self, index: int | None) -> None: ...
    def landmark_target(self, text: str) -> None: ...
    def remove_landmark(self) -> None: ...
    def save_landmarks(self) -> str | None: ...


def _from_page(fn: Callable[[Any], None]) -> Callable[[Any], None]:
    """An input's callback: ``fn(value)`` for the changes made on the page (not for the values
    the editor itself sets)."""

    def cb(event: Any) -> None:
        if event.client is not None:
            fn(event.target.value)

    return cb


def field_text(value: Any) -> str:
    """A field's value as the text of its input: JSON, numbers in their shortest exact form; a
    name (``wyvill``, ``euclidean``, a file path) as it is."""
    return value if isinstance(value, str) else json.dumps(value)


def entry_fields(entry: dict) -> list[tuple[str, Any]]:
    """The inputs of a constraint spec dict, in spec order: ``(label, value)``; a list of points
    gives one input per row (``vertices[0]``, ``vertices[1]``, ...)."""
    from ..constraints import KINDS

    cls = KINDS.get(entry["kind"])
    rows = set(cls.positions) if cls is not None else set()
    out: list[tuple[str, Any]] = []
    for key, value in entry.items():
        if key in _HIDDEN:
            continue
        if key in rows and isinstance(value, list) and value and isinstance(value[0], list):
            out.extend((f"{key}[{j}]", row) for j, row in enumerate(value))
        else:
            out.append((key, value))
    return out


def _label(i: int, entry: dict) -> str:
    return f"{i}: {entry['kind']}"


UP_CHOICES = ("+z", "+y", "+x", "-z", "-y", "-x")


class Panel:
    """The GUI of one editor.

    Parameters
    ----------
    server : viser.ViserServer
    actions : Actions
    header : str
        The first lines: the input, how its preview was sampled.
    save_path, landmarks_path : str
        The files "Save spec" and "Save landmarks" write (shown, never asked for).
    up : str
        The initial up direction (one of :data:`UP_CHOICES`).
    """

    def __init__(self, server: Any, actions: Actions, header: str, save_path: str, landmarks_path: str, up: str):
        gui = server.gui
        self.server = server
        self.actions = actions
        gui.configure_theme(show_share_button=False, control_width="large", dark_mode=False)
        gui.add_html(f"<b>metadeform edit</b><br>{html.escape(header)}")
        self.add = gui.add_button_group("new", tuple(f"Add {kind}" for kind in ADD_KINDS))
        self.add.on_click(lambda event: actions.add(event.target.value.split(" ", 1)[1], event.client))
        gui.add_html(
            "<small>A new constraint goes where you last clicked on the scan, else at the view centre.</small>"
        )
        with gui.add_folder("Constraints"):
            self.choice = gui.add_dropdown("constraint", ("(none)",))
            self.choice.on_update(self._on_choice)
            self.remove = gui.add_button("Remove")
            self.remove.on_click(lambda _: actions.remove())
        self.fields_folder = gui.add_folder("Fields")
        self._fields: dict[str, Any] = {}
        self._field_sig: tuple | None = None
        self.message = gui.add_html("")
        with gui.add_folder("Preview"):
            self.status = gui.add_html("")
            self.up = gui.add_dropdown("up", UP_CHOICES, initial_value=up)
            self.up.on_update(_from_page(actions.set_up))
        self.undo = gui.add_button("Undo")
        self.undo.on_click(lambda _: actions.undo())
        self.redo = gui.add_button("Redo")
        self.redo.on_click(lambda _: actions.redo())
        self.save = gui.add_button("Save spec")
        self.save.on_click(lambda _: actions.save())
        gui.add_html(f"<small>Save spec writes {html.escape(save_path)}</small>")
        with gui.add_folder("Landmarks", expand_by_default=False):
            self.lm_mode = gui.add_checkbox("landmark mode", False, hint="a click on the scan adds a landmark there")
            self.lm_mode.on_update(_from_page(lambda v: actions.landmark_mode(bool(v))))
            self.lm_choice = gui.add_dropdown("landmark", ("(none)",))
            self.lm_choice.on_update(self._on_landmark_choice)
            self.lm_source = gui.add_text("source", "", disabled=True)
            self.lm_target = gui.add_text("target", "")
            self.lm_target.on_update(_from_page(actions.landmark_target))
            self.lm_remove = gui.add_button("Remove landmark")
            self.lm_remove.on_click(lambda _: actions.remove_landmark())
            self.lm_status = gui.add_html("")
            self.lm_save = gui.add_button("Save landmarks")
            self.lm_save.on_click(lambda _: actions.save_landmarks())
            gui.add_html(f"<small>Save landmarks writes {html.escape(landmarks_path)}</small>")

    # -- the list and the fields -----------------------------------------------------------------
    def _on_choice(self, event: Any) -> None:
        if event.client is None:
            return
        value = event.target.value
        self.actions.select(None if value == "(none)" else int(value.split(":", 1)[0]))

    def _on_landmark_choice(self, event: Any) -> None:
        if event.client is None:
            return
        value = event.target.value
        self.actions.select_landmark(None if value == "(none)" else int(value.split(":", 1)[0]))

    def show_list(self, entries: list[dict], selected: int | None) -> None:
        """The constraint list and the selection."""
        options = tuple(_label(i, e) for i, e in enumerate(entries)) or ("(none)",)
        if tuple(self.choice.options) != options:
            self.choice.options = options
        self.choice.value = options[selected] if selected is not None else options[0]

    def show_fields(self, entry: dict | None, index: int | None, skip: str | None = None) -> None:
        """The selected constraint's fields as labelled inputs; inputs that stay get their new
        values, except ``skip`` (the one being typed into)."""
        fields = entry_fields(entry) if entry is not None else []
        sig = (index, entry["kind"] if entry else None, tuple(k for k, _ in fields))
        if sig != self._field_sig:
            for h in self._fields.values():
                h.remove()
            self._fields = {}
            self._field_sig = sig
            with self.fields_folder:
                for key, value in fields:
                    h = self.server.gui.add_text(key, field_text(value))
                    h.on_update(_from_page(functools.partial(self.actions.field, key)))
                    self._fields[key] = h
            return
        for key, value in fields:
            if key != skip:
                text = field_text(value)
                h = self._fields[key]
                if _differs(h.value, text):
                    h.value = text

    # -- figures and messages --------------------------------------------------------------------
    def show_status(self, frame: Frame, points: str, warnings: list[str]) -> None:
        """Moved points, min det J and the fold warning."""
        lines = [
            f"preview: {points}",
            f"moved: {frame.moved:,} points",
            f"min det J: {frame.min_det:.4g}",
        ]
        if frame.folded:
            lines.append(f"<b>fold: det J &lt;= 0 at {frame.folded:,} points</b> (in their own color)")
        body = "<br>".join(html.escape(s) if not s.startswith("<b>") else s for s in lines)
        body += "".join(f"<br><small>warning: {html.escape(w)}</small>" for w in warnings)
        self.status.content = f'<div id="md-status">{body}</div>'

    def show_message(self, text: str, error: bool = True) -> None:
        """A refusal (the validator's message) or a notice; empty text clears it."""
        if not text:
            self.message.content = ""
            return
        color = "#c92a2a" if error else "#2b8a3e"
        self.message.content = f'<div id="md-message" style="color:{color}">{html.escape(text)}</div>'

    def show_history(self, can_undo: bool, can_redo: bool) -> None:
        self.undo.disabled = not can_undo
        self.redo.disabled = not can_redo

    # -- landmarks -------------------------------------------------------------------------------
    def show_landmarks(self, names: list[str], sources: Any, targets: Any, selected: int | None, status: str) -> None:
        options = tuple(f"{k}: {n}" for k, n in enumerate(names)) or ("(none)",)
        if tuple(self.lm_choice.options) != options:
            self.lm_choice.options = options
        self.lm_choice.value = options[selected] if selected is not None else options[0]
        if selected is not None:
            self.lm_source.value = field_text([float(v) for v in sources[selected]])
            text = field_text([float(v) for v in targets[selected]])
            if _differs(self.lm_target.value, text):
                self.lm_target.value = text
        else:
            self.lm_source.value = ""
            self.lm_target.value = ""
        self.lm_status.content = f'<div id="md-landmarks">{html.escape(status)}</div>'


def _differs(shown: str, text: str) -> bool:
    """Whether an input's text means something else than ``text`` (so "0.50" typed is left alone)."""
    from .state import parse_value

    return parse_value(shown) != parse_value(text)
