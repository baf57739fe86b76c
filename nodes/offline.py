"""The session's closed loop in one process, without the bus: the reference for lockstep.

`run_offline(config)` composes the three steps the nodes host (`fesloop.nodes.steps`) in the
order of one lockstep tick: the plant's joint state k, the controller's answer at
t_k = k / rate_hz, the stimulator's delivery of it, which the plant holds over [t_k, t_k+1).
A lockstep session runs exactly these calls, one per node, so it records these joint states;
its plant answers and advances in another order (ahead of the answers by the muscles' delay),
which gives the same states bit for bit (`fesloop.nodes.steps`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fesloop.leg.layout import MUSCLES
from fesloop.nodes.config import SessionConfig
from fesloop.nodes.steps import ControllerStep, PlantStep, StimulatorStep

__all__ = ["OfflineResult", "run_offline"]


@dataclass(frozen=True)
class OfflineResult:
    """Per tick: time (s), measured angles/velocities (rad, rad/s), references (rad), the
    controller's levels and the delivered levels (MUSCLES order)."""

    time: np.ndarray
    measured: np.ndarray  # (n, 4): hip_angle, knee_angle, hip_velocity, knee_velocity
    reference: np.ndarray  # (n, 2): hip, knee angle
    commanded: np.ndarray  # (n, 4)
    delivered: np.ndarray  # (n, 4)


def run_offline(config: SessionConfig, ticks: int | None = None) -> OfflineResult:
    ticks = config.ticks if ticks is None else ticks
    plant, controller, stimulator = PlantStep(config), ControllerStep(config), StimulatorStep(config)
    stimulator.activate()
    dt = config.period_s
    measured = np.zeros((ticks + 1, 4))
    references = np.zeros((ticks + 1, 2))
    commanded = np.zeros((ticks + 1, 4))
    delivered = np.zeros((ticks + 1, 4))
    state = plant.start()
    for tick in range(ticks + 1):
        activation, reference = controller.update(state)
        stimulation, _ = stimulator.update(activation, tick * dt)
        measured[tick] = (state.hip.angle, state.knee.angle, state.hip.velocity, state.knee.velocity)
        references[tick] = (reference.hip.angle, reference.knee.angle)
        commanded[tick] = [getattr(activation, muscle) for muscle in MUSCLES]
        delivered[tick] = [getattr(stimulation, muscle).level for muscle in MUSCLES]
        if tick < ticks:
            plant.answer(tick, stimulation)
            state = plant.advance()
    return OfflineResult(time=np.arange(ticks + 1) * dt, measured=measured, reference=references,
                         commanded=commanded, delivered=delivered)
