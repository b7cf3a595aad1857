"""The new laws in the registry (simulation/build.py), the scenario sections that configure
them (simulation/scenario.py) and `run.py versus --controllers all`."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.ibvs2half import Ibvs2HalfLaw
from controllers.partitioned import PartitionedLaw
from controllers.pbvs import PbvsLaw
from experiments import versus
from simulation.build import make_law, resolve_task
from simulation.scenario import CONTROLLERS, ScenarioError, load_scenario
from vision.transforms import invert_pose


def _law(kin, *items):
    s = load_scenario("case_study", list(items))
    return make_law(s, resolve_task(s, kin), kin)


def test_the_scenario_keys_reach_each_law(kin, case_task):
    law = _law(kin, "controller.name=pbvs", "controller.pbvs.gain=3",
               "controller.pbvs.pose=ground_truth", "controller.pbvs.max_rms_px=7")
    assert isinstance(law, PbvsLaw) and law.pose == "ground_truth" and law.max_rms_px == 7.0
    assert law.schedule(np.ones(6)) == 3.0 and law.memory_size() == 0
    np.testing.assert_allclose(law.X_CdT, invert_pose(case_task.X_TCd), atol=1e-15)
    est = _law(kin, "controller.name=pbvs")
    assert est.pose == "estimated" and est.memory_size() == 13 and est.max_rms_px == 20.0
    # Taught by showing: PnP on the exact desired image gives the true desired pose.
    np.testing.assert_allclose(est.X_CdT, invert_pose(case_task.X_TCd), atol=1e-9)
    law = _law(kin, "controller.name=ibvs2half", "controller.ibvs2half.gain=2.5")
    assert isinstance(law, Ibvs2HalfLaw) and law.schedule(np.ones(6)) == 2.5
    law = _law(kin, "controller.name=partitioned", "controller.partitioned.gain=1.5",
               "controller.partitioned.rotation_gain=2.5",
               "controller.partitioned.translation_gain=0.5")
    assert isinstance(law, PartitionedLaw) and law.schedule(np.ones(6)) == 1.5
    assert (law.rotation_gain, law.translation_gain) == (2.5, 0.5)


@pytest.mark.parametrize("item,key", [
    ("controller.pbvs.pose=guess", "controller.pbvs.pose"),
    ("controller.pbvs.max_rms_px=0", "controller.pbvs.max_rms_px"),
    ("controller.ibvs2half.gain=0", "controller.ibvs2half.gain"),
    ("controller.partitioned.rotation_gain=-1", "controller.partitioned.rotation_gain"),
    ("controller.partitioned.translation_gain=1e9", "controller.partitioned.translation_gain"),
    ("controller.name=pbvss", "controller.name"),
])
def test_bad_values_name_their_key(item, key):
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        load_scenario("case_study", [item])


def test_versus_all_lists_every_law_and_the_table_has_the_retreat():
    assert versus.parse_controllers("all") == list(CONTROLLERS)
    assert {"pbvs", "ibvs2half", "partitioned"} <= set(CONTROLLERS)
    assert versus.parse_controllers("ibvs, pbvs") == ["ibvs", "pbvs"]
    row = {k: None for k, _, _ in versus.COLUMNS} | {"controller": "pbvs", "status": "converged",
                                                      "max_camera_retreat_m": 0.0123}
    text = versus.format_table([row], 1.0)
    assert "retreat (m)" in text and "0.012" in text
