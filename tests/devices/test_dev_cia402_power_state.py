"""The master-side power state table, exhaustively against a reference CiA 402 slave."""

from __future__ import annotations

import itertools

import pytest
from test_dev_cia402_peer import slave_transition

from handbus.devices.cia402.power_state import HOLD, TARGETS, next_controlword, reached
from handbus.protocol.cia402 import Command, PowerState

S = PowerState
LAST_WORDS = (None, 0x00, 0x06, 0x07, 0x0F, 0x02, 0x80, 0x8F)


def walk(start: PowerState, target: PowerState, last: int | None, max_steps: int = 8):
    """Run master and reference slave together; return (states visited, words sent)."""
    state, states, words = start, [start], []
    for _ in range(max_steps):
        if reached(state, target):
            return states, words
        word = next_controlword(state, target, last)
        words.append(word)
        # the slave's automatic transitions happen on their own, whatever we send
        if state == S.NOT_READY_TO_SWITCH_ON:
            new = S.SWITCH_ON_DISABLED
        elif state == S.FAULT_REACTION_ACTIVE:
            new = S.FAULT
        else:
            new = slave_transition(state, word, last)
        last, state = word, new
        states.append(state)
    raise AssertionError(f"{start.name} -> {target.name}: no arrival, went {states}")


@pytest.mark.parametrize("start, target, last",
                         list(itertools.product(PowerState, TARGETS, LAST_WORDS)))
def test_every_walk_arrives(start, target, last):
    states, words = walk(start, target, last)
    assert reached(states[-1], target)
    # a fault reset (bit 7) is only ever sent while the drive is in FAULT
    for state, word in zip(states, words):
        if word & 0x80:
            assert state == S.FAULT
    # re-enabling never skips the full walk through SWITCH_ON_DISABLED after a quick stop
    if start == S.QUICK_STOP_ACTIVE and target == S.OPERATION_ENABLED:
        assert states[1] == S.SWITCH_ON_DISABLED


@pytest.mark.parametrize("state, target, word", [
    (S.SWITCH_ON_DISABLED, S.OPERATION_ENABLED, 0x06),
    (S.READY_TO_SWITCH_ON, S.OPERATION_ENABLED, 0x07),
    (S.SWITCHED_ON, S.OPERATION_ENABLED, 0x0F),
    (S.OPERATION_ENABLED, S.OPERATION_ENABLED, 0x0F),
    (S.OPERATION_ENABLED, S.SWITCH_ON_DISABLED, 0x00),
    (S.SWITCHED_ON, S.SWITCH_ON_DISABLED, 0x00),
    (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE, 0x02),
    (S.QUICK_STOP_ACTIVE, S.QUICK_STOP_ACTIVE, 0x02),
    (S.QUICK_STOP_ACTIVE, S.OPERATION_ENABLED, 0x00),
    (S.OPERATION_ENABLED, S.SWITCHED_ON, 0x07),
    (S.NOT_READY_TO_SWITCH_ON, S.OPERATION_ENABLED, 0x00),
])
def test_table_entries(state, target, word):
    assert next_controlword(state, target, 0x00) == word


def test_enable_from_switch_on_disabled_is_three_words():
    states, words = walk(S.SWITCH_ON_DISABLED, S.OPERATION_ENABLED, None)
    assert words == [Command.SHUTDOWN, Command.SWITCH_ON, Command.ENABLE_OPERATION]
    assert states == [S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON, S.SWITCHED_ON,
                      S.OPERATION_ENABLED]


@pytest.mark.parametrize("last", [None, 0x80, 0x8F])
def test_fault_reset_sends_bit7_low_before_high_when_the_last_word_is_unknown_or_high(last):
    states, words = walk(S.FAULT, S.OPERATION_ENABLED, last)
    assert words[:2] == [0x00, 0x80]
    assert words[2:] == [0x06, 0x07, 0x0F]


def test_fault_reset_after_a_low_word_is_an_edge_at_once():
    assert next_controlword(S.FAULT, S.OPERATION_ENABLED, 0x0F) == 0x80


def test_a_persistent_fault_gets_fresh_edges():
    words, last = [], None
    for _ in range(6):           # the drive stays in FAULT whatever we send
        last = next_controlword(S.FAULT, S.SWITCH_ON_DISABLED, last)
        words.append(last)
    assert words == [0x00, 0x80] * 3


def test_hold_words_keep_the_state():
    for state, word in HOLD.items():
        assert slave_transition(state, word, word) == state
        assert next_controlword(state, state, word) == word


@pytest.mark.parametrize("target", [S.FAULT, S.NOT_READY_TO_SWITCH_ON, S.FAULT_REACTION_ACTIVE])
def test_unreachable_targets_are_refused(target):
    with pytest.raises(ValueError, match=target.name):
        next_controlword(S.SWITCH_ON_DISABLED, target, None)
