"""Monte Carlo's --set / --sweep items: the scalar Monte Carlo keys, their ranges, the sweep's
values and the configurations they make (experiments.montecarlo.cli), by hand.

README: a scalar `faults.intrinsics_error` is a +- level on fx, fy, cx, cy with random signs
(a list is the scenario's own key), `target.speed_mps` a linear motion at that speed in a
random direction; `--sweep KEY=v1,v2` makes one configuration per value, labelled by it.
Written against surviving mutants of experiments/ (docs/mutation.md).
"""

from __future__ import annotations

import pytest

from experiments.montecarlo.cli import _yaml_value, make_config, parse_sweep, split_special
from simulation.scenario import ScenarioError


def test_the_monte_carlo_keys_are_split_from_the_scenarios_own():
    generic, special = split_special(
        ["faults.intrinsics_error=0.1", "target.speed_mps = 0.05", "seed=3",
         "faults.intrinsics_error=[0.1, 0, 0, 0]"], "--set")
    assert generic == ["seed=3", "faults.intrinsics_error=[0.1, 0, 0, 0]"]
    assert special == {"faults.intrinsics_error": 0.1, "target.speed_mps": 0.05}
    assert isinstance(special["target.speed_mps"], float)
    assert split_special(["target.speed_mps=2"], "--set")[1] == {"target.speed_mps": 2.0}
    assert split_special(["target.speed_mps=0"], "--set")[1] == {"target.speed_mps": 0.0}
    assert split_special(["faults.intrinsics_error=0"], "--set")[1] == {
        "faults.intrinsics_error": 0.0}
    assert split_special(["faults.intrinsics_error=0.499"], "--set")[1] == {
        "faults.intrinsics_error": 0.499}


@pytest.mark.parametrize("item,what", [
    ("seed", "expected key=value"),
    ("target.speed_mps=[1", "value does not parse"),
    ("target.speed_mps=true", "must be a number"),
    ("target.speed_mps=fast", "must be a number"),
    ("target.speed_mps=.inf", "must be a number"),
    ("target.speed_mps=2.001", r"must be in \[0, 2\] m/s"),
    ("target.speed_mps=-0.001", r"must be in \[0, 2\] m/s"),
    ("faults.intrinsics_error=0.5", r"must be in \[0, 0.5\)"),
    ("faults.intrinsics_error=-0.01", r"must be in \[0, 0.5\)"),
    ("faults.intrinsics_error=abc", "must be a number"),
])
def test_a_bad_monte_carlo_value_is_named_with_its_flag(item, what):
    with pytest.raises(ScenarioError, match=what) as e:
        split_special([item], "--sweep")
    assert str(e.value).startswith(f"--sweep {item!r}")


def test_a_sweep_is_its_key_and_its_yaml_values():
    assert parse_sweep("faults.pixel_noise_px=0, 0.5,1") == ("faults.pixel_noise_px",
                                                             [0, 0.5, 1])
    assert parse_sweep(" faults.intrinsics_error = [0.1, 0, 0, 0],[0, 0.1, 0, 0]") == (
        "faults.intrinsics_error", [[0.1, 0, 0, 0], [0, 0.1, 0, 0]])
    for bad, what in (("faults.dropout", "expected KEY=v1"), ("=1,2", "expected KEY=v1"),
                      ("faults.dropout=", "expected KEY=v1"),
                      ("faults.dropout=[1", "do not parse")):
        with pytest.raises(ScenarioError, match=what) as e:
            parse_sweep(bad)
        assert str(e.value).startswith(f"--sweep {bad!r}")
    assert _yaml_value([0.1, [0, 1]]) == "[0.1, [0, 1]]"
    assert _yaml_value(0.5) == "0.5"


def test_a_configuration_holds_its_scenario_levels_and_label():
    c = make_config("case_study", ["faults.intrinsics_error=0.1", "seed=4"], 2.5, "lbl",
                    ("target.speed_mps", 0.05))
    assert c.label == "lbl" and c.scenario.seed == 4 and c.scenario.duration_s == 2.5
    assert c.intrinsics_level == 0.1 and c.speed_mps == 0.05
    assert (c.sweep_key, c.sweep_value) == ("target.speed_mps", 0.05)
    assert c.overrides == ["faults.intrinsics_error=0.1", "seed=4", "target.speed_mps=0.05"]
    # the scalar level is Monte Carlo's: the scenario's own key stays as the file gives it
    assert c.scenario.faults.intrinsics_error == [0.0, 0.0, 0.0, 0.0]
    c = make_config("case_study", [], None, "baseline",
                    ("faults.pixel_noise_px", 0.5))
    assert c.scenario.faults.pixel_noise_px == 0.5 and c.scenario.duration_s == 5.0
    assert c.intrinsics_level is None and c.speed_mps is None
    assert c.overrides == ["faults.pixel_noise_px=0.5"]
    c = make_config("case_study", ["faults.dropout=0.1"], None, "baseline")
    assert (c.sweep_key, c.sweep_value, c.overrides) == ("", None, ["faults.dropout=0.1"])
    assert c.scenario.faults.dropout == 0.1
