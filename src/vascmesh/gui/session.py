"""An editing session: the network, every edit made to it and to its model, undo / redo,
and the settings of the views; saved as a small JSON file and restored by replaying it.

State is kept declaratively, so that an undo is exact and a saved session rebuilds the
same objects:

- each :class:`Snapshot` holds an immutable Network, the per-vessel smoothing the
  user chose (``lambdas``), the control-point edits made since the last data edit
  (``control_edits``) and, once computed, its model;
- the model of a snapshot is a function of those three
  (:func:`vascmesh.gui.engine.model_for`); a model edit computes it incrementally from
  the previous snapshot's model, a data edit asks for a new one (the application
  computes it in the background when the network is large);
- a session file lists the base network (``base.npz``) and the operations (plain
  dicts, the ``op`` of each snapshot), replayed on restore; the views' settings
  (panes, camera, image, mesh parameters) are saved beside them.

Consecutive key presses on the same target (rotating one branch step by step, changing
one vessel's lambda, moving the resampling slider) merge into one operation computed
from the state before the first press, so ten presses undo in one step and replay
gives the same numbers.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vascmesh import edit as netedit
from vascmesh.errors import EditError, VascmeshError
from vascmesh.gui import edits as guiedit
from vascmesh.gui import engine
from vascmesh.network import Network

FORMAT = "vascmesh-gui-session"
VERSION = 1
#: undo depth kept in memory (each step holds a network and possibly a model)
MAX_HISTORY = 200

# operations whose consecutive repetitions on the same target merge into one
_MERGE_KEYS = {"rotate_branch": ("branch", "axis"), "lambda": ("vessel",), "resample": (), "set_radius": ("point",)}


@dataclass
class Snapshot:
    """One state of the session.

    Attributes
    ----------
    network : Network.
    lambdas : ``{vessel: (lambda_s, lambda_r)}`` smoothing chosen per vessel (None: AIC).
    control_edits : ``((vessel, index, xyz or None, r or None), ...)`` since the last data edit.
    op : the operation that made this state from the previous one (None for the first).
    description : one line for the history list.
    model : the NetworkModel of this state, once computed.
    edit : the EditResult (data edits) or ModelEdit (model edits) that made it.
    parent : the state it was made from (None for the first).
    touched : for a data edit, the vessels whose data changed when each can be refitted
        alone, or None when the whole network must be refitted.
    model_edit : the ModelEdit that made ``model`` from the parent's model, when it was
        made incrementally (a remesh can then rebuild only what changed).
    """

    network: Network
    lambdas: dict = field(default_factory=dict)
    control_edits: tuple = ()
    op: dict | None = None
    description: str = "loaded"
    model: object | None = None
    edit: object | None = None
    parent: "Snapshot | None" = field(default=None, repr=False)
    touched: list | None = None
    model_edit: object | None = field(default=None, repr=False)

    @property
    def model_ops(self) -> bool:
        return bool(self.op) and self.op["op"] in ("lambda", "control_point")


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    return value


class Session:
    """The edits of one network and the settings of its views.

    Parameters
    ----------
    network : the starting Network.
    source : the file it came from (a name inside the working folder, or a path).
    units : the units it was read in.
    settings : the views' settings (panes, camera, image, mesh parameters...), saved as is.
    """

    def __init__(self, network: Network, source: str | None = None, units: str = "mm", settings: dict | None = None):
        self.source = source
        self.units = units
        self.settings: dict = dict(settings or {})
        self.history: list[Snapshot] = [Snapshot(network)]
        self.index = 0
        self.base = network
        self._dropped = 0  # operations dropped from the front of the history (MAX_HISTORY)
        self._base_ops: list[dict] = []  # ... kept here so that saving replays them

    # ----------------------------------------------------------- the state
    @property
    def current(self) -> Snapshot:
        return self.history[self.index]

    @property
    def network(self) -> Network:
        return self.current.network

    @property
    def model(self):
        """The current model, or None while it is being computed."""
        return self.current.model

    @property
    def can_undo(self) -> bool:
        return self.index > 0

    @property
    def can_redo(self) -> bool:
        return self.index < len(self.history) - 1

    @property
    def ops(self) -> list[dict]:
        """Every operation since the base network (undone ones included, for redo)."""
        return self._base_ops + [s.op for s in self.history[1:]]

    @property
    def applied(self) -> int:
        """How many of :attr:`ops` are applied (the rest were undone)."""
        return len(self._base_ops) + self.index

    def descriptions(self) -> list[str]:
        """The history, oldest first, the current state last."""
        return [s.description for s in self.history[: self.index + 1]]

    # -------------------------------------------------------------- edits
    def apply(self, op: dict, model=None) -> Snapshot:
        """Apply one operation (see the module docstring) and make it the current state.

        Parameters
        ----------
        op : ``{"op": name, ...}``; names: ``move_points``, ``set_radius``,
            ``delete_point``, ``add_point``, ``add_branch``, ``remove_branch``,
            ``rotate_branch``, ``resample``, ``crop``, ``uncrop``, ``lambda``,
            ``control_point``.
        model : for ``control_point``, the edited model (a drag's working copy), which
            becomes the new state's model as it is.

        Returns
        -------
        The new current Snapshot.

        Raises
        ------
        EditError : the operation does not apply; the session is then unchanged.
        VascmeshError : a model operation while the model is still being computed.
        """
        op = _jsonable(dict(op))
        base_index = self.index
        merge = self._merges_with(op)
        if merge:
            base_index -= 1
            op = self._merged(self.current.op, op)
        base = self.history[base_index]
        snapshot = self._make(base, op, model)
        del self.history[base_index + 1:]
        self.history.append(snapshot)
        self.index = len(self.history) - 1
        if len(self.history) > MAX_HISTORY:
            self.history.pop(0)
            self._base_ops.append(self.history[0].op)
            self.history[0].parent = None
            self.index -= 1
        return snapshot

    def _merges_with(self, op: dict) -> bool:
        keys = _MERGE_KEYS.get(op["op"])
        last = self.current.op
        if keys is None or last is None or last["op"] != op["op"] or self.can_redo or self.index == 0:
            return False
        return all(last.get(k) == op.get(k) for k in keys)

    @staticmethod
    def _merged(last: dict, op: dict) -> dict:
        if op["op"] == "rotate_branch":
            return {**op, "angle_deg": float(last["angle_deg"]) + float(op["angle_deg"])}
        return op  # lambda, resample, set_radius: the latest value wins

    def _make(self, base: Snapshot, op: dict, model) -> Snapshot:
        name = op["op"]
        net = base.network
        if name in ("lambda", "control_point"):
            return self._model_op(base, op, model)
        if name == "move_points":
            result = guiedit.move_points(net, op["points"], _nan(op.get("xyz")), _nan(op.get("radii")))
        elif name == "set_radius":
            result = netedit.set_radius(net, int(op["point"]), float(op["r"]))
        elif name == "delete_point":
            result = guiedit.delete_point(net, int(op["point"]))
        elif name == "add_point":
            result = guiedit.add_point(net, int(op["point"]), op.get("xyz"), op.get("r"))
        elif name == "add_branch":
            result = guiedit.add_branch(net, int(op["point"]), op["direction"], op.get("length_mm"),
                                        int(op.get("n_points", 6)), op.get("radius_mm"))
        elif name == "remove_branch":
            result = netedit.remove_branch(net, int(op["branch"]))
        elif name == "rotate_branch":
            result = netedit.rotate_branch(net, int(op["branch"]), axis=op.get("axis"),
                                           angle_deg=float(op["angle_deg"]))
        elif name == "resample":
            result = netedit.resample(net, float(op["spacing_mm"]))
        elif name == "crop":
            result = netedit.crop(net, [int(b) for b in op["branches"]])
        elif name == "uncrop":
            result = self._uncrop(base)
        else:
            raise EditError(f"unknown operation {name!r}")
        mapping = engine.branch_map(result)
        lambdas = engine.remap_lambdas(base.lambdas, mapping) if result.topology_changed else dict(base.lambdas)
        touched = engine.touched_vessels(net, result)
        # control-point edits survive where the vessel keeps its data; a whole refit drops them
        kept = () if touched is None else tuple(e for e in base.control_edits if e[0] not in touched)
        return Snapshot(result.network, lambdas, kept, op, result.description, None, result, base, touched)

    def _uncrop(self, base: Snapshot):
        """The network before the latest crop still in the history (edits since are not carried)."""
        for k in range(self.history.index(base), 0, -1):
            if self.history[k].op and self.history[k].op["op"] == "crop":
                before = self.history[k - 1].network
                return netedit.EditResult(before, topology_changed=True,
                                          description="uncrop: back to the network before the crop")
        raise EditError("nothing to uncrop: no crop in the history")

    def _model_op(self, base: Snapshot, op: dict, model) -> Snapshot:
        if op["op"] == "control_point":
            edit_record = (int(op["vessel"]), int(op["index"]), op.get("xyz"), op.get("r"))
            if model is None:
                if base.model is None:
                    raise VascmeshError("the model is still being computed: wait for it, then edit it")
                model = engine.move_control_point(base.model, *edit_record).model
            changed = [i for i, (a, b) in enumerate(zip(base.model.vessels, model.vessels)) if a is not b] \
                if base.model is not None else [int(op["vessel"])]
            record = engine.ModelEdit(model, changed)
            return Snapshot(base.network, dict(base.lambdas), base.control_edits + (edit_record,), op,
                            f"move control point {op['index']} of vessel {op['vessel']}", model, record, base,
                            model_edit=record)
        vessel = int(op["vessel"])
        ls, lr = op.get("lambda_s"), op.get("lambda_r")
        lambdas = {**base.lambdas, vessel: (ls, lr)}
        if base.model is None:
            raise VascmeshError("the model is still being computed: wait for it, then change its smoothing")
        if not 0 <= vessel < len(base.model.vessels):
            raise EditError(f"vessel {vessel} does not exist (the model has {len(base.model.vessels)})")
        result = engine.refit_vessel(base.model, vessel, lambda_s=ls, lambda_r=lr)
        # control-point edits of this vessel are superseded by its refit
        kept = tuple(e for e in base.control_edits if e[0] != vessel)
        text = f"vessel {vessel}: lambda_s {_fmt(ls)}, lambda_r {_fmt(lr)}"
        return Snapshot(base.network, lambdas, kept, op, text, result.model, result, base, model_edit=result)

    def undo(self) -> Snapshot:
        """Go back one state.

        Raises
        ------
        EditError : nothing to undo.
        """
        if not self.can_undo:
            raise EditError("nothing to undo")
        self.index -= 1
        return self.current

    def redo(self) -> Snapshot:
        """Re-apply the last undone operation.

        Raises
        ------
        EditError : nothing to redo.
        """
        if not self.can_redo:
            raise EditError("nothing to redo")
        self.index += 1
        return self.current

    # ------------------------------------------------------------- models
    def model_inputs(self, snapshot: Snapshot | None = None) -> dict:
        """The arguments of :func:`vascmesh.gui.engine.model_for` for a snapshot's model."""
        snap = snapshot or self.current
        global_lambdas = self.settings.get("lambdas", {})
        return {"network": snap.network, "lambdas": dict(snap.lambdas), "control_edits": tuple(snap.control_edits),
                "lambda_s": global_lambdas.get("s"), "lambda_r": global_lambdas.get("r")}

    def set_model(self, snapshot: Snapshot, model) -> None:
        """Attach a computed model to ``snapshot`` (ignored when the snapshot left the history)."""
        if any(s is snapshot for s in self.history):
            snapshot.model = model

    def lambdas_of(self, vessel: int) -> tuple:
        """The (lambda_s, lambda_r) vessel ``vessel`` is fitted with (the model's values)."""
        model = self.model
        if model is None or not 0 <= vessel < len(model.vessels):
            return (None, None)
        v = model.vessels[vessel]
        return (float(v.lambda_s), float(v.lambda_r))

    # ------------------------------------------------------------ to disk
    def to_dict(self) -> dict:
        """The session as JSON-ready data (the base network goes to ``base.npz``, see :meth:`save`)."""
        return {"format": FORMAT, "version": VERSION, "source": self.source, "units": self.units,
                "ops": _jsonable(self.ops), "applied": self.applied, "settings": _jsonable(self.settings)}

    def save(self, folder) -> Path:
        """Write ``session.json`` and ``base.npz`` into ``folder`` (each through a rename).

        Returns
        -------
        Path of ``session.json``.
        """
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        base = folder / "base.npz"
        if not base.exists() or getattr(self, "_saved_base", None) is not self.base:
            tmp = folder / ".base.npz.part"
            with open(tmp, "wb") as handle:
                np.savez(handle, positions=self.base.positions, radii=self.base.radii, edges=self.base.edges)
            os.replace(tmp, base)
            self._saved_base = self.base
        target = folder / "session.json"
        tmp = folder / ".session.json.part"
        tmp.write_text(json.dumps(self.to_dict(), indent=1))
        os.replace(tmp, target)
        return target

    @classmethod
    def load(cls, folder) -> "Session":
        """Rebuild a session saved by :meth:`save` (models are not computed).

        Raises
        ------
        VascmeshError : not a session folder, a newer format, or an operation that no
            longer applies.
        """
        folder = Path(folder)
        try:
            data = json.loads((folder / "session.json").read_text())
            arrays = np.load(folder / "base.npz")
        except (OSError, ValueError) as exc:
            raise VascmeshError(f"{folder}: not a saved session ({exc})") from None
        if data.get("format") != FORMAT or int(data.get("version", 0)) > VERSION:
            raise VascmeshError(f"{folder}: not a session this vascmesh can read")
        base = Network(arrays["positions"], arrays["radii"], arrays["edges"], source=data.get("source"))
        session = cls(base, data.get("source"), data.get("units", "mm"), data.get("settings"))
        session._saved_base = None
        ops = data.get("ops", [])
        for k, op in enumerate(ops):
            try:
                session.apply_replay(op)
            except VascmeshError as exc:
                raise VascmeshError(f"{folder}: operation {k + 1} ({op.get('op')}) no longer applies: {exc}") from None
        applied = int(data.get("applied", len(ops))) - len(session._base_ops)
        session.index = max(0, min(applied, len(session.history) - 1))
        return session

    def apply_replay(self, op: dict) -> Snapshot:
        """Apply a saved operation without merging (the saved one is already merged).

        Model operations are recorded without computing a model (it is computed for the
        current state once the session is restored).
        """
        base = self.current
        if op["op"] in ("lambda", "control_point"):
            if op["op"] == "lambda":
                lambdas = {**base.lambdas, int(op["vessel"]): (op.get("lambda_s"), op.get("lambda_r"))}
                kept = tuple(e for e in base.control_edits if e[0] != int(op["vessel"]))
                snap = Snapshot(base.network, lambdas, kept, op, f"vessel {op['vessel']}: smoothing", parent=base)
            else:
                record = (int(op["vessel"]), int(op["index"]), op.get("xyz"), op.get("r"))
                snap = Snapshot(base.network, dict(base.lambdas), base.control_edits + (record,), op,
                                f"move control point {op['index']} of vessel {op['vessel']}", parent=base)
        else:
            snap = self._make(base, op, None)
        del self.history[self.index + 1:]
        self.history.append(snap)
        self.index += 1
        return snap


def _nan(values):
    """JSON null -> NaN in lists of numbers (a pending change that keeps a coordinate)."""
    if values is None:
        return None
    return np.array([[np.nan if v is None else v for v in row] if isinstance(row, list) else
                     (np.nan if row is None else row) for row in values], dtype=np.float64)


def _fmt(value) -> str:
    return "AIC" if value is None else f"{float(value):.3g}"


__all__ = ["Session", "Snapshot", "FORMAT", "VERSION", "MAX_HISTORY"]
