"""The plant: the simulated powertrain and the rest of the car's bus that the TCM talks to.

Of our packages it imports only dbc (the CAN contract), never tcm or hil: plant and TCM meet only
as frames. Its modules: ``params`` (with ``params.toml``) the parameter set, each value with its
unit and source; ``kernel`` the numba kernel's import path, its parts in ``kernel_layout`` (array
indices, compile options), ``kernel_step`` (the integrator step ``advance``), ``kernel_clutch``,
``kernel_sync``, ``kernel_engine``, ``kernel_math`` and ``kernel_energy``; ``physics`` the
:class:`~plant.physics.Powertrain` that packs the parameters and names the kernel's state;
``node`` the :class:`~plant.node.PlantNode` on the bus (ECM, ABS, gear lever, the TCM's wired
sensors and actuator feedback); ``ford`` and ``ford_map`` the optional Ford CGEA 1.2 PT-CAN
profile (the opendbc DBC, its encoder and the profile; the signal mapping table).
"""
