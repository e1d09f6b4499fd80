"""Plug-in planners: a class of your own, run by every command that runs a planner.

A plug-in is named ``package.module:Class`` (``[planner] name``, ``--planner``,
``sjrl compare --pairs MODEL:package.module:Class``), or by the name of an entry point in
the group ``sjrl.planners`` (sjrl.registry.PLANNER_ENTRY_POINTS) whose value is
``package.module:Class``. A built-in planner's name always means the built-in. The module
must be importable: installed, or its folder on ``PYTHONPATH``.

The protocol (docs/bring_your_own.md); the class need not subclass anything::

    class MyPlanner:
        models = ("r2", "rotation")  # the models it plans for (sjrl.registry.MODELS)

        def __init__(self, world, heuristic, guidance, seed):
            ...  # once per seed, before the first timestep

        def plan(self, world, proposals):
            return actions  # int array [N]: each agent's action code under world.model

The constructor takes the arguments of the built-in planners: the ``World`` at timestep
0, the ``HeuristicTable`` of the run's guidance graph (``heuristic.rows(world.goal)
.at(states)`` gives each agent's cost-to-go from its state, docs/architecture.md section
4), the guidance graph ``w[V, 5]`` and the run's seed (draw noise from a generator of your
own seeded with it, and a run is reproducible). ``plan`` is called once per timestep and
sees the world as it stands (``pos``, ``ori``, ``goal``, ``t``, ``map.nbr``, ...); it
must not change it. ``proposals`` is None under ``sjrl run``. Action codes are those of
sjrl.kinematics: FW, CR, CCR, W = 0..3 for the rotation models, E, S, W, N, wait = 0..4
for the vertex models.

The world checks every joint move against the model as it does for the built-in
planners; sjrl.episode reports an illegal one as ``plug-in NAME made an illegal move at
t=T: ...`` with the agents and cells of the broken rule. Loading checks the module, the
class, ``models`` and ``plan`` and reports each problem as one line (a ValueError that the
scenario checker turns into a ``[planner] name`` error).
"""

from __future__ import annotations

import importlib
import importlib.metadata
import inspect
from dataclasses import dataclass
from typing import Any

import numpy as np

from sjrl.errors import IllegalMove, PluginError
from sjrl.registry import MODELS, PLANNER_ENTRY_POINTS, PLANNERS

SPEC_FORM = "package.module:Class"


@dataclass(frozen=True)
class Plugin:
    """A loaded plug-in: the ``name`` it was asked for, the ``label`` that names it in
    messages, its class and the models it declares."""

    name: str
    label: str
    cls: type
    models: tuple[str, ...]


def is_plugin(name: str) -> bool:
    """Whether ``name`` names a plug-in rather than a built-in planner."""
    return name not in PLANNERS


def entry_points() -> dict[str, str]:
    """The installed plug-ins: entry point name -> ``package.module:Class``."""
    found = importlib.metadata.entry_points(group=PLANNER_ENTRY_POINTS)
    return {ep.name: ep.value for ep in found}


def is_known(name: str) -> bool:
    """A built-in's name, a ``package.module:Class`` spec or an installed entry point's
    name (whether the plug-in loads is :func:`load`'s question)."""
    return name in PLANNERS or ":" in name or name in entry_points()


def planner_names() -> tuple[str, ...]:
    """Every planner known by name: the built-ins, then the installed entry points."""
    return (*PLANNERS, *(name for name in entry_points() if name not in PLANNERS))


def load(name: str) -> Plugin:
    """Import and check the plug-in ``name`` (a spec or an entry point's name).

    ValueError, one line that starts with ``plug-in NAME``, for a malformed spec, a module
    that does not import, a missing class, or a class without ``models`` or ``plan`` or
    whose constructor cannot take ``(world, heuristic, guidance, seed)``.
    """
    if name in PLANNERS:
        raise ValueError(f"{name} is a built-in planner, not a plug-in")
    if ":" in name:
        spec, label = name, name
    else:
        points = entry_points()
        if name not in points:
            raise ValueError(
                f"unknown planner {name!r} (planners: {', '.join(planner_names())}; or a "
                f"plug-in {SPEC_FORM})"
            )
        spec = points[name]
        label = f"{name} ({spec})"
    module_name, _, class_path = spec.partition(":")
    module_name, class_path = module_name.strip(), class_path.strip()
    if not module_name or not class_path or ":" in class_path:
        raise ValueError(f"plug-in {label}: expected {SPEC_FORM}")
    cls = _plugin_class(label, module_name, class_path)
    return Plugin(name, label, cls, _declared_models(label, cls))


