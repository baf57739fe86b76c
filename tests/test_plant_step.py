"""The plant's step ahead of its answers (fesloop.nodes.steps.PlantStep): a lockstep plant
advances once the answer to tick k - lookahead_ticks has come, and whatever order the answers
then come in, the joint states are those of the loop that waits for every answer in turn."""

from __future__ import annotations

import numpy as np
import pytest
from msgspec.structs import replace

from fesloop.nodes.config import load_session
from fesloop.nodes.steps import ControllerStep, PlantStep, StimulatorStep, lookahead_ticks
from session_configs import write_config


@pytest.mark.parametrize("min_delay_s, period_s, expected", [
    (0.030, 0.01, 2),    # the default subject at 100 Hz: the answers to k-1 and k are not needed yet
    (0.0299, 0.01, 2),
    (0.020, 0.01, 1),    # tick k-1's level would reach a muscle exactly as tick k+1 begins: needed
    (0.0201, 0.01, 2),
    (0.009, 0.01, 0),    # shorter than a tick: every answer at once, as without lookahead
    (0.0, 0.002, 0),
    (0.030, 0.001, 29),
])
def test_the_lookahead_is_the_whole_ticks_strictly_within_the_shortest_delay(min_delay_s, period_s, expected):
    assert lookahead_ticks(min_delay_s, period_s) == expected


def _answers(config, ticks):
    """The stimulations of the offline loop (each answers its tick), and its joint states."""
    plant, controller, stimulator = PlantStep(config), ControllerStep(config), StimulatorStep(config)
    stimulator.activate()
    state, stimulations, states = plant.start(), [], []
    for tick in range(ticks):
        activation, _ = controller.update(state)
        stimulation, _ = stimulator.update(activation, tick * config.period_s)
        stimulations.append(stimulation)
        plant.answer(tick, stimulation)
        state = plant.advance()
        states.append(state)
    return stimulations, states


def test_answers_late_out_of_order_and_twice_give_the_states_of_answers_in_turn(tmp_path):
    config = load_session(write_config(tmp_path, duration_s=3.0))
    ticks = 300
    stimulations, expected = _answers(config, ticks)
    # the stimulation moved the knee: equal legs at rest would prove nothing
    assert np.ptp([s.knee.angle for s in expected]) > np.radians(10)
    plant = PlantStep(config)
    assert plant.lookahead_ticks == 2  # 30 ms delays at 100 Hz
    plant.start()
    lookahead, got = plant.lookahead_ticks, []
    for tick in range(ticks):
        needed = tick - lookahead
        if tick % 2 == 0:  # two answers at once, the newer first: it waits for the older one
            if needed + 1 >= 0:
                assert plant.answer(needed + 1, stimulations[needed + 1])
            if needed >= 0:
                assert plant.answer(needed, stimulations[needed])
        elif needed >= 0:  # a second answer to a tick answered already counts for nothing
            assert not plant.answer(needed, replace(stimulations[0], tick=needed))
        # nor one to a tick whose state is not out yet
        assert not plant.answer(tick + 1, replace(stimulations[0], tick=tick + 1))
        got.append(plant.advance())
    assert got == expected


def test_advancing_before_the_needed_answer_is_refused(tmp_path):
    plant = PlantStep(load_session(write_config(tmp_path, duration_s=1.0)))
    plant.start()
    for _ in range(plant.lookahead_ticks):  # the first ticks need no answer yet
        plant.advance()
    with pytest.raises(RuntimeError, match="tick 0 is not answered yet"):
        plant.advance()


def test_an_answer_given_up_on_is_zero_from_its_tick_and_a_late_one_changes_nothing(tmp_path):
    config = load_session(write_config(tmp_path, duration_s=3.0))
    ticks, lost = 200, 120
    stimulations, answered_in_full = _answers(config, ticks)
    zero = replace(stimulations[0], **{m: replace(getattr(stimulations[0], m), level=0.0)
                                      for m in ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor")})
    in_turn, ahead = PlantStep(config), PlantStep(config)
    in_turn.start(), ahead.start()
    expected, got = [], []
    for tick in range(ticks):
        in_turn.answer(tick, replace(zero, tick=tick) if tick == lost else stimulations[tick])
        expected.append(in_turn.advance())
        needed = tick - ahead.lookahead_ticks
        if needed == lost:
            assert ahead.give_up(lost)  # something was held until then
            assert not ahead.answer(lost, stimulations[lost])  # it came after all: too late
        elif needed >= 0:
            ahead.answer(needed, stimulations[needed])
        got.append(ahead.advance())
    assert got == expected
    assert got[lost + 3:] != answered_in_full[lost + 3:]  # the lost answer's zero moved the leg
