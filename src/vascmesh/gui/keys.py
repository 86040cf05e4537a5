"""Keyboard bindings of the editor (defaults from the editor paper), configurable per working folder.

A ``vascmesh-gui.json`` file in the working folder may override any binding and the step
sizes, e.g. ``{"keys": {"rotate_cw": "e"}, "rotation_step_deg": 2.0}``.  A binding is a
key name as the browser reports it (``"r"``, ``"R"``, ``"Delete"``, ``"+"``), prefixed by
``ctrl+`` (Ctrl or Cmd) and ``shift+`` for the Ctrl shortcuts (``"ctrl+shift+z"``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from vascmesh.errors import VascmeshError

#: action -> key bindings
DEFAULT_KEYS = {
    "undo": ["ctrl+z"],
    "redo": ["ctrl+shift+z", "ctrl+y"],
    "radius_up": ["u"],            # data mode: selected point's radius x radius_factor
    "radius_down": ["d"],
    "delete": ["Delete", "Backspace"],  # data: the selected point; topology: the selected branch and downstream
    "add_point": ["a"],
    "add_branch": ["b"],
    "update": ["Enter"],           # data mode: keep the pending changes
    "reset": ["Escape"],           # data mode: discard them
    "rotate_cw": ["r"],            # topology mode: rotate the selected branch clockwise about the view axis
    "rotate_ccw": ["R"],
    "lambda_up": ["+", "="],       # model mode: smoother selected vessel (checked lambda)
    "lambda_down": ["-", "_"],
    "lambda_aic": ["0"],
    "slice": ["i"],                # cut the image slice at the cursor, normal to the view
    "cursor_to_selection": ["c"],
}

SETTINGS_FILE = "vascmesh-gui.json"


@dataclass
class KeySettings:
    """Bindings and step sizes.

    Attributes
    ----------
    keys : action -> list of bindings.
    rotation_step_deg : one r / R press (0.1 rad, as in the editor paper).
    lambda_factor : one + / - press multiplies / divides the checked lambda by this.
    radius_factor : one u / d press multiplies / divides the selected radius by this.
    """

    keys: dict = field(default_factory=lambda: {k: list(v) for k, v in DEFAULT_KEYS.items()})
    rotation_step_deg: float = math.degrees(0.1)
    lambda_factor: float = 2.0
    radius_factor: float = 1.1

    def action(self, key: str, shift: bool = False, ctrl: bool = False) -> str | None:
        """The action bound to a key press, or None."""
        combo = binding(key, shift, ctrl)
        for action, bindings in self.keys.items():
            if combo in bindings:
                return action
        return None

    @classmethod
    def load(cls, folder) -> "KeySettings":
        """Defaults overridden by ``<folder>/vascmesh-gui.json`` when it exists.

        Raises
        ------
        VascmeshError : the file is not valid JSON or names an unknown action.
        """
        settings = cls()
        path = Path(folder) / SETTINGS_FILE
        if not path.exists():
            return settings
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise VascmeshError(f"{path}: not a valid settings file ({exc})") from None
        for action, bindings in (data.get("keys") or {}).items():
            if action not in DEFAULT_KEYS:
                raise VascmeshError(f"{path}: unknown key action {action!r} (known: {', '.join(DEFAULT_KEYS)})")
            settings.keys[action] = [bindings] if isinstance(bindings, str) else list(bindings)
        for name in ("rotation_step_deg", "lambda_factor", "radius_factor"):
            if name in data:
                setattr(settings, name, float(data[name]))
        return settings


def binding(key: str, shift: bool = False, ctrl: bool = False) -> str:
    """The binding string of a key press: the key itself, or ``ctrl+[shift+]key`` (lower case)."""
    if ctrl:
        return "ctrl+" + ("shift+" if shift else "") + key.lower()
    return key


__all__ = ["DEFAULT_KEYS", "KeySettings", "SETTINGS_FILE", "binding"]
