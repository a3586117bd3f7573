"""The TCM: our transmission control unit, the room that controls the DCT from CAN frames alone.
Of the project's rooms it may import only ``dbc`` (the frames, their codecs, the enums), never
``plant`` or ``hil``: it
knows the car through inputs decoded from the bus (tcm.inputs, tcm.node) and acts on it
through TcmOutputs encoded back. Its controller (tcm.controller.TcmController) runs, every
10 ms, one pipeline of components, each owning its state: signal validation (tcm.signals:
plausibility, substitutes, sample ages, accelerations) -> adaptation (tcm.adaptation: the
clutches' friction) and road load -> protection's judgement (tcm.protection: actuator watch,
heat, limp-home) -> driver intent (tcm.driver: lever, mode, tips, refusals) -> the phase that
runs, chosen by a table over tcm.state.Phase: launch control (tcm.launch, tcm.coast: creep,
launch, coast engagement, stall guard) or shift control (tcm.shifting, tcm.guards), both asking
the strategy (tcm.strategy, tcm.schedule, tcm.roadload: schedule, preselection, target gear) ->
protection's torque limits -> outputs. The control laws are small pure functions (tcm.laws,
tcm.thermal), the calibration is data (tcm/calibration.toml, tcm.calibration). The UDS
diagnostics server (a coming issue) will live here too, as one more component the controller
calls once per cycle with bounded work.
"""
