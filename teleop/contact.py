"""Contact detection with hysteresis and debounce.

Two signals, one rule. ``method: force`` watches the measured tissue force ``f_e`` (N; the
experiments used a 0.3 N threshold); ``method: position`` watches the penetration
``x_s - x_e`` (m) of the slave past the measured heart surface, as the paper's simulation did.
Contact starts when the signal has stayed above ``enter_threshold`` for ``enter_debounce_s`` and
ends when it has stayed below ``exit_threshold`` (<= enter) for ``exit_debounce_s``. Between the
two thresholds nothing changes: hysteresis. So a switch follows the previous one by at least the
debounce of its direction.

Why two debounce times: out of contact the slave model ignores the tissue force, so every
millisecond spent confirming a contact is a millisecond of unopposed penetration, which the
light contact model then receives at once as a force step. Entering wants a short debounce (none
by position; a few ms by force, against noise spikes); leaving can wait longer, so that one
heartbeat pulling away from the tool does not end the contact.
"""

from __future__ import annotations


class ContactDetector:
    __slots__ = ("enter_threshold", "exit_threshold", "enter_debounce_s", "exit_debounce_s", "in_contact",
                 "_pending_since_s", "switches")

    def __init__(self, enter_threshold: float, exit_threshold: float, enter_debounce_s: float, exit_debounce_s: float) -> None:
        if exit_threshold > enter_threshold:
            raise ValueError(f"exit_threshold {exit_threshold} must not exceed enter_threshold {enter_threshold}")
        if enter_debounce_s < 0.0 or exit_debounce_s < 0.0:
            raise ValueError(f"debounce times must be >= 0, got {enter_debounce_s} and {exit_debounce_s}")
        self.enter_threshold = enter_threshold
        self.exit_threshold = exit_threshold
        self.enter_debounce_s = enter_debounce_s
        self.exit_debounce_s = exit_debounce_s
        self.in_contact = False
        self._pending_since_s: float | None = None
        self.switches = 0

    def update(self, t_s: float, value: float) -> bool:
        """Feed one sample; return True if the contact state changed."""
        wants_change = (value < self.exit_threshold) if self.in_contact else (value > self.enter_threshold)
        if not wants_change:
            self._pending_since_s = None
            return False
        if self._pending_since_s is None:
            self._pending_since_s = t_s
        debounce = self.exit_debounce_s if self.in_contact else self.enter_debounce_s
        if t_s - self._pending_since_s + 1e-12 < debounce:
            return False
        self.in_contact = not self.in_contact
        self._pending_since_s = None
        self.switches += 1
        return True

    def reset(self) -> None:
        """Out of contact, nothing pending (the switch count stays)."""
        self.in_contact = False
        self._pending_since_s = None
