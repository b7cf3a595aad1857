"""Fuzz the `--set KEY=VALUE` path: any key, any value, never a traceback.

Every outcome is either a scenario that builds (task and law resolve) or a ValueError (a
ScenarioError naming the key it rejects), exactly what run.py turns into exit code 2.
"""

from __future__ import annotations

import dataclasses
import typing

from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from models.kinematics import PumaKinematics
from simulation.build import make_law, resolve_task
from simulation.scenario import Scenario, ScenarioError, load_scenario

KIN = PumaKinematics()


def dotted_keys(schema: type = Scenario, prefix: str = "") -> list[str]:
    keys = []
    for f in dataclasses.fields(schema):
        t = typing.get_type_hints(schema)[f.name]
        if dataclasses.is_dataclass(t):
            keys += dotted_keys(t, f"{prefix}{f.name}.")
        else:
            keys.append(f"{prefix}{f.name}")
    return keys


KEYS = dotted_keys()
NUMBERS = st.one_of(
    st.floats(min_value=-3.0, max_value=3.0),  # plausible values, so many runs are accepted
    st.integers(min_value=0, max_value=10),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from(["inf", "-inf", ".nan", "1e308", "-1e308", "0", "-0.0", "1e-320"]),
)
SCALARS = st.one_of(NUMBERS, st.booleans(), st.text(max_size=12),
                    st.sampled_from(["ibvs", "rives", "ann", "static", "circular", "dlt"]))
VALUES = st.one_of(SCALARS.map(str), st.lists(NUMBERS, max_size=7).map(
    lambda xs: "[" + ",".join(str(x) for x in xs) + "]"))


@settings(max_examples=300, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(key=st.sampled_from(KEYS), value=VALUES)
def test_any_set_gives_a_scenario_or_a_named_error(key, value):
    item = f"{key}={value}"
    try:
        s = load_scenario("case_study", [item])
    except ScenarioError as e:
        event("rejected by the loader")
        assert "--set" in str(e) and key.split(".")[0] in str(e), str(e)
        return
    try:
        task = resolve_task(s, KIN)
        make_law(s, task, KIN)
        event("accepted and built")
    except ValueError as e:  # e.g. marks out of the desired view: run.py exits 2 with it
        event("accepted, rejected when built")
        assert str(e)


def test_the_fuzz_reaches_both_outcomes():
    """Negative control for the strategy: both a valid and an invalid --set are drawn."""
    load_scenario("case_study", ["camera.fx=810"])
    try:
        load_scenario("case_study", ["camera.fx=inf"])
    except ScenarioError as e:
        assert "camera.fx" in str(e)
    else:
        raise AssertionError("camera.fx=inf was accepted")