def _plugin_class(label: str, module_name: str, class_path: str) -> type:
    """The class ``module_name:class_path``, imported, with a ``plan`` method and a
    constructor that takes the four arguments."""
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        hint = ""
        if err.name is not None and f"{module_name}.".startswith(f"{err.name}."):
            hint = "; is it installed, or its folder on PYTHONPATH?"
        raise ValueError(
            f"plug-in {label}: module {module_name} does not import "
            f"(ModuleNotFoundError: {err}){hint}"
        ) from None
    except Exception as err:  # the plug-in's own code failed: report it, do not crash
        reason = " ".join(f"{type(err).__name__}: {err}".split())
        raise ValueError(
            f"plug-in {label}: module {module_name} does not import ({reason})"
        ) from None
    found: Any = module
    for part in class_path.split("."):
        if not hasattr(found, part):
            raise ValueError(f"plug-in {label}: module {module_name} has no class {class_path}")
        found = getattr(found, part)
    if not inspect.isclass(found):
        raise ValueError(f"plug-in {label}: {module_name}.{class_path} is not a class")
    if not callable(getattr(found, "plan", None)):
        raise ValueError(
            f"plug-in {label}: class {class_path} has no method plan(world, proposals)"
        )
    try:
        signature = inspect.signature(found)
    except (TypeError, ValueError):  # no signature to read (e.g. a C extension): try it
        signature = None
    if signature is not None:
        try:
            signature.bind("world", "heuristic", "guidance", "seed")
        except TypeError as err:
            raise ValueError(
                f"plug-in {label}: {class_path}(world, heuristic, guidance, seed) does not "
                f"take these four arguments ({err})"
            ) from None
    return found


def _declared_models(label: str, cls: type) -> tuple[str, ...]:
    models = getattr(cls, "models", None)
    example = 'e.g. models = ("r2", "rotation")'
    if models is None:
        raise ValueError(
            f"plug-in {label}: class {cls.__name__} declares no models; add a class "
            f"attribute naming the models it plans for, {example}"
        )
    if isinstance(models, str) or not all(isinstance(m, str) for m in models) or not models:
        raise ValueError(
            f"plug-in {label}: {cls.__name__}.models must be a non-empty tuple of model "
            f"names, {example}; got {models!r}"
        )
    unknown = [m for m in models if m not in MODELS]
    if unknown:
        raise ValueError(
            f"plug-in {label}: {cls.__name__}.models names unknown model "
            f"{', '.join(map(repr, unknown))} (models: {', '.join(MODELS)})"
        )
    return tuple(models)


def planner_models(name: str) -> tuple[str, ...]:
    """The models the planner ``name`` plans for: a built-in's from sjrl.registry, a
    plug-in's from its class (loading it; ValueError as :func:`load`)."""
    if name in PLANNERS:
        return PLANNERS[name]
    return load(name).models


class PluginPlanner:
    """A plug-in's instance as sjrl drives it: named like the run's planner, its actions
    checked to be integer codes. sjrl.episode catches the world's IllegalMove for it and
    reports it through :meth:`illegal_move`."""

    def __init__(self, plugin: Plugin, world, heuristic, guidance: np.ndarray, seed: int = 0):
        if world.model.name not in plugin.models:
            raise ValueError(
                f"plug-in {plugin.label} plans for {' or '.join(plugin.models)}, not model "
                f"{world.model.name}"
            )
        self.name = plugin.name
        self.label = plugin.label
        self.planner = plugin.cls(world, heuristic, guidance, seed)

    def plan(self, world, proposals: np.ndarray | None = None) -> np.ndarray:
        """The plug-in's joint action of this timestep, as int64 [N]."""
        actions = np.asarray(self.planner.plan(world, proposals))
        if actions.dtype.kind not in "iu":
            raise PluginError(
                f"plug-in {self.label} returned {actions.dtype} actions at t={world.t}; plan() "
                f"must return an int array [{world.num_agents}] of {world.model.name} action "
                f"codes ({', '.join(world.model.actions)} = 0..{world.model.num_actions - 1})"
            )
        return actions.astype(np.int64, copy=False)

    def illegal_move(self, t: int, err: IllegalMove) -> PluginError:
        """The world's refusal of this plug-in's joint move from timestep ``t``."""
        return PluginError(f"plug-in {self.label} made an illegal move at t={t}: {err}")


def make(name: str, world, heuristic, guidance: np.ndarray, seed: int = 0) -> PluginPlanner:
    """The plug-in ``name`` built for ``world`` (ValueError as :func:`load`, or for a model
    it does not declare)."""
    return PluginPlanner(load(name), world, heuristic, guidance, seed)


__all__ = [
    "Plugin",
    "PluginPlanner",
    "entry_points",
    "is_known",
    "is_plugin",
    "load",
    "make",
    "planner_models",
    "planner_names",
]
