"""The four motion models of docs/architecture.md section 3: legal actions and transitions.

Rotation models (``r2``, ``rotation``) use the League of Robot Runners actions
``FW, CR, CCR, W``; vertex models (``robust``, ``standard``) move ``E, S, W, N`` or wait.
Action codes are small integers so that joint moves are arrays of shape [N].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Rotation-model action codes.
FW, CR, CCR, W = 0, 1, 2, 3
ROTATION_ACTIONS = ("FW", "CR", "CCR", "W")
# Vertex-model action codes: a move towards orientation d is code d; waiting is 4.
MOVE_E, MOVE_S, MOVE_W, MOVE_N, WAIT = 0, 1, 2, 3, 4
VERTEX_ACTIONS = ("E", "S", "W", "N", "wait")


@dataclass(frozen=True)
class Model:
    """A motion model: which actions exist and which collisions are forbidden.

    Every model forbids vertex collisions. ``forbid_following`` forbids entering a vertex
    that another agent occupied at the previous timestep (which includes swaps);
    ``forbid_swaps`` forbids only two agents exchanging vertices.
    """

    name: str
    rotates: bool
    forbid_following: bool
    forbid_swaps: bool

    @property
    def actions(self) -> tuple[str, ...]:
        return ROTATION_ACTIONS if self.rotates else VERTEX_ACTIONS

    @property
    def num_actions(self) -> int:
        return len(self.actions)

    @property
    def wait(self) -> int:
        """The code of the waiting action."""
        return W if self.rotates else WAIT

    def action_code(self, name: str) -> int:
        try:
            return self.actions.index(name)
        except ValueError:
            raise ValueError(
                f"model {self.name} has no action {name!r} (actions: {', '.join(self.actions)})"
            ) from None

    def transition(
        self, nbr: np.ndarray, v: np.ndarray, o: np.ndarray, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Next vertices and orientations for a joint action, ignoring other agents.

        The next vertex is -1 where an action runs into an obstacle or the code is
        unknown; orientations of vertex models stay 0.
        """
        a = np.asarray(actions, dtype=np.int64)
        v = np.asarray(v, dtype=np.int64)
        o = np.asarray(o, dtype=np.int64)
        known = (a >= 0) & (a < self.num_actions)
        if self.rotates:
            forward = a == FW
            v_next = np.where(forward, nbr[v, o], v)
            o_next = np.where(a == CR, (o + 1) % 4, np.where(a == CCR, (o + 3) % 4, o))
        else:
            move = known & (a < WAIT)
            v_next = np.where(move, nbr[v, np.where(move, a, 0)], v)
            o_next = np.zeros_like(o)
        v_next = np.where(known, v_next, -1)
        return v_next, o_next


MODELS: dict[str, Model] = {
    "r2": Model("r2", rotates=True, forbid_following=True, forbid_swaps=True),
    "rotation": Model("rotation", rotates=True, forbid_following=False, forbid_swaps=True),
    "robust": Model("robust", rotates=False, forbid_following=True, forbid_swaps=True),
    "standard": Model("standard", rotates=False, forbid_following=False, forbid_swaps=True),
}


def get_model(name: str) -> Model:
    """The model called ``name``; ValueError listing the valid names otherwise."""
    try:
        return MODELS[name]
    except KeyError:
        raise ValueError(f"unknown model {name!r} (models: {', '.join(MODELS)})") from None


def infer_actions(
    model: Model, nbr: np.ndarray, v0: np.ndarray, o0: np.ndarray, v1: np.ndarray, o1: np.ndarray
) -> np.ndarray:
    """The action that takes each agent from state 0 to state 1, or -1 where none does."""
    v0, o0, v1, o1 = (np.asarray(x, dtype=np.int64) for x in (v0, o0, v1, o1))
    actions = np.full(v0.shape, -1, dtype=np.int64)
    for code in range(model.num_actions):
        vn, on = model.transition(nbr, v0, o0, np.full(v0.shape, code))
        hit = (actions < 0) & (vn == v1) & (vn >= 0) & (on == o1)
        actions[hit] = code
    return actions
