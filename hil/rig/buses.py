"""Buses of the real-time rig: configuration, the multicast safety check, one node's bus I/O.

Configuration follows python-can's conventions: ``--interface``/``--channel``/``--bitrate``, and
what is not given comes from python-can's configuration (``can.util.load_config``: the
``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE`` environment variables, ``~/.canrc``,
``/etc/can.conf``).

Interfaces, as the rig uses them:

- ``virtual``: python-can's in-process bus (plant and TCM in one process). Opened with
  ``preserve_timestamps=False``: a frame carries the wall-clock time it was sent. Without a
  channel given or configured, channel ``DEFAULT_VIRTUAL_CHANNEL`` (no process but this one can
  hear it, so the name only has to be the same for the rig's nodes).
- ``udp_multicast``: between processes on one machine. It sends UDP datagrams to a multicast
  group; outside a private network namespace they leave the machine through its network
  interface, so :func:`check_multicast_local` refuses a group whose route is not via loopback
  (``ip route get GROUP`` must say ``dev lo``) unless ``allow_network`` is given. Default group:
  python-can's ``UdpMulticastBus.DEFAULT_GROUP_IPv4`` (the IPv6 default has no route in a bare
  namespace). A process receives its own datagrams back: every frame a :class:`NodeBus` sends
  carries a per-process tag in ``Message.channel`` (python-can packs it) and the bus drops frames
  with its own tag. Needs ``msgpack`` (``pip install "python-can[multicast]"``).
- ``socketcan``: ``vcan0``, ``can0``... The kernel does not hand a socket its own frames
  (``receive_own_messages=False``) but does hand them to the other sockets, the tap included.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import time
import uuid
from typing import Any

import can

DEFAULT_UDP_GROUP = "239.74.163.2"      # can.interfaces.udp_multicast.UdpMulticastBus.DEFAULT_GROUP_IPv4
DEFAULT_VIRTUAL_CHANNEL = "dct_hil"     # the in-process bus of `dct-hil run --realtime` when none is named


class BusError(Exception):
    """A bus that cannot be configured, is refused, or cannot be opened (message for the user)."""


def bus_settings(interface: str | None = None, channel: str | None = None, bitrate: int | None = None,
                 *, allow_network: bool = False) -> dict[str, Any]:
    """The bus configuration: the options given, then python-can's config; checked (see module doc)."""
    given: dict[str, Any] = {}
    if interface:
        given["interface"] = interface
    if channel is not None:
        given["channel"] = channel
    if bitrate:
        given["bitrate"] = int(bitrate)
    try:
        cfg = dict(can.util.load_config(config=given))
    except (can.CanInterfaceNotImplementedError, ValueError, KeyError) as e:
        raise BusError(f"--interface {interface}: {e} (python-can knows "
                       f"{', '.join(sorted(can.interfaces.VALID_INTERFACES))})") from None
    iface = cfg.get("interface")
    if not iface:
        raise BusError("no --interface given and none in python-can's configuration "
                       "(CAN_INTERFACE, ~/.canrc, /etc/can.conf)")
    if cfg.get("channel") is None:
        if iface == "udp_multicast":
            cfg["channel"] = DEFAULT_UDP_GROUP
        elif iface == "virtual":
            cfg["channel"] = DEFAULT_VIRTUAL_CHANNEL
        else:
            raise BusError(f"no --channel given for interface {iface!r} and none in python-can's "
                           "configuration (CAN_CHANNEL, ~/.canrc)")
    if iface == "udp_multicast":
        check_multicast_local(str(cfg["channel"]), allow_network)
        if allow_network:
            cfg["allow_network"] = True
    return cfg


def route_to(group: str) -> str:
    """``ip route get GROUP`` as text ('' when there is no route); BusError without ``ip``."""
    ip = route_cmd()
    if ip is None:
        raise BusError("udp_multicast: cannot check the route to the group: no `ip` command (iproute2)")
    try:
        r = subprocess.run([ip, "route", "get", group], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError) as e:
        raise BusError(f"udp_multicast: cannot check the route to {group}: {e}") from None
    return r.stdout if r.returncode == 0 else ""


def check_multicast_local(group: str, allow_network: bool = False) -> None:
    """Refuse a multicast group whose datagrams would leave this machine (route not via ``lo``)."""
    if allow_network:
        return
    route = route_to(group)
    if re.search(r"\bdev lo\b", route):
        return
    where = route.split("\n")[0].strip() or "no route"
    raise BusError(
        f"udp_multicast: refusing group {group}: its route is not via loopback ({where}); the frames "
        "would leave this machine. Run inside a private network namespace, e.g. `unshare -n sh -c "
        "'ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo; CMD'`, "
        "or pass --allow-network to send on the network on purpose")


#: the shell lines that make a private network namespace's loopback carry IPv4 multicast
NETNS_SETUP = "ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo"


