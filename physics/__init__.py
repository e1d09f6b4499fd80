"""Physical execution of sjrl plans in MuJoCo.

Everything that needs ``mujoco`` or ``ruckig`` lives here; ``physics`` imports ``sjrl``,
never the reverse (``sjrl.cli`` reaches it through one lazy import). Modules:

- ``robot``: robot parameters and presets, MJCF assembly of a fleet on a map (MjSpec),
  vectorised pose / velocity / wheel-speed / contact access.
- ``motion``: ruckig motion primitives (forward k cells, rotate +-90 deg), a vectorised
  reference for N robots and the tracking controller that turns it into wheel speeds.
- ``adg``, ``executor``, ``disturbances``, ``safety``, ``record``: the Action Dependency
  Graph executor and its measurements.

See docs/physics.md.
"""
