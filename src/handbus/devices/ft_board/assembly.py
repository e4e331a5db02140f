"""Pairing of F/T sample frames A (gauges 0-2) and B (gauges 3-5) into whole samples.

The board sends A then B with the same sequence number and status byte. Frames of one node
keep their order on CAN, so a sample is whole only when B directly follows its A. Every
sample the board sent ends up in exactly one counter (while fewer than 256 samples in a row
are lost, the limit of a u8 sequence):

- ``samples`` (via the caller): A and B arrived and agree;
- ``torn_samples``: some but not all of it arrived, or A and B disagree on the status byte
  (then they are not halves of the same acquisition): dropped;
- ``sequence_gaps``: samples of which no frame arrived at all, from jumps in the sequence.

A frame repeating the sequence number of the sample before it is a duplicate (CAN can
deliver a frame twice when the last bit of its end-of-frame is disturbed): it is counted in
``duplicate_frames`` and dropped, so no sample is delivered twice.
"""

from __future__ import annotations

from dataclasses import dataclass

from handbus.protocol.ft_board import SampleHalf


@dataclass
class FtCounters:
    samples: int = 0            # whole samples delivered (valid or not)
    saturated_samples: int = 0  # of those, with at least one saturated gauge
    fault_samples: int = 0      # of those, with the board fault bit set
    torn_samples: int = 0
    sequence_gaps: int = 0      # samples missing entirely (sum of sequence jumps)
    malformed_frames: int = 0   # sample frames with a wrong DLC or counts > 4095
    duplicate_frames: int = 0   # frames repeating the previous sequence number, dropped
    unconverted_samples: int = 0  # whole samples dropped because configure() had not run


class SampleAssembler:
    """Feed it decoded halves in arrival order; ``on_b`` returns the whole samples."""

    __slots__ = ("_counters", "_pending", "_last_sequence")

    def __init__(self, counters: FtCounters):
        self._counters = counters
        self._pending: tuple[SampleHalf, float] | None = None  # A waiting for its B
        self._last_sequence: int | None = None

    def reset(self) -> None:
        """Forget the pending A and the sequence history (stream restarted)."""
        self._pending = None
        self._last_sequence = None

    @property
    def pending(self) -> bool:
        """An A frame is waiting for its B."""
        return self._pending is not None

    def _is_duplicate(self, sequence: int) -> bool:
        if sequence == self._last_sequence:
            self._counters.duplicate_frames += 1
            return True
        return False

    def _new_sequence(self, sequence: int) -> None:
        last = self._last_sequence
        if last is not None:
            self._counters.sequence_gaps += (sequence - last - 1) & 0xFF
        self._last_sequence = sequence

    def on_a(self, half: SampleHalf, timestamp: float) -> None:
        if self._is_duplicate(half.sequence):
            return
        if self._pending is not None:  # the previous A never got its B
            self._counters.torn_samples += 1
        self._new_sequence(half.sequence)
        self._pending = (half, timestamp)

    def on_b(self, half: SampleHalf) -> tuple[SampleHalf, float] | None:
        """The matching A and its timestamp when ``half`` completes a sample, else None."""
        pending = self._pending
        if pending is None and self._is_duplicate(half.sequence):
            return None
        self._pending = None
        if pending is not None and pending[0].sequence == half.sequence:
            if pending[0].status == half.status:
                return pending
            self._counters.torn_samples += 1  # A and B of different acquisitions
            return None
        if pending is not None:  # the A lost its B, and this B lost its A
            self._counters.torn_samples += 1
        self._counters.torn_samples += 1
        self._new_sequence(half.sequence)
        return None
