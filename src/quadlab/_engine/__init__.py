"""The compiled engine (numba): the only part of quadlab that knows lanes and packed layouts.

:mod:`.layout` names every offset of every packed array and holds the functions that
pack quadlab's dataclasses and controllers into them; :mod:`.lanes` advances the physics
of a group of vehicles in SIMD lanes; :mod:`.loop` is the closed loop (environment,
measurement, controller kernel, mixer, physics, checks, metrics) of single runs and
batches; the ``ctrl_*`` modules are the compiled kernels of the built-in controllers,
dispatched by :mod:`.control`; :mod:`.actuators`, :mod:`.faults`, :mod:`.aero` and
:mod:`.power` are the rotor layer (the mixer's limits, rotor faults, the ground effect, the
battery). Everything above this package speaks in dataclasses and
named fields.
"""
