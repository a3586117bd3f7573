"""The rig itself: the buses (python-can virtual, udp_multicast in a private network namespace,
SocketCAN), the lockstep runner (:mod:`.runner`, the in-process deterministic loop, and its
:mod:`.lockstep_bus`), the real-time runner and its clock and statistics (:mod:`.realtime`,
:mod:`.rt_run`, :mod:`.rt_clock`, :mod:`.rt_stats`), scenarios (:mod:`.scenario`,
:mod:`.builder`), fault injection (:mod:`.faults`), and the options every command shares
(:mod:`.options`, :mod:`.signals`).

It imports ``dbc``, ``plant`` and ``tcm`` and nothing else of ``hil``. The virtual-time runner (a
TCM in another process stepped by ``HIL_SimClock`` / ``TCM_SimAck``) goes here, beside the
lockstep and real-time runners.
"""
