"""Physical execution of sjrl plans in MuJoCo.

Installed as ``sjrl.physics`` (the build configuration maps this folder there).
Everything that needs ``mujoco`` or ``ruckig`` lives here (the ``ticks`` fidelity needs
neither). The core reaches it in two ways only: ``sjrl.physics.params`` (plain
parameter dataclasses, no mujoco) sits at the bottom of the layers and is read by the
scenario checker; ``sjrl.runner`` imports the executor lazily when a scenario asks for
physical execution and hands it RobotParams and DisturbanceParams, never a Scenario. Modules:

- ``params``: robot parameters and presets, disturbance parameters and levels.
- ``robot``: MJCF assembly of a fleet on a map (MjSpec), vectorised pose / velocity /
  wheel-speed / contact access.
- ``motion``: ruckig motion primitives (forward k cells, rotate +-90 deg), a vectorised
  reference for N robots and the tracking controller that turns it into wheel speeds.
- ``adg``, ``executor``, ``disturbances``, ``safety``, ``record``: the Action Dependency
  Graph executor and its measurements.
- ``delays``: the League of Robot Runners v3 delay model (per-robot delay intervals in
  ticks); ``ticks``: the ``ticks`` fidelity, the ADG executed on the grid in integer
  ticks without MuJoCo (``executor.execute`` hands over to it).

See docs/physics.md.
"""
