"""Every error sjrl reports to its users, in one place.

Each is a ``ValueError`` (but :class:`UsageError`) whose ``str()`` is one line that says
where the problem is (file, table and key; the flag; the map line) and, where there is
one, how to fix it. The command line prints that line and exits with code 2; anything
else that escapes is a bug and keeps its traceback.
"""

from __future__ import annotations

from pathlib import Path


class UsageError(Exception):
    """A problem with the user's command line: reported as one line, exit code 2."""


class MapError(ValueError):
    """A map file or map specification that cannot be used; the message names where."""


class GuidanceError(ValueError):
    """A guidance graph that cannot be used; the message names the source and the fault."""


class CheckpointError(ValueError):
    """A checkpoint that is missing, damaged, or made for another setting."""


class BaselineError(ValueError):
    """A baseline file that cannot be read, or belongs to another configuration."""


class ProblemError(ValueError):
    """A League of Robot Runners problem or output file that cannot be used (sjrl.lorr);
    the message names the file, and the key or line."""


class IllegalMove(ValueError):
    """A joint move that breaks a rule of the model."""


class PluginError(IllegalMove):
    """A plug-in planner's joint move that the world refused, or actions it cannot take:
    the plug-in's fault, not sjrl's, so the command line reports it in one line (exit 4)
    naming the plug-in, the timestep and the agents."""


class ParamError(ValueError):
    """A physical setting that cannot be used: ``owner.field reason`` (``RobotParams.radius
    (1.5) must be smaller than cell (1.0)``). ``field`` and ``reason`` let the scenario
    checker report it as ``[robot] radius: (1.5) must be ...``; without an ``owner`` the
    reason stands alone."""

    def __init__(self, owner: str | None, field: str, reason: str) -> None:
        super().__init__(f"{owner}.{field} {reason}" if owner else reason)
        self.field = field
        self.reason = reason


class ScenarioError(ValueError):
    """A scenario that cannot be used. ``str()`` is one line naming file, table and key.

    ``source`` is the scenario file (None for dict scenarios), ``table`` and ``key`` the
    place (None where not applicable), ``reason`` the bare complaint without a location.
    """

    def __init__(
        self,
        reason: str,
        *,
        table: str | None = None,
        key: str | None = None,
        source: str | None = None,
        where: str | None = None,
    ) -> None:
        self.reason = reason
        self.table = table
        self.key = key
        self.source = source
        # `where` overrides the "[table] key" location (a command-line flag, or "" when
        # the reason already says where, as in "unknown key 'x' in [run]").
        if where is None:
            where = f"[{table}] {key}" if table and key else f"[{table}]" if table else ""
        self.where = where
        super().__init__(self._text())

    def _text(self) -> str:
        parts = [p for p in (self.source, self.where) if p]
        return ": ".join([*parts, self.reason])

    def __str__(self) -> str:
        return self._text()

    def located(self, source: str | Path | None) -> ScenarioError:
        """The same error, attributed to a scenario file."""
        return ScenarioError(
            self.reason,
            table=self.table,
            key=self.key,
            source=None if source is None else str(source),
            where=self.where,
        )
