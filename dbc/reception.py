"""What a :class:`dbc.Receiver` reports and the limits it judges by.

The kinds of rejected frame (:data:`ERROR_KINDS`), the parameters of the per-message E2E state
machine, the timeout tolerance, and :class:`MessageStatus`, the reception state of one message.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "ERROR_KINDS",
    "E2E_ERROR_KINDS",
    "E2E_WINDOW_FRAMES",
    "E2E_MAX_ERRORS",
    "E2E_RECOVERY_FRAMES",
    "TIMEOUT_TOLERANCE_S",
    "MessageStatus",
]

#: Every kind of rejected frame counted in :attr:`Receiver.errors`.
ERROR_KINDS: tuple[str, ...] = (
    "unknown_id",
    "wrong_dlc",
    "checksum",
    "counter_repeat",
    "counter_jump",
    "out_of_range",
    "malformed",
    "not_data_frame",
)

#: Rejections that count against a message's E2E state: the frame came, but its protection
#: (CRC, alive counter, length) says it cannot be trusted. Out-of-range values are a content
#: check, not E2E, and malformed input is not a frame of the message at all.
E2E_ERROR_KINDS: tuple[str, ...] = ("wrong_dlc", "checksum", "counter_repeat", "counter_jump")
#: rejections that leave the frame's counter unread: the next good frame jumps over it, and that
#: jump (rejected, as the contract says) is not counted as a second E2E error of the same fault
_COUNTER_UNREAD = frozenset(("wrong_dlc", "checksum", "malformed"))

#: E2E state machine (AUTOSAR E2E_SM style), per consumed message, over its own frames.
#: The window: the results of the last 10 frames (100 ms at the 10 ms cycle of the control
#: messages: the time the TCM's fault reactions are specified over).
E2E_WINDOW_FRAMES = 10
#: More than 2 E2E errors in the window make the message INVALID (no value, like a timeout). Two
#: isolated bad frames are tolerated: the 3-cycle timeout rides through two losses anyway and a
#: healthy bus gives practically none (CAN's own CRC catches line noise), so a 3rd within 100 ms
#: is a broken sender or gateway. A skipping or frozen counter, on every frame, is caught at its
#: 3rd bad frame (20 ms), before the timeout, and stays invalid through the timeouts that follow
#: (a jump is not taken as a sender restart while the message is E2E-invalid).
E2E_MAX_ERRORS = 2
#: An INVALID message is valid again after this many good frames in a row (one clean window:
#: 100 ms at 10 ms, 1 s for the 100 ms ECM_EngineTemp); any E2E error restarts the count, so a
#: sender that alternates good and bad frames stays invalid.
E2E_RECOVERY_FRAMES = 10

#: A message is timed out when its age exceeds ``timeout_cycles * cycle time``
#: by more than this (absorbs float rounding of ``now_s - last_rx_s``).
TIMEOUT_TOLERANCE_S = 1e-9


@dataclass(frozen=True, slots=True)
class MessageStatus:
    """Reception state of one consumed message at the time it was asked for."""

    name: str
    #: time of the last accepted frame, None if none ever was
    last_rx_s: float | None
    #: ``now_s - last_rx_s``; ``inf`` if never received
    age_s: float
    #: frames accepted
    accepted: int
    #: frames rejected for a repeated (frozen) or jumping alive counter
    counter_errors: int
    checksum_errors: int
    dlc_errors: int
    range_errors: int
    malformed: int
    #: no valid value right now (never received, older than the timeout, or E2E-invalid)
    timed_out: bool
    #: valid -> timed-out transitions seen so far
    timeouts: int
    #: too many E2E errors in the window: no value until the recovery frames came
    e2e_invalid: bool = False
    #: transitions into the E2E-invalid state so far
    e2e_invalidations: int = 0

    @property
    def errors_total(self) -> int:
        """All frames of this message rejected so far."""
        return (
            self.counter_errors + self.checksum_errors + self.dlc_errors
            + self.range_errors + self.malformed
        )
