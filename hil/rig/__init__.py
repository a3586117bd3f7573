"""The rig itself: the buses (:mod:`.buses`: python-can virtual, udp_multicast in a private network
namespace, SocketCAN), the lockstep runner (:mod:`.runner`, the in-process deterministic loop, on
its :mod:`.lockstep_bus`), the real-time runner (:mod:`.realtime` its entry points, :mod:`.rt_run`
one run's tick, :mod:`.rt_report` its figures, :mod:`.rt_options`, :mod:`.rt_tcm` the TCM child
process, :mod:`.rt_clock` pacing, :mod:`.rt_stats` statistics), the virtual-time runner (a TCM in
another process stepped by ``HIL_SimClock`` / ``TCM_SimAck``: :mod:`.virtual_time` the protocol and
our TCM's side, :mod:`.vt_run` the plant's), scenarios (:mod:`.scenario`,
:mod:`.builder`), fault injection (:mod:`.faults` what a fault is, :mod:`.injector` applying it),
and what every command shares (:mod:`.options`: ``UsageError``, ``--set``; :mod:`.signals`).

It imports ``dbc``, ``plant`` and ``tcm`` and nothing else of ``hil``.
"""