def netns_argv(argv: list[str], multicast_route: bool = True) -> list[str]:
    """``argv`` run in a new private network namespace (``unshare -n``, needs root or user
    namespaces) whose only interface is loopback: udp_multicast there cannot leave the machine."""
    setup = NETNS_SETUP if multicast_route else "ip link set lo up"
    return ["unshare", "-n", "sh", "-c", f'{setup}; exec "$@"', "sh", *argv]


def netns_available() -> str | None:
    """None when :func:`netns_argv` works here, else why not."""
    if shutil.which("unshare") is None or route_cmd() is None:
        return "no unshare or ip command (util-linux, iproute2)"
    try:
        r = subprocess.run(netns_argv(["true"]), capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.SubprocessError) as e:
        return f"unshare -n failed: {e}"
    if r.returncode != 0:
        return f"unshare -n failed: {r.stderr.strip() or r.returncode}"
    return None


def route_cmd() -> str | None:
    return shutil.which("ip") or next((p for p in ("/usr/sbin/ip", "/sbin/ip", "/usr/bin/ip") if os.path.exists(p)), None)


def describe(cfg: dict[str, Any]) -> str:
    return f"{cfg.get('interface')} {cfg.get('channel')}"


class NodeBus:
    """One node's bus: ``send`` (never raises on a bus error: counts it) and ``drain`` (non-blocking).

    ``drain`` drops the frames this process sent itself (udp_multicast loops them back).
    """

    #: frames read per drain at most (a flooded bus cannot hold a tick forever)
    MAX_DRAIN = 5000

    def __init__(self, cfg: dict[str, Any], role: str) -> None:
        kw = dict(cfg)
        self.interface = kw.get("interface")
        if self.interface == "virtual":
            kw["preserve_timestamps"] = False
            kw["receive_own_messages"] = False
        elif self.interface == "udp_multicast":
            check_multicast_local(str(kw.get("channel")), bool(kw.pop("allow_network", False)))
            kw.setdefault("fd", False)
        kw.pop("allow_network", None)
        self.tag = f"dct-hil/{role}/{os.getpid()}/{uuid.uuid4().hex[:8]}" if self.interface == "udp_multicast" else None
        try:
            self.bus = can.Bus(**kw)
        except Exception as e:  # noqa: BLE001 - python-can backends raise anything (ImportError, OSError, ...)
            hint = ""
            if self.interface == "udp_multicast" and "msgpack" in str(e):
                hint = ' (pip install "python-can[multicast]")'
            raise BusError(f"cannot open CAN interface {kw.get('interface')!r} channel {kw.get('channel')!r}: "
                           f"{type(e).__name__}: {e}{hint}") from None
        self.channel = kw.get("channel")
        self.sent = 0
        self.send_errors = 0
        self.first_send_error: str | None = None
        self.received = 0
        self.recv_errors = 0
        self.own_dropped = 0

    def send(self, msg: can.Message) -> bool:
        if self.tag is not None:
            msg.channel = self.tag
        try:
            self.bus.send(msg)
        except (can.CanError, OSError, ValueError) as e:
            self.send_errors += 1
            if self.first_send_error is None:
                self.first_send_error = f"{type(e).__name__}: {e}"
            return False
        self.sent += 1
        return True

    def drain(self) -> list[can.Message]:
        out: list[can.Message] = []
        recv = self.bus.recv
        tag = self.tag
        for _ in range(self.MAX_DRAIN):
            try:
                m = recv(0.0)
            except (can.CanError, OSError, ValueError):   # e.g. a datagram that is no CAN frame
                self.recv_errors += 1
                continue
            if m is None:
                break
            if tag is not None and m.channel == tag:
                self.own_dropped += 1
                continue
            out.append(m)
        self.received += len(out)
        return out

    def recv(self, timeout_s: float) -> can.Message | None:
        """The next frame another node sent, waiting at most ``timeout_s``; None when none came
        (virtual time: the rig waits for the TCM's acknowledgement, the TCM for the clock)."""
        recv, tag = self.bus.recv, self.tag
        end = time.monotonic() + timeout_s
        while True:
            left = end - time.monotonic()
            try:
                m = recv(max(0.0, left))
            except (can.CanError, OSError, ValueError):
                self.recv_errors += 1
                m = None
                if left > 0:
                    continue
            if m is None:
                return None
            if tag is not None and m.channel == tag:
                self.own_dropped += 1
                continue
            self.received += 1
            return m

    def counters(self) -> dict[str, Any]:
        return {"sent": self.sent, "send_errors": self.send_errors, "first_send_error": self.first_send_error,
                "received": self.received, "recv_errors": self.recv_errors, "own_dropped": self.own_dropped}

    def shutdown(self) -> None:
        try:
            self.bus.shutdown()
        except Exception:  # noqa: BLE001
            pass
