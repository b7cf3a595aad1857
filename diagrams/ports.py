"""Port layouts shared by the servo diagram's systems, and the input check they all use."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, Context, InputPort, LeafSystem

from models.kinematics import RevoluteChain


class NonFiniteInputError(RuntimeError):
    """A LeafSystem received NaN or inf on an input port."""


def check_port_value(system: LeafSystem, port: InputPort, context: Context, value) -> np.ndarray:
    """`value` (read from `port`, e.g. a pose from an abstract port) as a float array; raise
    NonFiniteInputError naming system, port and time if it has NaN or inf."""
    value = np.asarray(value, dtype=float)
    if not np.isfinite(value).all():
        bad = np.flatnonzero(~np.isfinite(value)).tolist()
        raise NonFiniteInputError(
            f"{system.get_name()}: input port '{port.get_name()}' has non-finite values at "
            f"indices {bad[:8]} at t = {context.get_time():.4f} s"
        )
    return value


def constant_features(system: LeafSystem, uv_desired, num_points: int) -> np.ndarray | None:
    """The desired features given at construction, (N, 2) px read-only (None: not given,
    read from the uv_desired input); a non-finite value is refused naming `system`."""
    if uv_desired is None:
        return None
    uv = np.array(uv_desired, dtype=float).reshape(num_points, 2)
    if not np.isfinite(uv).all():
        raise ValueError(f"{system.get_name()}: uv_desired must be finite")
    uv.setflags(write=False)
    return uv


def read_finite_inputs(
    system: LeafSystem, ports: list[InputPort], context: Context
) -> list[np.ndarray]:
    """Evaluate vector input ports, with one finiteness check over all of them; a non-finite
    value raises NonFiniteInputError naming system, port and time (check_port_value)."""
    values = [port.Eval(context) for port in ports]
    if not np.isfinite(np.concatenate(values)).all():
        for port, value in zip(ports, values, strict=True):
            check_port_value(system, port, context, value)
    return values


def declare_state_outputs(
    system: LeafSystem, layout: dict[str, np.ndarray]
) -> tuple[dict[str, int], dict]:
    """One discrete-state group per named output (initial value layout[name]) and a state
    output port for each: Drake copies the state to the port in C++, so evaluating an
    output (a logger, a consumer) runs no Python. Returns ({name: group index},
    {name: OutputPort})."""
    groups, ports = {}, {}
    for name, x0 in layout.items():
        groups[name] = system.DeclareDiscreteState(BasicVector(x0))  # (converts to float)
        ports[name] = system.DeclareStateOutputPort(name, groups[name])
    return groups, ports


def declare_state_slices(
    system: LeafSystem, state_index, layout: dict[str, int], start: int
) -> dict:
    """Declare one vector output port per named slice of a discrete state group, the slices
    laid out in order from index `start`.

    The ports depend on that state only, so they are recomputed only when a discrete update
    changes it (once per camera frame), not at every plant step. Returns {name: OutputPort}.
    """
    ticket = {system.discrete_state_ticket(state_index)}
    ports = {}
    for name, size in layout.items():
        ports[name] = system.DeclareVectorOutputPort(
            name, size, _slice_calc(state_index, start, size), prerequisites_of_calc=ticket
        )
        start += size
    return ports


def _slice_calc(state_index, start: int, size: int):
    def calc(context: Context, output) -> None:
        x = context.get_discrete_state(state_index).get_value()
        output.SetFromVector(x[start : start + size])

    return calc


def camera_pose_from_state(state_port: InputPort, context: Context,
                           chain: RevoluteChain) -> np.ndarray:
    """X_WC (4x4) of a camera at the end of the arm's joint chain (`chain`, to the camera
    frame C: models.kinematics.RevoluteChain), at the joint positions q = x[:6] rad of the
    arm's state x = [q; v] (12,) on `state_port`. Not checked: a non-finite q gives NaNs
    (the caller names the port, check_port_value)."""
    return chain.pose(state_port.Eval(context)[:6])
